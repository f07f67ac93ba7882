"""One entry point for any beam dropout: velocity for every DVL sample of a recording.

A *recording* is one continuous mission: IMU samples at 100 Hz (acc x, y, z [m/s^2], gyro x, y, z
[rad/s], body frame) with time stamps, and DVL samples with four measured beam velocities [m/s] each,
a missing beam being NaN, with time stamps on the same clock (docs/usage.md has the file formats).

For each DVL sample, by the number of beams present:

=====  ==========  ==========================================================================
beams  ``path``    estimate
=====  ==========  ==========================================================================
4      ``ls4``     least squares on the four beams, v = pinv(H) y
3      ``ls3``     least squares on those three beams
1, 2   ``model``   the registry's ``champion`` of that pattern (``libeamsnet-missing-2-4``, ...)
                   regresses the missing beams from the present beams and the sample's 1 s IMU
                   window; then least squares on all four (the evaluation's ``model`` method)
1, 2   ``mmse``    only with ``fallback="mmse"``: the Gaussian-prior MMSE baseline
                   (libeamsnet.baselines) from the present beams, when the pattern has no
                   champion or the sample has no usable IMU window
0      ``none``    NaN velocity, flag ``no_beams``
=====  ==========  ==========================================================================

Per-sample problems never give a silent number: the velocity is NaN, ``path`` is ``none`` (or
``mmse`` with the MMSE fallback) and ``flag`` names the reason:

* ``no_beams``               no beam present
* ``beam_out_of_range``      a present beam is not finite or |y| > ``MAX_BEAM_MPS`` (10 m/s)
* ``imu_window_incomplete``  the model is needed but the sample's IMU window is not complete (start
                             or end of the recording, an IMU gap): windowing.window_starts' rules
* ``imu_nan``                the model is needed but its IMU window holds NaN/inf
* ``no_champion``            (``mmse`` rows only) the pattern has no model under the alias

Structural problems of the whole input are errors (``DataError``): wrong array shapes or column
counts, missing CSV columns, NaN or non-increasing IMU time stamps, an IMU that is not at 100 Hz,
NaN DVL time stamps. A pattern that needs a model and has none under the alias is a
``PredictError`` listing what is registered (unless ``fallback="mmse"``).

Windowing reuses ``libeamsnet.windowing.window_starts`` with ``WindowConfig`` (``window.alignment``
of params.yaml): ``forward`` (the default, what the models are trained on: the second *after* the
ping, so in real time the estimate of ping t is ready at t + 1 s) or ``causal`` (the second before
the ping; only meaningful for models trained with ``window.alignment: causal``).

The samples are grouped by pattern; each champion is loaded once and runs batched.
"""

from __future__ import annotations

import json
import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from .errormodel import SynthesizeConfig, beam_matrix, least_squares
from .errors import DataError, LibeamsnetError
from .patterns import PATTERN_NAMES, get_pattern
from .windowing import WindowConfig, window_starts

PATHS = ("ls4", "ls3", "model", "mmse", "none")
FLAGS = ("no_beams", "beam_out_of_range", "imu_window_incomplete", "imu_nan", "no_champion")
FALLBACKS = ("error", "mmse")
MAX_BEAM_MPS = 10.0  # |beam velocity| above this is not a physical AUV speed: flagged
IMU_COLUMNS = ("acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z")
BEAM_COLUMNS = ("beam_1", "beam_2", "beam_3", "beam_4")
OUTPUT_COLUMNS = ("sample", "time", "n_beams", "pattern", "path", "vx", "vy", "vz", "speed",
                  "beam_1", "beam_2", "beam_3", "beam_4", "model_version", "model_uri", "flag")
DEFAULT_PRIOR = Path("data") / "windows" / "train.npz"


class PredictError(LibeamsnetError):
    """The recording cannot be processed as asked (no champion for a needed pattern, no prior, ...)."""


