import numpy as np
import pytest

from libeamsnet.data.rawdata import RawSplit, from_beamsnet_arrays
from libeamsnet.data.windowing import WindowConfig, make_windows, norm_stats, split_summary
from libeamsnet.errors import ConfigError, DataError


def ramp_split(n=10, mission=0):
    """BeamsNet-layout data whose IMU value is the IMU sample index: windows must hold 100n..100n+99."""
    k = np.arange(100 * n, dtype=np.float64)
    imu_in = np.stack([np.stack([k + a * 1e6, -(k + a * 1e6)], axis=1) for a in range(3)])  # (3, 100n, 2)
    v = np.stack([np.arange(n), np.zeros(n), np.zeros(n)]).astype(np.float64)
    return from_beamsnet_arrays(imu_in, v, mission)


def beams_for(raw):
    n = len(raw.dvl_v)
    return np.arange(4 * n, dtype=np.float64).reshape(n, 4), -np.arange(4 * n, dtype=np.float64).reshape(n, 4)


def test_forward_window_matches_paper_pairing():
    raw = ramp_split(10)
    w, dropped = make_windows(raw, *beams_for(raw), WindowConfig())
    assert dropped == 0 and w["acc"].shape == (10, 3, 100) and w["gyro"].shape == (10, 3, 100)
    for n in range(10):
        np.testing.assert_array_equal(w["acc"][n, 0], np.arange(100 * n, 100 * n + 100))
        np.testing.assert_array_equal(w["acc"][n, 2], np.arange(100 * n, 100 * n + 100) + 2e6)
        np.testing.assert_array_equal(w["gyro"][n, 1], -(np.arange(100 * n, 100 * n + 100) + 1e6))
    np.testing.assert_array_equal(w["v"][:, 0], np.arange(10))
    np.testing.assert_array_equal(w["beams_ref"], beams_for(raw)[0])
    assert w["acc"].dtype == np.float32


def test_causal_window_is_the_second_before():
    raw = ramp_split(10)
    w, dropped = make_windows(raw, *beams_for(raw), WindowConfig(alignment="causal"))
    assert dropped == 1  # DVL sample 0 has no past second
    np.testing.assert_array_equal(w["time"], np.arange(1, 10))
    for i, n in enumerate(range(1, 10)):
        np.testing.assert_array_equal(w["acc"][i, 0], np.arange(100 * n - 99, 100 * n + 1))


def test_incomplete_window_dropped_and_counted_per_mission():
    a, b = ramp_split(5, mission=1), ramp_split(4, mission=2)
    # drop the last IMU row of mission 1 (like the A-KIT run with 39,999 rows)
    keep = np.ones(len(a.imu), bool)
    keep[-1] = False
    raw = RawSplit(
        imu=np.concatenate([a.imu[keep], b.imu]),
        imu_time=np.concatenate([a.imu_time[keep], b.imu_time + 1000]),
        imu_mission=np.concatenate([a.imu_mission[keep], b.imu_mission]),
        dvl_v=np.concatenate([a.dvl_v, b.dvl_v]),
        dvl_time=np.concatenate([a.dvl_time, b.dvl_time + 1000]),
        dvl_mission=np.concatenate([a.dvl_mission, b.dvl_mission]),
    ).validate()
    w, dropped = make_windows(raw, *beams_for(raw), WindowConfig())
    assert dropped == 1 and len(w["v"]) == 8
    np.testing.assert_array_equal(w["mission"], [1] * 4 + [2] * 4)
    # mission 2's windows come from mission 2's IMU, not the end of mission 1
    np.testing.assert_array_equal(w["acc"][4, 0], np.arange(100))
    s = split_summary(w, dropped)
    assert s["count"] == 8 and s["dropped"] == 1 and s["missions"] == [1, 2]


def test_time_stamped_alignment_with_jittered_clock():
    # A-KIT-like clocks: IMU dt 0.0100002 s, DVL dt 1.0025 s
    t_imu = np.linspace(0, 40, 4001)
    t_dvl = np.linspace(0, 40, 40)
    imu = np.repeat(t_imu[:, None], 6, axis=1)
    raw = RawSplit(imu, t_imu, np.zeros(4001, np.int64), np.ones((40, 3)), t_dvl, np.zeros(40, np.int64)).validate()
    w, dropped = make_windows(raw, np.zeros((40, 4)), np.zeros((40, 4)), WindowConfig())
    assert dropped == 1  # the DVL sample at t=40 has no second after it
    first = w["acc"][:, 0, 0]
    assert np.all(first >= w["time"] - 1e-6) and np.all(first - w["time"] < 0.0101)
    assert np.all(w["acc"][:, 0, -1] - first < 1.0)


