"""Shared helpers for the MLflow tests: throwaway sqlite stores, tiny LiBeamsNet models, fake metrics.

Creating an MLflow sqlite schema takes seconds (alembic migrations), so one empty store is made per
session and copied for each test (``store`` fixture).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from .paths import REPO  # noqa: F401 (re-exported for the tests that run scripts)


def _quiet_env(env: dict) -> dict:
    env = dict(env)
    env.setdefault("MLFLOW_ENABLE_ASYNC_LOGGING", "false")
    env["PYTHONWARNINGS"] = "ignore"
    env.pop("MLFLOW_TRACKING_URI", None)
    return env


@pytest.fixture(scope="session")
def template_db(tmp_path_factory) -> Path:
    from mlflow import MlflowClient

    db = tmp_path_factory.mktemp("mlflow-template") / "mlflow.db"
    client = MlflowClient(f"sqlite:///{db}")
    client.search_experiments(max_results=1)
    client.search_registered_models(max_results=1)
    return db


@contextlib.contextmanager
def copied_store(template_db: Path, mlruns: Path) -> Iterator[str]:
    """A copy of the empty template store at ``mlruns``/mlflow.db, the process's tracking URI for the
    block (models:/ URIs resolve there, never to a stray ./mlflow.db); yields its URI."""
    import mlflow

    mlruns.mkdir(parents=True, exist_ok=True)
    shutil.copy(template_db, mlruns / "mlflow.db")
    uri = f"sqlite:///{mlruns / 'mlflow.db'}"
    previous = mlflow.get_tracking_uri()
    mlflow.set_tracking_uri(uri)
    try:
        yield uri
    finally:
        mlflow.set_tracking_uri(previous)


@pytest.fixture
def store(tmp_path, template_db, monkeypatch) -> str:
    """A fresh (copied) sqlite store in tmp_path/mlruns; returns its URI. MLFLOW_TRACKING_URI unset."""
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.delenv("LIBEAMSNET_MLFLOW_DIR", raising=False)
    with copied_store(template_db, tmp_path / "mlruns") as uri:
        yield uri


def tiny_model(pattern: str = "missing-2-4", seed: int = 0):
    """A small random LiBeamsNet (real architecture, narrow layers)."""
    import torch

    from libeamsnet.models.config import ModelConfig
    from libeamsnet.models.net import LiBeamsNet
    from libeamsnet.patterns import get_pattern

    torch.manual_seed(seed)
    return LiBeamsNet(ModelConfig(conv_filters=2, hidden=[8], dropout=0.2), get_pattern(pattern)).eval()


def fake_metrics(pattern: str, vaf: float, rmse: float = 0.05) -> dict:
    """Shaped like evaluation.py's metrics.json."""
    from libeamsnet.patterns import get_pattern

    p = get_pattern(pattern)
    block = lambda v, r: {
        "rmse": r,
        "mae": r * 0.8,
        "rmse_pct": r * 100,
        "mae_pct": r * 80,
        "r2": 0.9,
        "vaf": v,
        "n": 50,
    }
    split = lambda: {
        "model": block(vaf, rmse),
        "ls4": block(99.5, 0.01),
        "mmse": block(80.0, 0.2),
        "imu_ablation": block(vaf - 5, rmse * 2),
        "missing_beam_rmse": {"model": 0.03, "ls4": 0.01, "mmse": 0.1, "imu_ablation": 0.06},
    }
    return {
        "pattern": pattern,
        "available": list(p.available),
        "missing": list(p.missing),
        "plot_split": "test",
        "mmse_error_model": True,
        "val": split(),
        "test": split(),
    }


def run_python(code: str, *args: str, timeout: float = 180, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter (this venv), from the repository root."""
    return subprocess.run(
        [sys.executable, "-c", code, *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=_quiet_env(env if env is not None else os.environ),
    )


def register_champions(uri, patterns, source="simulated", seed0=0, tilt=20.0):
    """Tiny random LiBeamsNets logged, registered and promoted (champion) for ``patterns``."""
    from libeamsnet.mlops import publish, registry, runs
    from libeamsnet.mlops import store as st

    t = runs.Tracker.open(st.TrackingConfig(), uri=uri)
    parent = t.get_or_create_parent(f"predict-test-{seed0}", {"data_source": source})
    for i, p in enumerate(patterns):
        run_id = t.start_child_run(p, parent, {"window.alignment": "forward", "synthesize.tilt_deg": tilt})
        publish.log_evaluation(
            t,
            run_id,
            fake_metrics(p, 90.0),
            [],
            tiny_model(p, seed=seed0 + i),
            publish.ModelSource(p, source, tilt_deg=tilt),
        )
    registry.promote(list(patterns), source, t.client)
    return t


def register_tree_champion(uri, pattern="missing-2-4", source="simulated", tilt=20.0):
    """A small gbt family model (mlops.family_flavor) registered and promoted as ``pattern``'s champion;
    -> (the fitted model, its version). Its windows: 1 m/s forward plus the window's mean acc."""
    import numpy as np

    from libeamsnet.mlops import family_flavor, registry, runs
    from libeamsnet.mlops import store as st
    from libeamsnet.models.families import gbt
    from libeamsnet.patterns import get_pattern
    from libeamsnet.physics.beams import beam_matrix

    p, H = get_pattern(pattern), beam_matrix(tilt)
    rng = np.random.default_rng(0)
    acc = rng.normal(0, 0.3, (400, 3, 100)) + np.array([0, 0, -9.81])[None, :, None]
    v = np.column_stack([1 + acc[:, 0].mean(1), acc[:, 1].mean(1), np.zeros(400)])
    split = {"acc": acc, "gyro": rng.normal(0, 0.01, (400, 3, 100)), "v": v, "beams_meas": v @ H.T}
    fitted = gbt.fit(p, split, split, H, {"n_estimators": 30, "min_data_in_leaf": 5})
    t = runs.Tracker.open(st.TrackingConfig(), uri=uri)
    run_id = t.start_child_run(p.name, t.get_or_create_parent(f"tree-{pattern}", {"data_source": source}), {})
    with t.active_run(run_id):
        info = family_flavor.log_model(family_flavor.FamilyServing(fitted, tilt, 100))
    mv = registry.register_version(run_id, info.model_uri, p.name, 90.0, source, client=t.client)
    t.client.set_model_version_tag(registry.model_name(p.name), mv.version, "family", "gbt")
    registry.promote([p.name], source, t.client)
    return fitted, str(mv.version)
