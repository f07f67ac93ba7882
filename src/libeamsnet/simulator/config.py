"""params.yaml section ``simulator``: one dataclass per group (docs/simulator.md).

simulator:
  seed, speed_cues
  days:      {train: DayConfig, test: DayConfig}   what differs between the two recording days
  dvl:       mounting yaw, lever arm
  earth:     gravity, latitude, Earth rate
  motion:    mission plans, turns, depth changes, attitude and velocity jitter
  sea:       how the waves move the hull
  imu:       accelerometer / gyroscope noise and bias
  vibration: the thruster-vibration line (a speed cue when ``speed_cues``)
  ahrs:      the attitude channel's noise (roll, pitch, heading)
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..config import require
from ..errors import config_section

DT = 0.01  # s, IMU sample period (100 Hz, the BeamsNet format)


def _pair(lo: float, hi: float):
    return field(default_factory=lambda: [lo, hi])


def _triple(x: float, y: float, z: float):
    return field(default_factory=lambda: [x, y, z])


def _check_group(obj, name: str) -> None:
    with config_section(prefix=name):
        obj.check()


@dataclass
class DayConfig:
    """One recording day (the training/validation day or the test day, "another day")."""

    seconds: int = 13900  # DVL samples (1 Hz); BeamsNet TrainAndValidation: 13,886
    missions: int = 9  # the BeamsNet TrainAndValidation set concatenates nine missions
    survey_speeds_mps: list[float] = _pair(1.5, 2.05)
    survey_speed_weights: list[float] = _pair(0.25, 0.75)
    slow_fraction: float = 0.14  # expected share of time in slow manoeuvring at the surface
    slow_surge_mps: list[float] = _pair(-0.15, 0.15)  # through-water surge range while manoeuvring slowly
    sea_state_hs_m: float = 0.5  # significant wave height
    wave_period_s: float = 5.0  # peak period
    current_mps: float = 0.12  # deep current (random direction per mission)
    surface_current_mps: float = 0.1  # wind drift at the surface
    bias_scale: float = 1.0  # IMU bias std = this x imu.*_bias_std (a fresh draw per mission)

    def check(self) -> None:
        require(self.seconds >= 1, "seconds", f"must be >= 1 s, got {self.seconds}")
        require(self.missions >= 1, "missions", f"must be >= 1, got {self.missions}")
        sp, wt = self.survey_speeds_mps, self.survey_speed_weights
        require(len(sp) >= 1 and min(sp) > 0, "survey_speeds_mps", f"must be >= 1 speeds > 0 m/s, got {sp}")
        require(
            len(wt) == len(sp) and min(wt) >= 0 and sum(wt) > 0,
            "survey_speed_weights",
            f"expected {len(sp)} weights >= 0 with a positive sum, got {wt}",
        )
        require(0.0 <= self.slow_fraction < 1.0, "slow_fraction", f"must be in [0, 1), got {self.slow_fraction}")
        s = self.slow_surge_mps
        require(len(s) == 2 and s[0] <= s[1], "slow_surge_mps", f"expected a range [min, max], got {s}")
        for name in ("sea_state_hs_m", "current_mps", "surface_current_mps", "bias_scale"):
            require(getattr(self, name) >= 0, name, f"must be >= 0, got {getattr(self, name)}")
        require(self.wave_period_s > 0, "wave_period_s", "must be > 0 s")


def _test_day() -> DayConfig:
    return DayConfig(
        seconds=2000,
        missions=1,
        survey_speeds_mps=[1.8, 2.05],
        survey_speed_weights=[0.3, 0.7],
        slow_fraction=0.75,
        slow_surge_mps=[-0.6, 0.1],
        sea_state_hs_m=0.6,
        wave_period_s=6.0,
        current_mps=0.15,
        surface_current_mps=0.3,
        bias_scale=2.0,
    )


@dataclass
class DaysConfig:
    train: DayConfig = field(default_factory=DayConfig)  # TrainAndValidation (train + val splits)
    test: DayConfig = field(default_factory=_test_day)  # Test: other speeds, sea, currents, biases

    def check(self) -> None:
        _check_group(self.train, "train")
        _check_group(self.test, "test")


@dataclass
class DvlMountConfig:
    # x-y axes rotated +45 deg about z from the body (forward = (x - y)/sqrt 2), so beams 2 (azimuth
    # 135 deg) and 4 (315 deg) of physics.beams.beam_matrix are the aft/fore pair.
    mounting_yaw_deg: float = 45.0
    lever_arm_m: list[float] = _triple(0.0, 0.0, 0.0)  # DVL - IMU, body frame

    def check(self) -> None:
        require(len(self.lever_arm_m) == 3, "lever_arm_m", f"expected 3 values (x, y, z), got {self.lever_arm_m}")


@dataclass
class EarthConfig:
    gravity_mps2: float = 9.81
    latitude_deg: float = 32.8  # Haifa; Earth rate seen by the gyros
    earth_rate: bool = True

    def check(self) -> None:
        require(self.gravity_mps2 > 0, "gravity_mps2", f"must be > 0, got {self.gravity_mps2}")
        require(-90 <= self.latitude_deg <= 90, "latitude_deg", f"must be in [-90, 90], got {self.latitude_deg}")


@dataclass
class MotionConfig:
    slow_fraction_trend: float = 4.0  # mission i of n gets slow_fraction * ~((i+1/2)/n)^trend (0: even)
    surface_block_seconds: list[float] = _pair(300.0, 600.0)
    leg_seconds: list[float] = _pair(60.0, 300.0)
    turn_rate_deg_s: list[float] = _pair(3.0, 8.0)  # peak yaw rate of a turn
    turn_speed_factor: float = 0.85  # speed dip in turns
    sideslip_gain_s: float = 1.5  # v = -gain * u * r
    turn_roll_factor: float = 1.0  # bank = factor * atan(u r / g)
    survey_depth_m: list[float] = _pair(8.0, 30.0)
    depth_change_prob: float = 0.3  # per leg
    max_flight_path_deg: float = 15.0
    static_roll_deg: list[float] = _pair(0.0, 2.0)  # ballast heel, per mission
    trim_pitch_deg: list[float] = _pair(-0.3, 0.8)  # ballast trim, per mission (speed-independent)
    trim_pitch_deg_per_mps2: float = 0.0  # hydrodynamic trim: extra pitch = k u|u| (a speed cue)
    attitude_jitter_deg: list[float] = _triple(0.3, 0.045, 0.08)  # roll, pitch, yaw
    velocity_jitter_mps: list[float] = _triple(0.01, 0.02, 0.03)

    def check(self) -> None:
        for name in ("attitude_jitter_deg", "velocity_jitter_mps"):
            val = getattr(self, name)
            require(len(val) == 3 and min(val) >= 0, name, f"expected 3 values >= 0 (x, y, z), got {val}")
        for name in (
            "surface_block_seconds",
            "leg_seconds",
            "turn_rate_deg_s",
            "survey_depth_m",
            "static_roll_deg",
            "trim_pitch_deg",
        ):
            val = getattr(self, name)
            require(len(val) == 2 and val[0] <= val[1], name, f"expected a range [min, max], got {val}")
        for name in ("surface_block_seconds", "leg_seconds", "turn_rate_deg_s"):
            require(getattr(self, name)[0] > 0, name, f"must be > 0, got {getattr(self, name)}")
        require(
            self.survey_depth_m[0] >= 1.0,
            "survey_depth_m",
            f"must be >= 1 m (below the surface), got {self.survey_depth_m}",
        )
        require(
            0 < self.turn_speed_factor <= 1.5, "turn_speed_factor", f"must be in (0, 1.5], got {self.turn_speed_factor}"
        )
        require(
            0 <= self.depth_change_prob <= 1, "depth_change_prob", f"must be in [0, 1], got {self.depth_change_prob}"
        )
        require(
            0 < self.max_flight_path_deg < 60,
            "max_flight_path_deg",
            f"must be in (0, 60) deg, got {self.max_flight_path_deg}",
        )
        require(self.slow_fraction_trend >= 0, "slow_fraction_trend", f"must be >= 0, got {self.slow_fraction_trend}")


@dataclass
class SeaConfig:
    wave_roll_gain: float = 1.0  # roll / wave slope across the heading
    wave_pitch_gain: float = 0.7  # pitch / wave slope along the heading
    hull_length_m: float = 4.5  # the hull averages out waves shorter than this (assumed length)

    def check(self) -> None:
        require(self.hull_length_m >= 0, "hull_length_m", f"must be >= 0 m, got {self.hull_length_m}")


@dataclass
class ImuConfig:
    """Per sample at 100 Hz; biases drawn once per mission."""

    acc_noise_std: float = 0.003  # m/s^2
    gyro_noise_std: float = 1.0e-4  # rad/s
    acc_bias_std: float = 0.005  # m/s^2
    gyro_bias_std: float = 1.0e-5  # rad/s

    def check(self) -> None:
        for name in ("acc_noise_std", "gyro_noise_std", "acc_bias_std", "gyro_bias_std"):
            require(getattr(self, name) >= 0, name, f"must be >= 0, got {getattr(self, name)}")


@dataclass
class VibrationConfig:
    acc_rms: list[float] = _triple(0.015, 0.03, 0.02)  # m/s^2 at the reference speed
    freq_hz: float = 24.0
    freq_per_mps: float = 0.0  # line frequency shift per m/s of propeller speed (cue)
    speed_exponent: float = 0.5  # amplitude ~ (|u_water| / ref)^exponent (cue; 0: constant)
    ref_speed_mps: float = 2.0
    mission_spread: float = 0.3  # log-normal sigma of the per-mission amplitude

    def check(self) -> None:
        require(
            len(self.acc_rms) == 3 and min(self.acc_rms) >= 0,
            "acc_rms",
            f"expected 3 values >= 0 (x, y, z), got {self.acc_rms}",
        )
        require(
            0 < self.freq_hz < 50,
            "freq_hz",
            f"must be in (0, 50) Hz (below the 100 Hz IMU's Nyquist frequency), got {self.freq_hz}",
        )
        require(self.ref_speed_mps > 0, "ref_speed_mps", "must be > 0 m/s")
        for name in ("speed_exponent", "mission_spread"):
            require(getattr(self, name) >= 0, name, f"must be >= 0, got {getattr(self, name)}")


@dataclass
class AhrsConfig:
    """The attitude channel a vehicle has (an AHRS or the INS's own attitude output), at the DVL pings:
    the true roll, pitch, yaw plus white noise of these standard deviations (AHRS grade)."""

    roll_pitch_noise_deg: float = 0.05
    yaw_noise_deg: float = 0.5

    def check(self) -> None:
        for name in ("roll_pitch_noise_deg", "yaw_noise_deg"):
            require(getattr(self, name) >= 0, name, f"must be >= 0 deg, got {getattr(self, name)}")


@dataclass
class SimulatorConfig:
    seed: int = 0
    speed_cues: bool = True  # thruster vibration ~ speed, speed-dependent trim; false = pure kinematics
    days: DaysConfig = field(default_factory=DaysConfig)
    dvl: DvlMountConfig = field(default_factory=DvlMountConfig)
    earth: EarthConfig = field(default_factory=EarthConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    sea: SeaConfig = field(default_factory=SeaConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    vibration: VibrationConfig = field(default_factory=VibrationConfig)
    ahrs: AhrsConfig = field(default_factory=AhrsConfig)

    def check(self) -> None:
        for name in ("days", "dvl", "earth", "motion", "sea", "imu", "vibration", "ahrs"):
            _check_group(getattr(self, name), name)

    def day(self, part: str) -> DayConfig:
        return self.days.test if part == "test" else self.days.train
