"""`mlflow models serve -m models:/libeamsnet-hybrid@champion` (a segment model: the filter, a network and
its pseudo-measurement variance) answers what `libeamsnet predict --method hybrid` computes."""

from __future__ import annotations

import json
import os
import sys
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from helpers.httpserver import free_port, server_process
from helpers.mlflow_store import copied_store, tiny_model
from libeamsnet.config import build
from libeamsnet.deploy import predict
from libeamsnet.mlops import registry
from libeamsnet.mlops.segment_flavor import make_bundle, segment_frame
from libeamsnet.mlops.segment_registry import register
from libeamsnet.nav.config import FilterConfig, with_vehicle
from libeamsnet.nav.segment import Segment
from libeamsnet.physics.beams import beam_matrix
from libeamsnet.simulator import SimulatorConfig, simulate_mission

pytestmark = pytest.mark.slow
UP_TIMEOUT_S = 180
CELL = {"120": {"rmse": 0.05, "vaf": 99.0, "n": 10}}


def simulated_recording() -> predict.Recording:
    sim = build(SimulatorConfig, {}, "serve test mission")
    traj, acc, gyro, dvl = simulate_mission(sim, "test", 0, 150)
    rng = np.random.default_rng(0)
    beams = dvl @ beam_matrix(20.0).T + rng.normal(0.0, 0.042, (len(dvl), 4))
    beams[60:100, [1, 3]] = np.nan  # a 40-s outage of the fore/aft pair
    return predict.Recording(
        np.hstack([acc, gyro]), traj.t, beams, np.arange(len(dvl), dtype=float), "sim", traj.euler[::100]
    ).validate(), with_vehicle(FilterConfig(), sim)


@pytest.fixture(scope="module")
def served(tmp_path_factory, template_db):
    from libeamsnet.mlops.runs import Tracker
    from libeamsnet.mlops.side_runs import SideRuns
    from libeamsnet.mlops.store import TrackingConfig

    d = tmp_path_factory.mktemp("serve-segment")
    rec, cfg = simulated_recording()
    with copied_store(template_db, d / "mlruns") as uri:
        t = Tracker.open(TrackingConfig(experiment="serve-segment"), uri=uri)
        side = SideRuns(t, t.write(t.client.create_run, t.experiment_id, run_name="p").info.run_id, "k")
        bundle = make_bundle(
            "hybrid",
            20.0,
            cfg,
            networks={"missing-2-4": tiny_model("missing-2-4")},
            pseudo_var={"missing-2-4": [0.01, 0.01]},
        )
        summary = {"hybrid": {"missing-2-4": CELL}, "mmse": {"missing-2-4": {"120": {"rmse": 1.0}}}}
        register(side, "hybrid", bundle, summary, "simulated", {})
        registry.promote(["hybrid"], "simulated", t.client)
        port = free_port()
        exe = Path(sys.executable).with_name("mlflow")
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
                "models:/libeamsnet-hybrid@champion",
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
            yield {"base": base, "uri": uri, "rec": rec}


def test_served_segment_model_answers_what_predict_computes(served):
    rec = served["rec"]
    pred = predict.predict_recording(rec, opts=predict.PredictOptions(tracking_uri=served["uri"], method="hybrid"))
    assert set(pred.path) == {"hybrid"} and np.isfinite(pred.velocity).all()
    frame = segment_frame(Segment(rec.imu, rec.imu_time, rec.dvl_time, rec.beams, rec.attitude))
    body = json.loads(frame.to_json(orient="split", index=False, double_precision=15))  # NaN beams: null
    req = urllib.request.Request(
        f"{served['base']}/invocations",
        data=json.dumps({"dataframe_split": body}).encode(),
        headers={"Content-Type": "application/json"},
        method="POST",
    )
    with urllib.request.urlopen(req, timeout=120) as r:
        rows = json.loads(r.read())["predictions"]
    got = np.array([[row[c] for c in ("vx", "vy", "vz")] for row in rows])
    assert len(rows) == len(rec.dvl_time) and {row["method"] for row in rows} == {"hybrid"}
    np.testing.assert_allclose(got, pred.velocity, rtol=0, atol=1e-8)  # JSON: 15 significant digits
    np.testing.assert_allclose([row["time"] for row in rows], rec.dvl_time)
