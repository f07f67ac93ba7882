"""Vehicle motion for the simulator: mission plans -> a kinematically consistent 6-DOF trajectory.

A mission is planned as smooth commands (surge speed, heading, depth), each a piecewise-constant level
with raised-cosine transitions (``Steps``, C1-smooth, analytic derivative). ``fly`` turns the plan into
the motion at 100 Hz:

* through-water body velocity (u, v, w): u commanded, v the sideslip of turns, w whatever makes the
  vertical velocity follow the depth plan exactly;
* attitude: heading command, flight-path pitch of depth changes + trim, static heel + turn bank, small
  band-limited control/hull jitter, and the roll/pitch of the waves;
* ground velocity in NED: the body velocity rotated to NED + ocean current (depth dependent) + the
  orbital velocity of the waves (attenuated with depth, Doppler shifted by the vehicle's own motion).

Everything the IMU measures is then *derived* from that one motion (``v_n`` and the Euler angles):
specific force f_b = C_nb^T (dv_n/dt - g_n), angular rate from the Euler-angle rates. The speed of the
vehicle can reach the IMU only through physics (accelerations, omega x v terms of the kinematics);
the sensor-level cues (thruster vibration, speed-dependent trim) live in sensors.py behind a switch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..physics.rotations import dcm
from .config import DT, DayConfig, MotionConfig
from .sea import Waves, band_noise, upsample_cubic

WAVE_DECIMATION = 10  # the waves are computed at 100 Hz / 10
SURFACE_LAYER_M = 3.0  # e-folding depth of the wind-driven surface drift current


class Steps:
    """A command that holds a level and moves to new ones with raised-cosine transitions
    (value and first derivative continuous). Transitions of one command never overlap: a new one
    starts no earlier than the previous one ends."""

    def __init__(self, level: float):
        self.level0 = float(level)
        self.start: list[float] = []
        self.dur: list[float] = []
        self.level: list[float] = []

    @property
    def last(self) -> float:
        return self.level[-1] if self.level else self.level0

    @property
    def free_at(self) -> float:
        return self.start[-1] + self.dur[-1] if self.start else -np.inf

    def to(self, t: float, dur: float, level: float) -> float:
        """Move to ``level`` over ``dur`` s starting at ``t`` (or when the last move ends); returns the end."""
        t = max(float(t), self.free_at)
        self.start.append(t)
        self.dur.append(max(float(dur), 1e-3))
        self.level.append(float(level))
        return t + self.dur[-1]

    def eval(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(value, d value / dt) at times ``t``, vectorised: each time sees at most one transition."""
        if not self.start:
            return np.full(t.shape, self.level0), np.zeros(t.shape)
        s, d, lv = np.array(self.start), np.array(self.dur), np.array(self.level)
        prev = np.concatenate([[self.level0], lv[:-1]])
        i = np.searchsorted(s, t, side="right") - 1
        ic = np.maximum(i, 0)
        x = np.clip((t - s[ic]) / d[ic], 0.0, 1.0)
        jump = lv[ic] - prev[ic]
        val = prev[ic] + jump * (0.5 - 0.5 * np.cos(np.pi * x))
        der = jump * 0.5 * np.pi * np.sin(np.pi * x) / d[ic]
        before = i < 0
        val[before], der[before] = self.level0, 0.0
        return val, der


@dataclass
class Plan:
    """The commands of one mission plus its fixed per-mission conditions."""

    u: Steps  # through-water surge speed [m/s] (also the propeller-speed proxy)
    psi: Steps  # heading [rad]
    depth: Steps  # depth [m], >= 0
    static_roll: float = 0.0  # rad, ballast heel
    trim_pitch: float = 0.0  # rad, ballast trim (speed-independent part)
    current_n: tuple = (0.0, 0.0)  # deep current, NED north/east [m/s]
    surface_current_n: tuple = (0.0, 0.0)  # drift current at the surface [m/s]


