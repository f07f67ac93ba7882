"""`mlflow models serve -m models:/libeamsnet-missing-2-4@champion --env-manager local` answers what
`libeamsnet predict` computes."""

from __future__ import annotations

import json
import os
import sys
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from helpers.data import make_recording
from helpers.httpserver import free_port, server_process
from helpers.mlflow_store import copied_store, register_champions
from libeamsnet.data.windowing import WindowConfig, gather_windows, window_starts
from libeamsnet.deploy import predict
from libeamsnet.mlops import flavor
from libeamsnet.patterns import get_pattern

pytestmark = pytest.mark.slow
PATTERN = "missing-2-4"
UP_TIMEOUT_S = 180


@pytest.fixture(scope="module")
def served(tmp_path_factory, template_db):
    """A temp store with a missing-2-4 champion and `mlflow models serve` over it (killed at the end)."""
    d = tmp_path_factory.mktemp("serve")
    with copied_store(template_db, d / "mlruns") as uri:
        register_champions(uri, [PATTERN], seed0=7)
        port = free_port()
        exe = Path(sys.executable).with_name("mlflow")
        # mlflow serve execs `uvicorn` by name: the venv's bin must be on PATH even when pytest runs as
        # .venv/bin/python without an activated venv.
        env = {
            **os.environ,
            "MLFLOW_TRACKING_URI": uri,
            "PYTHONWARNINGS": "ignore",
            "PATH": f"{exe.parent}{os.pathsep}{os.environ.get('PATH', '')}",
        }
        base = f"http://127.0.0.1:{port}"
        with server_process(
            [
                str(exe),
                "models",
                "serve",
                "-m",
                f"models:/libeamsnet-{PATTERN}@champion",
                "--env-manager",
                "local",
                "-h",
                "127.0.0.1",
                "-p",
                str(port),
                "-w",
                "1",
            ],
            f"{base}/ping",
            d / "serve.log",
            "mlflow models serve",
            UP_TIMEOUT_S,
            env=env,
            cwd=d,
        ):
            yield {"base": base, "uri": uri}


def invoke(base: str, body: dict) -> dict:
    req = urllib.request.Request(
        f"{base}/invocations",
        data=json.dumps(body).encode(),
        headers={"Content-Type": "application/json"},
        method="POST",
    )
    with urllib.request.urlopen(req, timeout=60) as r:
        return json.loads(r.read())


def invoke_error(base: str, body: dict) -> tuple[int, str]:
    """(HTTP status, the error line) of a request the server refuses. MLflow puts a few lines of the
    request's repr before the model's own line; the schema (602 columns) must not be in it."""
    try:
        invoke(base, body)
    except urllib.error.HTTPError as e:
        message = json.loads(e.read())["message"]
        assert len(message) < 3000 and "double (" not in message, message[:3000]
        return e.code, message.splitlines()[-1]
    raise AssertionError("the server answered a bad request")


def test_a_bad_request_gets_one_line_naming_what_is_wrong(served):
    """The signature names the 602 columns; a request that does not fit is told what, in one line (not
    MLflow's dump of the schema)."""
    rec, _ = make_recording(n_cycles=1, extra=False)
    starts, valid = window_starts(rec.imu_time, rec.dvl_time, WindowConfig())
    acc, gyro = gather_windows(rec.imu, starts[valid][:2], 100)
    frame = flavor.input_frame(acc, gyro, np.full((2, 2), 0.4), get_pattern(PATTERN))
    split = frame.to_dict(orient="split")
    split.pop("index")

    short = {"columns": split["columns"][:-1], "data": [r[:-1] for r in split["data"]]}
    status, line = invoke_error(served["base"], {"dataframe_split": short})
    assert status == 400 and line.endswith("missing 1 of the 602 input columns: beam_3"), line
    text = {"columns": split["columns"], "data": [[*r[:-1], "abc"] for r in split["data"]]}
    status, line = invoke_error(served["base"], {"dataframe_split": text})
    assert status == 400 and "beam_3" in line and len(line) < 400, line
    status, line = invoke_error(served["base"], {"inputs": frame.to_numpy().tolist()})  # unnamed rows
    assert status == 400 and "no named input column" in line and len(line) < 400, line


def test_served_model_answers_what_predict_computes(served):
    rec, _ = make_recording(n_cycles=1, extra=False)
    # predict on a recording whose samples all have beams 1 and 3 only (pattern missing-2-4)
    beams = np.nan_to_num(rec.beams, nan=0.4)
    beams[:, [1, 3]] = np.nan
    rec = predict.Recording(rec.imu, rec.imu_time, beams, rec.dvl_time)
    pred = predict.predict_recording(rec, opts=predict.PredictOptions(tracking_uri=served["uri"]))
    assert set(pred.path) == {"model"}
    rows = np.array([3, 11])  # two samples
    starts, valid = window_starts(rec.imu_time, rec.dvl_time, WindowConfig())
    assert valid[rows].all()
    acc, gyro = gather_windows(rec.imu, starts[rows], 100)
    frame = flavor.input_frame(acc, gyro, beams[np.ix_(rows, [0, 2])], get_pattern(PATTERN))

    split = invoke(served["base"], {"dataframe_split": frame.to_dict(orient="split")})
    out = np.array([[r[c] for c in ("beam_2", "beam_4", "vx", "vy", "vz")] for r in split["predictions"]])
    np.testing.assert_allclose(out[:, 2:], pred.velocity[rows], atol=1e-5)
    np.testing.assert_allclose(out[:, :2], pred.beams[np.ix_(rows, [1, 3])], atol=1e-5)

    records = invoke(served["base"], {"dataframe_records": frame[frame.columns[::-1]].to_dict(orient="records")})
    out2 = np.array([[r[c] for c in ("beam_2", "beam_4", "vx", "vy", "vz")] for r in records["predictions"]])
    np.testing.assert_allclose(out2, out, atol=1e-6)  # named columns, any order
    assert pred.model_version[rows[0]] == "1" and pred.model_uri[rows[0]] == f"models:/libeamsnet-{PATTERN}/1"
