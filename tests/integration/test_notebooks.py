"""The notebooks run top to bottom on a tiny pipeline output, and are committed without outputs.

The tiny output is made with the project's own stages and functions, in tmp_path: the download,
synthesize, window, train (two patterns, 1 epoch, with their MLflow runs), evaluate (log + register)
and promote stages, as dvc.yaml runs them, into a temp sqlite store.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import pytest
import yaml

from helpers.paths import REPO, SHARED_DATA
from helpers.pipeline import tiny_params_dict
from libeamsnet.cli import command_main

NOTEBOOKS = ("01-data.ipynb", "02-results.ipynb")
PATTERNS = ["missing-2-4", "missing-1-2-3"]


def stage(name: str, *argv: str):
    return command_main(name)(list(argv))


@pytest.fixture(scope="module")
def tiny_pipeline(tmp_path_factory, template_db):
    """<tmp>/repo: params.yaml, data/{raw,beams,windows}, models/, metrics/ and an MLflow store with a
    champion for each of PATTERNS."""
    for mod in ("nbformat", "nbclient", "ipykernel"):  # before the (slow) build
        pytest.importorskip(mod, reason="the notebook tests need nbformat, nbclient, ipykernel")
    import mlflow

    repo = tmp_path_factory.mktemp("nb") / "repo"
    repo.mkdir()
    shutil.copy(REPO / "dvc.yaml", repo / "dvc.yaml")
    params = tiny_params_dict(
        {"patterns": PATTERNS, "tracking": {"enabled": True}, "train": {"compile_optimizer": False, "batch_size": 32}}
    )
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    (repo / "mlruns").mkdir()
    shutil.copy(template_db, repo / "mlruns" / "mlflow.db")
    uri = f"sqlite:///{repo / 'mlruns' / 'mlflow.db'}"
    old_cwd, old_env, old_uri = Path.cwd(), os.environ.get("MLFLOW_TRACKING_URI"), mlflow.get_tracking_uri()
    os.chdir(repo)
    os.environ["MLFLOW_TRACKING_URI"] = uri
    mlflow.set_tracking_uri(uri)
    try:
        stage("download", "--params", "params.yaml", "--set", "download.progress=false")
        stage("synthesize", "--params", "params.yaml")
        stage("window", "--params", "params.yaml")
        stage("train", "--params", "params.yaml", "--metrics", "metrics/train.json")
        stage("evaluate", "--params", "params.yaml")
        stage("promote", "--params", "params.yaml", "--set", "promote.guard=false")  # 1-epoch models
        stage("outage", "--params", "params.yaml", "--set", "tracking.enabled=false")  # the error-vs-time curves
    finally:
        os.chdir(old_cwd)
        if old_env is None:
            os.environ.pop("MLFLOW_TRACKING_URI", None)
        else:
            os.environ["MLFLOW_TRACKING_URI"] = old_env
        mlflow.set_tracking_uri(old_uri)
    return {"repo": repo, "uri": uri}


def execute(name: str, env: dict, cwd: Path):
    from unittest import mock

    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(REPO / "notebooks" / name, as_version=4)
    with mock.patch.dict(os.environ, env):  # the kernel inherits this process's environment
        NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(cwd)}}).execute()
    return nb


def images(nb) -> int:
    return sum(
        1
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.outputs
        if o.get("output_type") == "display_data" and "image/png" in o.get("data", {})
    )


def text(nb) -> str:
    out = []
    for c in nb.cells:
        for o in c.get("outputs", []):
            out.append(
                o.get("text", "") if o.get("output_type") == "stream" else str(o.get("data", {}).get("text/plain", ""))
            )
    return "\n".join(out)


@pytest.mark.slow
def test_notebooks_run_top_to_bottom_on_a_tiny_pipeline(tiny_pipeline, tmp_path):
    repo = tiny_pipeline["repo"]
    env = {
        "LIBEAMSNET_REPO": str(repo),
        "MLFLOW_TRACKING_URI": tiny_pipeline["uri"],
        "LIBEAMSNET_PATTERN": "missing-2-4",
        "PYTHONWARNINGS": "ignore",
        "LIBEAMSNET_SHARED_DATA": str(SHARED_DATA if SHARED_DATA.is_dir() else tmp_path / "no-shared-data"),
    }
    data = execute("01-data.ipynb", env, tmp_path)
    real = SHARED_DATA.is_dir()
    assert images(data) == 5 + (2 if real else 0)
    t = text(data)
    assert f"repo {repo}" in t and "source: simulated" in t
    if not real:
        assert "A-KIT data not found" in t and "BeamsNet data not found" in t

    results = execute("02-results.ipynb", env, tmp_path)
    assert images(results) == 5
    t = text(results)
    curves = re.search(r"outage curves of missing-2-4: (.*)", t)
    assert curves and {"ekf", "libeamsnet", "mmse", "auto"} <= set(curves.group(1).split(", "))
    assert "2 patterns with a 'champion' model" in t and "missing-1-2-3" in t
    assert "missing-2-4 v1 on" in t
    assert re.search(r"DVL samples: ls4 0, ls3 0, model [1-9]", t)  # the predict summary: the model path ran
    dv = re.search(r"max \|dv\| = (\S+) m/s", t)
    assert dv and float(dv.group(1)) < 1e-5  # libeamsnet.predict == the evaluation's model estimate
    assert not list(tmp_path.glob("*.db")) and not (repo / "mlflow.db").exists()  # no stray stores


def read_raw(name: str) -> dict:
    """The committed file as JSON (no nbformat needed)."""
    return json.loads((REPO / "notebooks" / name).read_text())


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_committed_notebooks_have_no_outputs(name):
    nb = read_raw(name)
    assert nb["nbformat"] == 4
    for c in nb["cells"]:
        if c["cell_type"] == "code":
            assert c["outputs"] == [] and c["execution_count"] is None, (
                f"{name}: a code cell has outputs (run nbstripout)"
            )
    assert "widgets" not in nb["metadata"] and nb["metadata"].get("kernelspec", {}).get("name") == "python3"


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebooks_define_no_model_or_metric_code(name):
    """Everything numeric comes from the package: no functions, classes or torch modules of their own;
    the paths are parameters read from the environment in the first code cell."""
    cells = [c for c in read_raw(name)["cells"] if c["cell_type"] == "code"]
    code = "\n".join("".join(c["source"]) for c in cells)
    for banned in ("def ", "class ", "nn.Module", "import torch", "lambda"):
        assert banned not in code, f"{name} defines its own code ({banned!r})"
    first = "".join(cells[0]["source"])
    assert "from libeamsnet" in code and 'os.environ.get("LIBEAMSNET_REPO")' in first