# ------------------------------------------------------------------------------------ recording
@dataclass
class Recording:
    """One mission: ``imu`` (M, 6) acc xyz + gyro xyz, ``imu_time`` (M,) s, ``beams`` (N, 4) m/s with
    NaN for a missing beam, ``dvl_time`` (N,) s on the IMU's clock."""

    imu: np.ndarray
    imu_time: np.ndarray
    beams: np.ndarray
    dvl_time: np.ndarray
    source: str = "<memory>"

    def validate(self, rate_hz: float = 100.0, max_jitter: float = 0.05) -> "Recording":
        """Structural checks (DataError naming the source and the field); per-sample problems (NaN
        IMU values, out-of-range beams) are left for the flags."""
        where = self.source
        arrays = {}
        for name in ("imu", "imu_time", "beams", "dvl_time"):
            try:
                arrays[name] = np.asarray(getattr(self, name), dtype=np.float64)
            except (TypeError, ValueError) as e:
                raise DataError(where, name, f"is not numeric ({e})") from None
        imu, imu_t, beams, dvl_t = arrays["imu"], arrays["imu_time"], arrays["beams"], arrays["dvl_time"]
        if imu.ndim != 2 or imu.shape[1] != 6:
            raise DataError(where, "imu", f"expected shape (M, 6) = acc x, y, z, gyro x, y, z, got {imu.shape}")
        if imu_t.shape != (len(imu),):
            raise DataError(where, "imu_time", f"expected shape ({len(imu)},) to match imu, got {imu_t.shape}")
        if beams.ndim != 2 or beams.shape[1] != 4:
            raise DataError(where, "beams", f"expected shape (N, 4) = beams 1..4 (NaN = missing), got {beams.shape}")
        if dvl_t.shape != (len(beams),):
            raise DataError(where, "dvl_time", f"expected shape ({len(beams)},) to match beams, got {dvl_t.shape}")
        if len(beams) == 0:
            raise DataError(where, "beams", "is empty (no DVL sample)")
        if len(imu) == 0:
            raise DataError(where, "imu", "is empty (no IMU sample)")
        for name, t in (("imu_time", imu_t), ("dvl_time", dvl_t)):
            if not np.isfinite(t).all():
                raise DataError(where, name, f"holds NaN/inf (first at index {int(np.argmax(~np.isfinite(t)))})")
        d = np.diff(imu_t)
        if np.any(d <= 0):
            k = int(np.argmax(d <= 0)) + 1
            raise DataError(where, "imu_time", f"must increase strictly: sample {k} ({imu_t[k]} s) after {imu_t[k - 1]} s")
        if len(d):
            dt = float(np.median(d))
            if abs(dt * rate_hz - 1.0) > max_jitter:
                raise DataError(where, "imu_time", f"the IMU must be at {rate_hz:g} Hz: median sample interval is "
                                                   f"{dt:.6g} s ({1 / dt:.4g} Hz)")
        self.imu, self.imu_time, self.beams, self.dvl_time = imu, imu_t, beams, dvl_t
        return self


def _norm_name(name: str) -> str:
    """'ACC X [m/s^2]' -> 'accx', 'beam_1' -> 'beam1', 'Time [s]' -> 'time'."""
    return re.sub(r"[^a-z0-9]", "", re.sub(r"\[.*?\]|\(.*?\)", "", str(name).lower()))


def _csv_columns(path: Path, columns: tuple[str, ...], allow_nan: bool) -> np.ndarray:
    """Named columns (any order, case / spacing / units ignored: ``ACC X [m/s^2]`` is ``acc_x``) as
    (rows, len(columns)) float64; empty cells and ``nan`` are NaN (allowed only if ``allow_nan``)."""
    import pandas as pd

    if not path.is_file():
        raise DataError(path, "file", "does not exist")
    try:
        frame = pd.read_csv(path, encoding="utf-8-sig")
    except Exception as e:  # noqa: BLE001 - pandas raises several types
        raise DataError(path, "file", f"cannot be read as CSV ({type(e).__name__}: {e})") from None
    names = {}
    for c in frame.columns:
        names.setdefault(_norm_name(c), []).append(c)
    picked = []
    for col in columns:
        hits = names.get(_norm_name(col), [])
        if len(hits) != 1:
            problem = "missing column" if not hits else f"column appears {len(hits)} times"
            raise DataError(path, col, f"{problem} (the header has {list(frame.columns)}; expected the columns "
                                       f"{list(columns)} in any order)")
        picked.append(hits[0])
    data = frame[picked]
    bad = [c for c in picked if not pd.api.types.is_numeric_dtype(data[c])]
    if bad:
        col = bad[0]
        values = pd.to_numeric(data[col], errors="coerce")
        row = int(np.argmax(values.isna() & data[col].notna()))
        raise DataError(path, col, f"line {row + 2}: non-numeric value {data[col].iloc[row]!r}")
    out = data.to_numpy(dtype=np.float64)
    if len(out) == 0:
        raise DataError(path, "file", "has no data rows")
    if not allow_nan and np.isnan(out).any():
        r, c = np.argwhere(np.isnan(out))[0]
        raise DataError(path, columns[c], f"line {r + 2}: missing value")
    return out


