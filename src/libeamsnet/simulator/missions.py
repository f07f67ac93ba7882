"""Missions and files of the simulator: ``simulate(cfg, out_dir)`` writes the BeamsNet on-disk layout

    out_dir/TrainAndValidation/IMU_in.npy      float64 (3, N*100, 2)  axis x,y,z; sensor 0 acc, 1 gyro
    out_dir/TrainAndValidation/V.npy           float64 (3, N)         DVL-frame velocity, 1 Hz
    out_dir/TrainAndValidation/mission_ids.npy int64 (N,)
    out_dir/TrainAndValidation/attitude.npy    float64 (3, N)         the attitude channel: roll, pitch, yaw [rad]
    out_dir/Test/IMU_in_test.npy, V_test.npy, mission_ids_test.npy, attitude_test.npy   likewise ("another day")

DVL sample n is taken at t = n s and pairs with IMU samples 100n..100n+99 (t = n .. n+0.99 s). V is the
true velocity over ground in the DVL frame; beam errors are added later by the ``synthesize`` stage.
The attitude channel is the true attitude at the DVL samples plus white AHRS noise (``ahrs`` group),
drawn from a stream of its own, so it changes none of the other files.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..io import save_npy
from .config import SimulatorConfig
from .motion import fly, plan_mission, slow_fractions
from .sea import Waves
from .sensors import dvl_velocity, imu_readings

MIN_MISSION_SECONDS = 60  # shorter parts get fewer missions (e.g. a 120 s test part -> 2 missions)


def mission_seconds(total: int, n_missions: int) -> list[int]:
    n = max(1, min(n_missions, total // MIN_MISSION_SECONDS))
    base, rem = divmod(total, n)
    return [base + (1 if i < rem else 0) for i in range(n)]


def simulate_mission(cfg: SimulatorConfig, part: str, index: int, seconds: int, slow_fraction: float | None = None):
    """One mission -> (trajectory, acc, gyro, dvl_v). Its own random stream: (seed, part, index)."""
    rng = np.random.default_rng([cfg.seed, 1 if part == "test" else 0, index])
    day = cfg.day(part)
    plan = plan_mission(rng, seconds, day, cfg.motion, slow_fraction)
    waves = Waves.draw(
        rng,
        day.sea_state_hs_m * rng.uniform(0.7, 1.3),
        day.wave_period_s,
        g=cfg.earth.gravity_mps2,
        hull_length=cfg.sea.hull_length_m,
    )
    trim = np.deg2rad(cfg.motion.trim_pitch_deg_per_mps2) if cfg.speed_cues else 0.0
    traj = fly(plan, seconds, rng, cfg, waves, trim_per_speed2=trim)
    acc, gyro = imu_readings(traj, rng, cfg, day.bias_scale)
    return traj, acc, gyro, dvl_velocity(traj, cfg)


def attitude_channel(traj, cfg: SimulatorConfig, part: str, index: int) -> np.ndarray:
    """(N, 3) roll, pitch, yaw at the DVL samples (IMU samples 0, 100, ...) plus AHRS noise [rad]; the
    noise has its own random stream (seed, part, mission, 1), so no other draw moves."""
    rng = np.random.default_rng([cfg.seed, 1 if part == "test" else 0, index, 1])
    euler = traj.euler[::100]
    std = np.deg2rad([cfg.ahrs.roll_pitch_noise_deg, cfg.ahrs.roll_pitch_noise_deg, cfg.ahrs.yaw_noise_deg])
    return euler + rng.standard_normal(euler.shape) * std


def simulate_part(cfg: SimulatorConfig, part: str, first_id: int = 0):
    """All missions of one part -> (IMU_in (3, N*100, 2), V (3, N), mission ids (N,), attitude (3, N), summary)."""
    total = cfg.day(part).seconds
    secs = mission_seconds(total, cfg.day(part).missions)
    imu_in = np.empty((3, 100 * total, 2))
    v = np.empty((3, total))
    ids = np.empty(total, dtype=np.int64)
    att = np.empty((3, total))
    fwd = []
    n0 = 0
    # the BeamsNet day has its slow manoeuvring in the later missions (validation quarter: 1.15 m/s)
    slow = slow_fractions(cfg.day(part).slow_fraction, len(secs), cfg.motion.slow_fraction_trend)
    for i, s in enumerate(secs):
        traj, acc, gyro, dvl = simulate_mission(cfg, part, i, s, float(slow[i]))
        imu_in[:, 100 * n0 : 100 * (n0 + s), 0] = acc.T
        imu_in[:, 100 * n0 : 100 * (n0 + s), 1] = gyro.T
        v[:, n0 : n0 + s] = dvl.T
        ids[n0 : n0 + s] = first_id + i
        att[:, n0 : n0 + s] = attitude_channel(traj, cfg, part, i).T
        fwd.append(traj.v_b[::100, 0])
        n0 += s
    speed = np.linalg.norm(v, axis=0)
    summary = {
        "seconds": total,
        "missions": len(secs),
        "mean_speed_mps": round(float(speed.mean()), 4),
        "mean_forward_mps": round(float(np.concatenate(fwd).mean()), 4),
    }
    return imu_in, v, ids, att, summary


def simulate(cfg: SimulatorConfig, out_dir: str | Path) -> dict:
    """Write both parts in the BeamsNet layout (atomically, file by file); returns a summary."""
    cfg.check()
    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    imu, v, ids, att, tv = simulate_part(cfg, "train_val", 0)
    save_npy(out_dir / "TrainAndValidation" / "IMU_in.npy", imu)
    save_npy(out_dir / "TrainAndValidation" / "V.npy", v)
    save_npy(out_dir / "TrainAndValidation" / "mission_ids.npy", ids)
    save_npy(out_dir / "TrainAndValidation" / "attitude.npy", att)
    del imu
    imu, v, ids, att, te = simulate_part(cfg, "test", tv["missions"])
    save_npy(out_dir / "Test" / "IMU_in_test.npy", imu)
    save_npy(out_dir / "Test" / "V_test.npy", v)
    save_npy(out_dir / "Test" / "mission_ids_test.npy", ids)
    save_npy(out_dir / "Test" / "attitude_test.npy", att)
    return {"train_val": tv, "test": te, "elapsed_s": round(time.perf_counter() - t0, 2)}
