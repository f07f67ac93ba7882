"""Dead reckoning's own error (models/dead_reckoning.py, the history networks' input) on a split of the
pipeline's data: from fixes every ``--every`` full pings (with 60 s of mission before them), the
dead-reckoned velocity ``--horizons`` seconds later against the reference DVL velocity, RMS of the speed
and of the vector error. Beside it the model it replaced, a line in NED fitted to u (which holds a
body-frame accelerometer bias only while the heading does), computed here from the same u and S.
Usage: python research/outage/dead_reckoning.py [--split test] [--every 7] [--out research/outage/results/dead_reckoning.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from libeamsnet.config import load_section
from libeamsnet.data.rawdata import load_split
from libeamsnet.io import load_npz, write_json
from libeamsnet.models.dead_reckoning import dvl_frame, extrapolate, mission_history
from libeamsnet.models.history import geometry


def ned_line(m, f: int, q: int, lead_s: float) -> np.ndarray:
    sel = np.flatnonzero((m.time >= m.time[f] - lead_s) & (m.time <= m.time[f]) & np.isfinite(m.u[:, 0]))
    t = m.time[sel] - m.time[f]
    coef = np.linalg.lstsq(np.stack([np.ones_like(t), t], axis=1), m.u[sel], rcond=None)[0]
    return m.S[q] + coef[0] + (m.time[q] - m.time[f]) * coef[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="test")
    ap.add_argument("--every", type=int, default=7)
    ap.add_argument("--lead-s", type=float, default=60.0)
    ap.add_argument("--horizons", default="10,30,60,120")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "dead_reckoning.json"))
    a = ap.parse_args()
    meta = json.loads(Path("data/raw/meta.json").read_text())
    raw = load_split(f"data/raw/{a.split}.npz")
    beams = load_npz(f"data/beams/{a.split}.npz", {"beams_meas": 2})["beams_meas"]
    geo = geometry(meta["vehicle"], float(load_section("synthesize").tilt_deg))
    errors = {}
    for mission in np.unique(raw.dvl_mission):
        imu_sel, dvl = raw.imu_mission == mission, np.flatnonzero(raw.dvl_mission == mission)
        m = mission_history(
            raw.imu[imu_sel],
            raw.imu_time[imu_sel],
            raw.dvl_time[dvl],
            beams[dvl],
            raw.dvl_attitude[dvl],
            geo.H,
            geo.R,
            geo.lever,
            geo.gravity,
        )
        fixes = np.flatnonzero(np.isfinite(m.u[:, 0]) & (m.time - m.time[0] >= a.lead_s))[:: a.every]
        for h in (float(x) for x in a.horizons.split(",")):
            q = np.searchsorted(m.time, m.time[fixes] + h)
            keep = q < len(m.time)
            f, q = fixes[keep], q[keep]
            body = extrapolate(m, f, q, a.lead_s)
            for name, v_n in (
                ("body_bias", body),
                ("ned_line", np.stack([ned_line(m, i, j, a.lead_s) for i, j in zip(f, q)])),
            ):
                v = dvl_frame(m, q, v_n, geo.R, geo.lever)
                truth = raw.dvl_v[dvl][q]
                e = errors.setdefault(name, {}).setdefault(f"{h:g}", {"speed": [], "vector": []})
                e["speed"] += (np.linalg.norm(v, axis=1) - np.linalg.norm(truth, axis=1)).tolist()
                e["vector"] += np.linalg.norm(v - truth, axis=1).tolist()
    out = {
        "command": "python research/outage/dead_reckoning.py " + f"--split {a.split} --every {a.every}",
        "lead_s": a.lead_s,
        "rms_error_mps": {
            name: {
                h: {k: round(float(np.sqrt(np.mean(np.square(x)))), 4) for k, x in e.items()} | {"n": len(e["speed"])}
                for h, e in by_h.items()
            }
            for name, by_h in errors.items()
        },
    }
    for name, by_h in out["rms_error_mps"].items():
        print(f"{name:10s} speed RMS error: " + "  ".join(f"{h} s {e['speed']:.3f}" for h, e in by_h.items()))
    write_json(Path(a.out), out)


if __name__ == "__main__":
    main()