def test_gap_in_imu_drops_window():
    raw = ramp_split(6)
    t = raw.imu_time.copy()
    t[250:] += 0.5  # a half-second IMU gap inside DVL sample 2's window
    raw = RawSplit(raw.imu, t, raw.imu_mission, raw.dvl_v, raw.dvl_time, raw.dvl_mission).validate()
    w, dropped = make_windows(raw, *beams_for(raw), WindowConfig())
    assert 2 not in w["time"] and dropped >= 1


@pytest.mark.parametrize("alignment", ["forward", "causal"])
def test_one_missing_imu_row_drops_the_windows_that_hold_it(alignment):
    """A dropped row adds one period to the span, within its 5 % tolerance: the step itself must tell."""
    from libeamsnet.data.windowing import window_starts

    t_imu = np.delete(np.arange(1000) / 100.0, 450)  # IMU row at 4.50 s missing
    t_dvl = np.arange(1.0, 9.0)
    s, valid = window_starts(t_imu, t_dvl, WindowConfig(alignment=alignment))
    hold = (t_imu[s] <= 4.495) & (t_imu[np.minimum(s + 99, len(t_imu) - 1)] >= 4.505)
    assert hold.sum() == 1  # forward: the 4 s ping's window; causal: the 5 s one's
    np.testing.assert_array_equal(valid, ~hold)


def test_vectorised_windowing_is_fast_enough_to_run_on_full_size():
    # functional check on ~1.6 M samples (speed itself is measured in bench/window_speed.py)
    raw = ramp_split(16_000)
    w, dropped = make_windows(raw, *beams_for(raw), WindowConfig())
    assert len(w["v"]) == 16_000 and dropped == 0
    np.testing.assert_array_equal(w["acc"][12_345, 0, :3], [1_234_500, 1_234_501, 1_234_502])


def test_norm_stats_from_train_only():
    raw = ramp_split(4)
    w, _ = make_windows(raw, *beams_for(raw), WindowConfig())
    s = norm_stats(w)
    assert s["n"] == 4 and len(s["acc_mean"]) == 3 and len(s["beams_std"]) == 4
    assert s["acc_mean"][0] == pytest.approx(np.arange(400).mean())


def test_a_mission_without_imu_samples_is_dropped_not_a_crash():
    t = np.arange(1000) / 100.0
    raw = RawSplit(
        np.zeros((1000, 6)),
        t,
        np.zeros(1000, np.int64),
        np.ones((12, 3)),
        np.r_[np.arange(1.0, 9.0), np.arange(4.0)],
        np.r_[np.zeros(8, np.int64), np.ones(4, np.int64)],
    ).validate()
    w, dropped = make_windows(raw, np.zeros((12, 4)), np.zeros((12, 4)), WindowConfig())
    assert len(w["v"]) == 8 and dropped == 4 and set(w["mission"]) == {0}


def still_split(attitudes, g=9.81):
    """A vehicle at rest, one ping per second with the given (roll, pitch, yaw): the accelerometer reads
    gravity's projection only, so removing it must leave zeros."""
    from libeamsnet.physics.gravity import gravity_body

    att = np.asarray(attitudes, dtype=np.float64)
    n = len(att)
    acc = np.repeat(gravity_body(att, g), 100, axis=0)
    imu = np.column_stack([acc, np.zeros((100 * n, 3))])
    return RawSplit(
        imu,
        np.arange(100 * n) / 100.0,
        np.zeros(100 * n, np.int64),
        np.zeros((n, 3)),
        np.arange(n, dtype=np.float64),
        np.zeros(n, np.int64),
        att,
    ).validate()