@dataclass
class Trajectory:
    t: np.ndarray  # (M,) s
    v_n: np.ndarray  # (M, 3) ground velocity, NED
    v_b: np.ndarray  # (M, 3) ground velocity, body (x fwd, y stbd, z down): what the DVL sees
    euler: np.ndarray  # (M, 3) roll, pitch, yaw [rad]
    omega_b: np.ndarray  # (M, 3) body angular rate w.r.t. the (local-level) nav frame [rad/s]
    f_b: np.ndarray  # (M, 3) specific force, body [m/s^2]
    u_water: np.ndarray  # (M,) through-water surge [m/s] (drives the propeller)
    depth: np.ndarray  # (M,) m
    C_nb: np.ndarray  # (M, 3, 3) body -> NED


# ---------------------------------------------------------------- rotations


def body_rates(euler: np.ndarray, euler_dot: np.ndarray) -> np.ndarray:
    """Euler-angle rates -> body angular rate (p, q, r): omega = E(roll, pitch) [roll', pitch', yaw']."""
    r, p = euler[:, 0], euler[:, 1]
    dr, dp, dy = euler_dot.T
    return np.stack(
        [
            dr - dy * np.sin(p),
            dp * np.cos(r) + dy * np.sin(r) * np.cos(p),
            -dp * np.sin(r) + dy * np.cos(r) * np.cos(p),
        ],
        -1,
    )


def to_body(C: np.ndarray, x_n: np.ndarray) -> np.ndarray:
    return np.einsum("mji,mj->mi", C, x_n)  # C^T x


def to_nav(C: np.ndarray, x_b: np.ndarray) -> np.ndarray:
    return np.einsum("mij,mj->mi", C, x_b)


# ---------------------------------------------------------------- planning


def _uniform(rng, lo_hi) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


def _change_depth(plan: Plan, t: float, target: float, speed: float, cfg) -> float:
    """Schedule a depth change slow enough that the flight-path angle stays below the limit."""
    dd = abs(target - plan.depth.last)
    if dd < 0.05:
        return t
    sin_max = np.sin(np.deg2rad(cfg.max_flight_path_deg))
    dur = max(10.0, 1.3 * np.pi * dd / (2 * max(speed, 0.5) * sin_max))  # peak rate = pi dd / (2 dur)
    return plan.depth.to(t, dur, target)


def _survey(plan: Plan, rng, t: float, t_end: float, speed: float, cfg) -> float:
    """Lawn-mower legs at ``speed`` with turns (speed dip, sideslip, bank) and occasional depth changes."""
    if abs(plan.u.last - speed) > 1e-6:
        t = plan.u.to(t, rng.uniform(15, 30), speed)
    if plan.depth.last < 1.0:  # dive from the surface
        t = _change_depth(plan, t, _uniform(rng, cfg.survey_depth_m), speed, cfg)
    side = rng.choice([-1.0, 1.0])
    while t < t_end:
        if rng.random() < cfg.depth_change_prob:  # runs during the leg; does not hold the timeline
            _change_depth(plan, t, _uniform(rng, cfg.survey_depth_m), speed, cfg)
        t += _uniform(rng, cfg.leg_seconds)
        if t >= t_end:
            break
        dpsi = np.pi if rng.random() < 0.6 else np.deg2rad(rng.uniform(30, 120))
        dpsi *= side
        side = -side  # alternate: lawn-mower pattern
        dur = abs(dpsi) * np.pi / (2 * np.deg2rad(_uniform(rng, cfg.turn_rate_deg_s)))  # peak rate as drawn
        t0 = max(t, plan.psi.free_at, plan.u.free_at)
        plan.psi.to(t0, dur, plan.psi.last + dpsi)
        plan.u.to(t0, dur / 2, speed * cfg.turn_speed_factor)
        t = plan.u.to(t0 + dur / 2, dur / 2, speed)
    return t


