"""Throwaway DVC pipelines: a copy of the project with a tiny params.yaml, and ``dvc`` run in it."""

from __future__ import annotations

import copy
import os
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

from .paths import REPO

# Small enough for seconds-long pipeline runs, big enough for every split to have windows.
TINY = {
    "simulator": {"days": {"train": {"seconds": 240}, "test": {"seconds": 60}}},
    "train": {"epochs": 1, "warmup_epochs": 0, "progress_bar": False},
    "patterns": ["missing-2-4", "missing-1-2-3"],
    "outage": {
        "durations_s": [5, 10],
        "lead_s": 10.0,
        "gap_s": 5.0,
        "min_outages": 2,  # 60-s val: 2-3 outages
        "hybrid_adapt_s": 10.0,
    },  # <= lead_s (the lead window must not reach the previous outage)
    "history": {"epochs": 2, "lead_s": 10.0, "max_outage_s": 10.0},
    "tracking": {"enabled": False},  # the MLflow tests turn it on with their own store
}


def merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = merge(out.get(k) or {}, v) if isinstance(v, dict) else copy.deepcopy(v)
    return out


def tiny_params_dict(extra: dict | None = None) -> dict:
    base = yaml.safe_load((REPO / "params.yaml").read_text())
    return merge(merge(base, TINY), extra or {})


def make_pipeline_repo(dest: Path, params: dict) -> Path:
    """A throwaway copy of the project (dvc.yaml, pipelines/, src/) with its own params.yaml."""
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copy(REPO / "dvc.yaml", dest / "dvc.yaml")
    for d in ("pipelines", "src"):
        shutil.copytree(REPO / d, dest / d, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    (dest / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    subprocess.run([sys.executable, "-m", "dvc", "init", "--no-scm", "-q"], cwd=dest, check=True, env=dvc_env())
    subprocess.run(
        [sys.executable, "-m", "dvc", "config", "core.analytics", "false"], cwd=dest, check=True, env=dvc_env()
    )
    shutil.copytree(REPO / ".dvc/plots", dest / ".dvc/plots", dirs_exist_ok=True)  # the custom plot templates
    return dest


def dvc_env() -> dict:
    """`python` in dvc.yaml commands must be this interpreter (the venv's)."""
    env = dict(os.environ)
    # The throwaway pipelines choose their store in params.yaml; an inherited MLFLOW_TRACKING_URI (which
    # mlflow.set_tracking_uri exports for child processes) would override it.
    for key in ("MLFLOW_TRACKING_URI", "MLFLOW_REGISTRY_URI"):
        env.pop(key, None)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.setdefault("MPLBACKEND", "Agg")
    return env


def dvc(repo: Path, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, "-m", "dvc", *args], cwd=repo, env=dvc_env(), capture_output=True, text=True)
    if check and r.returncode != 0:
        raise AssertionError(f"dvc {' '.join(args)} failed ({r.returncode}):\n{r.stdout}\n{r.stderr}")
    return r
