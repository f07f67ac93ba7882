"""The segment models through the registry: logged, registered, promoted by test VAF with the guard,
loaded by ``models:/...@champion`` and used by ``predict --method`` (deploy/stateful.py)."""

from __future__ import annotations

import numpy as np
import pytest

from libeamsnet.deploy import predict
from libeamsnet.mlops import registry
from libeamsnet.mlops.segment_flavor import make_bundle, segment_frame
from libeamsnet.mlops.segment_registry import register, scores
from libeamsnet.models.history import HistoryConfig, HistoryNet, geometry
from libeamsnet.nav.rule import Rule
from libeamsnet.nav.segment import Segment
from libeamsnet.patterns import get_pattern

GEO = geometry({"dvl_mounting_yaw_deg": 45.0, "dvl_lever_arm_m": [0.0, 0.0, 0.0], "gravity_mps2": 9.81}, 20.0)
CELL = lambda rmse, vaf: {"120": {"rmse": rmse, "vaf": vaf, "n": 100}}


def summary(ekf_rmse=0.05, ekf_vaf=99.0, hist_rmse=0.1, hist_vaf=90.0, mmse_rmse=1.0) -> dict:
    return {
        "ekf": {"missing-2-4": CELL(ekf_rmse, ekf_vaf), "missing-1-3": CELL(ekf_rmse, ekf_vaf)},
        "history": {"missing-2-4": CELL(hist_rmse, hist_vaf)},
        "mmse": {"missing-2-4": CELL(mmse_rmse, 0.0), "missing-1-3": CELL(mmse_rmse, 0.0)},
    }


def recording(m, lost=(1, 3), window=(80, 120)) -> predict.Recording:
    beams = np.array(m.beams)
    beams[window[0] : window[1], list(lost)] = np.nan
    return predict.Recording(
        np.array(m.imu), np.array(m.t), beams, np.array(m.dvl_time), "sim", np.array(m.attitude)
    ).validate()


@pytest.fixture
def side(store):
    from libeamsnet.mlops.runs import Tracker
    from libeamsnet.mlops.side_runs import SideRuns
    from libeamsnet.mlops.store import TrackingConfig

    t = Tracker.open(TrackingConfig(experiment="seg-test"), uri=store)
    parent = t.write(t.client.create_run, t.experiment_id, run_name="parent").info.run_id
    return SideRuns(t, parent, "key")


def history_net():
    p = get_pattern("missing-2-4")
    return HistoryNet(len(p.available_idx), p.missing_idx, [8]).eval(), HistoryConfig(lead_s=30.0, hidden=[8])


def test_scores_pool_the_patterns_at_the_longest_outage():
    s = summary()
    assert scores("ekf", s) == {"test_vaf": 99.0, "test_rmse": 0.05, "test_mmse_rmse": 1.0}
    assert scores("history-missing-2-4", s)["test_rmse"] == 0.1
    assert scores("history-missing-1-3", s)["test_vaf"] is None  # no cell: nothing to promote on


def test_a_bundle_with_a_history_network_has_a_stable_digest():
    """Two digests of one bundle agree (each saves the history network through its own temp file)."""
    from libeamsnet.mlops.segment_flavor import bundle_digest

    b = make_bundle("history", 20.0, history={"missing-2-4": history_net()}, geometry=GEO)
    assert bundle_digest(b) == bundle_digest(b)


def test_a_bundle_keeps_its_error_frame_and_an_older_one_reads_as_per_beam(short, tmp_path):
    """ekf.pseudo_error_frame is saved with the bundle; a bundle saved before the key existed had the
    per-beam error states only, so it loads as "beam" (not today's default)."""
    import json

    from libeamsnet.mlops.segment_flavor import BUNDLE_FILE, load_bundle, save_bundle

    b = make_bundle("ekf", 20.0, short.cfg(pseudo_error_frame="ned"))
    save_bundle(tmp_path / "new", b)
    assert load_bundle(tmp_path / "new").filter_cfg.pseudo_error_frame == "ned"
    save_bundle(tmp_path / "old", b)
    spec = json.loads((tmp_path / "old" / BUNDLE_FILE).read_text())
    del spec["filter_cfg"]["pseudo_error_frame"]
    (tmp_path / "old" / BUNDLE_FILE).write_text(json.dumps(spec))
    assert load_bundle(tmp_path / "old").filter_cfg.pseudo_error_frame == "beam"
    assert short.cfg().pseudo_error_frame == "both"


