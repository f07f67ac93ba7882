"""The history estimator: dead reckoning from the last full fixes (models/dead_reckoning.py) and the
history network on top of it (models/history.py), on the filter tests' simulated missions."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from libeamsnet.data.rawdata import RawSplit
from libeamsnet.errors import ConfigError, DataError
from libeamsnet.models.history import (
    HistoryConfig,
    dataset,
    draw,
    features,
    geometry,
    load_history,
    predict_history,
    save_history,
)
from libeamsnet.models.history_fit import fit_history
from libeamsnet.patterns import get_pattern

VEHICLE = {"dvl_mounting_yaw_deg": 45.0, "dvl_lever_arm_m": [0.0, 0.0, 0.0], "gravity_mps2": 9.81}
GEO = geometry(VEHICLE, 20.0)
CFG = HistoryConfig(lead_s=30.0, max_outage_s=40.0, fix_every=3, per_fix=4, hidden=[16], epochs=3, batch_size=64)


def split(m) -> RawSplit:
    n, k = len(m.dvl_time), len(m.t)
    return RawSplit(
        np.array(m.imu),
        np.array(m.t),
        np.zeros(k, dtype=np.int64),
        np.array(m.dvl),
        np.array(m.dvl_time),
        np.zeros(n, dtype=np.int64),
        np.array(m.attitude),
    )


def test_dead_reckoning_follows_the_truth_with_a_clean_imu(clean):
    raw = split(clean)
    fix, query = np.full(40, 100), np.arange(101, 141)
    dr, since = features(raw, np.array(clean.beams), fix, query, GEO, CFG.lead_s)
    true_beams = np.array(clean.beams)[query]  # sigma 1e-4: the measured beams are the truth
    err = np.abs(dr - true_beams).max()
    print(f"dead reckoning over 40 s, clean IMU: max beam error {err:.4f} m/s")
    assert dr.shape == (40, 4) and np.allclose(since, np.arange(1, 41))
    # measured 0.0055 m/s (Coriolis is left out); 0.045 when the attitude between the 1-Hz pings was a
    # linear interpolation, which misses the wave motion inside a second that the gyro sees
    assert err < 0.01


def test_dead_reckoning_estimates_a_body_frame_accelerometer_bias_through_turns(clean):
    """A constant accelerometer bias in body axes (what an IMU has) integrates to a - K(t) b in NED, a
    line only while the heading holds. Fitted as such, the biased IMU dead-reckons as the unbiased one
    through a 43-degree turn (with a line in NED the two were 0.36 m/s apart here)."""
    raw = split(clean)
    biased = dataclasses.replace(raw, imu=raw.imu + np.array([0.03, -0.02, 0.01, 0.0, 0.0, 0.0]))
    fix, query = np.full(40, 140), np.arange(141, 181)
    turn = np.ptp(np.rad2deg(np.unwrap(raw.dvl_attitude[140 - int(CFG.lead_s) : 181, 2])))
    dr = [features(r, np.array(clean.beams), fix, query, GEO, CFG.lead_s)[0] for r in (raw, biased)]
    diff = np.abs(dr[1] - dr[0]).max()
    print(f"heading change {turn:.0f} deg; dead reckoning with - without the bias: max {diff:.5f} m/s")
    assert turn > 30 and diff < 0.005


def test_no_look_ahead(short):
    """Changing the IMU after a ping, and the beams and attitude after it, leaves its features alone."""
    raw, beams = split(short), np.array(short.beams)
    fix, query = np.array([80, 80, 80]), np.array([90, 100, 110])
    dr, _ = features(raw, beams, fix, query, GEO, CFG.lead_s)
    later = raw.imu_time > raw.dvl_time[110]
    changed = dataclasses.replace(
        raw,
        imu=np.where(later[:, None], raw.imu + 0.5, raw.imu),
        dvl_attitude=np.where(np.arange(len(beams))[:, None] > 110, 0.3, raw.dvl_attitude),
    )
    beams2 = beams.copy()
    beams2[111:] += 1.0
    beams2[81:110] = np.nan  # the outage itself: nothing after the fix enters the line
    dr2, _ = features(changed, beams2, fix, query, GEO, CFG.lead_s)
    np.testing.assert_array_equal(dr, dr2)


def test_an_untrained_network_is_dead_reckoning_and_training_keeps_the_best(short, noisy, tmp_path):
    p = get_pattern("missing-2-4")
    train, val = (
        draw(split(noisy), np.array(noisy.beams), GEO, CFG),
        draw(split(short), np.array(short.beams), GEO, CFG),
    )
    x, y = dataset(val, p.name, CFG)
    assert x.shape[1] == 2 * 2 + 4 + 2 and y.shape == (len(x), 2)
    net, info = fit_history(p.name, train, val, CFG)
    assert info["val_loss"] <= info["val_loss_dead_reckoning"] and info["n_train"] > 100
    untrained = dataclasses.replace(CFG, epochs=0)
    net0, info0 = fit_history(p.name, train, val, untrained)
    raw, beams = split(short), np.array(short.beams)
    fix, query = np.full(20, 60), np.arange(61, 81)
    dr, since = features(raw, beams, fix, query, GEO, CFG.lead_s)
    np.testing.assert_allclose(
        predict_history(net0, beams[query][:, p.available_idx], dr, since, p.name, CFG),
        dr[:, p.missing_idx],
        rtol=1e-6,
        atol=1e-6,
    )
    save_history(tmp_path / "h.pt", net, p.name, CFG, info)
    back, cfg = load_history(tmp_path / "h.pt", p.name)
    a = predict_history(net, beams[query][:, p.available_idx], dr, since, p.name, CFG)
    assert cfg == CFG and np.array_equal(
        a, predict_history(back, beams[query][:, p.available_idx], dr, since, p.name, cfg)
    )
    with pytest.raises(DataError, match="expected a history model of missing-1-3"):
        load_history(tmp_path / "h.pt", "missing-1-3")


@pytest.mark.parametrize("field,value", [("lead_s", 0.0), ("hidden", [0]), ("per_fix", 0), ("lr", 0.0)])
def test_bad_history_config_names_the_field(field, value):
    from libeamsnet.config import build

    with pytest.raises(ConfigError, match="fix_every" if field == "per_fix" else "epochs" if field == "lr" else field):
        build(HistoryConfig, {field: value}, "params.yaml [history]")


def test_history_runs_in_mlflow(noisy, short, tmp_path, store):
    """One parent per stage run, a child per pattern: the params, per-epoch losses (step = epoch, 0 =
    dead reckoning) and the model file."""
    import yaml
    from mlflow import MlflowClient

    from libeamsnet.mlops.history_runs import log_history

    cfg = dataclasses.replace(CFG, epochs=2)
    net, info = fit_history(
        "missing-1-3",
        draw(split(noisy), np.array(noisy.beams), GEO, cfg),
        draw(split(short), np.array(short.beams), GEO, cfg),
        cfg,
    )
    save_history(tmp_path / "h" / "missing-1-3.pt", net, "missing-1-3", cfg, info)
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"tracking": {"uri": store, "experiment": "t"}, "history": {"epochs": 2}}))
    parent = log_history({"missing-1-3": info}, tmp_path / "h", params, data_dir=tmp_path / "h")
    client = MlflowClient(store)
    exp = client.get_experiment_by_name("t-history")
    runs = client.search_runs([exp.experiment_id])
    child = next(r for r in runs if r.info.run_id != parent)
    assert child.data.tags["mlflow.parentRunId"] == parent and child.data.params["history.epochs"] == "2"
    val = client.get_metric_history(child.info.run_id, "val_loss")
    assert [m.step for m in val] == [0, 1, 2] and len(client.get_metric_history(child.info.run_id, "train_loss")) == 2
    assert child.data.metrics["best_val_loss"] == pytest.approx(min(m.value for m in val))
    assert [a.path for a in client.list_artifacts(child.info.run_id, "model")] == ["model/missing-1-3.pt"]
    assert all(r.info.status == "FINISHED" for r in runs)


def test_the_memoryless_input_adds_the_network_of_the_previous_ping(short, noisy):
    """history.memoryless: the LiBeamsNet regression at the ping before is an input; shapes, the
    untrained network is still dead reckoning, and a missing model is a named error."""
    from helpers.mlflow_store import tiny_model

    cfg = dataclasses.replace(CFG, memoryless=True, epochs=1)
    p = get_pattern("missing-1-2-3")
    net_lb = tiny_model(p.name)
    d = draw(split(short), np.array(short.beams), GEO, cfg)
    assert d.prev_windows[0].shape == (len(d.since), 3, 100) and d.prev_windows[2].mean() > 0.9
    x, y = dataset(d, p.name, cfg, net_lb)
    assert x.shape[1] == 2 * 1 + 4 + 2 + 2 * 3 and np.isfinite(x).all()
    net, info = fit_history(p.name, draw(split(noisy), np.array(noisy.beams), GEO, cfg), d, cfg, net_lb)
    assert info["val_loss"] <= info["val_loss_dead_reckoning"]
    untrained, _ = fit_history(p.name, d, d, dataclasses.replace(cfg, epochs=0), net_lb)
    import torch

    with torch.inference_mode():
        out = untrained(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(out, x[:, 1:5][:, p.missing_idx], atol=1e-6)  # x: [beam 4, dead reckoning (4), ...]
    with pytest.raises(ConfigError, match="memoryless"):
        dataset(d, p.name, cfg, None)


@pytest.mark.parametrize("shuffle", [True, False])
def test_the_batch_loader_gives_the_batches_of_a_tensor_dataset_loader(shuffle):
    """Whole-batch indexing (models/history_fit.loader) must not change what the network trains on: the same
    batches, in the same order, as DataLoader(TensorDataset, shuffle) from the same random state."""
    import torch
    from torch.utils.data import DataLoader, TensorDataset

    from libeamsnet.models.history_fit import loader as _loader

    x, y = np.arange(70, dtype=np.float32).reshape(35, 2), np.arange(35, dtype=np.float32)[:, None]
    torch.manual_seed(5)
    want = [
        b
        for _ in range(2)
        for b in DataLoader(TensorDataset(torch.from_numpy(x), torch.from_numpy(y)), batch_size=8, shuffle=shuffle)
    ]
    torch.manual_seed(5)
    got = [b for _ in range(2) for b in _loader(x, y, 8, shuffle)]
    assert len(got) == len(want) == 10
    for (gx, gy), (wx, wy) in zip(got, want):
        assert torch.equal(gx, wx) and torch.equal(gy, wy)
    assert shuffle == (not torch.equal(got[0][0], torch.from_numpy(x[:8])))


def test_history_networks_trained_as_one_stack_equal_them_trained_alone(short, noisy, monkeypatch):
    """models/history_stack.fit_histories: patterns of one shape share a minibatch stream and one step;
    each network ends as fit_history trains it alone (weights, best epoch, curve); a pattern of another
    shape is fitted alone."""
    from libeamsnet.models import history_stack

    stacks, real = [], history_stack._fit_stack
    monkeypatch.setattr(history_stack, "_fit_stack", lambda g, *a: stacks.append(list(g)) or real(g, *a))
    cfg = dataclasses.replace(CFG, hidden=[16, 8], epochs=4)
    train, val = (
        draw(split(noisy), np.array(noisy.beams), GEO, cfg),
        draw(split(short), np.array(short.beams), GEO, cfg),
    )
    names = ["missing-2-4", "missing-1-3", "missing-1-2", "missing-1-2-3"]
    together = history_stack.fit_histories(names, train, val, cfg)
    assert list(together) == names and stacks == [names[:3]]  # the three pairs as one stack
    for p in names:
        net, info = fit_history(p, train, val, cfg)
        got, got_info = together[p]
        assert got_info["best_epoch"] == info["best_epoch"] and got_info["n_train"] == info["n_train"]
        assert got_info["val_loss_dead_reckoning"] == pytest.approx(info["val_loss_dead_reckoning"], rel=1e-6)
        assert [r["epoch"] for r in got_info["curve"]] == [r["epoch"] for r in info["curve"]]
        for a, b in zip(got_info["curve"], info["curve"]):
            assert a["val_loss"] == pytest.approx(b["val_loss"], rel=1e-4)
        want = net.state_dict()
        assert set(got.state_dict()) == set(want)
        for k, v in got.state_dict().items():
            torch.testing.assert_close(v, want[k], rtol=1e-4, atol=1e-5)
    assert info["best_epoch"] > 0  # the networks did train (else equal weights would prove nothing)


def test_the_memoryless_input_of_a_gravity_free_network_uses_the_previous_pings_attitude(short):
    """A LiBeamsNet trained with window.gravity: remove gets, as the history networks' input, the
    previous ping's window minus gravity at *that* ping's roll/pitch; without attitude: no input (NaN)."""
    from helpers.mlflow_store import tiny_model
    from libeamsnet.models.history import memoryless_beams
    from libeamsnet.models.inference import predict_missing
    from libeamsnet.physics.gravity import remove_gravity

    cfg = dataclasses.replace(CFG, memoryless=True, epochs=1)
    p = get_pattern("missing-1-2-3")
    raw = split(short)
    d = draw(raw, np.array(short.beams), GEO, cfg)
    acc, gyro, valid, att = d.prev_windows
    net = tiny_model(p.name, seed=1)
    net.cfg = dataclasses.replace(net.cfg, input_gravity=9.81)
    avail = d.prev_beams[:, p.available_idx]
    got = memoryless_beams(net, avail, d.prev_windows)
    v = np.flatnonzero(valid)
    want = predict_missing(net, remove_gravity(acc[v], att[v], 9.81), gyro[v], avail[v].astype(np.float32))
    np.testing.assert_allclose(got[v], want, atol=1e-6)
    raw_input = predict_missing(net, acc[v], gyro[v], avail[v].astype(np.float32))
    assert np.abs(raw_input - want).max() > 1e-3  # the compensation changes the input
    assert np.isnan(memoryless_beams(net, avail, (acc, gyro, valid, None))).all()


def test_the_history_stage_refuses_beams_made_with_another_tilt(tmp_path):
    """data/beams/error_model.json says tilt 25, the synthesize section 20: a DataError before any training."""
    import json

    import pytest

    from libeamsnet.cli import train_history as stage
    from libeamsnet.errors import DataError

    beams = tmp_path / "beams"
    beams.mkdir()
    (beams / "error_model.json").write_text(json.dumps({"tilt_deg": 25.0}))
    (tmp_path / "params.yaml").write_text("synthesize:\n  tilt_deg: 20.0\npatterns: [missing-2-4]\n")
    with pytest.raises(DataError, match=r"error_model.json: tilt_deg: the beams were synthesized with tilt_deg = 25.0"):
        stage.main(
            [
                "--params",
                str(tmp_path / "params.yaml"),
                "--raw",
                str(tmp_path / "raw"),
                "--beams",
                str(beams),
                "--out",
                str(tmp_path / "h"),
                "--metrics",
                str(tmp_path / "m.json"),
            ]
        )
    assert not (tmp_path / "h").exists() and not (tmp_path / "m.json").exists()


def test_the_history_and_outage_stages_reach_the_store_before_any_work(tmp_path, monkeypatch):
    """A tracking server that is down: both stages stop before training / benchmarking and write nothing
    (they used to write complete-looking outputs, then fail when logging)."""
    import json

    import pytest

    from libeamsnet.cli import outage, train_history
    from libeamsnet.mlops.store import TrackingError

    raw = tmp_path / "raw"
    raw.mkdir()
    vehicle = {
        "dvl_mounting_yaw_deg": 45.0,
        "dvl_lever_arm_m": [0, 0, 0],
        "latitude_deg": 32.8,
        "gravity_mps2": 9.81,
        "earth_rate": True,
    }
    (raw / "meta.json").write_text(json.dumps({"vehicle": vehicle}))
    (tmp_path / "params.yaml").write_text("patterns: [missing-2-4]\n")
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:9/")  # a server that is down
    base = ["--params", str(tmp_path / "params.yaml"), "--raw", str(raw), "--beams", str(tmp_path / "beams")]
    with pytest.raises(TrackingError, match="not reachable"):
        train_history.main(base + ["--out", str(tmp_path / "h"), "--metrics", str(tmp_path / "h.json")])
    monkeypatch.setattr(outage, "_context", lambda *args: (None, None))  # the inputs, loaded first, are not the point
    with pytest.raises(TrackingError, match="not reachable"):
        outage.main(base + ["--out", str(tmp_path / "o")])
    assert not any((tmp_path / n).exists() for n in ("h", "h.json", "o"))
