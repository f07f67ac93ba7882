"""Simulated vs real Snapir AUV data: speed distribution, IMU variability, and how much a simple
regression on per-window IMU features can tell about the forward speed (the "speed cue" of the IMU).

Real data (read-only, never copied): the BeamsNet V files (speeds, no IMU in our copy) and the A-KIT
runs 1..9 (IMU + DVL, all cruising at depth, ~1.6-2.3 m/s). Writes research/akit/results/sim_vs_real.json and
.md. Usage: python research/akit/sim_vs_real.py [--shared DIR] [--seed 0] [--seconds-scale 1.0]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from libeamsnet.io import write_json, write_text
from libeamsnet.simulator import SimulatorConfig, simulate

SQ2 = np.sqrt(2.0)
CRUISE_MPS = 1.2  # windows at or above this forward speed: comparable with the A-KIT runs
AXES = [f"{s}_{a}" for s in ("acc", "gyro") for a in "xyz"]


# ---------------------------------------------------------------- data


def load_akit(shared: Path) -> list[dict]:
    """Per run: IMU windows (n, 100, 6) starting at each DVL time, and the forward DVL speed (n,)."""
    runs = []
    for n in range(1, 10):
        folder = shared / "akit" / "Data" / f"Trajectory{n}"
        imu = np.loadtxt(folder / f"IMU_trajectory{n}.csv", delimiter=",", skiprows=1)
        dvl = np.loadtxt(folder / f"DVL_trajectory{n}.csv", delimiter=",", skiprows=1)
        k0 = np.searchsorted(imu[:, 0], dvl[:, 0])
        ok = k0 + 100 <= len(imu)
        idx = k0[ok][:, None] + np.arange(100)
        runs.append({"id": n, "win": imu[idx, 1:], "fwd": dvl[ok, 1]})
    return runs


def sim_windows(imu_in: np.ndarray, v: np.ndarray, ids: np.ndarray) -> list[dict]:
    win = np.concatenate([imu_in[:, :, 0].T, imu_in[:, :, 1].T], 1).reshape(v.shape[1], 100, 6)
    fwd = (v[0] - v[1]) / SQ2  # DVL frame rotated 45 deg: forward = (x - y) / sqrt 2
    return [{"id": int(m), "win": win[ids == m], "fwd": fwd[ids == m]} for m in np.unique(ids)]


def cruise(runs: list[dict]) -> list[dict]:
    out = []
    for r in runs:
        m = r["fwd"] >= CRUISE_MPS
        if m.sum() >= 20:
            out.append({"id": r["id"], "win": r["win"][m], "fwd": r["fwd"][m]})
    return out


# ---------------------------------------------------------------- statistics


def speed_stats(x: np.ndarray) -> dict:
    if not len(x):  # e.g. no slow manoeuvring in a short simulated day
        return dict.fromkeys(("mean", "std", "p5", "p25", "p50", "p75", "p95"))
    p = np.percentile(x, [5, 25, 50, 75, 95])
    return {
        "mean": float(x.mean()),
        "std": float(x.std()),
        "p5": p[0],
        "p25": p[1],
        "p50": p[2],
        "p75": p[3],
        "p95": p[4],
    }


def imu_stats(runs: list[dict]) -> dict:
    """Per axis: std within 1 s windows (mean over windows) and std over whole runs (mean over runs)."""
    within = np.concatenate([r["win"].std(1) for r in runs]).mean(0)
    total = np.mean([r["win"].reshape(-1, 6).std(0) for r in runs], 0)
    return {"within_window_std": dict(zip(AXES, within.tolist())), "run_std": dict(zip(AXES, total.tolist()))}


def features(win: np.ndarray, vibration_band: bool) -> np.ndarray:
    f = [win.mean(1), win.std(1)]
    if vibration_band:  # rms of the accelerometers in 18-32 Hz: where the thruster line sits
        acc = win[:, :, :3] - win[:, :, :3].mean(1, keepdims=True)
        spec = np.abs(np.fft.rfft(acc, axis=1)) ** 2
        freq = np.fft.rfftfreq(100, 0.01)
        f.append(np.sqrt(spec[:, (freq >= 18) & (freq <= 32)].sum(1)) / 100 * SQ2)
    return np.concatenate(f, 1)


def ridge_fit_predict(xtr, ytr, xte, lam=1.0):
    mu, sd = xtr.mean(0), xtr.std(0) + 1e-12
    a = (xtr - mu) / sd
    w = np.linalg.solve(a.T @ a + lam * np.eye(a.shape[1]), a.T @ (ytr - ytr.mean()))
    return ((xte - mu) / sd) @ w + ytr.mean()


def r2(y, p) -> float:
    return float(1 - np.sum((y - p) ** 2) / np.sum((y - y.mean()) ** 2))


def cv_r2(runs: list[dict], vibration_band: bool) -> dict:
    """Leave-one-mission-out ridge regression of the forward speed on per-window IMU features."""
    x = [features(r["win"], vibration_band) for r in runs]
    y = [r["fwd"] for r in runs]
    pred = [
        ridge_fit_predict(np.concatenate(x[:i] + x[i + 1 :]), np.concatenate(y[:i] + y[i + 1 :]), x[i])
        for i in range(len(runs))
    ]
    yy, pp = np.concatenate(y), np.concatenate(pred)
    return {
        "r2": r2(yy, pp),
        "rmse": float(np.sqrt(np.mean((yy - pp) ** 2))),
        "windows": int(len(yy)),
        "missions": len(runs),
        "target_std": float(yy.std()),
    }


def cross_day_r2(train: list[dict], test: list[dict], vibration_band: bool) -> dict | None:
    if not test:
        return None
    xtr = np.concatenate([features(r["win"], vibration_band) for r in train])
    ytr = np.concatenate([r["fwd"] for r in train])
    xte = np.concatenate([features(r["win"], vibration_band) for r in test])
    yte = np.concatenate([r["fwd"] for r in test])
    return {"r2": r2(yte, ridge_fit_predict(xtr, ytr, xte)), "windows": int(len(yte))}


# ---------------------------------------------------------------- report


def fmt(x, nd=3):
    return "n/a" if x is None else f"{x:.{nd}f}"


def markdown(res: dict) -> str:
    s = res["speed"]
    lines = [
        f"# Simulator vs real data (`{res['command']}`)",
        "",
        f"Simulation of the full-size dataset: {res['simulate_seconds']:.2f} s ({res['sim_config']['days']['train']['seconds']}"
        f" + {res['sim_config']['days']['test']['seconds']} s of data).",
        "",
        "## Speed [m/s] (BeamsNet V files vs simulated V; DVL frame, forward = (x - y)/sqrt 2)",
        "",
        "| data | mean | std | p5 | p25 | p50 | p75 | p95 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for key, d in s.items():
        lines.append(
            f"| {key} | " + " | ".join(fmt(d[k], 2) for k in ("mean", "std", "p5", "p25", "p50", "p75", "p95")) + " |"
        )
    lines += [
        "",
        f"Validation quarter (last 25 % of TrainAndValidation) mean speed: real "
        f"{res['val_quarter_speed']['real']:.3f}, simulated {res['val_quarter_speed']['sim']:.3f}.",
        "",
        f"## IMU std per axis (A-KIT runs 1-9 vs simulated cruise windows, forward >= {CRUISE_MPS} m/s)",
        "",
        "| statistic | data | " + " | ".join(AXES) + " |",
        "|---|---|" + "---|" * len(AXES),
    ]
    for stat in ("within_window_std", "run_std"):
        for key in ("akit", "sim_cruise", "sim_all"):
            d = res["imu"][key][stat]
            lines.append(f"| {stat} | {key} | " + " | ".join(fmt(d[a], 4) for a in AXES) + " |")
    lines += [
        "",
        "## Speed cue: leave-one-mission-out ridge R^2 of forward speed from per-window IMU features",
        "",
        "features: per-axis mean and std of the 1 s window (12); `+vib`: plus the 18-32 Hz accelerometer rms (15)",
        "",
        "| data | windows | missions | target std | R^2 | RMSE | R^2 +vib |",
        "|---|---|---|---|---|---|---|",
    ]
    for key, d in res["regression"].items():
        v = res["regression_vib"][key]
        lines.append(
            f"| {key} | {d['windows']} | {d['missions']} | {d['target_std']:.3f} | {d['r2']:.3f} | "
            f"{d['rmse']:.3f} | {v['r2']:.3f} |"
        )
    cd = res["cross_day"]
    lines += [
        "",
        f"Simulated train/validation day -> test day (cruise windows): R^2 {fmt(cd['plain'] and cd['plain']['r2'])}"
        f", +vib {fmt(cd['vib'] and cd['vib']['r2'])}.",
        "",
    ]
    return "\n".join(lines)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shared", default=str(Path(__file__).resolve().parents[2].parent / "shared" / "data"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "sim_vs_real"))
    p.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="FIELD=VALUE",
        help="simulator overrides (YAML values, dotted keys), e.g. speed_cues=false vibration.freq_hz=20",
    )
    a = p.parse_args()
    shared = Path(a.shared)

    import yaml

    from libeamsnet.config import build

    data: dict = {"seed": a.seed}
    for kv in a.set:  # dotted keys into the nested section, as `dvc exp run -S simulator.<key>=...`
        keys, value = kv.split("=", 1)[0].split("."), yaml.safe_load(kv.split("=", 1)[1])
        node = data
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        node[keys[-1]] = value
    cfg = build(SimulatorConfig, data, "--set")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        simulate(cfg, tmp)
        t_sim = time.perf_counter() - t0
        d = Path(tmp)
        tv = [np.load(d / "TrainAndValidation" / f) for f in ("IMU_in.npy", "V.npy", "mission_ids.npy")]
        te = [np.load(d / "Test" / f) for f in ("IMU_in_test.npy", "V_test.npy", "mission_ids_test.npy")]
    sim_tv, sim_te = sim_windows(*tv), sim_windows(*te)
    real_v = np.load(shared / "beamsnet" / "dataset" / "TrainAndValidation" / "V.npy")
    real_vt = np.load(shared / "beamsnet" / "dataset" / "Test" / "V_test.npy")
    akit = load_akit(shared)

    def speeds(v):
        return np.linalg.norm(v, axis=0)

    n_real, n_sim = real_v.shape[1], tv[1].shape[1]
    res = {
        "command": "python research/akit/sim_vs_real.py"
        + (f" --seed {a.seed}" if a.seed else "")
        + (" --set " + " ".join(a.set) if a.set else ""),
        "simulate_seconds": t_sim,
        "sim_config": dataclasses.asdict(cfg),
        "speed": {
            "real train/val |v|": speed_stats(speeds(real_v)),
            "sim train/val |v|": speed_stats(speeds(tv[1])),
            "real train/val forward": speed_stats((real_v[0] - real_v[1]) / SQ2),
            "sim train/val forward": speed_stats((tv[1][0] - tv[1][1]) / SQ2),
            "real train/val vertical": speed_stats(real_v[2]),
            "sim train/val vertical": speed_stats(tv[1][2]),
            "real train/val vertical, slow (|v| < 0.8)": speed_stats(real_v[2][speeds(real_v) < 0.8]),
            "sim train/val vertical, slow (|v| < 0.8)": speed_stats(tv[1][2][speeds(tv[1]) < 0.8]),
            "real test |v|": speed_stats(speeds(real_vt)),
            "sim test |v|": speed_stats(speeds(te[1])),
            "real test forward": speed_stats((real_vt[0] - real_vt[1]) / SQ2),
            "sim test forward": speed_stats((te[1][0] - te[1][1]) / SQ2),
            "real test vertical, slow (|v| < 0.8)": speed_stats(real_vt[2][speeds(real_vt) < 0.8]),
            "sim test vertical, slow (|v| < 0.8)": speed_stats(te[1][2][speeds(te[1]) < 0.8]),
            "real A-KIT forward": speed_stats(np.concatenate([r["fwd"] for r in akit])),
        },
        "val_quarter_speed": {
            "real": float(speeds(real_v)[-(n_real // 4) :].mean()),
            "sim": float(speeds(tv[1])[-(n_sim // 4) :].mean()),
        },
        "imu": {"akit": imu_stats(akit), "sim_cruise": imu_stats(cruise(sim_tv)), "sim_all": imu_stats(sim_tv)},
    }
    sets = {"real A-KIT (cruise)": akit, "sim train/val cruise": cruise(sim_tv), "sim train/val all": sim_tv}
    res["regression"] = {k: cv_r2(v, False) for k, v in sets.items()}
    res["regression_vib"] = {k: cv_r2(v, True) for k, v in sets.items()}
    res["cross_day"] = {
        "plain": cross_day_r2(cruise(sim_tv), cruise(sim_te), False),
        "vib": cross_day_r2(cruise(sim_tv), cruise(sim_te), True),
    }
    out = Path(a.out)
    write_json(out.with_suffix(".json"), res)
    md = markdown(res)
    write_text(out.with_suffix(".md"), md)
    print(md)


if __name__ == "__main__":
    main()
