"""What no memoryless estimator can reach on the simulated test day: the ocean current's share of the
velocity the available beams do not see (issue #11's <= 0.90 x linear target, missed on missing-1-3).

The available beams of a pattern observe the velocity's component in the row space of their rows of H
(projector P); the rest, (I - P) v, must come from the regression. The simulator knows the current
(fixed in NED per mission, depth dependent: re-flown here by ``current_share.currents``, checked against
the windows); a 1-s window holds neither the current nor the heading that would turn it into the body
frame. An *oracle* that knows (I - P) v exactly except the current's part (replaced by its mean over the
test split, itself more than a learner knows) gives a speed RMSE below which a memoryless learner would
have to know the current. Three versions per pattern, test split, speed RMSE [m/s]:

* ``oracle_net``: P v from the network's own estimate (data/eval, the evaluate stage's test estimates);
* ``oracle_ls4``: P v from the four-beam least squares (beams a network does not have: generous);
* ``current_only``: P v exact, so only the current's part is wrong (no beam noise at all);
* ``oracle_meas``: P v from the measured available beams alone (pinv of their rows): what the LS of a
  beams-then-LS estimator keeps of them wherever the missing rows cannot reach (the horizontal seen part).

The validation split's network, linear and LS-4 RMSE (metrics.json) show what a recipe chosen there can
see: ``val_target_0.90x_linear`` below ``val_ls4`` is a target under the four-beam floor on that day.
With ``--val-estimates`` (the evaluate stage run with ``evaluate.plot_split=val`` into a scratch folder),
also a speed-level correction chosen on validation: a velocity estimate's norm is biased low (Jensen:
E|v| >= |E v|), and ``sqrt(|v_hat|^2 + c)`` with c minimising the val speed RMSE is applied to the test
estimates of the network and of the linear reference alike (``speed_corrected``): does the ratio move?

Also the RMS of the network's error in the unseen directions against the current's there, and their
correlation (-1 would be: the network's unseen-direction error is the current, sign reversed), and
``max_noncurrent_error_fraction``: the largest k (grid 0.01) at which the oracle_meas velocity plus k times
the network's unseen error less the current's part still meets the target: how much of the network's
learnable unseen error a memoryless estimator could keep (1.0: the grid's end, all of it).
Usage: python research/bounds/memoryless_bound.py [--params params.yaml] [--windows data/windows]
                                        [--estimates data/eval] [--out research/bounds/results/memoryless_bound.json]
                                        [--val-estimates DIR]
  e.g. libeamsnet evaluate --set tracking.enabled=false --set evaluate.plot_split=val --out /tmp/ev_val/m \
         --plots /tmp/ev_val/p --estimates /tmp/ev_val/e; python research/bounds/memoryless_bound.py --val-estimates /tmp/ev_val/e
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from current_share import currents

from libeamsnet.config import load_section
from libeamsnet.io import write_json
from libeamsnet.physics.beams import beam_matrix

OBSERVABLE = (
    "missing-1-2",
    "missing-1-3",
    "missing-1-4",
    "missing-2-3",
    "missing-3-4",
    "missing-1-2-3",
    "missing-1-3-4",
)  # #11's seven: the remaining beams see the forward speed


def rmse(speed: np.ndarray, ref: np.ndarray) -> float:
    return float(np.sqrt(np.mean((speed - ref) ** 2)))


def bounds(e: dict, cur: np.ndarray, H: np.ndarray, target: float) -> dict:
    """The three oracle RMSEs and the unseen-direction comparison of one pattern's test estimates."""
    Ha = H[np.asarray(e["available"]) - 1]
    P = np.linalg.pinv(Ha) @ Ha  # onto what the available beams see
    N = np.eye(3) - P
    v, s = e["v_ref"].astype(np.float64), e["speed_ref"].astype(np.float64)
    unseen = (v - cur + cur.mean(0)) @ N.T  # exact, but for the current (its split mean instead)
    v_meas = e["beams_meas"][:, np.asarray(e["available"]) - 1] @ np.linalg.pinv(Ha).T  # = P v_meas
    err_net, cur_unseen = (e["v_model"] - v) @ N.T, (cur - cur.mean(0)) @ N.T
    speed = {
        k: np.linalg.norm(x @ P.T + unseen, axis=1)
        for k, x in (
            ("oracle_net", e["v_model"]),
            ("oracle_ls4", e["v_ls4"]),
            ("current_only", v),
            ("oracle_meas", v_meas),
        )
    }
    out = {k: round(rmse(x, s), 4) for k, x in speed.items()}
    err_rest = err_net + cur_unseen  # the network's unseen error without the current's part
    ks = [
        k for k in np.arange(0, 101) / 100 if rmse(np.linalg.norm(v_meas + unseen + k * err_rest, axis=1), s) <= target
    ]
    out["max_noncurrent_error_fraction"] = float(max(ks)) if ks else None
    out["noncurrent_error_rms_net"] = round(float(np.sqrt((err_rest**2).sum(1).mean())), 4)
    out.update(
        unseen_error_rms_net=round(float(np.sqrt((err_net**2).sum(1).mean())), 4),
        unseen_current_rms=round(float(np.sqrt((cur_unseen**2).sum(1).mean())), 4),
    )
    if round(N.trace()) == 1:  # one unseen direction n: the signed correlation along it is defined
        n = np.linalg.svd(N)[0][:, 0]
        out["corr_net_error_current"] = round(float(np.corrcoef(err_net @ n, cur_unseen @ n)[0, 1]), 3)
    return out


