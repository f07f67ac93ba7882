"""The recording-segment estimators as MLflow pyfunc models: ``libeamsnet-ekf``, ``libeamsnet-hybrid``
and ``libeamsnet-history-<pattern>`` (docs/mlflow.md "Segment models").

Their input is a recording segment, not a window: one DataFrame in long form, one row per IMU sample
(``kind`` = ``imu``: ``time``, ``acc_x .. gyro_z``) and one per DVL ping (``kind`` = ``dvl``: ``time``,
``beam_1 .. beam_4`` with NaN/null = absent beam, optionally ``roll, pitch, yaw`` [rad]), on one clock,
in any order. The output is one row per ping in time order: ``time, vx, vy, vz, speed`` (the velocity
at the DVL in its frame, NaN where the method gives none) and ``method``.

A model is a *bundle* folder: ``bundle.json`` (the method, the filter's config, the window rule, the
beam tilt, the hybrid's pseudo-measurement variances, the history networks' geometry) and the networks'
weights (``nets/<pattern>/``: the LiBeamsNet data folder of flavor.py; ``history/<pattern>.pt``),
read with ``weights_only=True``: no pickle of libeamsnet objects. ``predict`` builds the same bundles
from the registry, so the served answer equals its rows (tests/integration/test_serve_segment.py).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.windowing import WindowConfig
from ..errors import DataError
from ..models.history import Geometry, load_history, save_history
from ..nav.config import FilterConfig
from ..nav.segment import METHODS, Learned, Segment, run_method
from ..physics.beams import beam_matrix
from . import flavor

IMU_COLUMNS = ("acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z")
BEAM_COLUMNS = ("beam_1", "beam_2", "beam_3", "beam_4")
ATTITUDE_COLUMNS = ("roll", "pitch", "yaw")
INPUT_COLUMNS = ("kind", "time", *IMU_COLUMNS, *BEAM_COLUMNS, *ATTITUDE_COLUMNS)
OUTPUT_COLUMNS = ("time", "vx", "vy", "vz", "speed", "method")
BUNDLE_FILE = "bundle.json"


@dataclass
class Bundle:
    """One method with everything it needs (``filter_cfg`` for ekf/hybrid, ``learned`` for the rest)."""

    method: str
    tilt_deg: float
    filter_cfg: FilterConfig | None
    learned: Learned

    def run(self, seg: Segment) -> np.ndarray:
        return run_method(self.method, seg, self.filter_cfg, self.learned)


HYBRID_SECONDS = ("debias", "pseudo_tau", "adapt")  # the hybrid's per-pattern settings in Learned: seconds
HYBRID_ARRAYS = ("pseudo_bias", "pseudo_mse")  # and per-beam variances


def make_bundle(
    method: str,
    tilt_deg: float,
    filter_cfg=None,
    window=None,
    networks=None,
    pseudo_var=None,
    history=None,
    geometry=None,
    **hybrid,
) -> Bundle:
    """``hybrid``: the hybrid's other per-pattern settings, Learned's fields HYBRID_SECONDS + HYBRID_ARRAYS."""
    if method not in METHODS:
        raise DataError("<bundle>", "method", f"expected one of {list(METHODS)}, got {method!r}")
    unknown = set(hybrid) - set(HYBRID_SECONDS + HYBRID_ARRAYS)
    if unknown:
        raise DataError("<bundle>", sorted(unknown)[0], f"expected one of {list(HYBRID_SECONDS + HYBRID_ARRAYS)}")
    extra = {k: {p: float(v) for p, v in (hybrid.get(k) or {}).items()} for k in HYBRID_SECONDS}
    extra |= {k: {p: np.asarray(v, float) for p, v in (hybrid.get(k) or {}).items()} for k in HYBRID_ARRAYS}
    learned = Learned(
        beam_matrix(tilt_deg),
        window or WindowConfig(),
        dict(networks or {}),
        {p: np.asarray(v, float) for p, v in (pseudo_var or {}).items()},
        dict(history or {}),
        geometry,
        **extra,
    )
    return Bundle(method, float(tilt_deg), filter_cfg, learned)


def save_bundle(path, b: Bundle) -> Path:
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    import torch

    for p, net in b.learned.networks.items():
        sv = flavor.serving_from_model(net, b.tilt_deg)
        (path / "nets" / p).mkdir(parents=True, exist_ok=True)
        torch.save(sv.model.state_dict(), path / "nets" / p / flavor.STATE_FILE)
        (path / "nets" / p / flavor.SPEC_FILE).write_text(json.dumps(sv.metadata(), indent=2) + "\n")
    for p, (net, cfg) in b.learned.history.items():
        save_history(path / "history" / f"{p}.pt", net, p, cfg, {})
    g = b.learned.geometry
    spec = {
        "method": b.method,
        "tilt_deg": b.tilt_deg,
        "filter_cfg": None if b.filter_cfg is None else dataclasses.asdict(b.filter_cfg),
        "window": dataclasses.asdict(b.learned.window),
        "pseudo_var": {p: np.asarray(v, float).tolist() for p, v in b.learned.pseudo_var.items()},
        "networks": sorted(b.learned.networks),
        "history": sorted(b.learned.history),
        **{k: getattr(b.learned, k) for k in HYBRID_SECONDS},
        **{k: {p: np.asarray(v, float).tolist() for p, v in getattr(b.learned, k).items()} for k in HYBRID_ARRAYS},
        "geometry": None
        if g is None
        else {"H": g.H.tolist(), "R": g.R.tolist(), "lever": g.lever.tolist(), "gravity": g.gravity},
    }
    (path / BUNDLE_FILE).write_text(json.dumps(spec, indent=2) + "\n")
    return path


def bundle_digest(b: Bundle) -> str:
    """sha256 of the bundle's files (names and bytes): equal for equal models (the registry reuses a
    version of the same bundle and scores instead of adding one per stage run)."""
    import hashlib

    with tempfile.TemporaryDirectory() as tmp:
        d = save_bundle(Path(tmp) / "bundle", b)
        h = hashlib.sha256()
        for f in sorted(p for p in d.rglob("*") if p.is_file()):
            h.update(f.relative_to(d).as_posix().encode() + b"\0")
            h.update(f.read_bytes())
        return h.hexdigest()


def load_bundle(path) -> Bundle:
    path = Path(path)
    if not (path / BUNDLE_FILE).is_file():
        raise DataError(path / BUNDLE_FILE, "file", "missing: not a libeamsnet segment model")
    s = json.loads((path / BUNDLE_FILE).read_text())
    nets = {p: flavor.build_from_dir(path / "nets" / p).model for p in s["networks"]}
    history = {p: load_history(path / "history" / f"{p}.pt", p) for p in s["history"]}
    g = s.get("geometry")
    geo = None if g is None else Geometry(np.asarray(g["H"]), np.asarray(g["R"]), np.asarray(g["lever"]), g["gravity"])
    # bundles saved before ekf.pseudo_error_frame existed had the per-beam error states only
    fcfg = None if s["filter_cfg"] is None else FilterConfig(**{"pseudo_error_frame": "beam", **s["filter_cfg"]})
    return make_bundle(
        s["method"],
        s["tilt_deg"],
        fcfg,
        WindowConfig(**s["window"]),
        nets,
        s["pseudo_var"],
        history,
        geo,
        **{k: s.get(k, {}) for k in HYBRID_SECONDS + HYBRID_ARRAYS},
    )


# ----------------------------------------------------------------------------- the long frame
def segment_frame(seg: Segment):
    """The long DataFrame of a segment (the models' input)."""
    import pandas as pd

    n_imu, n_dvl = len(seg.imu_time), len(seg.dvl_time)
    data = {"kind": ["imu"] * n_imu + ["dvl"] * n_dvl, "time": np.r_[seg.imu_time, seg.dvl_time]}
    for i, c in enumerate(IMU_COLUMNS):
        data[c] = np.r_[seg.imu[:, i], np.full(n_dvl, np.nan)]
    for i, c in enumerate(BEAM_COLUMNS):
        data[c] = np.r_[np.full(n_imu, np.nan), seg.beams[:, i]]
    att = np.full((n_dvl, 3), np.nan) if seg.attitude is None else seg.attitude
    for i, c in enumerate(ATTITUDE_COLUMNS):
        data[c] = np.r_[np.full(n_imu, np.nan), att[:, i]]
    return pd.DataFrame(data)


def frame_segment(df) -> Segment:
    """A Segment from the long DataFrame; DataError naming the column for bad input."""
    import pandas as pd

    if not isinstance(df, pd.DataFrame):
        raise DataError("<input>", "type", f"expected a DataFrame with columns {list(INPUT_COLUMNS)}")
    need = [c for c in ("kind", "time", *IMU_COLUMNS, *BEAM_COLUMNS) if c not in df.columns]
    if need:
        raise DataError(
            "<input>", need[0], f"missing column (a segment has {list(INPUT_COLUMNS)}; roll, pitch, yaw optional)"
        )
    kind = df["kind"].astype(str).to_numpy()
    bad = sorted(set(kind) - {"imu", "dvl"})
    if bad:
        raise DataError("<input>", "kind", f"expected 'imu' or 'dvl', got {bad[:3]}")
    num = lambda rows, cols: df.loc[rows, list(cols)].to_numpy(dtype=np.float64)
    imu_rows, dvl_rows = kind == "imu", kind == "dvl"
    if not imu_rows.any() or not dvl_rows.any():
        raise DataError("<input>", "kind", "a segment needs IMU rows and DVL rows")
    imu_t, dvl_t = num(imu_rows, ["time"])[:, 0], num(dvl_rows, ["time"])[:, 0]
    io, do = np.argsort(imu_t, kind="stable"), np.argsort(dvl_t, kind="stable")
    att = None
    if all(c in df.columns for c in ATTITUDE_COLUMNS):
        att = num(dvl_rows, ATTITUDE_COLUMNS)[do]
        att = None if np.isnan(att).all() else att
    return Segment(num(imu_rows, IMU_COLUMNS)[io], imu_t[io], dvl_t[do], num(dvl_rows, BEAM_COLUMNS)[do], att)


def output_frame(seg: Segment, v: np.ndarray, method) -> object:
    import pandas as pd

    out = pd.DataFrame(
        {"time": seg.dvl_time, "vx": v[:, 0], "vy": v[:, 1], "vz": v[:, 2], "speed": np.linalg.norm(v, axis=1)}
    )
    out["method"] = method
    return out


# ------------------------------------------------------------------------------ the pyfunc model
import pandas as pd  # noqa: E402 - the predict type hint (MLflow reads it: a DataFrame is not validated further)
from mlflow.pyfunc import PythonModel  # noqa: E402


class SegmentModel(PythonModel):
    """``mlflow.pyfunc.load_model(uri).predict(segment_frame(seg))`` -> one row per ping."""

    def load_context(self, context):
        self.bundle = load_bundle(context.artifacts["bundle"])

    def predict(self, context, model_input: pd.DataFrame, params=None):
        seg = frame_segment(model_input)
        return output_frame(seg, self.bundle.run(seg), self.bundle.method)


def signature():
    from mlflow.models import ModelSignature
    from mlflow.types import ColSpec, Schema

    cols = [ColSpec("string", "kind"), ColSpec("double", "time")]
    cols += [ColSpec("double", c, required=False) for c in (*IMU_COLUMNS, *BEAM_COLUMNS, *ATTITUDE_COLUMNS)]
    outs = [ColSpec("double", c) for c in OUTPUT_COLUMNS[:-1]] + [ColSpec("string", "method")]
    return ModelSignature(inputs=Schema(cols), outputs=Schema(outs))


def log_segment_model(b: Bundle, *, run_id: str, name: str = "model", metadata: dict | None = None):
    """Log the bundle as a pyfunc model into run ``run_id`` (the global tracking URI must be the run's)."""
    import logging
    import os

    import mlflow.pyfunc
    from mlflow.models import Model

    tmp = Path(tempfile.mkdtemp(prefix="libeamsnet-bundle-"))
    quiet = logging.getLogger("mlflow.pyfunc")
    level, quiet_level = quiet.level, logging.ERROR
    bar = os.environ.get("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR")
    os.environ["MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"] = "false"
    quiet.setLevel(quiet_level)  # its cloudpickle note: SegmentModel holds no state, it is rebuilt from the bundle
    try:
        save_bundle(tmp / "bundle", b)
        meta = {
            "method": b.method,
            "tilt_deg": b.tilt_deg,
            "input": "segment (docs/mlflow.md)",
            "patterns": sorted(set(b.learned.networks) | set(b.learned.history)),
            **(metadata or {}),
        }
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*input example.*")
            return Model.log(
                artifact_path=None,
                name=name,
                flavor=mlflow.pyfunc,
                run_id=run_id,
                metadata=meta,
                python_model=SegmentModel(),
                artifacts={"bundle": str(tmp / "bundle")},
                signature=signature(),
                pip_requirements=flavor.default_requirements(),
            )
    finally:
        quiet.setLevel(level)
        if bar is None:
            os.environ.pop("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", None)
        else:
            os.environ["MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"] = bar
        shutil.rmtree(tmp, ignore_errors=True)


def bundle_from_uri(model_uri: str, tracking_uri: str | None = None) -> Bundle:
    """The bundle of a logged segment model (``models:/libeamsnet-ekf@champion``, a run's URI, a path)."""
    import mlflow.artifacts

    local = Path(mlflow.artifacts.download_artifacts(artifact_uri=model_uri, tracking_uri=tracking_uri))
    found = sorted(local.rglob(BUNDLE_FILE))
    if not found:
        raise DataError(model_uri, BUNDLE_FILE, "not found: not a libeamsnet segment model")
    return load_bundle(found[0].parent)