def _surface(plan: Plan, rng, t: float, dur: float, surge_range, cfg) -> float:
    """Ascend, then ``dur`` s of slow manoeuvring at the surface (drifting with the surface current, in
    the waves)."""
    t = _change_depth(plan, t, 0.0, max(plan.u.last, 1.0), cfg)
    t_end = t + dur
    while t < t_end:
        plan.u.to(t, 10.0, _uniform(rng, surge_range))
        if rng.random() < 0.5:
            dpsi = np.deg2rad(rng.uniform(-90, 90))
            plan.psi.to(t, max(5.0, abs(dpsi) * np.pi / (2 * np.deg2rad(2.0))), plan.psi.last + dpsi)
        t += rng.uniform(20, 90)
    return t


def _blocks(rng, seconds: float, slow_fraction: float, cfg) -> list[tuple[str, float]]:
    """Alternating survey / surface blocks; the expected surface time is ``slow_fraction`` of the mission."""
    lo, hi = cfg.surface_block_seconds
    slow = slow_fraction * seconds
    n_surf = int(np.floor(slow / ((lo + hi) / 2) + 0.5))  # blocks of about the configured length
    surf = slow / max(n_surf, 1) * rng.uniform(0.85, 1.15, n_surf)
    if surf.sum() > 0.9 * seconds:
        surf *= 0.9 * seconds / surf.sum()
    survey = rng.dirichlet(np.ones(n_surf + 1)) * (seconds - surf.sum())
    blocks = [("survey", float(survey[0]))]
    for s, v in zip(surf, survey[1:]):
        blocks += [("surface", float(s)), ("survey", float(v))]
    if blocks[0][1] < 60 and len(blocks) > 1:  # a mission may also start at the surface
        blocks = blocks[1:]
    return blocks


def slow_fractions(mean: float, n: int, trend: float) -> np.ndarray:
    """Per-mission slow fractions with the given mean, growing through the day as ((i + 1/2)/n)^trend
    (trend 0: the same for every mission). Capped at 0.9."""
    w = ((np.arange(n) + 0.5) / n) ** trend
    return np.minimum(mean * w / w.mean(), 0.9)


def plan_mission(
    rng: np.random.Generator, seconds: float, day: DayConfig, cfg: MotionConfig, slow_fraction: float | None = None
) -> Plan:
    """The commands of one mission of ``seconds`` s: survey blocks (each at one survey speed drawn from
    the day's speeds) alternating with surface blocks (``slow_fraction`` of the time, default the day's)."""
    blocks = _blocks(rng, seconds, day.slow_fraction if slow_fraction is None else slow_fraction, cfg)
    weights = np.asarray(day.survey_speed_weights, dtype=float) / np.sum(day.survey_speed_weights)
    speeds = [float(rng.choice(day.survey_speeds_mps, p=weights)) for _ in blocks]
    speed = speeds[0]
    at_surface = blocks[0][0] == "surface"
    psi0 = rng.uniform(0, 2 * np.pi)
    cur = day.current_mps * rng.uniform(0.5, 1.5) * np.exp(1j * rng.uniform(0, 2 * np.pi))
    surf = day.surface_current_mps * rng.uniform(0.7, 1.3) * np.exp(1j * rng.uniform(0, 2 * np.pi))
    plan = Plan(
        u=Steps(0.0 if at_surface else speed),
        psi=Steps(psi0),
        depth=Steps(0.0 if at_surface else _uniform(rng, cfg.survey_depth_m)),
        static_roll=np.deg2rad(_uniform(rng, cfg.static_roll_deg)),
        trim_pitch=np.deg2rad(_uniform(rng, cfg.trim_pitch_deg)),
        current_n=(cur.real, cur.imag),
        surface_current_n=(surf.real, surf.imag),
    )
    t = 0.0
    for (kind, dur), speed in zip(blocks, speeds):
        if kind == "survey":
            t = _survey(plan, rng, t, t + dur, speed, cfg)
        else:
            t = _surface(plan, rng, t, dur, day.slow_surge_mps, cfg)
    return plan


# ---------------------------------------------------------------- flying the plan


