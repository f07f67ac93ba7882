"""`mlflow models serve -m models:/libeamsnet-missing-2-4@champion --env-manager local` answers what
`libeamsnet predict` computes."""

from __future__ import annotations

import json
import os
import sys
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

    arr = invoke(served["base"], {"inputs": frame.to_numpy().tolist()})  # unnamed rows in the column order
    out2 = np.array([[r[c] for c in ("beam_2", "beam_4", "vx", "vy", "vz")] for r in arr["predictions"]])
    np.testing.assert_allclose(out2, out, atol=1e-6)
    assert pred.model_version[rows[0]] == "1" and pred.model_uri[rows[0]] == f"models:/libeamsnet-{PATTERN}/1"
