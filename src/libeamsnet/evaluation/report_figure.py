"""The README's figure: one test mission's speed per method, and the error through outages by duration.

Left: the speed over one test mission of ``plots/speed/<pattern>.csv`` (the evaluate stage's plot data):
the reference, LiBeamsNet, MMSE and LS with four beams. Right: the speed RMSE over the outage pings
against the outage's duration, per estimator (outage/summary.json), on a log scale.
"""

from __future__ import annotations

import csv
from pathlib import Path

from ..errors import DataError
from ..io import atomic_path
from .report import SPEED_DIR, Results

# drawn in this order, the reference last (on top)
SPEED_METHODS = {"mmse": "MMSE", "libeamsnet": "LiBeamsNet", "ls4": "LS 4 beams", "reference": "reference"}
OUTAGE_LINES = {
    "ekf": "filter (ekf)",
    "hybrid": "hybrid",
    "history": "history",
    "libeamsnet": "LiBeamsNet",
    "mmse": "MMSE",
    "ins": "IMU only (ins)",
    "hold": "hold",
}
COLORS = {  # one colour per method in both panels
    "reference": "black",
    "mmse": "tab:orange",
    "libeamsnet": "tab:red",
    "ls4": "tab:green",
    "ekf": "tab:blue",
    "hybrid": "tab:cyan",
    "history": "tab:purple",
    "ins": "tab:brown",
    "hold": "tab:gray",
}
FIGURE_PATTERN = "missing-2-4"  # the fore/aft pair: no remaining beam sees the forward speed
DPI = 80


def figure_pattern(res: Results, wanted: str | None) -> str:
    if wanted is None:
        return FIGURE_PATTERN if FIGURE_PATTERN in res.patterns else res.patterns[0]
    if wanted not in res.patterns:
        raise DataError(res.folder, "pattern", f"{wanted} has no results here (have {res.patterns})")
    return wanted


def read_speed(path: Path) -> dict[str, tuple[list[float], list[float]]]:
    """The first mission of a speed plot CSV (sample,time,mission,method,speed): method -> (time, speed)."""
    out: dict[str, tuple[list[float], list[float]]] = {}
    try:
        with open(path, newline="") as f:
            rows = csv.DictReader(f)
            missing = {"time", "mission", "method", "speed"} - set(rows.fieldnames or ())
            if missing:
                raise DataError(path, "header", f"lacks the columns {sorted(missing)}")
            first = None
            for line, r in enumerate(rows, start=2):
                first = r["mission"] if first is None else first
                if r["mission"] != first or r["method"] not in SPEED_METHODS:
                    continue
                try:
                    t, v = float(r["time"]), float(r["speed"])
                except ValueError:
                    raise DataError(
                        path, f"line {line}", f"expected numbers, got {r['time']!r}, {r['speed']!r}"
                    ) from None
                ts, vs = out.setdefault(r["method"], ([], []))
                ts.append(t)
                vs.append(v)
    except FileNotFoundError:
        raise DataError(path, "file", "does not exist (run the evaluate stage: dvc repro)") from None
    if "reference" not in out:
        raise DataError(path, "method", "no 'reference' rows")
    return out


def overview_png(res: Results, path: str | Path, pattern: str | None = None) -> Path:
    """Draw the two panels for ``pattern`` (default missing-2-4 where it was run) into ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pattern = figure_pattern(res, pattern)
    speed = read_speed(res.folder / SPEED_DIR / f"{pattern}.csv")
    fig, (left, right) = plt.subplots(1, 2, figsize=(10.5, 3.6), gridspec_kw={"width_ratios": [1.6, 1]})
    for method, label in SPEED_METHODS.items():
        if method in speed:
            t, v = speed[method]
            ref = method == "reference"
            left.plot(t, v, lw=1.6 if ref else 0.8, label=label, color=COLORS[method], zorder=3 if ref else 2)
    left.set(xlabel="time [s]", ylabel="speed [m/s]", title=f"{pattern}: one test mission")
    top = max(max(v) for _, v in speed.values())
    left.set_ylim(top=1.22 * top)  # room for the legend above the lines
    left.legend(fontsize=8, ncol=4, loc="upper center")
    durations = [float(d) for d in res.durations]
    for method, label in OUTAGE_LINES.items():
        ys = [res.outage_rmse(method, pattern, d) for d in res.durations]
        if any(y is not None for y in ys):
            ys = [float("nan") if y is None else y for y in ys]
            right.plot(durations, ys, marker="o", ms=3, label=label, color=COLORS[method])
    right.set(xscale="log", yscale="log", xlabel="outage duration [s]", ylabel="speed RMSE [m/s]")
    right.set_title(f"{pattern}: beam outages")
    right.set_xticks(durations, [f"{d:g}" for d in durations])
    right.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    for ax in (left, right):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=DPI, metadata={"Software": None})  # no version string: same bytes
    plt.close(fig)
    return path
