"""Plots of an Optuna study: optimization history, parameter importances, intermediate values."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

from ..io import atomic_path, make_dir


def save_plots(study, out_dir: str | os.PathLike, target_name: str) -> list[Path]:
    """Optimization history, parameter importances and intermediate values (pruning curves) as PNG
    (matplotlib) and, when plotly is installed, as one self-contained ``study.html``. A plot that
    cannot be drawn (e.g. importances with fewer than two complete trials) is skipped."""
    import optuna

    out = Path(out_dir)
    make_dir(out)
    done = [t for t in study.get_trials(deepcopy=False) if t.state == optuna.trial.TrialState.COMPLETE]
    written: list[Path] = []
    evaluator = lambda: optuna.importance.FanovaImportanceEvaluator(seed=0)
    specs = [
        ("optimization_history", True, lambda v: v.plot_optimization_history(study, target_name=target_name)),
        (
            "param_importances",
            len(done) >= 2,
            lambda v: v.plot_param_importances(study, evaluator=evaluator(), target_name=target_name),
        ),
        ("intermediate_values", True, lambda v: v.plot_intermediate_values(study)),
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ExperimentalWarning of the matplotlib backend, empty-plot notes
        import matplotlib

        if not os.environ.get("MPLBACKEND"):
            matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from optuna.visualization import matplotlib as vm

        for name, ok, make in specs:
            if not ok:
                continue
            try:
                ax = make(vm)
            except (ValueError, RuntimeError) as e:
                print(f"optuna: plot {name} skipped ({e})")
                continue
            fig = (ax.flat[0] if hasattr(ax, "flat") else ax).figure
            fig.set_size_inches(9, 5)
            fig.tight_layout()
            path = _save_atomic(out / f"{name}.png", lambda p: fig.savefig(p, dpi=100, format="png"))  # noqa: B023
            plt.close(fig)
            written.append(path)
        try:
            import plotly  # noqa: F401
        except ImportError:
            print("optuna: plotly is not installed; PNG plots only (pip install plotly for study.html)")
            return written
        from optuna import visualization as vp

        parts = []
        for _name, ok, make in specs:
            if not ok:
                continue
            try:
                fig = make(vp)
            except (ValueError, RuntimeError):
                continue
            parts.append(fig.to_html(full_html=False, include_plotlyjs=not parts))
        if parts:
            html = (
                f"<!doctype html><html><head><meta charset='utf-8'><title>{study.study_name}</title></head>"
                f"<body><h1>Optuna study {study.study_name}</h1>" + "\n".join(parts) + "</body></html>"
            )
            written.append(_save_atomic(out / "study.html", lambda p: Path(p).write_text(html)))
    return written


def _save_atomic(path: Path, write) -> Path:
    with atomic_path(path, suffix=path.suffix) as tmp:
        write(tmp)
    return path
