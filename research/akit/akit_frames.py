"""A-KIT frames and clocks: how the IMU, attitude, DVL and GT of each run relate (docs/frames.md).

Per run: the consistency checks without, with and with one part less of the AKIT_FIRST_UPLOAD
correction; the GT track checked against the IMU (GT clock, GT velocity point); the integrated
acceleration over 1-10 s; gyro-propagated attitude vs GT over 10 and 60 s for every gyro/pitch sign
combination; DVL vs GT (lever arm, yaw); the yaw-rate cross-correlation lag of gyro z vs GT yaw.
Writes research/akit/results/akit_frames.json, merging runs already there (a run of all nine takes ~2 min on
2 busy cores, so it can be split: --runs 1 2 3). ``--table`` prints the docs' markdown tables.

Usage: python research/akit/akit_frames.py [--data DIR] [--runs 1 2 ...] [--simulator] [--table] [--out FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import time
from pathlib import Path

import numpy as np

from libeamsnet.data.akit import dvl_vs_gt, gyro_window_error, load_akit_run
from libeamsnet.data.frames import AKIT_FIRST_UPLOAD as AKIT
from libeamsnet.data.frames import NONE, DvlMounting, FrameCorrection
from libeamsnet.io import write_json
from libeamsnet.nav.consistency import CheckOptions, check_consistency
from libeamsnet.nav.verdicts import failed_checks
from libeamsnet.physics.rotations import attitude_rotation, rz
from libeamsnet.simulator import SimulatorConfig, simulate_mission

ROOT = Path(__file__).resolve().parents[2]
OUT = Path(__file__).resolve().parent / "results" / "akit_frames.json"


def _without(part: str, **changes) -> FrameCorrection:
    return dataclasses.replace(AKIT, name=f"akit-first-upload without {part}", **changes)


CORRECTIONS = {
    "none": NONE,
    "akit-first-upload": AKIT,
    "without acc-y flip": _without("acc-y flip", imu_signs=(1.0, 1.0, 1.0, 1.0, -1.0, 1.0)),
    "without gyro-y flip": _without("gyro-y flip", imu_signs=(1.0, -1.0, 1.0, 1.0, 1.0, 1.0)),
    "without pitch negation": _without("pitch negation", attitude_signs=(1.0, 1.0, 1.0)),
    "without acc-y flip and pitch negation": _without(
        "acc-y flip and pitch negation", imu_signs=(1.0, 1.0, 1.0, 1.0, -1.0, 1.0), attitude_signs=(1.0, 1.0, 1.0)
    ),
    "without clock model": _without(
        "clock model", imu_rate_hz=None, dvl_rate_hz=None, gt_rate_hz=None, dvl_time_offset_s=0.0, gt_time_offsets_s=()
    ),
    "without DVL lever arm": _without("DVL lever arm", dvl_lever_arm_m=(0.0, 0.0, 0.0)),
    "without DVL yaw": _without("DVL yaw", dvl_yaw_deg=0.0),
}
KEYS = (
    "gravity_deg",
    "gyro_dps",
    "attitude_lag_s",
    "dvl_mps",
    "dvl_yaw_deg",
    "acc_bias_mps2",
    "dvl_lag_s",
    "dvl_lever_arm_fit_m",
    "gravity_flip_deg",
    "gyro_flip_dps",
    "attitude_lag_gyro_dps",
    "dvl_lag_mps",
)


def summary(report) -> dict:
    out = {k: getattr(report, k) for k in KEYS}
    out["failed"] = [name for name, _ in failed_checks(report)]
    return out


def check_run(run, horizon_s: float = 5.0):
    options = CheckOptions(mounting=run.mounting, latitude_rad=run.latitude, gravity=run.gravity, horizon_s=horizon_s)
    return check_consistency(
        run.imu, run.imu_time, run.dvl_v, run.dvl_time, run.attitude, f"run {run.run} ({run.correction})", options
    )


def check_gt_track(run):
    """The GT file against the IMU: its attitude on its own clock, its velocity (body axes, at the GT point)."""
    gt = run.gt
    inside = (gt.time >= run.imu_time[0]) & (gt.time <= run.imu_time[-1])
    v_b = attitude_rotation(gt.attitude).inv().apply(gt.v_ned)
    options = CheckOptions(
        mounting=DvlMounting(0.0, run.gt_lever_arm_m), latitude_rad=run.latitude, gravity=run.gravity
    )
    return check_consistency(
        run.imu,
        run.imu_time,
        v_b[inside],
        gt.time[inside],
        gt.attitude[inside],
        f"run {run.run} GT ({run.correction})",
        options,
    )


def yaw_rate_lag(run, span=(-np.inf, np.inf)) -> dict:
    """Lag L maximising corr(gyro-z mean over [t_k - L, t_k+1 - L], GT yaw difference / dt) over the GT
    intervals starting in span: L > 0 = the GT time stamps are late relative to the IMU."""
    gt, t = run.gt, run.imu_time
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (run.imu[1:, 5] + run.imu[:-1, 5]) * np.diff(t))])
    k = np.flatnonzero((gt.time[:-1] >= max(span[0], t[0] + 2.1)) & (gt.time[1:] <= min(span[1], t[-1] - 2.1)))
    dt = gt.time[k + 1] - gt.time[k]
    rate_gt = np.angle(np.exp(1j * (gt.attitude[k + 1, 2] - gt.attitude[k, 2]))) / dt
    lags = np.arange(-2.0, 2.0001, 0.01)
    corr = [
        np.corrcoef((np.interp(gt.time[k + 1] - x, t, cum) - np.interp(gt.time[k] - x, t, cum)) / dt, rate_gt)[0, 1]
        for x in lags
    ]
    i = int(np.argmax(corr))
    return {"lag_s": float(lags[i]), "corr": float(corr[i]), "corr_at_0": float(corr[200])}


def gyro_sign_search(run, seconds: float) -> list[dict]:
    """All 8 gyro sign patterns x 2 GT pitch signs, best first (the run's other corrections kept)."""
    rows = []
    for signs in itertools.product((1.0, -1.0), repeat=3):
        for pitch in (1.0, -1.0):
            e = gyro_window_error(run, seconds, signs, pitch)
            rows.append({"gyro_signs_vs_loaded": signs, "pitch_sign_vs_loaded": pitch, **e})
    return sorted(rows, key=lambda r: r["angle_deg"])


def analyse(folder: Path, n: int) -> dict:
    t0 = time.perf_counter()
    runs = {name: load_akit_run(folder, n, c) for name, c in CORRECTIONS.items()}
    run = runs["akit-first-upload"]
    gt_checks = {name: check_gt_track(runs[name]) for name in ("none", "akit-first-upload")}
    out = {
        "run": n,
        "gt_layout": run.gt_layout,
        "n_imu": len(run.imu_time),
        "n_dvl": len(run.dvl_time),
        "latitude_deg": float(np.degrees(run.latitude)),
        "gravity_mps2": run.gravity,
        "checks": {name: summary(check_run(r)) for name, r in runs.items()},
        "gt_track_checks": {name: summary(r) for name, r in gt_checks.items()},
        "dvl_horizon_mps": {str(h): check_run(run, h).dvl_axis_mps for h in (1.0, 2.0, 10.0)},
        "gyro_windows": {
            str(s): {
                "loaded": gyro_window_error(run, s),
                "none": gyro_window_error(runs["none"], s),
                "sign_search_top3": gyro_sign_search(run, s)[:3],
            }
            for s in (10, 60)
        },
        "dvl_vs_gt": {
            name: dvl_vs_gt(runs[name])
            for name in ("akit-first-upload", "without clock model", "without pitch negation")
        },
        "yaw_rate_lag": {
            name: {
                "all": yaw_rate_lag(runs[name]),
                "first 100 s": yaw_rate_lag(runs[name], (0, 100)),
                "last 100 s": yaw_rate_lag(runs[name], (300, 400)),
            }
            for name in ("none", "akit-first-upload")
        },
    }
    # the clock offsets these residual lags imply (preset value minus the lag still measured)
    out["clock"] = {
        "gt_offset_s": dict(AKIT.gt_time_offsets_s)[n] - gt_checks["akit-first-upload"].attitude_lag_s,
        "dvl_offset_s": AKIT.dvl_time_offset_s - out["checks"]["akit-first-upload"]["dvl_lag_s"],
    }
    out["seconds"] = time.perf_counter() - t0
    return out


# ---------------------------------------------------------------- docs tables


def print_simulator(sim: dict) -> None:
    _table(
        [
            "simulated mission",
            "gravity deg",
            "gyro deg/s",
            "attitude lag s",
            "DVL 5 s m/s",
            "DVL yaw deg",
            "acc bias m/s²",
            "failed",
        ],
        [
            [
                name,
                *(f"{r[k]:.3g}" for k in ("gravity_deg", "gyro_dps", "attitude_lag_s", "dvl_mps", "dvl_yaw_deg")),
                f"{np.linalg.norm(r['acc_bias_mps2']):.3g}",
                ", ".join(r["failed"]) or "pass",
            ]
            for name, r in sim.items()
        ],
    )


def _row(cells) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def _table(head, rows) -> None:
    print(_row(head))
    print(_row(["---"] * len(head)))
    for r in rows:
        print(_row(r))
    print()


def _vec(v, fmt="{:+.2f}") -> str:
    return "(" + ", ".join(fmt.format(x) for x in v) + ")"


def print_tables(runs: dict) -> None:
    c = {n: r["checks"] for n, r in runs.items()}
    _table(
        [
            "run",
            "gravity deg",
            "gyro deg/s",
            "attitude lag s",
            "DVL 5 s m/s",
            "DVL lag s",
            "DVL yaw deg",
            "acc bias m/s²",
            "failed (none)",
        ],
        [
            [
                n,
                *(
                    f"{c[n]['none'][k]:.3g} → {c[n]['akit-first-upload'][k]:.3g}"
                    for k in ("gravity_deg", "gyro_dps", "attitude_lag_s", "dvl_mps", "dvl_lag_s", "dvl_yaw_deg")
                ),
                f"{np.linalg.norm(c[n]['none']['acc_bias_mps2']):.3g} → "
                f"{np.linalg.norm(c[n]['akit-first-upload']['acc_bias_mps2']):.3g}",
                len(c[n]["none"]["failed"]),
            ]
            for n in c
        ],
    )
    names = [k for k in CORRECTIONS if k not in ("none", "akit-first-upload")]
    _table(
        ["correction", *(f"run {n}" for n in c)],
        [
            [
                k,
                *(
                    ", ".join(
                        x.replace("_deg", "")
                        .replace("_dps", "")
                        .replace("_mps2", "")
                        .replace("_mps", "")
                        .replace("_s", "")
                        for x in c[n][k]["failed"]
                    )
                    or "pass"
                    for n in c
                ),
            ]
            for k in names
        ],
    )
    _table(
        ["acc-y, GT pitch", *(f"run {n}" for n in c)],
        [
            [label, *(f"{c[n][k]['gravity_deg']:.2f}" for n in c)]
            for label, k in (
                ("flipped, negated (preset)", "akit-first-upload"),
                ("as file, negated", "without acc-y flip"),
                ("flipped, as file", "without pitch negation"),
                ("as file, as file", "without acc-y flip and pitch negation"),
            )
        ],
    )
    g = {n: r["gyro_windows"] for n, r in runs.items()}
    _table(
        [
            "run",
            "10 s: preset",
            "10 s: as file",
            "10 s: next-best signs",
            "60 s: preset",
            "60 s: as file",
            "60 s: next-best signs",
        ],
        [
            [
                n,
                *(
                    x
                    for s in ("10", "60")
                    for x in (
                        f"{g[n][s]['loaded']['angle_deg']:.3f}",
                        f"{g[n][s]['none']['angle_deg']:.2f}",
                        f"{g[n][s]['sign_search_top3'][1]['angle_deg']:.2f} (gyro "
                        f"{_vec(g[n][s]['sign_search_top3'][1]['gyro_signs_vs_loaded'], '{:+.0f}')}, pitch "
                        f"{g[n][s]['sign_search_top3'][1]['pitch_sign_vs_loaded']:+.0f})",
                    )
                ),
            ]
            for n in g
        ],
    )
    d = {n: r["dvl_vs_gt"] for n, r in runs.items()}
    _table(
        [
            "run",
            "raw rms x,y,z m/s",
            "lever arm DVL−GT m",
            "lateral var explained (turns)",
            "after rms m/s",
            "DVL yaw vs GT deg",
            "file clock: lever arm, explained",
            "vertical raw rms, file pitch",
        ],
        [
            [
                n,
                _vec(d[n]["akit-first-upload"]["raw_rms_mps"], "{:.3f}"),
                _vec(d[n]["akit-first-upload"]["lever_arm_m"]),
                f"{d[n]['akit-first-upload']['lateral_var_explained']:.3f} ({d[n]['akit-first-upload']['turn_samples']})",
                _vec(d[n]["akit-first-upload"]["after_rms_mps"], "{:.3f}"),
                f"{d[n]['akit-first-upload']['yaw_dvl_from_gt_deg']:+.3f}",
                f"{_vec(d[n]['without clock model']['lever_arm_m'])}, {d[n]['without clock model']['lateral_var_explained']:.2f}",
                f"{d[n]['without pitch negation']['raw_rms_mps'][2]:.3f}",
            ]
            for n in d
        ],
    )
    _table(
        ["run", "DVL 1 s", "2 s", "5 s", "10 s", "GT velocity 5 s", "DVL lever arm fit m", "GT point fit m"],
        [
            [
                n,
                *(f"{max(runs[n]['dvl_horizon_mps'][h]):.4f}" for h in ("1.0", "2.0")),
                f"{c[n]['akit-first-upload']['dvl_mps']:.4f}",
                f"{max(runs[n]['dvl_horizon_mps']['10.0']):.4f}",
                f"{runs[n]['gt_track_checks']['akit-first-upload']['dvl_mps']:.4f}",
                _vec(c[n]["akit-first-upload"]["dvl_lever_arm_fit_m"]),
                _vec(runs[n]["gt_track_checks"]["akit-first-upload"]["dvl_lever_arm_fit_m"]),
            ]
            for n in c
        ],
    )
    y = {n: r["yaw_rate_lag"] for n, r in runs.items()}
    _table(
        [
            "run",
            "yaw-rate lag, file times: all / first 100 s / last 100 s",
            "preset",
            "GT attitude lag (preset)",
            "GT offset s",
            "DVL lag (file → preset)",
            "DVL offset s",
        ],
        [
            [
                n,
                " / ".join(f"{y[n]['none'][p]['lag_s']:+.2f}" for p in ("all", "first 100 s", "last 100 s")),
                f"{y[n]['akit-first-upload']['all']['lag_s']:+.2f}",
                f"{runs[n]['gt_track_checks']['akit-first-upload']['attitude_lag_s']:+.4f}",
                f"{runs[n]['clock']['gt_offset_s']:+.4f}",
                f"{c[n]['none']['dvl_lag_s']:+.2f} → {c[n]['akit-first-upload']['dvl_lag_s']:+.3f}",
                f"{runs[n]['clock']['dvl_offset_s']:.3f}",
            ]
            for n in y
        ],
    )


def simulator() -> dict:
    """The checks on one simulated 300 s mission (test day, seed 0), as is and with planted faults."""
    traj, acc, gyro, dvl_v = simulate_mission(SimulatorConfig(), "test", 0, 300)
    imu, att = np.concatenate([acc, gyro], 1), traj.euler[::100]
    cases = {
        "as simulated": {},
        "acc-y flipped": {"imu": imu * [1, -1, 1, 1, 1, 1]},
        "pitch negated": {"att": att * [1, -1, 1]},
        "DVL rotated 5 deg": {"dvl": dvl_v @ rz(5.0).T},
        "DVL mounting not passed": {"mounting": DvlMounting()},
        "gyro-z flipped": {"imu": imu * [1, 1, 1, 1, 1, -1]},
    }
    out = {}
    for name, kw in cases.items():
        r = check_consistency(
            kw.get("imu", imu),
            traj.t,
            kw.get("dvl", dvl_v),
            traj.t[::100],
            kw.get("att", att),
            name,
            CheckOptions(mounting=kw.get("mounting", DvlMounting(45.0)), latitude_rad=np.deg2rad(32.8), gravity=9.81),
        )
        out[name] = {**summary(r), "messages": [text for _, text in failed_checks(r)]}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "akit" / "Data")
    ap.add_argument("--runs", type=int, nargs="*", default=list(range(1, 10)))
    ap.add_argument("--simulator", action="store_true", help="also check a simulated mission (with planted faults)")
    ap.add_argument("--table", action="store_true", help="print the markdown tables from the JSON and exit")
    ap.add_argument("--out", type=Path, default=OUT, help="the result file (runs already in it are kept)")
    args = ap.parse_args()
    out = args.out
    if args.table:
        results = json.loads(out.read_text())
        print_tables(results["runs"])
        print_simulator(results.get("simulator", {}))
        return
    results = json.loads(out.read_text()) if out.exists() else {"runs": {}}
    for n in args.runs:
        results["runs"][str(n)] = analyse(args.data, n)
        print(f"run {n}: {results['runs'][str(n)]['seconds']:.1f} s", flush=True)
    if args.simulator:
        results["simulator"] = simulator()
    results["preset"] = dataclasses.asdict(AKIT)
    results["runs"] = dict(sorted(results["runs"].items(), key=lambda kv: int(kv[0])))
    write_json(out, results)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
