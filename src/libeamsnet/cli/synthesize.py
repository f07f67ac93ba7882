"""DVC stage `synthesize`: beams from the reference DVL velocity with the error model (paper eq. 4).

Writes data/beams/{train,val,test}.npz with `beams_ref` (error-free H v) and `beams_meas`
(H(v(1+s)) + b + n), row-aligned with data/raw/<split>.npz, and data/beams/error_model.json (tilt and
error model in force: the window stage passes it on, evaluate and outage check their section against it).
Usage: libeamsnet synthesize [--params params.yaml] [--set synthesize.noise_std=0.02] [--raw data/raw] [--out data/beams]
"""

from pathlib import Path

import numpy as np

from ..config import load_section
from ..data.rawdata import SPLITS, load_split
from ..io import save_npz, write_json
from ..physics.beams import ERROR_MODEL_FILE, error_model, synthesize_beams
from .common import base_parser


def main(argv=None):
    p = base_parser(__doc__.splitlines()[0])
    p.add_argument("--raw", default="data/raw")
    p.add_argument("--out", default="data/beams")
    a = p.parse_args(argv)
    cfg = load_section("synthesize", a.params, a.overrides)
    # One child stream per split: changing the test data never changes the training noise.
    seeds = np.random.SeedSequence(cfg.seed).spawn(len(SPLITS))
    beams = {}  # every split first: a bad one leaves the old outputs as they were, not a mixed set
    for name, seed in zip(SPLITS, seeds):
        raw = load_split(Path(a.raw) / f"{name}.npz")
        beams[name] = synthesize_beams(raw.dvl_v, cfg, np.random.default_rng(seed))
    for name, (ref, meas) in beams.items():
        save_npz(Path(a.out) / f"{name}.npz", beams_ref=ref, beams_meas=meas)
        print(f"{name:5s}: {len(ref)} beam samples, error model {cfg.values()}")
    write_json(Path(a.out) / ERROR_MODEL_FILE, error_model(cfg))
