"""How much of a memoryless regression's missing-beam error is the ocean current it cannot see (the
measurement behind ``ekf.pseudo_error_frame``, docs/ekf.md "Hybrid").

The simulator knows the current (depth-dependent, fixed in NED per mission); the pipeline's files do not
carry it, so the missions are re-flown here from the simulator's seeds (checked: the re-flown DVL velocity
equals data/windows' to float32). Per split and pattern: the RMS error of the ``linear`` reference's
regressed beams (a ridge on the available beams and IMU statistics, evaluation/linear.py; on the
simulated data the networks are within 0-10 % of it), the RMS of the current's projection on those beams,
the share of the error's variance that the projection explains (R^2 of error = -projection) and the
least-squares slope (-1: the regression ignores the current entirely).
Usage: python research/bounds/current_share.py [--params params.yaml] [--windows data/windows]
                                     [--out research/bounds/results/current_share.json]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from libeamsnet.config import load_section
from libeamsnet.evaluation.linear import fit_ridge_reference
from libeamsnet.io import write_json
from libeamsnet.patterns import get_pattern
from libeamsnet.physics.beams import beam_matrix
from libeamsnet.simulator.missions import mission_seconds
from libeamsnet.simulator.motion import SURFACE_LAYER_M, fly, plan_mission, slow_fractions
from libeamsnet.simulator.sea import Waves
from libeamsnet.simulator.sensors import dvl_velocity, mounting_matrix

PATTERNS = ("missing-1-3", "missing-1-2", "missing-1-4", "missing-3-4", "missing-1-2-3", "missing-1-3-4")


def currents(cfg, part: str) -> tuple[np.ndarray, np.ndarray]:
    """(current, velocity) in the DVL frame at every DVL sample of a simulated part, as missions.simulate_part
    draws them (the same random streams)."""
    day = cfg.day(part)
    secs = mission_seconds(day.seconds, day.missions)
    slow = slow_fractions(day.slow_fraction, len(secs), cfg.motion.slow_fraction_trend)
    cur_out, v_out = [], []
    for i, s in enumerate(secs):
        rng = np.random.default_rng([cfg.seed, 1 if part == "test" else 0, i])
        plan = plan_mission(rng, s, day, cfg.motion, float(slow[i]))
        waves = Waves.draw(
            rng,
            day.sea_state_hs_m * rng.uniform(0.7, 1.3),
            day.wave_period_s,
            g=cfg.earth.gravity_mps2,
            hull_length=cfg.sea.hull_length_m,
        )
        trim = np.deg2rad(cfg.motion.trim_pitch_deg_per_mps2) if cfg.speed_cues else 0.0
        traj = fly(plan, s, rng, cfg, waves, trim_per_speed2=trim)
        k = slice(0, len(traj.t), 100)
        surf = np.exp(-traj.depth[k] / SURFACE_LAYER_M)
        cur_n = np.outer(1 - surf, [*plan.current_n, 0.0]) + np.outer(surf, [*plan.surface_current_n, 0.0])
        cur_b = np.einsum("nji,nj->ni", traj.C_nb[k], cur_n)  # C_nb^T: NED -> body
        cur_out.append(cur_b @ mounting_matrix(cfg.dvl.mounting_yaw_deg))
        v_out.append(dvl_velocity(traj, cfg))
    return np.concatenate(cur_out), np.concatenate(v_out)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--windows", default="data/windows")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "current_share.json"))
    a = ap.parse_args(argv)
    cfg = load_section("simulator", a.params, [])
    synth = load_section("synthesize", a.params, [])
    H = beam_matrix(synth.tilt_deg)
    d = {s: dict(np.load(Path(a.windows) / f"{s}.npz")) for s in ("train", "val", "test")}
    parts = {"train": currents(cfg, "train_val"), "test": currents(cfg, "test")}
    out = {}
    for split, x in d.items():
        cur, v = parts["test" if split == "test" else "train"]
        rows = x["time"].astype(int)  # DVL sample n of a part is at n s
        mismatch = float(np.abs(v[rows] - x["v"]).max())
        if mismatch > 1e-5:
            raise SystemExit(
                f"{a.windows}/{split}.npz: the re-flown velocity differs by {mismatch:.3g} m/s "
                "(other simulator params than the windows'?)"
            )
        out[split] = {}
        for name in PATTERNS:
            p = get_pattern(name)
            ref = fit_ridge_reference(p, d["train"], d["val"], H)
            err = ref.predict_missing(x) - x["beams_ref"][:, p.missing_idx]
            proj = cur[rows] @ H[p.missing_idx].T
            out[split][name] = {
                "beams": [i + 1 for i in p.missing_idx],
                "error_rms": np.round(np.sqrt((err**2).mean(0)), 4).tolist(),
                "current_rms": np.round(np.sqrt((proj**2).mean(0)), 4).tolist(),
                "r2": [
                    round(float(1 - np.var(err[:, k] + proj[:, k]) / np.var(err[:, k])), 3) for k in range(err.shape[1])
                ],
                "slope": [round(float(np.polyfit(proj[:, k], err[:, k], 1)[0]), 3) for k in range(err.shape[1])],
            }
            print(split, name, out[split][name])
    write_json(a.out, {"command": "python research/bounds/current_share.py", **out})
    print(f"-> {a.out}")


if __name__ == "__main__":
    main()