def test_registry_round_trip_promotion_guard_and_predict(short, side, store):
    import mlflow.pyfunc

    src = "simulated"
    v1 = register(side, "ekf", make_bundle("ekf", 20.0, short.cfg()), summary(), src, {})
    hist = make_bundle("history", 20.0, None, history={"missing-2-4": history_net()}, geometry=GEO)
    register(side, "history-missing-2-4", hist, summary(), src, {})
    rows = registry.promote(["ekf", "history-missing-2-4"], src, side.tracker.client)
    assert [r.action for r in rows] == ["first champion", "first champion"] and v1 == "1"
    # the same bundle with the same scores again (a rerun of the stage): no new version
    assert register(side, "ekf", make_bundle("ekf", 20.0, short.cfg()), summary(), src, {}) == "1"
    # a newer filter whose RMSE is 20 % worse is blocked although its VAF is higher
    register(side, "ekf", make_bundle("ekf", 20.0, short.cfg()), summary(ekf_rmse=0.06, ekf_vaf=99.5), src, {})
    row = registry.promote(["ekf"], src, side.tracker.client)[0]
    assert row.champion_version == "1" and "more than 5 % worse" in row.blocked["2"]

    rec = recording(short)
    seg = Segment(rec.imu, rec.imu_time, rec.dvl_time, rec.beams, rec.attitude)
    direct = make_bundle("ekf", 20.0, short.cfg()).run(seg)
    loaded = mlflow.pyfunc.load_model("models:/libeamsnet-ekf@champion")
    out = loaded.predict(segment_frame(seg))
    np.testing.assert_allclose(out[["vx", "vy", "vz"]].to_numpy(), direct, rtol=0, atol=1e-12)
    assert list(out["method"].unique()) == ["ekf"]

    pred = predict.predict_recording(rec, opts=predict.PredictOptions(tracking_uri=store, method="ekf"))
    np.testing.assert_allclose(pred.velocity, direct, atol=1e-12)
    assert set(pred.path) == {"ekf"} and pred.model_uri[0] == "models:/libeamsnet-ekf/1"

    # auto: history for the first 20 s of a missing-2-4 outage, then the filter
    rule = Rule({"missing-2-4": [{"until_s": 20.0, "method": "history"}, {"until_s": None, "method": "ekf"}]})
    auto = predict.predict_recording(rec, opts=predict.PredictOptions(tracking_uri=store, method="auto", rule=rule))
    hist_v = hist.run(seg)
    np.testing.assert_allclose(auto.velocity[80:100], hist_v[80:100], atol=1e-12)
    np.testing.assert_allclose(auto.velocity[100:120], direct[100:120], atol=1e-12)
    assert list(auto.path[[0, 80, 100]]) == ["ekf", "history", "ekf"]
    assert auto.model_uri[80] == "models:/libeamsnet-history-missing-2-4/1"
    assert "history" in auto.summary() and "[0, 20) s history" in auto.summary()
    # a hedged rule: the mean of the two methods' velocities, each run once; path and model say so
    hedge = Rule({"missing-2-4": [{"until_s": 20.0, "method": "ekf"}, {"until_s": None, "method": "ekf+history"}]})
    mixed = predict.predict_recording(rec, opts=predict.PredictOptions(tracking_uri=store, method="auto", rule=hedge))
    np.testing.assert_allclose(mixed.velocity[100:120], 0.5 * (hist_v + direct)[100:120], atol=1e-12)
    np.testing.assert_allclose(mixed.velocity[80:100], direct[80:100], atol=1e-12)
    assert list(mixed.path[[0, 80, 100]]) == ["ekf", "ekf", "ekf+history"]
    assert mixed.model_uri[100] == "models:/libeamsnet-history-missing-2-4/1" and "ekf+history" in mixed.summary()
    # history for a recording with a second outage pattern that has no history network: a note names it
    two = recording(short)
    two.beams[130:150][:, [0, 2]] = np.nan  # beams 1 and 3 lost there: missing-1-3
    h2 = predict.predict_recording(two, opts=predict.PredictOptions(tracking_uri=store, method="history"))
    assert "no libeamsnet-history model under alias 'champion' for missing-1-3" in h2.summary()
    assert set(h2.flag[130:150]) == {"no_estimate"} and np.isfinite(h2.velocity[100:120]).all()
    rec.attitude = None  # without the attitude channel: the filter levels, history has nothing, both said
    blind = predict.predict_recording(rec, opts=predict.PredictOptions(tracking_uri=store, method="auto", rule=rule))
    assert set(blind.flag[80:100]) == {"no_estimate"} and np.isfinite(blind.velocity[100:120]).all()
    assert "no attitude channel" in blind.summary() and "history has no estimate" in blind.summary()


