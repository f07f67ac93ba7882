"""What ``predict`` returns: one row per DVL sample (velocity, the path that made it, flags)."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import DataError
from ..io import atomic_path, check_writable_output

PATHS = (
    "ls4",
    "ls3",
    "model",
    "mmse",
    "ekf",
    "hybrid",
    "history",
    "ekf+hybrid",
    "ekf+history",
    "ekf+libeamsnet",
    "none",
)
MAX_BEAM_MPS = 10.0  # |beam velocity| above this is not a physical AUV speed: flagged


def check_output_path(path: str | os.PathLike, inputs: dict | None = None) -> None:
    """A prediction is written as .csv or .npz, into a writable folder, over none of the ``inputs``
    ({option: path}: the recording, the DVL CSV) - all checked before the work, not after it."""
    if Path(path).suffix.lower() not in (".csv", ".npz"):
        raise DataError(path, "file", "output must be .csv or .npz")
    check_writable_output(path, "--out", inputs)


def out_of_range(beams: np.ndarray) -> np.ndarray:
    """(N, 4) mask: a present beam (not NaN) that is not finite or beyond ``MAX_BEAM_MPS``."""
    return ~np.isnan(beams) & ~(np.isfinite(beams) & (np.abs(beams) <= MAX_BEAM_MPS))


FLAGS = (
    "no_beams",
    "beam_out_of_range",
    "imu_window_incomplete",
    "imu_nan",
    "no_attitude",
    "no_champion",
    "no_estimate",
)
OUTPUT_COLUMNS = (
    "sample",
    "time",
    "n_beams",
    "pattern",
    "path",
    "vx",
    "vy",
    "vz",
    "speed",
    "beam_1",
    "beam_2",
    "beam_3",
    "beam_4",
    "model_version",
    "model_uri",
    "flag",
)


@dataclass
class Prediction:
    """Per DVL sample: ``velocity`` (N, 3) [m/s], ``speed``, ``path``, ``flag``, ``pattern`` (the
    missing beams, ``missing-none`` with four beams), ``n_beams``, ``beams`` (N, 4) the beams that
    entered the final LS (measured, plus the regressed ones on the ``model`` path; NaN otherwise),
    ``model_version`` / ``model_uri`` (empty unless ``model``)."""

    time: np.ndarray
    n_beams: np.ndarray
    pattern: np.ndarray
    path: np.ndarray
    velocity: np.ndarray
    beams: np.ndarray
    model_version: np.ndarray
    model_uri: np.ndarray
    flag: np.ndarray
    alignment: str = "forward"
    tilt_deg: float = 20.0
    models: dict = field(default_factory=dict)  # pattern -> {registered_model, version, uri, alias, run_id}
    notes: list = field(default_factory=list)

    @property
    def speed(self) -> np.ndarray:
        return np.linalg.norm(self.velocity, axis=1)

    def columns(self) -> dict[str, np.ndarray]:
        return {
            "sample": np.arange(len(self.time)),
            "time": self.time,
            "n_beams": self.n_beams,
            "pattern": self.pattern,
            "path": self.path,
            "vx": self.velocity[:, 0],
            "vy": self.velocity[:, 1],
            "vz": self.velocity[:, 2],
            "speed": self.speed,
            **{f"beam_{i + 1}": self.beams[:, i] for i in range(4)},
            "model_version": self.model_version,
            "model_uri": self.model_uri,
            "flag": self.flag,
        }

    def to_frame(self):
        import pandas as pd

        return pd.DataFrame(self.columns())

    def counts(self) -> dict[str, dict[str, int]]:
        paths = {
            p: int((self.path == p).sum())
            for p in PATHS
            if p in ("ls4", "ls3", "model", "mmse", "none") or (self.path == p).any()
        }  # others when used
        flags = {f: int((self.flag == f).sum()) for f in FLAGS if (self.flag == f).any()}
        return {"path": paths, "flag": flags}

    def summary(self) -> str:
        c = self.counts()
        lines = [f"{len(self.time)} DVL samples: " + ", ".join(f"{k} {v}" for k, v in c["path"].items())]
        if c["flag"]:
            lines.append("flags: " + ", ".join(f"{k} {v}" for k, v in c["flag"].items()))
        for p, m in sorted(self.models.items()):
            lines.append(f"{p}: {m['uri']} ({m['alias']})")
        return "\n".join(lines + list(self.notes))

    def save(self, path: str | os.PathLike) -> Path:
        """``.csv`` (one row per DVL sample, NaN written as ``nan``) or ``.npz`` (one array per column,
        plus ``alignment``, ``tilt_deg`` and ``models`` (JSON text)); atomic."""
        path = Path(path)
        if path.suffix.lower() == ".npz":
            cols = {k: np.asarray(v) for k, v in self.columns().items()}
            cols.update(
                alignment=np.array(self.alignment),
                tilt_deg=np.array(self.tilt_deg),
                models=np.array(json.dumps(self.models)),
            )
            with atomic_path(path, suffix=".npz") as tmp:  # not io.save_npz: a column is named "path"
                with open(tmp, "wb") as f:
                    np.savez(f, **cols)
        elif path.suffix.lower() == ".csv":
            with atomic_path(path, suffix=".csv") as tmp:
                self.to_frame().to_csv(tmp, index=False, float_format="%.9g", na_rep="nan")
        else:
            check_output_path(path)
        return path
