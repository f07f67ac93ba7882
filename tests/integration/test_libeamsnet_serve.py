"""`libeamsnet serve`: checked before it starts (store, model, alias, port: one line each), then strict
JSON answers equal to the pyfunc's, one-line 400s, 413 over the size limit, the router by pattern."""

from __future__ import annotations

import json
import os
import socket
import sys
import urllib.error
import urllib.request

import numpy as np
import pytest

from helpers.httpserver import free_port, server_process
from helpers.mlflow_store import copied_store, register_champions
from libeamsnet.cli import main
from libeamsnet.mlops import flavor
from libeamsnet.patterns import get_pattern

PATTERNS = ["missing-2-4", "missing-1-2-3"]


def _post(url: str, body: bytes) -> tuple[int, dict]:
    req = urllib.request.Request(url, data=body, headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


@pytest.fixture(scope="module")
def store_uri(tmp_path_factory, template_db):
    d = tmp_path_factory.mktemp("serve-store")
    with copied_store(template_db, d / "mlruns") as uri:
        register_champions(uri, PATTERNS, seed0=3)
        yield uri


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--pattern", "missing-1-2"], "no registered model libeamsnet-missing-1-2"),  # S09
        (["--pattern", "missing-2-4", "--alias", "nosuch"], "has no alias 'nosuch' (its aliases: champion"),  # S08
    ],
)
def test_a_missing_model_or_alias_is_one_line(store_uri, capsys, extra, message):
    assert main(["serve", "--tracking-uri", store_uri, "--port", str(free_port()), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_a_port_in_use_is_one_line_at_once(store_uri, capsys):
    """S07: 11.7 s of model loading, then a uvicorn traceback."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert main(["serve", "--tracking-uri", store_uri, "--port", str(port), "--pattern", "missing-2-4"]) == 2
    assert f"port {port} on 127.0.0.1 cannot be used" in capsys.readouterr().err


def test_a_store_that_does_not_exist_is_refused(tmp_path, capsys):
    uri = f"sqlite:///{tmp_path / 'none.db'}"
    assert main(["serve", "--tracking-uri", uri, "--port", str(free_port()), "--pattern", "missing-2-4"]) == 2
    assert "no MLflow store at" in capsys.readouterr().err and not (tmp_path / "none.db").exists()


@pytest.mark.slow
def test_served_answers_strict_json_like_the_pyfunc(store_uri, tmp_path):
    import mlflow.pyfunc
    import pandas as pd

    port = free_port()
    cmd = [sys.executable, "-m", "libeamsnet.cli", "serve", "--tracking-uri", store_uri, "--port", str(port)]
    cmd += ["--pattern", PATTERNS[0], "--pattern", PATTERNS[1], "--max-request-mb", "0.5"]
    base = f"http://127.0.0.1:{port}"
    env = {k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", "MLFLOW_REGISTRY_URI")}
    cwd = tmp_path / "elsewhere"  # the store comes from --tracking-uri alone, not from ./mlflow.db
    cwd.mkdir()
    with server_process(cmd, f"{base}/health", tmp_path / "serve.log", "libeamsnet serve", 180, cwd=cwd, env=env):
        pf = mlflow.pyfunc.load_model(f"models:/libeamsnet-{PATTERNS[0]}@champion")
        cols = flavor.input_columns(get_pattern(PATTERNS[0]))
        x = np.random.default_rng(0).normal(0, 0.1, (3, len(cols)))
        frame = pd.DataFrame(x, columns=cols)
        want = pf.predict(frame).to_numpy()
        body = json.dumps({"dataframe_split": {"columns": cols, "data": x.tolist()}}).encode()
        status, got = _post(f"{base}/invocations/{PATTERNS[0]}", body)
        assert status == 200 and len(got["predictions"]) == 3
        np.testing.assert_allclose([list(r.values()) for r in got["predictions"]], want, atol=1e-6)
        x[1, -1] = np.nan  # a NaN beam: the answer is strict JSON (null), not a bare NaN
        body = json.dumps({"dataframe_split": {"columns": cols, "data": x.tolist()}}).encode()
        status, got = _post(f"{base}/invocations/{PATTERNS[0]}", body)
        assert status == 200 and None in got["predictions"][1].values()
        status, got = _post(
            f"{base}/invocations/{PATTERNS[0]}", json.dumps({"dataframe_records": [{"acc_x_0": 1}]}).encode()
        )
        assert status == 400 and "missing" in got["error"] and "\n" not in got["error"]
        status, got = _post(f"{base}/invocations/{PATTERNS[0]}", b"{not json")
        assert status == 400 and "bad request" in got["error"]
        status, got = _post(f"{base}/invocations/{PATTERNS[0]}", b"[" + b"1," * 400_000 + b"1]")
        assert status == 413
        status, got = _post(f"{base}/invocations", body)  # two patterns: the route must name one
        assert status == 404 and "missing-1-2-3" in got["error"]
    assert not list(cwd.iterdir()), "serve wrote into its working directory (an empty ./mlflow.db?)"
