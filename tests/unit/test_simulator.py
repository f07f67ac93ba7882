"""The 6-DOF mission simulator: file format, determinism, physical consistency, no speed leak."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from libeamsnet.config import build
from libeamsnet.data.rawdata import from_beamsnet_arrays
from libeamsnet.errors import ConfigError
from libeamsnet.physics.beams import beam_matrix
from libeamsnet.physics.rotations import dcm, mounting_matrix
from libeamsnet.simulator import SimulatorConfig, simulate, simulate_mission
from libeamsnet.simulator.missions import mission_seconds
from libeamsnet.simulator.motion import Plan, Steps, fly
from libeamsnet.simulator.sensors import dvl_velocity, imu_readings

TINY = {"days": {"train": {"seconds": 120}, "test": {"seconds": 60}}}
FILES = {
    "TrainAndValidation/IMU_in.npy": ((3, 12000, 2), np.float64),
    "TrainAndValidation/V.npy": ((3, 120), np.float64),
    "TrainAndValidation/mission_ids.npy": ((120,), np.int64),
    "Test/IMU_in_test.npy": ((3, 6000, 2), np.float64),
    "Test/V_test.npy": ((3, 60), np.float64),
    "Test/mission_ids_test.npy": ((60,), np.int64),
    "TrainAndValidation/attitude.npy": ((3, 120), np.float64),
    "Test/attitude_test.npy": ((3, 60), np.float64),
}
# everything that is not the vehicle's motion: sensor errors, disturbances, waves, currents, cues
QUIET_DAY = dict(sea_state_hs_m=0.0, current_mps=0.0, surface_current_mps=0.0)
QUIET = {
    "days": {"train": QUIET_DAY, "test": QUIET_DAY},
    "motion": dict(
        attitude_jitter_deg=[0.0, 0.0, 0.0],
        velocity_jitter_mps=[0.0, 0.0, 0.0],
        static_roll_deg=[0.0, 0.0],
        trim_pitch_deg=[0.0, 0.0],
    ),
    "imu": dict(acc_noise_std=0.0, gyro_noise_std=0.0, acc_bias_std=0.0, gyro_bias_std=0.0),
    "earth": {"earth_rate": False},
    "vibration": {"acc_rms": [0.0, 0.0, 0.0]},
}


def merged(*dicts) -> dict:
    out: dict = {}
    for d in dicts:
        for k, v in d.items():
            out[k] = merged(out.get(k, {}), v) if isinstance(v, dict) else v
    return out


def cfg_of(*groups: dict) -> SimulatorConfig:
    return build(SimulatorConfig, merged(*groups), "test")


@pytest.fixture(scope="module")
def tiny_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    summary = simulate(cfg_of(TINY), out)
    return out, summary


def test_files_shapes_dtypes_and_summary(tiny_dir):
    out, summary = tiny_dir
    for rel, (shape, dtype) in FILES.items():
        a = np.load(out / rel)
        assert a.shape == shape and a.dtype == dtype, rel
        assert np.isfinite(a).all(), rel
    imu = np.load(out / "TrainAndValidation/IMU_in.npy")
    assert -10.2 < imu[2, :, 0].mean() < -9.4  # acc z ~ -g (NED, z down), like the real A-KIT data
    assert np.abs(imu[:, :, 1]).max() < 1.0  # gyro in rad/s, not deg/s
    ids, ids_test = (np.load(out / f) for f in ("TrainAndValidation/mission_ids.npy", "Test/mission_ids_test.npy"))
    assert list(np.unique(ids)) == [0, 1] and np.all(np.diff(ids) >= 0)  # 120 s -> two 60 s missions
    assert set(ids_test.tolist()).isdisjoint(ids.tolist())  # the test day has its own mission ids
    assert summary["train_val"]["missions"] == 2 and summary["test"]["seconds"] == 60
    v = np.load(out / "TrainAndValidation/V.npy")
    from_beamsnet_arrays(imu, v, ids).validate()  # what the download stage does with these files
    assert summary["train_val"]["mean_speed_mps"] == pytest.approx(np.linalg.norm(v, axis=0).mean(), abs=1e-4)


def test_same_seed_same_bytes_other_seed_other_data(tiny_dir, tmp_path):
    out, _ = tiny_dir
    simulate(cfg_of(TINY), tmp_path / "a")
    simulate(cfg_of(TINY, {"seed": 1}), tmp_path / "b")
    for rel in FILES:
        assert (out / rel).read_bytes() == (tmp_path / "a" / rel).read_bytes(), rel
    assert not np.array_equal(np.load(out / "Test/V_test.npy"), np.load(tmp_path / "b" / "Test/V_test.npy"))
    assert not list(tmp_path.rglob("*.tmp"))  # atomic writes leave no temp files


def test_mission_split():
    assert mission_seconds(13900, 9) == [1545] * 4 + [1544] * 5
    assert mission_seconds(120, 9) == [60, 60] and mission_seconds(30, 9) == [30]


def test_dvl_mounting_makes_beams_2_and_4_the_fore_aft_pair():
    R = mounting_matrix(SimulatorConfig().dvl.mounting_yaw_deg)
    v_dvl = np.array([2.0, 0.0, 0.0]) @ R  # pure forward motion of the body
    assert (v_dvl[0] - v_dvl[1]) / np.sqrt(2) == pytest.approx(2.0)  # forward = (x - y)/sqrt 2
    assert (v_dvl[0] + v_dvl[1]) / np.sqrt(2) == pytest.approx(0.0, abs=1e-12)
    H = beam_matrix(20.0)
    beams = H @ v_dvl
    assert beams[0] == pytest.approx(0.0, abs=1e-12) and beams[2] == pytest.approx(0.0, abs=1e-12)
    assert beams[3] == pytest.approx(2.0 * np.sin(np.deg2rad(20)))  # beam 4 looks forward
    assert beams[1] == pytest.approx(-2.0 * np.sin(np.deg2rad(20)))  # beam 2 looks aft
    lateral = np.array([0.0, 1.0, 0.0]) @ R  # sideways motion shows on beams 1 and 3 only
    assert abs((H @ lateral)[1]) < 1e-12 and abs((H @ lateral)[3]) < 1e-12


def test_dvl_sample_n_is_the_body_velocity_at_t_equals_n():
    cfg = cfg_of({"dvl": {"lever_arm_m": [1.0, 0.2, 0.3]}})
    traj, acc, gyro, dvl = simulate_mission(cfg, "train_val", 0, 60)
    assert dvl.shape == (60, 3) and acc.shape == gyro.shape == (6000, 3)
    n = 17
    expect = (traj.v_b[100 * n] + np.cross(traj.omega_b[100 * n], [1.0, 0.2, 0.3])) @ mounting_matrix(45.0)
    np.testing.assert_allclose(dvl[n], expect, atol=1e-12)
    assert traj.t[100 * n] == pytest.approx(n)


def two_leg_plan(speeds=(1.5, 2.0)) -> Plan:
    u = Steps(speeds[0])
    u.to(100.0, 20.0, speeds[1])  # straight and level at 15 m: first speed, then the second
    return Plan(u=u, psi=Steps(0.7), depth=Steps(15.0))


def two_leg_imu(*groups):
    cfg = cfg_of(QUIET, *groups)
    rng = np.random.default_rng(0)
    traj = fly(
        two_leg_plan(),
        220,
        rng,
        cfg,
        waves=None,
        trim_per_speed2=np.deg2rad(cfg.motion.trim_pitch_deg_per_mps2) if cfg.speed_cues else 0.0,
    )
    acc, gyro = imu_readings(traj, rng, cfg)
    legs = (slice(1000, 9000), slice(13000, 21000))  # 10-90 s and 130-210 s: both steady
    return traj, acc, gyro, dvl_velocity(traj, cfg), legs


def test_straight_level_constant_speed_reads_minus_g_and_no_rotation():
    traj, acc, gyro, _, (a, b) = two_leg_imu()
    np.testing.assert_allclose(acc[a], np.broadcast_to([0.0, 0.0, -9.81], acc[a].shape), atol=1e-12)
    np.testing.assert_allclose(gyro[b], 0.0, atol=1e-12)
    np.testing.assert_allclose(traj.v_b[a], np.broadcast_to([1.5, 0.0, 0.0], traj.v_b[a].shape), atol=1e-12)


def test_no_leak_speed_does_not_reach_the_imu_when_cues_are_off():
    traj, acc, gyro, dvl, (a, b) = two_leg_imu({"speed_cues": False, "motion": {"trim_pitch_deg_per_mps2": 0.3}})
    assert traj.v_b[b, 0].mean() - traj.v_b[a, 0].mean() == pytest.approx(0.5)  # the speeds do differ
    assert np.ptp(dvl[:, 0]) > 0.3
    np.testing.assert_allclose(acc[a], acc[b], rtol=0, atol=1e-12)
    np.testing.assert_allclose(gyro[a], gyro[b], rtol=0, atol=1e-12)
    # the speed change itself is physics: it must show as a surge acceleration
    assert acc[10000:12000, 0].max() > 0.01


def test_speed_cues_switch_vibration_and_trim():
    on = {"vibration": dict(acc_rms=[0.02, 0.02, 0.02], speed_exponent=0.5, mission_spread=0.0)}
    _, acc, _, _, (a, b) = two_leg_imu(on)
    ratio = acc[a, 1].std() / acc[b, 1].std()
    assert ratio == pytest.approx((1.5 / 2.0) ** 0.5, rel=0.02)  # amplitude ~ (propeller speed)^0.5
    _, acc, _, _, (a, b) = two_leg_imu(on, {"speed_cues": False})
    assert acc[a, 1].std() / acc[b, 1].std() == pytest.approx(1.0, rel=0.02)
    assert acc[a, 1].std() == pytest.approx(0.02, rel=0.05)  # the vibration is still there, speed-blind
    _, acc, _, _, (a, b) = two_leg_imu({"motion": {"trim_pitch_deg_per_mps2": 0.3}})  # cue on: pitch = k u|u|
    dpitch = np.deg2rad(0.3) * (2.0**2 - 1.5**2)
    assert acc[b, 0].mean() - acc[a, 0].mean() == pytest.approx(9.81 * np.sin(dpitch), rel=1e-3)


def test_imu_is_consistent_with_the_motion():
    """Noise-free IMU of a full mission (turns, depth changes, waves, surface, currents, jitter):
    the accelerometers integrate to the ground velocity and the gyros match the attitude change."""
    cfg = cfg_of(
        {
            "imu": QUIET["imu"],
            "earth": {"earth_rate": False},
            "vibration": {"acc_rms": [0.0, 0.0, 0.0]},
            "motion": dict(
                leg_seconds=[20.0, 30.0],
                depth_change_prob=1.0,
                slow_fraction_trend=0.0,
                surface_block_seconds=[100.0, 120.0],
                survey_depth_m=[3.0, 6.0],
            ),
            "days": {"train": dict(slow_fraction=0.4, sea_state_hs_m=1.0)},
        }
    )
    traj, acc, gyro, dvl = simulate_mission(cfg, "train_val", 0, 300)
    assert np.ptp(traj.euler[:, 2]) > np.pi / 2 and traj.depth.min() < 0.1 < 2.0 < traj.depth.max()
    assert traj.omega_b[:, 0].std() > 1e-3 and traj.f_b[:, 2].std() > 0.01  # the test has something to check
    # accelerometers: v_n(t) = v_n(0) + integral of (C f + g) dt
    a_n = np.einsum("mij,mj->mi", traj.C_nb, acc) + [0.0, 0.0, cfg.earth.gravity_mps2]
    v = traj.v_n[0] + np.concatenate([[[0, 0, 0]], np.cumsum(0.5 * (a_n[1:] + a_n[:-1]) * 0.01, 0)])
    assert np.abs(v - traj.v_n).max() < 1e-3  # m/s after 300 s of dead reckoning
    # DVL = the same ground velocity, seen in the DVL frame
    v_body = dvl @ mounting_matrix(cfg.dvl.mounting_yaw_deg).T
    np.testing.assert_allclose(np.einsum("mij,mj->mi", traj.C_nb[::100], v_body), traj.v_n[::100], atol=1e-12)
    # gyros: skew(omega) = C^T dC/dt, from the attitude alone (independent of the Euler-rate formula)
    C = dcm(*traj.euler.T)
    np.testing.assert_allclose(traj.C_nb, C, atol=1e-15)  # the attitude used for f_b and v_b
    W = np.einsum("mji,mjk->mik", C, np.gradient(C, 0.01, axis=0))
    omega = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], -1)
    assert np.abs(omega - gyro)[10:-10].max() < 1e-4  # rad/s


def test_test_day_differs_from_the_train_day():
    cfg = SimulatorConfig()
    train, test = cfg.day("train_val"), cfg.day("test")
    assert (train.sea_state_hs_m, train.bias_scale) == (0.5, 1.0)
    assert (test.sea_state_hs_m, test.bias_scale, test.survey_speeds_mps) == (0.6, 2.0, [1.8, 2.05])
    slow = simulate_mission(cfg, "test", 0, 900)[0]  # test day: mostly slow manoeuvring at the surface
    fast = simulate_mission(cfg, "train_val", 0, 900)[0]
    assert np.linalg.norm(slow.v_b, axis=1).mean() < np.linalg.norm(fast.v_b, axis=1).mean() - 0.5


@pytest.mark.parametrize(
    "override, field",
    [
        ({"days": {"train": {"seconds": -5}}}, "days.train.seconds"),
        ({"days": {"test": {"seconds": 0}}}, "days.test.seconds"),
        ({"motion": {"leg_seconds": [300.0, 60.0]}}, "motion.leg_seconds"),
        ({"days": {"train": {"survey_speed_weights": [1.0]}}}, "days.train.survey_speed_weights"),
        ({"vibration": {"freq_hz": 60.0}}, "vibration.freq_hz"),
        ({"imu": {"acc_noise_std": -0.1}}, "imu.acc_noise_std"),
        ({"motion": {"attitude_jitter_deg": [0.1, 0.1]}}, "motion.attitude_jitter_deg"),
        ({"days": {"test": {"slow_fraction": 1.0}}}, "days.test.slow_fraction"),
        ({"days": {"train": {"secs": 100}}}, "days.train.secs"),
        ({"speed_cues": "yes"}, "speed_cues"),
        ({"ahrs": {"yaw_noise_deg": -1.0}}, "ahrs.yaw_noise_deg"),
    ],
)
def test_bad_config_raises_config_error_naming_the_field(override, field):
    with pytest.raises(ConfigError) as e:
        build(SimulatorConfig, override, "params.yaml [simulator]")
    assert e.value.field == field and str(e.value).startswith("params.yaml [simulator]: " + field)


def test_defaults_pass_check_and_use_loader_types():
    cfg = build(SimulatorConfig, {}, "params.yaml [simulator]")

    def leaves(obj, prefix=""):
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if dataclasses.is_dataclass(v):
                yield from leaves(v, f"{prefix}{f.name}.")
            else:
                yield prefix + f.name, v

    names = []
    for name, v in leaves(cfg):
        names.append(name)
        assert isinstance(v, (int, float, bool, str, list)), name
        if isinstance(v, list):
            assert all(type(x) in (int, float) for x in v), name
    assert "days.test.seconds" in names and "vibration.acc_rms" in names


def test_attitude_channel_is_the_true_attitude_plus_ahrs_noise():
    from libeamsnet.simulator.missions import attitude_channel

    cfg = cfg_of({"ahrs": {"roll_pitch_noise_deg": 0.2, "yaw_noise_deg": 1.0}})
    traj, _, _, dvl = simulate_mission(cfg, "test", 0, 600)
    att = attitude_channel(traj, cfg, "test", 0)
    err = np.rad2deg(att - traj.euler[::100])
    assert att.shape == dvl.shape == (600, 3)
    np.testing.assert_allclose(err.std(axis=0), [0.2, 0.2, 1.0], rtol=0.15)
    # its own random stream: the IMU and the DVL of the mission do not move with the AHRS noise
    quiet = cfg_of({"ahrs": {"roll_pitch_noise_deg": 0.0, "yaw_noise_deg": 0.0}})
    t2, acc2, _, dvl2 = simulate_mission(quiet, "test", 0, 600)
    np.testing.assert_array_equal(dvl2, dvl)
    np.testing.assert_array_equal(attitude_channel(t2, quiet, "test", 0), traj.euler[::100])
