"""Time (and check the accuracy of) the INS/DVL filter on the simulated 2,000-s test mission.

The mission: ``simulate_mission(SimulatorConfig(), "test", 0, 2000)``, beams with the synthesize error
model, an attitude channel of truth + (0.05, 0.05, 0.5) deg noise. Timed: ``run_filter`` for S = 1
(all beams) and S = 56 (all beams + 11 loss patterns (the ten of patterns.py and total loss) x 5
outage durations, placed at random), median of ``--repeats`` rounds after a warm-up call. Target:
>= 100x real time for each scenario set (2,000 s in < 20 s). Also written: accuracy on the same
mission (full beams vs LS-4, NIS, speed error at the end of 30-s / 120-s outages after >= 120 s of
full beams, with the mean (error / sigma)^2), the covariance-step check, and with ``--pyins`` the
same mission through pyins.filters.run_feedback_filter (one scenario, 6-15 min; without the flag the
``pyins.*`` values already in the output file are kept, marked ``pyins.carried_over`` = 1).
Main figure (bench/harness.py schema): seconds of one ``run_filter`` call over the S = 56 scenarios,
target < 20 s (``--seconds`` / 100); the rest under ``values``.
Usage: python bench/ekf_speed.py [--repeats 3] [--pyins] [--tiny] [--out bench/results/ekf_speed.json]
"""

from __future__ import annotations

import dataclasses
import json
import os
import statistics
import sys
import time

import harness
import numba
import numpy as np

from libeamsnet.nav.config import FilterConfig, with_error_model, with_vehicle
from libeamsnet.nav.ekf import run_filter
from libeamsnet.patterns import ALL_PATTERNS
from libeamsnet.physics.beams import SynthesizeConfig, beam_matrix, synthesize_beams
from libeamsnet.simulator import SimulatorConfig, simulate_mission
from libeamsnet.simulator.sensors import mounting_matrix

SECONDS = 2000
TINY_SECONDS = 300  # the shortest mission with a 120-s outage after 120 s of full beams
DURATIONS = (10, 30, 60, 120, 300)
LOSSES = [p.missing_idx for p in ALL_PATTERNS] + [[0, 1, 2, 3]]


@dataclasses.dataclass
class Day:
    sim: SimulatorConfig
    imu: np.ndarray
    t: np.ndarray
    dvl_time: np.ndarray
    dvl: np.ndarray
    beams: np.ndarray
    attitude: np.ndarray
    cfg: FilterConfig


def make_day(seconds: int) -> Day:
    sim = SimulatorConfig()
    traj, acc, gyro, dvl = simulate_mission(sim, "test", 0, seconds)
    rng = np.random.default_rng(2024)
    synth = SynthesizeConfig()
    _, beams = synthesize_beams(dvl, synth, rng)
    cfg = with_vehicle(with_error_model(FilterConfig(), synth), sim)
    attitude = traj.euler[::100] + rng.normal(0, 1, (len(dvl), 3)) * np.deg2rad(cfg.attitude_std_deg)
    return Day(sim, np.hstack([acc, gyro]), traj.t, np.arange(len(dvl), dtype=float), dvl, beams, attitude, cfg)


