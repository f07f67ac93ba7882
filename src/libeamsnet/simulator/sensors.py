"""The simulator's sensors: the IMU (bias, noise, Earth rotation, thruster vibration) and the DVL
(mounting yaw about z, lever arm), from one trajectory of motion.py."""

from __future__ import annotations

import numpy as np

from ..physics.rotations import EARTH_RATE, mounting_matrix
from .config import DT, SimulatorConfig
from .motion import Trajectory, to_body
from .sea import band_noise


def vibration(rng: np.random.Generator, u_water: np.ndarray, cfg: SimulatorConfig) -> np.ndarray:
    """Thruster vibration at the accelerometers (M, 3): a narrow-band line near vibration_freq_hz whose
    amplitude follows the propeller speed (proxy: |through-water surge|) when speed cues are on."""
    rms = np.asarray(cfg.vibration.acc_rms, dtype=float)
    if not np.any(rms > 0):
        return np.zeros((len(u_water), 3))
    level = np.exp(rng.normal(0.0, cfg.vibration.mission_spread))  # mounting / hull differences
    f0 = cfg.vibration.freq_hz + rng.uniform(-2.0, 2.0)  # the real runs show 20-25 Hz lines
    wander = band_noise(rng, len(u_water), [0.2], 0.0, 0.05)[:, 0]  # Hz, slow drift of the line
    phase0 = rng.uniform(0, 2 * np.pi, 3)
    ratio = np.clip(np.abs(u_water) / cfg.vibration.ref_speed_mps, 0.0, 1.5)
    if cfg.speed_cues:
        amp = ratio**cfg.vibration.speed_exponent
        freq = np.clip(f0 + wander + cfg.vibration.freq_per_mps * np.abs(u_water), 1.0, 49.0)
    else:  # same disturbance whatever the speed
        amp = np.ones_like(ratio)
        freq = np.clip(f0 + wander, 1.0, 49.0)
    phase = 2 * np.pi * np.cumsum(freq) * DT
    return np.sqrt(2) * level * rms * amp[:, None] * np.sin(phase[:, None] + phase0)


def imu_readings(traj: Trajectory, rng: np.random.Generator, cfg: SimulatorConfig, bias_scale: float = 1.0):
    """(acc, gyro), each (M, 3): true specific force / rate + Earth rate + vibration + bias + noise."""
    m = len(traj.t)
    acc = traj.f_b + vibration(rng, traj.u_water, cfg)
    gyro = traj.omega_b.copy()
    if cfg.earth.earth_rate:
        lat = np.deg2rad(cfg.earth.latitude_deg)
        w_ie = EARTH_RATE * np.array([np.cos(lat), 0.0, -np.sin(lat)])
        gyro += to_body(traj.C_nb, np.broadcast_to(w_ie, (m, 3)))
    acc += rng.normal(0, cfg.imu.acc_bias_std * bias_scale, 3) + rng.normal(0, cfg.imu.acc_noise_std, (m, 3))
    gyro += rng.normal(0, cfg.imu.gyro_bias_std * bias_scale, 3) + rng.normal(0, cfg.imu.gyro_noise_std, (m, 3))
    return acc, gyro


def dvl_velocity(traj: Trajectory, cfg: SimulatorConfig) -> np.ndarray:
    """(N, 3) DVL-frame velocity at t = 0, 1, 2, ... s (IMU samples 0, 100, 200, ...)."""
    k = slice(0, len(traj.t), 100)
    v = traj.v_b[k] + np.cross(traj.omega_b[k], np.asarray(cfg.dvl.lever_arm_m, dtype=float))
    return v @ mounting_matrix(cfg.dvl.mounting_yaw_deg)