def test_a_missing_segment_model_is_a_clear_error(short, store):
    rec = recording(short)
    with pytest.raises(predict.PredictError, match="libeamsnet-hybrid under alias 'champion'"):
        predict.predict_recording(rec, opts=predict.PredictOptions(tracking_uri=store, method="hybrid"))
    with pytest.raises(
        predict.PredictError,
        match=r"the history method needs registry models libeamsnet-history-"
        r"<pattern> under alias 'nosuch' .* for missing-2-4; none is there",
    ):
        predict.predict_recording(
            rec, opts=predict.PredictOptions(tracking_uri=store, method="history", alias="nosuch")
        )
    ls = predict.predict_recording(rec, opts=predict.PredictOptions(tracking_uri=store, method="ls"))
    assert set(ls.path[80:120]) == {"none"} and set(ls.flag[80:120]) == {"no_estimate"} and set(ls.path[:80]) == {"ls4"}


def test_a_bundle_keeps_a_gravity_free_network_and_its_window_rule(short, tmp_path):
    """A hybrid bundle saved and loaded again keeps its network's model.input_gravity (window.gravity:
    remove) and the window rule, so the registered segment model removes the same gravity."""
    import dataclasses

    from helpers.mlflow_store import tiny_model
    from libeamsnet.data.windowing import WindowConfig
    from libeamsnet.mlops.segment_flavor import load_bundle, save_bundle

    net = tiny_model("missing-2-4", seed=2)
    net.cfg = dataclasses.replace(net.cfg, input_gravity=9.795)
    window = WindowConfig(alignment="causal", gravity="remove", gravity_mps2=9.795)
    b = make_bundle("hybrid", 20.0, short.cfg(), window, {"missing-2-4": net}, {"missing-2-4": [0.01, 0.02]})
    save_bundle(tmp_path / "b", b)
    back = load_bundle(tmp_path / "b")
    assert back.learned.networks["missing-2-4"].cfg.input_gravity == 9.795
    assert back.learned.window == window


def test_a_beam_out_of_range_is_dropped_for_the_segment_methods(short, store):
    """A 50 m/s or inf beam is not used by ls (nor by the filters: the segment they see has it as missing);
    its row is flagged beam_out_of_range and estimated from the other three beams."""
    rec = recording(short)
    bad = recording(short)
    bad.beams = bad.beams.copy()
    bad.beams[10, 1], bad.beams[11, 3] = 50.0, np.inf
    dropped = recording(short)
    dropped.beams = dropped.beams.copy()
    dropped.beams[10, 1] = dropped.beams[11, 3] = np.nan
    opts = predict.PredictOptions(tracking_uri=store, method="ls")
    got, want = predict.predict_recording(bad, opts=opts), predict.predict_recording(dropped, opts=opts)
    np.testing.assert_array_equal(got.velocity, want.velocity)
    assert list(got.flag[[9, 10, 11, 12]]) == ["", "beam_out_of_range", "beam_out_of_range", ""]
    assert list(got.path[[10, 11]]) == ["ls3", "ls3"] and np.isfinite(got.velocity[[10, 11]]).all()
    assert np.abs(got.velocity[10] - predict.predict_recording(rec, opts=opts).velocity[10]).max() < 0.5
