"""6-DOF AUV mission simulator: the project's embedded default data source (docs/simulator.md).

``simulate(cfg, out_dir)`` writes the BeamsNet on-disk layout

    out_dir/TrainAndValidation/IMU_in.npy      float64 (3, N*100, 2)  axis x,y,z; sensor 0 acc, 1 gyro
    out_dir/TrainAndValidation/V.npy           float64 (3, N)         DVL-frame velocity, 1 Hz
    out_dir/TrainAndValidation/mission_ids.npy int64 (N,)
    out_dir/Test/IMU_in_test.npy, V_test.npy, mission_ids_test.npy   likewise ("another day")

DVL sample n is taken at t = n s and pairs with IMU samples 100n..100n+99 (t = n .. n+0.99 s). V is the
true velocity over ground in the DVL frame; beam errors are added later by the ``synthesize`` stage.
The motion comes from motion.py; this module adds the sensors: IMU bias and noise, Earth rotation,
the optional speed-related cues (thruster vibration, speed-dependent trim; ``speed_cues``), and the DVL
mounting (yaw about z, lever arm).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import require
from .io import save_npy
from .motion import DT, Day, Trajectory, Waves, band_noise, fly, plan_mission, slow_fractions, to_body

MIN_MISSION_SECONDS = 60  # shorter parts get fewer missions (e.g. a 120 s test part -> 2 missions)
EARTH_RATE = 7.292115e-5  # rad/s


def _pair(lo: float, hi: float):
    return field(default_factory=lambda: [lo, hi])


@dataclass
class SimulatorConfig:
    seed: int = 0
    train_val_seconds: int = 13900  # DVL samples (1 Hz) of TrainAndValidation (BeamsNet: 13886)
    test_seconds: int = 2000  # of Test (BeamsNet: 2001)
    train_val_missions: int = 9  # the BeamsNet TrainAndValidation set concatenates nine missions
    test_missions: int = 1
    # --- DVL mounting: x-y axes rotated +45 deg about z from the body (forward = (x - y)/sqrt 2), so
    # beams 2 (azimuth 135 deg) and 4 (315 deg) of errormodel.beam_matrix are the aft/fore pair.
    dvl_mounting_yaw_deg: float = 45.0
    dvl_lever_arm_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # DVL - IMU, body
    gravity_mps2: float = 9.81
    latitude_deg: float = 32.8  # Haifa; Earth rate seen by the gyros
    earth_rate: bool = True
    # --- motion, train/validation day
    survey_speeds_mps: list[float] = field(default_factory=lambda: [1.5, 2.05])
    survey_speed_weights: list[float] = field(default_factory=lambda: [0.25, 0.75])
    slow_fraction: float = 0.14  # expected share of time in slow manoeuvring at the surface
    slow_fraction_trend: float = 4.0  # mission i of n gets slow_fraction * ~((i+1/2)/n)^trend (0: even)
    slow_surge_mps: list[float] = _pair(-0.15, 0.15)  # through-water surge range while manoeuvring slowly
    surface_block_seconds: list[float] = _pair(300.0, 600.0)
    leg_seconds: list[float] = _pair(60.0, 300.0)
    turn_rate_deg_s: list[float] = _pair(3.0, 8.0)  # peak yaw rate of a turn
    turn_speed_factor: float = 0.85  # speed dip in turns
    sideslip_gain_s: float = 1.5  # v = -gain * u * r
    turn_roll_factor: float = 1.0  # bank = factor * atan(u r / g)
    survey_depth_m: list[float] = _pair(8.0, 30.0)
    depth_change_prob: float = 0.3  # per leg
    max_flight_path_deg: float = 15.0
    current_mps: float = 0.12  # deep current (random direction per mission)
    surface_current_mps: float = 0.1  # wind drift at the surface
    static_roll_deg: list[float] = _pair(0.0, 2.0)  # ballast heel, per mission
    trim_pitch_deg: list[float] = _pair(-0.3, 0.8)  # ballast trim, per mission (speed-independent)
    attitude_jitter_deg: list[float] = field(default_factory=lambda: [0.3, 0.045, 0.08])  # roll, pitch, yaw
    velocity_jitter_mps: list[float] = field(default_factory=lambda: [0.01, 0.02, 0.03])
    sea_state_hs_m: float = 0.5  # significant wave height
    wave_period_s: float = 5.0  # peak period
    wave_roll_gain: float = 1.0  # roll / wave slope across the heading
    wave_pitch_gain: float = 0.7  # pitch / wave slope along the heading
    hull_length_m: float = 4.5  # the hull averages out waves shorter than this (assumed length)
    # --- test day ("another day": other speeds, sea, currents, sensor biases)
    test_survey_speeds_mps: list[float] = field(default_factory=lambda: [1.8, 2.05])
    test_survey_speed_weights: list[float] = field(default_factory=lambda: [0.3, 0.7])
    test_slow_fraction: float = 0.75
    test_slow_surge_mps: list[float] = _pair(-0.6, 0.1)  # backing / holding against the drift
    test_sea_state_hs_m: float = 0.6
    test_wave_period_s: float = 6.0
    test_current_mps: float = 0.15
    test_surface_current_mps: float = 0.3
    test_bias_scale: float = 2.0  # test-day IMU bias std = this x the train-day std (fresh draw)
    # --- IMU (per sample at 100 Hz; biases drawn once per mission)
    acc_noise_std: float = 0.003  # m/s^2
    gyro_noise_std: float = 1.0e-4  # rad/s
    acc_bias_std: float = 0.005  # m/s^2
    gyro_bias_std: float = 1.0e-5  # rad/s
    # --- speed-related IMU cues (assumptions, docs/simulator.md); speed_cues: false switches them off
    speed_cues: bool = True
    vibration_acc_rms: list[float] = field(default_factory=lambda: [0.015, 0.03, 0.02])  # at ref speed
    vibration_freq_hz: float = 24.0
    vibration_freq_per_mps: float = 0.0  # line frequency shift per m/s of propeller speed (cue)
    vibration_speed_exponent: float = 0.5  # amplitude ~ (|u_water| / ref)^exponent (cue; 0: constant)
    vibration_ref_speed_mps: float = 2.0
    vibration_mission_spread: float = 0.3  # log-normal sigma of the per-mission amplitude
    trim_pitch_deg_per_mps2: float = 0.0  # hydrodynamic trim: extra pitch = k u|u| (cue)

    def check(self) -> None:
        require(self.train_val_seconds >= 1, "train_val_seconds", f"must be >= 1 s, got {self.train_val_seconds}")
        require(self.test_seconds >= 1, "test_seconds", f"must be >= 1 s, got {self.test_seconds}")
        require(self.train_val_missions >= 1, "train_val_missions", f"must be >= 1, got {self.train_val_missions}")
        require(self.test_missions >= 1, "test_missions", f"must be >= 1, got {self.test_missions}")
        require(self.gravity_mps2 > 0, "gravity_mps2", f"must be > 0, got {self.gravity_mps2}")
        require(-90 <= self.latitude_deg <= 90, "latitude_deg", f"must be in [-90, 90], got {self.latitude_deg}")
        for name in ("dvl_lever_arm_m", "attitude_jitter_deg", "velocity_jitter_mps", "vibration_acc_rms"):
            val = getattr(self, name)
            require(len(val) == 3, name, f"expected 3 values (x, y, z), got {val}")
        for name in ("attitude_jitter_deg", "velocity_jitter_mps", "vibration_acc_rms"):
            require(min(getattr(self, name)) >= 0, name, f"must be >= 0, got {getattr(self, name)}")
        for name in ("slow_surge_mps", "test_slow_surge_mps", "surface_block_seconds", "leg_seconds", "turn_rate_deg_s",
                     "survey_depth_m", "static_roll_deg", "trim_pitch_deg"):
            val = getattr(self, name)
            require(len(val) == 2 and val[0] <= val[1], name, f"expected a range [min, max], got {val}")
        for name in ("surface_block_seconds", "leg_seconds", "turn_rate_deg_s"):
            require(getattr(self, name)[0] > 0, name, f"must be > 0, got {getattr(self, name)}")
        require(self.survey_depth_m[0] >= 1.0, "survey_depth_m", f"must be >= 1 m (below the surface), got {self.survey_depth_m}")
        for prefix in ("", "test_"):
            sp, wt = getattr(self, prefix + "survey_speeds_mps"), getattr(self, prefix + "survey_speed_weights")
            require(len(sp) >= 1 and min(sp) > 0, prefix + "survey_speeds_mps", f"must be >= 1 speeds > 0 m/s, got {sp}")
            require(len(wt) == len(sp) and min(wt) >= 0 and sum(wt) > 0, prefix + "survey_speed_weights",
                    f"expected {len(sp)} weights >= 0 with a positive sum, got {wt}")
            for name in ("slow_fraction",):
                val = getattr(self, prefix + name)
                require(0.0 <= val < 1.0, prefix + name, f"must be in [0, 1), got {val}")
            for name in ("sea_state_hs_m", "current_mps", "surface_current_mps"):
                val = getattr(self, prefix + name)
                require(val >= 0, prefix + name, f"must be >= 0, got {val}")
            require(getattr(self, prefix + "wave_period_s") > 0, prefix + "wave_period_s", "must be > 0 s")
        require(0 < self.turn_speed_factor <= 1.5, "turn_speed_factor", f"must be in (0, 1.5], got {self.turn_speed_factor}")
        require(0 <= self.depth_change_prob <= 1, "depth_change_prob", f"must be in [0, 1], got {self.depth_change_prob}")
        require(0 < self.max_flight_path_deg < 60, "max_flight_path_deg", f"must be in (0, 60) deg, got {self.max_flight_path_deg}")
        require(self.slow_fraction_trend >= 0, "slow_fraction_trend", f"must be >= 0, got {self.slow_fraction_trend}")
        require(self.test_bias_scale >= 0, "test_bias_scale", f"must be >= 0, got {self.test_bias_scale}")
        for name in ("acc_noise_std", "gyro_noise_std", "acc_bias_std", "gyro_bias_std",
                     "vibration_speed_exponent", "vibration_mission_spread"):
            require(getattr(self, name) >= 0, name, f"must be >= 0, got {getattr(self, name)}")
        require(0 < self.vibration_freq_hz < 50, "vibration_freq_hz",
                f"must be in (0, 50) Hz (below the 100 Hz IMU's Nyquist frequency), got {self.vibration_freq_hz}")
        require(self.hull_length_m >= 0, "hull_length_m", f"must be >= 0 m, got {self.hull_length_m}")
        require(self.vibration_ref_speed_mps > 0, "vibration_ref_speed_mps", "must be > 0 m/s")

    def day(self, part: str) -> Day:
        p = "test_" if part == "test" else ""
        return Day(
            speeds=list(getattr(self, p + "survey_speeds_mps")),
            speed_weights=list(getattr(self, p + "survey_speed_weights")),
            slow_fraction=getattr(self, p + "slow_fraction"),
            slow_surge=list(getattr(self, p + "slow_surge_mps")),
            sea_state_hs=getattr(self, p + "sea_state_hs_m"),
            wave_period=getattr(self, p + "wave_period_s"),
            current=getattr(self, p + "current_mps"),
            surface_current=getattr(self, p + "surface_current_mps"),
            bias_scale=self.test_bias_scale if part == "test" else 1.0,
        )


# ---------------------------------------------------------------- sensors

def mounting_matrix(yaw_deg: float) -> np.ndarray:
    """R (3x3) whose columns are the DVL axes in body coordinates: v_dvl = R^T v_body."""
    c, s = np.cos(np.deg2rad(yaw_deg)), np.sin(np.deg2rad(yaw_deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def vibration(rng: np.random.Generator, u_water: np.ndarray, cfg: SimulatorConfig) -> np.ndarray:
    """Thruster vibration at the accelerometers (M, 3): a narrow-band line near vibration_freq_hz whose
    amplitude follows the propeller speed (proxy: |through-water surge|) when speed cues are on."""
    rms = np.asarray(cfg.vibration_acc_rms, dtype=float)
    if not np.any(rms > 0):
        return np.zeros((len(u_water), 3))
    level = np.exp(rng.normal(0.0, cfg.vibration_mission_spread))  # mounting / hull differences
    f0 = cfg.vibration_freq_hz + rng.uniform(-2.0, 2.0)  # the real runs show 20-25 Hz lines
    wander = band_noise(rng, len(u_water), [0.2], 0.0, 0.05)[:, 0]  # Hz, slow drift of the line
    phase0 = rng.uniform(0, 2 * np.pi, 3)
    ratio = np.clip(np.abs(u_water) / cfg.vibration_ref_speed_mps, 0.0, 1.5)
    if cfg.speed_cues:
        amp = ratio ** cfg.vibration_speed_exponent
        freq = np.clip(f0 + wander + cfg.vibration_freq_per_mps * np.abs(u_water), 1.0, 49.0)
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
    if cfg.earth_rate:
        lat = np.deg2rad(cfg.latitude_deg)
        w_ie = EARTH_RATE * np.array([np.cos(lat), 0.0, -np.sin(lat)])
        gyro += to_body(traj.C_nb, np.broadcast_to(w_ie, (m, 3)))
    acc += rng.normal(0, cfg.acc_bias_std * bias_scale, 3) + rng.normal(0, cfg.acc_noise_std, (m, 3))
    gyro += rng.normal(0, cfg.gyro_bias_std * bias_scale, 3) + rng.normal(0, cfg.gyro_noise_std, (m, 3))
    return acc, gyro


def dvl_velocity(traj: Trajectory, cfg: SimulatorConfig) -> np.ndarray:
    """(N, 3) DVL-frame velocity at t = 0, 1, 2, ... s (IMU samples 0, 100, 200, ...)."""
    k = slice(0, len(traj.t), 100)
    v = traj.v_b[k] + np.cross(traj.omega_b[k], np.asarray(cfg.dvl_lever_arm_m, dtype=float))
    return v @ mounting_matrix(cfg.dvl_mounting_yaw_deg)


# ---------------------------------------------------------------- missions and files

def mission_seconds(total: int, n_missions: int) -> list[int]:
    n = max(1, min(n_missions, total // MIN_MISSION_SECONDS))
    base, rem = divmod(total, n)
    return [base + (1 if i < rem else 0) for i in range(n)]


def simulate_mission(cfg: SimulatorConfig, part: str, index: int, seconds: int, slow_fraction: float | None = None):
    """One mission -> (trajectory, acc, gyro, dvl_v). Its own random stream: (seed, part, index)."""
    rng = np.random.default_rng([cfg.seed, 1 if part == "test" else 0, index])
    day = cfg.day(part)
    plan = plan_mission(rng, seconds, day, cfg, slow_fraction)
    waves = Waves.draw(rng, day.sea_state_hs * rng.uniform(0.7, 1.3), day.wave_period, g=cfg.gravity_mps2,
                       hull_length=cfg.hull_length_m)
    trim = np.deg2rad(cfg.trim_pitch_deg_per_mps2) if cfg.speed_cues else 0.0
    traj = fly(plan, seconds, rng, cfg, waves, trim_per_speed2=trim)
    acc, gyro = imu_readings(traj, rng, cfg, day.bias_scale)
    return traj, acc, gyro, dvl_velocity(traj, cfg)


def simulate_part(cfg: SimulatorConfig, part: str, first_id: int = 0):
    """All missions of one part -> (IMU_in (3, N*100, 2), V (3, N), mission ids (N,), summary)."""
    total = cfg.test_seconds if part == "test" else cfg.train_val_seconds
    n_missions = cfg.test_missions if part == "test" else cfg.train_val_missions
    secs = mission_seconds(total, n_missions)
    imu_in = np.empty((3, 100 * total, 2))
    v = np.empty((3, total))
    ids = np.empty(total, dtype=np.int64)
    fwd = []
    n0 = 0
    # the BeamsNet day has its slow manoeuvring in the later missions (validation quarter: 1.15 m/s)
    slow = slow_fractions(cfg.day(part).slow_fraction, len(secs), cfg.slow_fraction_trend)
    for i, s in enumerate(secs):
        traj, acc, gyro, dvl = simulate_mission(cfg, part, i, s, float(slow[i]))
        imu_in[:, 100 * n0:100 * (n0 + s), 0] = acc.T
        imu_in[:, 100 * n0:100 * (n0 + s), 1] = gyro.T
        v[:, n0:n0 + s] = dvl.T
        ids[n0:n0 + s] = first_id + i
        fwd.append(traj.v_b[::100, 0])
        n0 += s
    speed = np.linalg.norm(v, axis=0)
    summary = {"seconds": total, "missions": len(secs), "mean_speed_mps": round(float(speed.mean()), 4),
               "mean_forward_mps": round(float(np.concatenate(fwd).mean()), 4)}
    return imu_in, v, ids, summary


def simulate(cfg: SimulatorConfig, out_dir: str | Path) -> dict:
    """Write both parts in the BeamsNet layout (atomically, file by file); returns a summary."""
    cfg.check()
    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    imu, v, ids, tv = simulate_part(cfg, "train_val", 0)
    save_npy(out_dir / "TrainAndValidation" / "IMU_in.npy", imu)
    save_npy(out_dir / "TrainAndValidation" / "V.npy", v)
    save_npy(out_dir / "TrainAndValidation" / "mission_ids.npy", ids)
    del imu
    imu, v, ids, te = simulate_part(cfg, "test", tv["missions"])
    save_npy(out_dir / "Test" / "IMU_in_test.npy", imu)
    save_npy(out_dir / "Test" / "V_test.npy", v)
    save_npy(out_dir / "Test" / "mission_ids_test.npy", ids)
    return {"train_val": tv, "test": te, "elapsed_s": round(time.perf_counter() - t0, 2)}