def fly(
    plan: Plan, seconds: int, rng: np.random.Generator, cfg, waves: Waves | None = None, trim_per_speed2: float = 0.0
) -> Trajectory:
    """The motion at 100 Hz over [0, seconds). ``trim_per_speed2`` [rad/(m/s)^2] is the optional
    speed-dependent hydrodynamic trim (a speed cue; simulator.py passes 0 when cues are off)."""
    g = cfg.earth.gravity_mps2
    t = np.arange(int(seconds) * 100) * DT
    u, _ = plan.u.eval(t)
    psi, r = plan.psi.eval(t)
    depth, ddepth = plan.depth.eval(t)
    v = -cfg.motion.sideslip_gain_s * u * r  # turning: the velocity vector points outside the turn
    roll0 = plan.static_roll + cfg.motion.turn_roll_factor * np.arctan(u * r / g)
    sin_max = np.sin(np.deg2rad(cfg.motion.max_flight_path_deg))
    path = -np.arcsin(np.clip(ddepth / np.maximum(u, 0.5), -sin_max, sin_max))  # nose down to descend
    pitch0 = path + plan.trim_pitch + trim_per_speed2 * u * np.abs(u)
    C0 = dcm(roll0, pitch0, psi)
    # w such that the NED down velocity of the body motion is exactly d(depth)/dt
    w = (ddepth - C0[:, 2, 0] * u - C0[:, 2, 1] * v) / C0[:, 2, 2]
    jit_v = band_noise(rng, len(t), cfg.motion.velocity_jitter_mps, 0.02, 0.5)
    v_water_b = np.stack([u, v, w], -1) + jit_v
    surf_w = np.exp(-depth / SURFACE_LAYER_M)
    cur = np.outer(1 - surf_w, [*plan.current_n, 0.0]) + np.outer(surf_w, [*plan.surface_current_n, 0.0])
    v_n = to_nav(C0, v_water_b) + cur
    roll_w = pitch_w = 0.0
    if waves is not None:
        pos = np.cumsum(v_n[:, :2], axis=0) * DT  # mean-motion position: Doppler shift of the waves
        # The sea is band-limited (encounter frequencies < 1 Hz): evaluate it at 10 Hz and upsample with
        # a C1 cubic, 10x cheaper than 100 Hz. The IMU is derived from the upsampled motion, so this
        # changes nothing about consistency.
        k = np.minimum(np.arange(-1, -(-len(t) // WAVE_DECIMATION) + 2) * WAVE_DECIMATION, len(t) - 1)
        k = np.maximum(k, 0)
        tc = np.arange(-1, len(k) - 1) * WAVE_DECIMATION * DT
        coarse = waves.at(tc, pos[k], depth[k], psi[k])
        v_wave, slope_along, slope_across = (upsample_cubic(c, WAVE_DECIMATION, len(t)) for c in coarse)
        v_n = v_n + v_wave
        pitch_w, roll_w = cfg.sea.wave_pitch_gain * slope_along, cfg.sea.wave_roll_gain * slope_across
    # control / hull attitude jitter: white angular-rate noise in 0.05-3 Hz, integrated (the A-KIT gyros
    # show broad-band rate fluctuations up to a few Hz with sub-degree attitude wander)
    jit_a = band_noise(rng, len(t), np.deg2rad(cfg.motion.attitude_jitter_deg), 0.05, 3.0, tilt=-1.0)
    euler = np.stack([roll0 + roll_w, pitch0 + pitch_w, psi], -1) + jit_a
    C = dcm(*euler.T)
    omega = body_rates(euler, np.gradient(euler, DT, axis=0, edge_order=2))
    a_n = np.gradient(v_n, DT, axis=0, edge_order=2)
    f_b = to_body(C, a_n - np.array([0.0, 0.0, g]))
    return Trajectory(
        t=t, v_n=v_n, v_b=to_body(C, v_n), euler=euler, omega_b=omega, f_b=f_b, u_water=u, depth=depth, C_nb=C
    )