def test_gravity_body_by_hand_and_in_the_frames_convention():
    from libeamsnet.physics.gravity import gravity_body
    from libeamsnet.physics.rotations import attitude_rotation

    # level: -g on z; 30 deg nose up: +g/2 forward (what A-KIT's climbs show); rolled 90 deg: -g on y
    att = np.array([[0, 0, 1.0], [0, np.pi / 6, 2.0], [np.pi / 2, 0, 0], [0.3, -0.4, -2.0]])
    got = gravity_body(att, 9.81)
    np.testing.assert_allclose(
        got[:3], [[0, 0, -9.81], [9.81 / 2, 0, -9.81 * np.cos(np.pi / 6)], [0, -9.81, 0]], atol=1e-12
    )
    # f_b = C_bn (a_n - g_n) at rest, with C_nb = attitude_rotation (NED, z down; the simulator's IMU model)
    np.testing.assert_allclose(got, -attitude_rotation(att).inv().apply([0.0, 0.0, 9.81]), atol=1e-12)


def test_gravity_remove_leaves_the_motion_and_needs_the_attitude():
    raw = still_split([[0.0, 0.0, 0.0], [0.1, 0.3, 1.0], [-0.2, -0.25, 3.0]])
    zeros = np.zeros((3, 4))
    kept, _ = make_windows(raw, zeros, zeros, WindowConfig())
    removed, _ = make_windows(raw, zeros, zeros, WindowConfig(gravity="remove", gravity_mps2=9.81))
    assert np.abs(kept["acc"]).max() > 9.0  # the raw specific force holds gravity
    np.testing.assert_allclose(removed["acc"], 0.0, atol=1e-5)
    np.testing.assert_array_equal(removed["gyro"], kept["gyro"])
    no_att = RawSplit(raw.imu, raw.imu_time, raw.imu_mission, raw.dvl_v, raw.dvl_time, raw.dvl_mission).validate()
    with pytest.raises(DataError, match=r"some/raw.npz: dvl_attitude: window.gravity: remove needs roll and pitch"):
        make_windows(no_att, zeros, zeros, WindowConfig(gravity="remove", gravity_mps2=9.81), "some/raw.npz")
    with pytest.raises(ConfigError, match="gravity: must be one of"):
        WindowConfig(gravity="subtract").check()


def test_the_window_stage_removes_the_vehicles_gravity_and_records_it(tmp_path):
    """`libeamsnet window --set window.gravity=remove`: g from data/raw/meta.json's vehicle (A-KIT's
    9.795, not a constant 9.81) unless window.gravity_mps2 is set; norm.json and the summary record it."""
    import json

    from libeamsnet.cli.window import main
    from libeamsnet.data.rawdata import save_split
    from libeamsnet.io import save_npz

    raw_dir, beams_dir = tmp_path / "raw", tmp_path / "beams"
    vehicle = {
        "dvl_mounting_yaw_deg": 45.0,
        "dvl_lever_arm_m": [0, 0, 0],
        "latitude_deg": 32.8,
        "gravity_mps2": 9.795,
        "earth_rate": True,
    }
    raw_dir.mkdir()
    (raw_dir / "meta.json").write_text(json.dumps({"vehicle": vehicle}))
    for name in ("train", "val", "test"):
        raw = still_split([[0.1, -0.2, 0.0], [0.0, 0.3, 1.0], [-0.1, 0.1, 2.0]], g=9.795)
        save_split(raw_dir / f"{name}.npz", raw)
        save_npz(beams_dir / f"{name}.npz", beams_ref=np.zeros((3, 4)), beams_meas=np.zeros((3, 4)))
    (tmp_path / "params.yaml").write_text("window:\n  gravity: remove\n")
    args = ["--params", str(tmp_path / "params.yaml"), "--raw", str(raw_dir), "--beams", str(beams_dir)]
    main(args + ["--out", str(tmp_path / "w"), "--summary", str(tmp_path / "s.json")])
    np.testing.assert_allclose(np.load(tmp_path / "w" / "train.npz")["acc"], 0.0, atol=1e-5)
    assert json.loads((tmp_path / "w" / "norm.json").read_text())["input_gravity"] == 9.795
    assert json.loads((tmp_path / "s.json").read_text())["gravity_removed_mps2"] == 9.795
    main(
        args
        + ["--out", str(tmp_path / "w2"), "--summary", str(tmp_path / "s2.json"), "--set", "window.gravity_mps2=9.81"]
    )
    assert np.abs(np.load(tmp_path / "w2" / "train.npz")["acc"]).max() > 1e-3  # 9.81 leaves 0.015 m/s^2 of the 9.795
