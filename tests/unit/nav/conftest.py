"""Fixtures of the filter tests: short missions from the project's simulator, beams with the known
error model (paper eq. 4) and an AHRS-grade attitude channel (truth + white noise, docs/ekf.md)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pytest

from libeamsnet.config import build
from libeamsnet.nav.config import FilterConfig, with_vehicle
from libeamsnet.physics.beams import beam_matrix
from libeamsnet.simulator import SimulatorConfig, simulate_mission

SCALE, BIAS, SIGMA = 0.007, 1.0e-4, 0.042  # the synthesize defaults
ATTITUDE_STD_DEG = (0.05, 0.05, 0.5)  # roll, pitch, yaw: the FilterConfig defaults
CLEAN_IMU = {
    "imu": dict(acc_noise_std=0.0, gyro_noise_std=0.0, acc_bias_std=0.0, gyro_bias_std=0.0),
    "vibration": {"acc_rms": [0.0, 0.0, 0.0]},
    "speed_cues": False,
}


@dataclass(frozen=True)
class Mission:
    sim: SimulatorConfig
    t: np.ndarray  # (M,) IMU time
    imu: np.ndarray  # (M, 6) acc, gyro
    euler: np.ndarray  # (M, 3) true roll, pitch, yaw
    omega_b: np.ndarray  # (M, 3) true body rate
    v_b: np.ndarray  # (M, 3) true body velocity (IMU point)
    dvl_time: np.ndarray  # (N,)
    dvl: np.ndarray  # (N, 3) true DVL-frame velocity
    beams: np.ndarray  # (N, 4) measured
    attitude: np.ndarray  # (N, 3) attitude channel
    sigma: float
    attitude_std_deg: tuple

    def cfg(self, **kw) -> FilterConfig:
        """The filter told this mission's vehicle and noise levels (overrides in ``kw``)."""
        base = dict(beam_noise_std=self.sigma, attitude_std_deg=list(self.attitude_std_deg))
        return with_vehicle(FilterConfig(**{**base, **kw}), self.sim)


def make_beams(dvl: np.ndarray, sigma: float, seed: int) -> np.ndarray:
    """Measured beams y = H (v (1 + s)) + b + n of the true DVL velocity ``dvl`` (N, 3)."""
    rng = np.random.default_rng(seed)
    return (dvl * (1 + SCALE)) @ beam_matrix(20.0).T + BIAS + rng.normal(0.0, sigma, (len(dvl), 4))


@lru_cache(maxsize=8)
def mission(
    seconds: int,
    clean: bool = False,
    index: int = 0,
    sigma: float = SIGMA,
    att_scale: float = 1.0,
    lever: tuple = (0.0, 0.0, 0.0),
) -> Mission:
    """One simulated test-day mission with its measured beams and attitude channel (cached: treat
    the arrays as read-only)."""
    groups = {"dvl": {"lever_arm_m": list(lever)}, **(CLEAN_IMU if clean else {})}
    sim = build(SimulatorConfig, groups, "nav test mission")
    traj, acc, gyro, dvl = simulate_mission(sim, "test", index, seconds)
    rng = np.random.default_rng([7, index, int(clean)])
    att_std = tuple(att_scale * s for s in ATTITUDE_STD_DEG)
    attitude = traj.euler[::100] + rng.normal(0.0, 1.0, (len(dvl), 3)) * np.deg2rad(att_std)
    m = Mission(
        sim,
        traj.t,
        np.hstack([acc, gyro]),
        traj.euler,
        traj.omega_b,
        traj.v_b,
        np.arange(len(dvl), dtype=float),
        dvl,
        make_beams(dvl, sigma, 11 + index),
        attitude,
        sigma,
        att_std,
    )
    for a in (m.t, m.imu, m.euler, m.omega_b, m.v_b, m.dvl, m.beams, m.attitude):
        a.setflags(write=False)
    return m


@pytest.fixture(scope="session")
def noisy() -> Mission:
    """600 s with the default (noisy) simulator IMU, sigma = 0.042 m/s beams."""
    return mission(600)


@pytest.fixture(scope="session")
def short() -> Mission:
    """200 s, default simulator: for the input checks and the batching test."""
    return mission(200)


@pytest.fixture(scope="session")
def clean() -> Mission:
    """300 s, noise-free IMU (no noise, bias or vibration), beams sigma 1e-4 m/s, attitude noise / 100."""
    return mission(300, clean=True, sigma=1e-4, att_scale=0.01)


def speed_error(v: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.linalg.norm(v, axis=-1) - np.linalg.norm(truth, axis=-1)


def ls4(beams: np.ndarray) -> np.ndarray:
    """The four-beam least-squares DVL velocity with the known scale factor and bias removed."""
    return (beams - BIAS) @ np.linalg.pinv(beam_matrix(20.0)).T / (1 + SCALE)