C_GRID = np.linspace(0.0, 0.1, 101)  # m^2/s^2


def corrected_rmse(e: dict, key: str, c: float) -> float:
    return rmse(np.sqrt((e[key].astype(np.float64) ** 2).sum(1) + c), e["speed_ref"].astype(np.float64))


def speed_corrected(val: dict, test: dict) -> dict:
    """c chosen on val per method, then the test RMSE with it (network and linear alike)."""
    out = {}
    for name, key in (("network", "v_model"), ("linear", "v_linear")):
        c = float(C_GRID[np.argmin([corrected_rmse(val, key, c) for c in C_GRID])])
        out[name] = {
            "c_m2ps2": round(c, 4),
            "val": round(corrected_rmse(val, key, c), 4),
            "test": round(corrected_rmse(test, key, c), 4),
        }
    out["ratio_test"] = round(out["network"]["test"] / out["linear"]["test"], 3)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--windows", default="data/windows")
    ap.add_argument("--estimates", default="data/eval")
    ap.add_argument("--metrics", default="metrics/eval")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "memoryless_bound.json"))
    ap.add_argument("--val-estimates", default=None, help="the evaluate stage's estimates of the val split")
    a = ap.parse_args(argv)
    cfg = load_section("simulator", a.params, [])
    H = beam_matrix(load_section("synthesize", a.params, []).tilt_deg)
    cur_all, v_all = currents(cfg, "test")
    out = {}
    for name in OBSERVABLE:
        path = Path(a.estimates) / f"{name}.npz"
        e = dict(np.load(path))
        if str(e["split"]) != "test":
            raise SystemExit(f"{path}: split {e['split']!s}, expected test (the evaluate stage's --estimates)")
        rows = e["time"].astype(int)  # DVL sample n of the test part is at n s
        mismatch = float(np.abs(v_all[rows] - e["v_ref"]).max())
        if mismatch > 1e-5:
            raise SystemExit(f"{path}: the re-flown velocity differs by {mismatch:.3g} m/s (other simulator params?)")
        metrics = json.loads((Path(a.metrics) / name / "metrics.json").read_text())
        m, mv = metrics["test"], metrics["val"]
        row = {
            "network": round(m["model"]["rmse"], 4),
            "linear": round(m["linear"]["rmse"], 4),
            "target_0.90x_linear": round(0.9 * m["linear"]["rmse"], 4),
            "ls4": round(m["ls4"]["rmse"], 4),
            **bounds(e, cur_all[rows].astype(np.float64), H, 0.9 * m["linear"]["rmse"]),
            "val_network": round(mv["model"]["rmse"], 4),
            "val_linear": round(mv["linear"]["rmse"], 4),
            "val_target_0.90x_linear": round(0.9 * mv["linear"]["rmse"], 4),
            "val_ls4": round(mv["ls4"]["rmse"], 4),
        }
        if a.val_estimates:
            vpath = Path(a.val_estimates) / f"{name}.npz"
            val = dict(np.load(vpath))
            if str(val["split"]) != "val":
                raise SystemExit(f"{vpath}: split {val['split']!s}, expected val (evaluate.plot_split=val)")
            row["speed_corrected"] = speed_corrected(val, e)
        out[name] = row
        print(name, row)
    cmd = "python research/bounds/memoryless_bound.py" + (
        f" --val-estimates {a.val_estimates}" if a.val_estimates else ""
    )
    write_json(a.out, {"command": cmd, "split": "test", **out})
    print(f"-> {a.out}")


if __name__ == "__main__":
    main()