def read_recording(path: str | os.PathLike, dvl_path: str | os.PathLike | None = None) -> Recording:
    """A recording from ``.npz`` (keys ``imu`` (M, 6) [or ``acc`` and ``gyro`` (M, 3)], ``imu_time``,
    ``beams`` (N, 4), ``dvl_time``) or from two CSV files: ``path`` = the IMU CSV (columns ``time,
    acc_x, acc_y, acc_z, gyro_x, gyro_y, gyro_z``) and ``dvl_path`` = the DVL CSV (``time, beam_1,
    beam_2, beam_3, beam_4``, an empty cell or ``nan`` = missing beam). Validated."""
    from .io import load_npz

    path = Path(path)
    if path.suffix.lower() == ".npz":
        if dvl_path is not None:
            raise DataError(path, "dvl", "an .npz recording holds the beams itself; give no DVL file")
        z = load_npz(path)
        if "imu" not in z and "acc" in z and "gyro" in z:
            acc, gyro = z["acc"], z["gyro"]
            if acc.ndim != 2 or acc.shape[1:] != (3,) or gyro.shape != acc.shape:
                raise DataError(path, "acc/gyro", f"expected two (M, 3) arrays, got {acc.shape} and {gyro.shape}")
            z["imu"] = np.concatenate([acc, gyro], axis=1)
        missing = [k for k in ("imu", "imu_time", "beams", "dvl_time") if k not in z]
        if missing:
            raise DataError(path, missing[0], f"missing array (the file has {sorted(z)}; a recording needs imu "
                                              "(M, 6), imu_time (M,), beams (N, 4), dvl_time (N,))")
        return Recording(z["imu"], z["imu_time"], z["beams"], z["dvl_time"], str(path)).validate()
    if path.suffix.lower() == ".csv":
        if dvl_path is None:
            raise DataError(path, "dvl", "a CSV recording is two files: the IMU CSV and the DVL (beams) CSV "
                                         "(libeamsnet predict --input imu.csv --dvl dvl.csv)")
        imu = _csv_columns(path, ("time", *IMU_COLUMNS), allow_nan=True)
        dvl = _csv_columns(Path(dvl_path), ("time", *BEAM_COLUMNS), allow_nan=True)
        return Recording(imu[:, 1:], imu[:, 0], dvl[:, 1:], dvl[:, 0], f"{path} + {dvl_path}").validate()
    raise DataError(path, "file", "expected a .npz recording or an IMU .csv with a DVL .csv (docs/usage.md)")


def write_recording_csv(rec: Recording, imu_path: str | os.PathLike, dvl_path: str | os.PathLike) -> None:
    """The two-CSV form of a recording (the reader's column names; NaN beams as empty cells)."""
    import pandas as pd

    from .io import atomic_path

    imu = pd.DataFrame(np.column_stack([rec.imu_time, rec.imu]), columns=["time", *IMU_COLUMNS])
    dvl = pd.DataFrame(np.column_stack([rec.dvl_time, rec.beams]), columns=["time", *BEAM_COLUMNS])
    for frame, p in ((imu, imu_path), (dvl, dvl_path)):
        with atomic_path(p, suffix=".csv") as tmp:
            frame.to_csv(tmp, index=False, float_format="%.9g")


def save_recording(rec: Recording, path: str | os.PathLike) -> None:
    from .io import save_npz

    save_npz(path, imu=np.asarray(rec.imu, np.float64), imu_time=np.asarray(rec.imu_time, np.float64),
             beams=np.asarray(rec.beams, np.float64), dvl_time=np.asarray(rec.dvl_time, np.float64))