def outage_scenarios(beams: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(56, N, 4): all beams, then each loss pattern x duration, one outage of that length every
    ~4 durations (at least 150 s apart) at random places after the first 120 s."""
    out = [beams]
    for lost in LOSSES:
        for dur in DURATIONS:
            b = beams.copy()
            gap = max(150, 4 * dur)
            for start in range(120, len(beams) - dur, gap):
                s = start + int(rng.integers(0, gap - dur))
                b[s : min(s + dur, len(b)), lost] = np.nan
            out.append(b)
    return np.stack(out)


def timed(day: Day, beams: np.ndarray, repeats: int) -> tuple[list[float], dict]:
    runs = harness.timed(lambda: run_filter(day.imu, day.t, day.dvl_time, beams, day.attitude, day.cfg), repeats)
    med, seconds = statistics.median(runs), len(day.dvl)
    return runs, {
        "scenarios": int(beams.shape[0]),
        "median_s": med,
        "real_time_factor": seconds / med,
        "scenario_seconds_per_s": seconds * beams.shape[0] / med,
    }


def fixed_outages(beams: np.ndarray, lost: list[int], dur: int) -> tuple[np.ndarray, list[int]]:
    """Outages of ``dur`` s, each after 120 s of full beams; returns the beams and the last outage pings."""
    b, ends = beams.copy(), []
    for s in range(120, len(beams) - dur, 120 + dur):
        b[s : s + dur, lost] = np.nan
        ends.append(s + dur - 1)
    return b, ends


def speed_err(v: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.linalg.norm(v, axis=-1) - np.linalg.norm(truth, axis=-1)


def rmse(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(e))))


def consistency(r, day: Day, k: int, pings) -> list[float]:
    """Mean (error / sigma)^2 along body forward, lateral and vertical (DVL frame) over ``pings``:
    ~1 when the filter's covariance is right."""
    axes = np.array([[1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, np.sqrt(2)]]) / np.sqrt(2)
    err = (r.v_dvl[k, pings] - day.dvl[pings]) @ axes.T
    var = np.einsum("ai,nij,aj->na", axes, r.v_dvl_cov[k, pings], axes)
    return (err**2 / var).mean(axis=0).tolist()


def accuracy(day: Day, attitude) -> dict:
    """Full beams vs LS-4, NIS, and outage-end speed errors (2+4 lost, all lost; 30 s and 120 s)."""
    cases = [
        (name, lost, dur)
        for name, lost in (("beams_2_4_lost", [1, 3]), ("all_lost", [0, 1, 2, 3]))
        for dur in (30, 120)
    ]
    built = [fixed_outages(day.beams, lost, dur) for _, lost, dur in cases]
    r = run_filter(day.imu, day.t, day.dvl_time, np.stack([day.beams] + [b for b, _ in built]), attitude, day.cfg)
    ls = (
        (day.beams - day.cfg.beam_bias)
        @ np.linalg.pinv(beam_matrix(day.cfg.tilt_deg)).T
        / (1 + day.cfg.beam_scale_factor)
    )
    res = {
        "attitude_source": r.attitude_source,
        "full_speed_rmse_mps": rmse(speed_err(r.v_dvl[0, 10:], day.dvl[10:])),
        "ls4_speed_rmse_mps": rmse(speed_err(ls[10:], day.dvl[10:])),
        "full_mean_nis_per_beam": np.nanmean(r.nis[0, 1:], axis=0).tolist(),
        "full_mean_z2_fwd_lat_up": consistency(r, day, 0, slice(10, None)),
        "outage_end_speed_error_mps": {},
    }
    for k, ((name, _, dur), (_, ends)) in enumerate(zip(cases, built), start=1):
        e = np.abs(speed_err(r.v_dvl[k, ends], day.dvl[ends]))
        res["outage_end_speed_error_mps"][f"{name}_{dur}s"] = {
            "n": len(ends),
            "mean": float(e.mean()),
            "median": float(np.median(e)),
            "max": float(e.max()),
            "mean_z2_fwd_lat_up": consistency(r, day, k, ends),
        }
    return res


def cov_step_check(day: Day) -> dict:
    """The covariance propagation step: 0.01 s (the IMU rate) against 0.1 and 1 s."""
    beams = np.stack([day.beams, fixed_outages(day.beams, [0, 1, 2, 3], 120)[0]])
    res = {}
    for step in (0.01, 0.1, 1.0):
        cfg = dataclasses.replace(day.cfg, cov_step_s=step)
        t0 = time.perf_counter()
        res[step] = (run_filter(day.imu, day.t, day.dvl_time, beams, day.attitude, cfg), time.perf_counter() - t0)
    ref = res[0.01][0]
    return {
        str(step): {
            "seconds_S2": sec,
            "max_abs_dv_mps": float(np.nanmax(np.abs(r.v_dvl - ref.v_dvl))),
            "max_rel_dstd": float(np.nanmax(np.abs(r.v_dvl_std / ref.v_dvl_std - 1))),
            "max_abs_dnis": float(np.nanmax(np.abs(r.nis - ref.nis))),
        }
        for step, (r, sec) in res.items()
    }


def pyins_run(day: Day) -> dict:
    """One scenario through pyins' feedback filter: LS-4 velocity as a BodyVelocity measurement."""
    import pandas as pd
    from pyins import filters, measurements, strapdown, util

    imu = pd.DataFrame(
        np.hstack([day.imu[:, 3:], day.imu[:, :3]]), index=day.t, columns=util.GYRO_COLS + util.ACCEL_COLS
    )
    v_dvl = (
        (day.beams - day.cfg.beam_bias)
        @ np.linalg.pinv(beam_matrix(day.cfg.tilt_deg)).T
        / (1 + day.cfg.beam_scale_factor)
    )
    v_b = v_dvl @ mounting_matrix(day.cfg.dvl_mounting_yaw_deg).T
    meas = measurements.BodyVelocity(pd.DataFrame(v_b, index=day.dvl_time, columns=["VX", "VY", "VZ"]), 0.09)
    e = np.rad2deg(day.attitude[0])
    pva = pd.Series(
        {
            "lat": day.sim.earth.latitude_deg,
            "lon": 35.0,
            "alt": -10.0,
            "VN": 0.0,
            "VE": 0.0,
            "VD": 0.0,
            "roll": e[0],
            "pitch": e[1],
            "heading": e[2] % 360,
        },
        name=0.0,
    )
    t0 = time.perf_counter()
    inc = strapdown.compute_increments_from_imu(imu, "rate")
    filters.run_feedback_filter(pva, 1.0, 1.0, 0.1, 1.0, inc, measurements=[meas], time_step=0.1)
    sec = time.perf_counter() - t0
    # pyins 1.0.1 run_feedback_filter, 1 scenario, BodyVelocity (LS-4) at 1 Hz, time_step 0.1 s
    return {"seconds": sec, "real_time_factor": len(day.dvl) / sec}


def kept_pyins(path: str) -> dict:
    """The pyins figures of the previous result (~15 min to measure), marked as carried over (git log of
    the result file says when they were measured)."""
    if not os.path.isfile(path):
        return {}
    kept = {k: v for k, v in json.loads(open(path).read()).get("values", {}).items() if k.startswith("pyins.")}
    return {**kept, "pyins.carried_over": 1} if kept else {}


def main(argv=None) -> int:
    p = harness.parser("ekf_speed", __doc__)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seconds", type=int, default=SECONDS, help="mission length [s]")
    p.add_argument("--pyins", action="store_true", help="also time pyins' feedback filter (~6 min)")
    a = p.parse_args(argv)
    if a.tiny:
        a.seconds, a.repeats = TINY_SECONDS, 2
    mach = {**harness.machine(), "numba": numba.__version__, "numba_threads": numba.get_num_threads()}
    day = make_day(a.seconds)
    scen = outage_scenarios(day.beams, np.random.default_rng(7))
    run_filter(day.imu, day.t, day.dvl_time, day.beams, day.attitude, day.cfg)  # warm-up: numba cache
    _, s1 = timed(day, day.beams[None], a.repeats)
    runs, s56 = timed(day, scen, a.repeats)
    values = {
        "mission_s": a.seconds,
        "S1": s1,
        "S56": s56,
        "accuracy_channel": accuracy(day, day.attitude),
        "accuracy_leveling": accuracy(day, None),
        "cov_step_check": cov_step_check(day),
    }
    values = harness.flatten(values)
    if a.pyins:
        values.update({**harness.flatten(pyins_run(day), "pyins"), "pyins.carried_over": 0})
    else:
        values.update(kept_pyins(a.out))
    limit = a.seconds / 100.0
    res = harness.record("ekf_speed", "s", runs, target=limit, values=values, mach=mach, argv=argv)
    harness.write(a.out, res)
    return 0 if res["median"] < limit and s1["median_s"] < limit else 1


if __name__ == "__main__":
    sys.exit(main())