def recording_from_split(raw, beams_meas: np.ndarray, mission: int | None = None) -> Recording:
    """One mission of a pipeline split (``rawdata.RawSplit`` + its ``data/beams`` ``beams_meas``) as
    a recording with all four beams present (set beams to NaN to simulate dropouts)."""
    mission = raw.missions()[0] if mission is None else int(mission)
    imu_sel, dvl_sel = raw.imu_mission == mission, raw.dvl_mission == mission
    if not dvl_sel.any():
        raise DataError("<split>", "mission", f"mission {mission} not in the split (has {raw.missions()})")
    return Recording(raw.imu[imu_sel], raw.imu_time[imu_sel], np.asarray(beams_meas, np.float64)[dvl_sel],
                     raw.dvl_time[dvl_sel], f"mission {mission}").validate()


# ---------------------------------------------------------------------------------------- models
@dataclass
class LoadedModel:
    """A champion as loaded from the registry (``serving``: the LiBeamsNetServing wrapper)."""

    pattern: str
    serving: object
    name: str
    version: str
    alias: str
    run_id: str | None = None
    alignment: str | None = None  # the training run's window.alignment param, when logged

    @property
    def uri(self) -> str:
        return f"models:/{self.name}/{self.version}"


class ChampionModels:
    """Champions from the MLflow registry, loaded once each (no pickle: rebuilt from the weights).

    ``tracking_uri``: default ``libeamsnet.tracking.resolve_uri`` ($MLFLOW_TRACKING_URI, else the
    repository's ``sqlite:///<repo>/mlruns/mlflow.db``). A sqlite store that does not exist is an
    error (it is never created here)."""

    def __init__(self, tracking_uri: str | None = None, alias: str = "champion", start=None):
        from . import tracking

        self.uri = tracking_uri or tracking.resolve_uri(tracking.TrackingConfig(), start)
        self.alias = alias
        db = tracking.sqlite_path(self.uri)
        if db is not None and not db.is_file():
            raise PredictError(f"no MLflow store at {db} ({self.uri}): train, evaluate and promote models first "
                               "(dvc repro), or point MLFLOW_TRACKING_URI / --tracking-uri at a store")
        if db is None:
            tracking.check_reachable(self.uri)
        from mlflow import MlflowClient

        self.client = MlflowClient(self.uri, registry_uri=self.uri)
        self._cache: dict[str, LoadedModel | None] = {}

    def get(self, pattern: str) -> LoadedModel | None:
        """The ``alias`` version of ``libeamsnet-<pattern>``, or None if there is none."""
        if pattern not in self._cache:
            self._cache[pattern] = self._load(pattern)
        return self._cache[pattern]

    def _load(self, pattern: str) -> LoadedModel | None:
        import mlflow.artifacts
        from mlflow.exceptions import MlflowException

        from . import registry, serving

        name = registry.model_name(pattern)
        try:
            mv = self.client.get_model_version_by_alias(name, self.alias)
        except MlflowException:
            return None
        # The version's artifact location (file:, mlflow-artifacts:, s3: ...), not a models:/ URI: MLflow
        # resolves models:/ through the process-wide registry URI, whatever this client's store is.
        try:
            source = self.client.get_model_version_download_uri(name, mv.version)
            local = mlflow.artifacts.download_artifacts(artifact_uri=source, tracking_uri=self.uri)
        except MlflowException as e:
            raise PredictError(f"models:/{name}/{mv.version} ({self.alias}) in {self.uri}: its files cannot be read "
                               f"({str(e).splitlines()[0][:300]})") from None
        sv = serving._build_from_dir(Path(local) / serving.DATA_DIR)
        if sv.pattern.name != pattern:
            raise PredictError(f"{name} version {mv.version} holds a {sv.pattern.name} model, not {pattern}")
        run_id = mv.run_id or mv.tags.get("run_id")
        alignment = None
        if run_id:
            try:
                alignment = self.client.get_run(run_id).data.params.get("window.alignment")
            except MlflowException:
                alignment = None
        return LoadedModel(pattern, sv, name, str(mv.version), self.alias, run_id, alignment)

    def registered(self) -> list[str]:
        """``libeamsnet-missing-2-4 (champion v3, champion-simulated v3)`` for every registered model."""
        from . import registry

        out = []
        for rm in self.client.search_registered_models(max_results=1000):
            if not rm.name.startswith(registry.PREFIX):
                continue
            aliases = dict(getattr(rm, "aliases", {}) or {})
            shown = ", ".join(f"{a} v{v}" for a, v in sorted(aliases.items())) or "no aliases"
            out.append(f"{rm.name} ({shown})")
        return sorted(out)

    def missing_error(self, patterns: list[str]) -> PredictError:
        from . import registry

        have = self.registered()
        names = ", ".join(registry.model_name(p) for p in patterns)
        listing = "; ".join(have) if have else "nothing"
        return PredictError(
            f"no '{self.alias}' model for pattern(s) {', '.join(patterns)} ({names}) in {self.uri}; registered: "
            f"{listing}. Train + promote those patterns (add them to params.yaml patterns, dvc repro), pick "
            f"another alias (--alias), or fall back to the MMSE baseline for them (--fallback mmse)")


class StaticModels:
    """A fixed mapping pattern -> LiBeamsNetServing (or LiBeamsNet + tilt) instead of the registry,
    e.g. freshly trained models; version labels are ``local``."""

    def __init__(self, models: Mapping[str, object], tilt_deg: float = 20.0, label: str = "local"):
        from .model import LiBeamsNet
        from .serving import serving_from_model

        self.uri, self.alias = label, label
        self._m = {}
        for p, m in models.items():
            sv = serving_from_model(m, tilt_deg) if isinstance(m, LiBeamsNet) else m
            self._m[get_pattern(p).name] = LoadedModel(get_pattern(p).name, sv, label, "0", label)

    def get(self, pattern: str) -> LoadedModel | None:
        return self._m.get(pattern)

    def missing_error(self, patterns: list[str]) -> PredictError:
        return PredictError(f"no model for pattern(s) {', '.join(patterns)}; given: {sorted(self._m) or 'none'}")


# ------------------------------------------------------------------------------------------ prior
def load_prior(path: str | os.PathLike):
    """The MMSE prior: a JSON ``{"mean": [3], "cov": [[3 x 3]], "n": int}`` (``save_prior``) or a
    windows ``.npz`` with ``v`` (N, 3) (data/windows/train.npz: mean / covariance of the training
    split's reference velocity, as the evaluation's MMSE)."""
    from .baselines import GaussianPrior, fit_gaussian_prior
    from .io import load_npz

    path = Path(path)
    if not path.is_file():
        raise PredictError(f"{path}: no MMSE prior there (--fallback mmse needs one: the training windows "
                           f"{DEFAULT_PRIOR} of the pipeline, or a JSON written by libeamsnet.predict.save_prior; "
                           "give it with --prior)")
    if path.suffix.lower() == ".json":
        try:
            d = json.loads(path.read_text())
            mean, cov = np.asarray(d["mean"], np.float64), np.asarray(d["cov"], np.float64)
        except (ValueError, KeyError, TypeError) as e:
            raise DataError(path, "file", f"not a prior JSON with mean (3) and cov (3 x 3): {e}") from None
        if mean.shape != (3,) or cov.shape != (3, 3) or not (np.isfinite(mean).all() and np.isfinite(cov).all()):
            raise DataError(path, "mean/cov", f"expected finite mean (3,) and cov (3, 3), got {mean.shape}, {cov.shape}")
        return GaussianPrior(mean=mean, cov=cov, n=int(d.get("n", 0)))
    return fit_gaussian_prior(load_npz(path, {"v": 2})["v"])


def save_prior(path: str | os.PathLike, prior) -> None:
    from .io import write_json

    write_json(path, {"mean": [float(x) for x in prior.mean], "cov": [[float(x) for x in r] for r in prior.cov],
                      "n": int(prior.n)})


# ------------------------------------------------------------------------------------ prediction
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
        return {"sample": np.arange(len(self.time)), "time": self.time, "n_beams": self.n_beams,
                "pattern": self.pattern, "path": self.path, "vx": self.velocity[:, 0], "vy": self.velocity[:, 1],
                "vz": self.velocity[:, 2], "speed": self.speed,
                **{f"beam_{i + 1}": self.beams[:, i] for i in range(4)},
                "model_version": self.model_version, "model_uri": self.model_uri, "flag": self.flag}

    def to_frame(self):
        import pandas as pd

        return pd.DataFrame(self.columns())

    def counts(self) -> dict[str, dict[str, int]]:
        paths = {p: int((self.path == p).sum()) for p in PATHS}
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
        from .io import atomic_path

        path = Path(path)
        if path.suffix.lower() == ".npz":
            cols = {k: np.asarray(v) for k, v in self.columns().items()}
            cols.update(alignment=np.array(self.alignment), tilt_deg=np.array(self.tilt_deg),
                        models=np.array(json.dumps(self.models)))
            with atomic_path(path, suffix=".npz") as tmp:  # not io.save_npz: a column is named "path"
                with open(tmp, "wb") as f:
                    np.savez(f, **cols)
        elif path.suffix.lower() == ".csv":
            with atomic_path(path, suffix=".csv") as tmp:
                self.to_frame().to_csv(tmp, index=False, float_format="%.9g", na_rep="nan")
        else:
            raise DataError(path, "file", "output must be .csv or .npz")
        return path


def pattern_label(present: np.ndarray) -> str:
    missing = [str(i + 1) for i in range(4) if not present[i]]
    return "missing-" + ("-".join(missing) if missing else "none")


def imu_windows(rec: Recording, rows: np.ndarray, starts: np.ndarray, length: int) -> tuple[np.ndarray, np.ndarray]:
    """(acc, gyro), each (K, 3, length) float32, of the DVL samples ``rows`` (window start indices
    ``starts`` from ``window_starts``): the layout the model takes."""
    idx = starts[rows][:, None] + np.arange(length)
    acc, gyro = (np.empty((len(rows), 3, length), np.float32) for _ in range(2))
    for c in range(6):
        (acc if c < 3 else gyro)[:, c % 3] = rec.imu[:, c][idx]
    return acc, gyro


def predict_recording(rec: Recording, *, models=None, tracking_uri: str | None = None, alias: str = "champion",
                      fallback: str = "error", prior=None, synth_cfg: SynthesizeConfig | None = None,
                      window_cfg: WindowConfig | None = None, use_error_model: bool = True,
                      batch_size: int = 4096) -> Prediction:
    """Velocity of every DVL sample of ``rec`` (see the module docstring for the paths and flags).

    ``models``: a ``ChampionModels`` / ``StaticModels`` (default: ``ChampionModels(tracking_uri,
    alias)``, opened only if some sample needs a model). ``fallback``: ``error`` (a needed pattern
    without a model raises PredictError) or ``mmse``. ``prior``: for the MMSE fallback, a
    ``GaussianPrior`` or a path for ``load_prior`` (default ``data/windows/train.npz`` of the
    repository). ``synth_cfg``: the beam geometry (``tilt_deg``) and, for the MMSE, the error model
    (``use_error_model`` as ``evaluate.mmse_error_model``). ``window_cfg``: alignment and length."""
    from .evaluation import predict_missing

    if fallback not in FALLBACKS:
        raise PredictError(f"fallback must be one of {list(FALLBACKS)}, got {fallback!r}")
    synth_cfg = synth_cfg or SynthesizeConfig()
    window_cfg = window_cfg or WindowConfig()
    window_cfg.check()
    rec.validate(window_cfg.rate_hz, window_cfg.max_jitter)
    H = beam_matrix(synth_cfg.tilt_deg)
    n = len(rec.beams)
    beams = rec.beams
    present = ~np.isnan(beams)
    n_beams = present.sum(axis=1)
    in_range = np.isfinite(beams) & (np.abs(beams) <= MAX_BEAM_MPS)
    bad_beam = (present & ~in_range).any(axis=1)

    velocity = np.full((n, 3), np.nan)
    used = np.full((n, 4), np.nan)
    path = np.full(n, "none", dtype="<U5")
    flag = np.full(n, "", dtype="<U21")
    version = np.full(n, "", dtype="<U16")
    uri = np.full(n, "", dtype="<U128")
    label = np.array([pattern_label(p) for p in present], dtype="<U16")
    notes: list[str] = []

    flag[n_beams == 0] = "no_beams"
    flag[bad_beam] = "beam_out_of_range"
    ok = (n_beams > 0) & ~bad_beam

    # ---- 3 or 4 beams: least squares on the present beams
    for key in np.unique(label[ok & (n_beams >= 3)]):
        rows = np.flatnonzero(ok & (label == key))
        idx = np.flatnonzero(present[rows[0]])
        velocity[rows] = least_squares(H[idx], beams[np.ix_(rows, idx)])
        used[np.ix_(rows, idx)] = beams[np.ix_(rows, idx)]
        path[rows] = "ls4" if len(idx) == 4 else "ls3"

    # ---- 1 or 2 beams: the pattern's model (or the MMSE fallback)
    need = ok & (n_beams <= 2)
    needed = sorted(set(label[need]), key=PATTERN_NAMES.index)  # the registry's order
    loaded: dict[str, LoadedModel | None] = {}
    if needed:
        if models is None:
            models = ChampionModels(tracking_uri, alias)
        loaded = {p: models.get(p) for p in needed}
        absent = [p for p in needed if loaded[p] is None]
        if absent and fallback == "error":
            raise models.missing_error(absent)
        for p, lm in loaded.items():
            if lm is None:
                continue
            if abs(lm.serving.tilt_deg - synth_cfg.tilt_deg) > 1e-9:
                raise PredictError(f"{lm.uri} was trained with beam tilt {lm.serving.tilt_deg} deg, the recording's "
                                   f"geometry is {synth_cfg.tilt_deg} deg (synthesize.tilt_deg)")
            if lm.serving.window != window_cfg.length:
                raise PredictError(f"{lm.uri} takes {lm.serving.window}-sample IMU windows, window.length is "
                                   f"{window_cfg.length}")
            if lm.alignment and lm.alignment != window_cfg.alignment:
                notes.append(f"warning: {lm.uri} was trained with window.alignment={lm.alignment}, "
                             f"predicting with {window_cfg.alignment}")
        starts, valid = window_starts(rec.imu_time, rec.dvl_time, window_cfg)
        mmse_rows: list[np.ndarray] = []
        for p in needed:
            pat = get_pattern(p)
            rows = np.flatnonzero(need & (label == p))
            lm = loaded[p]
            if lm is None:  # fallback == mmse
                flag[rows] = "no_champion"
                mmse_rows.append(rows)
                continue
            win_ok = valid[rows]
            flag[rows[~win_ok]] = "imu_window_incomplete"
            good = rows[win_ok]
            acc, gyro = imu_windows(rec, good, starts, window_cfg.length)
            finite = np.isfinite(acc).all(axis=(1, 2)) & np.isfinite(gyro).all(axis=(1, 2))
            flag[good[~finite]] = "imu_nan"
            if fallback == "mmse":
                mmse_rows.append(np.concatenate([rows[~win_ok], good[~finite]]))
            good = good[finite]
            if len(good):
                avail, miss = pat.available_idx, pat.missing_idx
                pred = predict_missing(lm.serving.model, acc[finite], gyro[finite],
                                       beams[np.ix_(good, avail)].astype(np.float32), batch_size)
                full = beams[good].copy()
                full[:, miss] = pred
                velocity[good] = least_squares(H, full)
                used[good] = full
                path[good] = "model"
                version[good], uri[good] = lm.version, lm.uri
        if mmse_rows and len(np.concatenate(mmse_rows)):
            from .baselines import GaussianPrior, mmse_from_config

            if not isinstance(prior, GaussianPrior):
                if prior is None:
                    from .tracking import repo_root

                    prior = repo_root() / DEFAULT_PRIOR
                prior = load_prior(prior)
            for rows in mmse_rows:
                for p in np.unique(label[rows]):
                    r = rows[label[rows] == p]
                    idx = get_pattern(p).available_idx
                    est = mmse_from_config(prior, synth_cfg, idx, use_error_model=use_error_model)
                    velocity[r] = est.predict(beams[np.ix_(r, idx)])
                    used[np.ix_(r, idx)] = beams[np.ix_(r, idx)]
                    path[r] = "mmse"
    info = {p: {"registered_model": lm.name, "version": lm.version, "uri": lm.uri, "alias": lm.alias,
                "run_id": lm.run_id} for p, lm in loaded.items() if lm is not None}
    return Prediction(time=rec.dvl_time.copy(), n_beams=n_beams.astype(np.int64), pattern=label, path=path,
                      velocity=velocity, beams=used, model_version=version, model_uri=uri, flag=flag,
                      alignment=window_cfg.alignment, tilt_deg=float(synth_cfg.tilt_deg), models=info, notes=notes)


def predict_file(input_path, out_path=None, dvl_path=None, **kwargs) -> Prediction:
    """``read_recording`` + ``predict_recording`` (+ ``Prediction.save`` when ``out_path``)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=UserWarning, module="mlflow")
        pred = predict_recording(read_recording(input_path, dvl_path), **kwargs)
    if out_path is not None:
        pred.save(out_path)
    return pred
