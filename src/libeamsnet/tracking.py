"""MLflow experiment tracking for the DVC pipeline (params.yaml section ``tracking``).

One ``dvc repro`` = one *parent* run per pipeline, one *child* run per variant (pattern), although every
stage is its own process:

* ``train@<pattern>`` (``training_run``) computes a deterministic pipeline key = hash(params.yaml
  without ``patterns``/``tracking``) + the data hash of ``data/windows`` (dvc.lock's ``window`` out,
  else a content hash of the files), finds the RUNNING parent run tagged with that key or creates it
  (``Tracker.get_or_create_parent``; safe against racing processes), creates the child run
  (``mlflow.parentRunId`` = the parent, params = flattened params.yaml), hands Lightning an
  ``MLFlowLogger`` attached to that run (per-epoch ``train_loss``/``val_loss``), and writes
  ``models/<pattern>/mlflow_run.json`` (``RunRecord``) - a DVC output, so a cached stage is not logged
  again and ``evaluate@<pattern>`` knows its run.
* ``evaluate@<pattern>`` (``log_evaluation_stage``) logs the metrics (``test_vaf``, ``test_rmse_pct``,
  ``val_r2``, references as ``test_ls4_vaf``, ``test_mmse_rmse``, ``test_imu_ablation_vaf``, ...), the
  evaluation files as artifacts, the model (``libeamsnet.serving``) and registers it as a version of
  ``libeamsnet-<pattern>`` (``libeamsnet.registry``).
* ``promote`` (pipelines/promote.py) moves the ``champion`` aliases and marks the parent FINISHED, so
  the next ``dvc repro`` (even with the same params and data) starts a new parent.

Store: ``tracking.uri`` empty = ``sqlite:///<repo>/mlruns/mlflow.db`` (absolute; artifacts in
``<repo>/mlruns/artifacts``). ``<repo>`` is ``$LIBEAMSNET_MLFLOW_DIR`` if set, else the original
checkout also from a ``dvc exp run --temp/--queue`` copy (``.dvc/tmp/...``) or a git worktree. The
environment variable ``MLFLOW_TRACKING_URI`` overrides ``tracking.uri`` (e.g. ``http://host:5000`` for
an ``mlflow server`` backed by PostgreSQL). ``check_reachable`` fails fast, naming the URI.

SQLite with several writers (two pipelines at once): every write from this module (and from the
Lightning logger it makes) holds an exclusive ``fcntl`` lock on ``<db>.lock`` and is retried with a
bounded backoff on "database is locked".
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import random
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator
from urllib.parse import urlparse

from .config import build, flatten, read_params, require
from .errors import LibeamsnetError

ENV_DIR = "LIBEAMSNET_MLFLOW_DIR"
ENV_URI = "MLFLOW_TRACKING_URI"
RUN_FILE = "mlflow_run.json"
DB_SCHEMES = ("sqlite", "postgresql", "mysql", "mssql")
REMOTE_SCHEMES = ("http", "https", "databricks")
# tags
TAG_KEY = "libeamsnet.pipeline_key"
TAG_ROLE = "libeamsnet.role"  # pipeline | variant | duplicate
TAG_PATTERN = "pattern"
TAG_DATA_SOURCE = "data_source"
TAG_DATA_HASH = "libeamsnet.data_hash"
TAG_PARAMS_HASH = "libeamsnet.params_hash"
TAG_GIT_COMMIT = "libeamsnet.git_commit"
TAG_GIT_DIRTY = "libeamsnet.git_dirty"
PARENT_TAG = "mlflow.parentRunId"
KEY_EXCLUDED = ("patterns", "tracking")  # params sections that do not change what a pipeline computes
METHOD_PREFIX = {"model": "", "ls4": "ls4_", "mmse": "mmse_", "imu_ablation": "imu_ablation_"}
LOCK_WAIT_S = 600.0
PER_EPOCH = ("train_loss", "val_loss", "epoch")  # logged every epoch by Lightning's MLFlowLogger


class TrackingError(LibeamsnetError):
    """The tracking store cannot be used (unreachable server, unwritable folder, lost run)."""


@dataclass
class TrackingConfig:
    enabled: bool = True
    uri: str = ""  # empty: sqlite:///<repo>/mlruns/mlflow.db ; $MLFLOW_TRACKING_URI overrides
    experiment: str = "libeamsnet"

    def check(self) -> None:
        require(bool(self.experiment.strip()), "experiment", "must be a non-empty experiment name")
        if self.uri.strip():
            require(_scheme(self.uri) in DB_SCHEMES + REMOTE_SCHEMES, "uri",
                    f"must be empty (the embedded sqlite store) or a sqlite:///, postgresql://, mysql://, "
                    f"http(s):// URI, got {self.uri!r} (MLflow 3 has no file store: use sqlite:///path.db)")


def load_config(params: str | os.PathLike | dict = "params.yaml", overrides: list[str] | None = None) -> TrackingConfig:
    """The ``tracking`` section (defaults where absent), from a params file or an already read dict."""
    where = f"{params} [tracking]" if not isinstance(params, dict) else "params [tracking]"
    raw = params if isinstance(params, dict) else read_params(params, overrides)
    return build(TrackingConfig, raw.get("tracking"), where)


# ------------------------------------------------------------------------------------- the store
def _scheme(uri: str) -> str:
    return urlparse(uri.strip()).scheme.split("+")[0].lower()


def repo_root(start: str | os.PathLike | None = None) -> Path:
    """The folder holding dvc.yaml, from ``start`` (default: the working directory) upwards."""
    p = Path(start or Path.cwd()).resolve()
    for d in (p, *p.parents):
        if (d / "dvc.yaml").is_file():
            return d
    return p


def _git(root: Path, *args: str) -> str | None:
    try:
        r = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return r.stdout.strip() if r.returncode == 0 else None


def store_root(start: str | os.PathLike | None = None) -> Path:
    """Where ``mlruns/`` lives: $LIBEAMSNET_MLFLOW_DIR, else the original checkout (not a
    ``dvc exp run`` temp copy under .dvc/tmp, not a git worktree), else the repository root."""
    env = os.environ.get(ENV_DIR, "").strip()
    if env:
        return Path(env).expanduser().resolve()
    root = repo_root(start)
    marker = f"{os.sep}.dvc{os.sep}tmp{os.sep}"
    if marker in f"{root}{os.sep}":
        return Path(f"{root}{os.sep}".split(marker)[0])
    common, top = _git(root, "rev-parse", "--git-common-dir"), _git(root, "rev-parse", "--show-toplevel")
    if common and top:
        common_p = Path(common) if Path(common).is_absolute() else (root / common)
        try:
            rel = root.relative_to(Path(top).resolve())
        except ValueError:
            rel = Path()
        original = common_p.resolve().parent / rel
        if (original / "dvc.yaml").is_file() or original == root:
            return original
    return root


def default_uri(start: str | os.PathLike | None = None) -> str:
    """``sqlite:///<absolute repo>/mlruns/mlflow.db``."""
    return f"sqlite:///{store_root(start) / 'mlruns' / 'mlflow.db'}"


def resolve_uri(cfg: TrackingConfig | None = None, start: str | os.PathLike | None = None) -> str:
    """$MLFLOW_TRACKING_URI, else ``tracking.uri``, else the default; relative sqlite paths are made
    absolute against the store root (a stage's working directory must not matter)."""
    cfg = cfg or TrackingConfig()
    env = os.environ.get(ENV_URI, "").strip()
    uri = env or cfg.uri.strip() or default_uri(start)
    if env and _scheme(env) not in DB_SCHEMES + REMOTE_SCHEMES:
        raise TrackingError(f"{ENV_URI}={env!r}: expected a sqlite:///, postgresql://, mysql:// or http(s):// URI "
                            "(MLflow 3 has no file store)")
    if _scheme(uri) == "sqlite":
        path = sqlite_path(uri)
        if path is not None and not path.is_absolute():
            uri = f"sqlite:///{(store_root(start) / path).resolve()}"
    return uri


def sqlite_path(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI (relative as written), None for other URIs."""
    if _scheme(uri) != "sqlite":
        return None
    rest = uri.split(":", 1)[1]
    if not rest.startswith("///"):
        return None  # sqlite:// (in memory) - no file
    path = rest[3:].split("?", 1)[0]
    return Path(path) if path else None


def artifact_location(uri: str, start: str | os.PathLike | None = None) -> str | None:
    """Artifacts of a new experiment: beside the sqlite file; a server decides itself (None)."""
    scheme = _scheme(uri)
    if scheme in REMOTE_SCHEMES:
        return None
    db = sqlite_path(uri)
    folder = db.parent / "artifacts" if db is not None and db.is_absolute() else store_root(start) / "mlruns" / "artifacts"
    return folder.resolve().as_uri()


# ---------------------------------------------------------------------------- locking and retry
_guard = threading.RLock()
_held: dict[str, list] = {}  # lock path -> [fd, depth]


@contextlib.contextmanager
def store_lock(uri: str, wait_s: float = LOCK_WAIT_S) -> Iterator[None]:
    """Exclusive inter-process lock for writes to a sqlite store (``<db>.lock``); re-entrant within
    a process; a no-op for other stores (their servers handle concurrency)."""
    db = sqlite_path(uri)
    if db is None:
        yield
        return
    key = str(db) + ".lock"
    with _guard:
        entry = _held.get(key)
        if entry is None:
            import fcntl

            Path(key).parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(key, os.O_RDWR | os.O_CREAT, 0o644)
            deadline = time.monotonic() + wait_s
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() > deadline:
                        os.close(fd)
                        raise TrackingError(f"{key}: waited {wait_s:.0f} s for another process's write to {uri}") from None
                    time.sleep(0.02 + random.random() * 0.05)
            entry = _held[key] = [fd, 0]
        entry[1] += 1
        try:
            yield
        finally:
            entry[1] -= 1
            if entry[1] == 0:
                import fcntl

                del _held[key]
                fcntl.flock(entry[0], fcntl.LOCK_UN)
                os.close(entry[0])


def is_locked_error(e: BaseException) -> bool:
    msg = str(e).lower()
    return "database is locked" in msg or "database table is locked" in msg or "database schema is locked" in msg


def with_retry(fn: Callable, *args, attempts: int = 10, base_s: float = 0.05, max_s: float = 2.0, **kwargs):
    """``fn(*args, **kwargs)``, retried with jittered exponential backoff on SQLite lock errors
    (sqlite3/SQLAlchemy OperationalError or MlflowException wrapping one); other errors pass through."""
    for i in range(attempts):
        try:
            return fn(*args, **kwargs)
        except Exception as e:  # noqa: BLE001 - filtered just below
            if not is_locked_error(e) or i == attempts - 1:
                raise
            time.sleep(min(max_s, base_s * 2 ** i) * (0.5 + random.random()))


def write(uri: str, fn: Callable, *args, **kwargs):
    """A store write: under ``store_lock`` and ``with_retry``."""
    with store_lock(uri):
        return with_retry(fn, *args, **kwargs)


@contextlib.contextmanager
def _env(**values: str) -> Iterator[None]:
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def database_unreachable(url: str, timeout_s: float = 5.0) -> str | None:
    """None if one SQLAlchemy connection to ``url`` opens (within ``timeout_s`` on PostgreSQL/MySQL),
    else "<ExceptionType>: <first line of its message>". Used for the MLflow and the Optuna stores."""
    import sqlalchemy

    scheme = url.split(":", 1)[0].split("+")[0].lower()
    connect_args = {"connect_timeout": max(1, int(timeout_s))} if scheme in ("postgresql", "mysql") else {}
    try:
        engine = sqlalchemy.create_engine(url, connect_args=connect_args)
        with engine.connect():
            pass
        engine.dispose()
    except Exception as e:  # noqa: BLE001 - any failure means "cannot use it"
        return f"{type(e).__name__}: {(str(e).splitlines() or [type(e).__name__])[0][:300]}"
    return None


def check_reachable(uri: str, timeout_s: float = 5.0) -> None:
    """Raise one TrackingError naming ``uri`` if the store cannot be used - fast (no retries)."""
    scheme = _scheme(uri)
    hint = ("fix tracking.uri / $MLFLOW_TRACKING_URI, or run without tracking: "
            "--set tracking.enabled=false (dvc exp run -S tracking.enabled=false)")
    if scheme in REMOTE_SCHEMES:
        from mlflow import MlflowClient

        with _env(MLFLOW_HTTP_REQUEST_MAX_RETRIES="0", MLFLOW_HTTP_REQUEST_TIMEOUT=str(max(1, int(timeout_s))),
                  MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR="0"):
            try:
                MlflowClient(uri).search_experiments(max_results=1)
            except Exception as e:  # noqa: BLE001 - any failure means "cannot use it"
                reason = str(e).splitlines()[0][:300] if str(e) else type(e).__name__
                raise TrackingError(f"MLflow tracking server {uri} is not reachable ({type(e).__name__}: {reason}); "
                                    f"start it (mlflow server --host 127.0.0.1 --port 5000 ...) or {hint}") from None
        return
    if scheme == "sqlite":
        db = sqlite_path(uri)
        if db is None:
            return
        try:
            db.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise TrackingError(f"tracking store {uri}: cannot create {db.parent} ({e}); {hint}") from None
        if not os.access(db.parent, os.W_OK) or (db.exists() and not os.access(db, os.W_OK)):
            raise TrackingError(f"tracking store {uri}: {db} is not writable; {hint}")
        return
    if scheme in DB_SCHEMES:
        problem = database_unreachable(uri, timeout_s)
        if problem:
            raise TrackingError(f"tracking database {uri} is not reachable ({problem}); {hint}")
        return
    raise TrackingError(f"tracking URI {uri!r}: unsupported scheme {scheme!r}; {hint}")


def ensure_store(uri: str):
    """An MlflowClient whose store exists (the first process creates the sqlite schema, under the lock)."""
    from mlflow import MlflowClient

    def make():  # MlflowClient() opens the store at once: that is where a new schema is created
        client = MlflowClient(uri)
        client.search_experiments(max_results=1)
        client.search_registered_models(max_results=1)
        return client

    return write(uri, make)


# --------------------------------------------------------------------------- keys, hashes, tags
def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def params_hash(params: dict) -> str:
    """Hash of params.yaml without the sections that do not change what a pipeline computes."""
    return _digest({k: v for k, v in params.items() if k not in KEY_EXCLUDED})[:16]


def data_hash(windows_dir: str | os.PathLike = "data/windows", root: str | os.PathLike | None = None) -> str:
    """``dvc:<md5>`` of the ``window`` stage's out in dvc.lock, else ``sha256:<hash>`` of the files."""
    import yaml

    root = Path(root) if root is not None else repo_root()
    wdir = Path(windows_dir)
    abs_w = (wdir if wdir.is_absolute() else Path.cwd() / wdir).resolve()
    lock = root / "dvc.lock"
    if lock.is_file():
        try:
            stages = (yaml.safe_load(lock.read_text()) or {}).get("stages", {})
        except yaml.YAMLError:
            stages = {}
        for out in (stages.get("window") or {}).get("outs", []) or []:
            if (root / out.get("path", "")).resolve() == abs_w:
                h = out.get("md5") or out.get("etag") or out.get("checksum")
                if h:
                    return f"dvc:{h}"
    h = hashlib.sha256()
    files = sorted(p for p in abs_w.rglob("*") if p.is_file()) if abs_w.is_dir() else []
    for p in files:
        h.update(str(p.relative_to(abs_w)).encode() + b"\0")
        with open(p, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    return f"sha256:{h.hexdigest()[:32]}" if files else "none"


def pipeline_key(params: dict, data: str) -> str:
    return hashlib.sha256(f"{params_hash(params)}|{data}".encode()).hexdigest()[:16]


def pipeline_tags(params: dict, data: str, root: str | os.PathLike | None = None) -> dict[str, str]:
    """Tags of a parent run (children copy them): key, git commit, data hash, params hash, source."""
    root = Path(root) if root is not None else repo_root()
    commit = _git(root, "rev-parse", "HEAD")
    dirty = _git(root, "status", "--porcelain", "--untracked-files=no")
    source = str((params.get("download") or {}).get("source", "unknown"))
    tags = {TAG_KEY: pipeline_key(params, data), TAG_DATA_HASH: data, TAG_PARAMS_HASH: params_hash(params),
            TAG_DATA_SOURCE: source, TAG_GIT_COMMIT: commit or "unknown",
            TAG_GIT_DIRTY: "unknown" if dirty is None else str(bool(dirty)).lower()}
    if commit:
        tags["mlflow.source.git.commit"] = commit
    return tags


def evaluation_metrics(result: dict, splits: Iterable[str] = ("train", "val", "test")) -> dict[str, float]:
    """evaluation.py's metrics dict -> flat MLflow metrics: ``test_vaf``, ``val_r2``, ``test_ls4_vaf``,
    ``test_mmse_rmse``, ``test_imu_ablation_vaf``, ``test_missing_beam_rmse``, ...; None / non-finite
    values are left out."""
    out: dict[str, float] = {}
    for split in splits:
        block = result.get(split)
        if not isinstance(block, dict):
            continue
        for method, prefix in METHOD_PREFIX.items():
            for name, value in (block.get(method) or {}).items():
                if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
                    out[f"{split}_{prefix}{name}"] = float(value)
        for method, value in (block.get("missing_beam_rmse") or {}).items():
            if method in METHOD_PREFIX and isinstance(value, (int, float)) and math.isfinite(value):
                out[f"{split}_{METHOD_PREFIX[method]}missing_beam_rmse"] = float(value)
    return out


# ---------------------------------------------------------------------------------- run record
@dataclass
class RunRecord:
    """``models/<pattern>/mlflow_run.json``: which run a trained model belongs to."""

    enabled: bool
    run_id: str | None = None
    parent_run_id: str | None = None
    tracking_uri: str | None = None
    experiment_id: str | None = None
    experiment: str | None = None
    pattern: str | None = None
    pipeline_key: str | None = None
    data_source: str | None = None

    def write(self, path: str | os.PathLike) -> None:
        from .io import write_json

        write_json(path, dataclasses.asdict(self))

    @classmethod
    def read(cls, path: str | os.PathLike) -> "RunRecord":
        from .errors import DataError

        path = Path(path)
        if not path.is_file():
            raise DataError(path, "file", "does not exist (rerun the train stage: dvc repro train@<pattern>)")
        try:
            data = json.loads(path.read_text())
            names = {f.name for f in dataclasses.fields(cls)}
            return cls(**{k: v for k, v in data.items() if k in names})
        except (json.JSONDecodeError, TypeError) as e:
            raise DataError(path, "file", f"is not a run record ({e})") from e


# -------------------------------------------------------------------------------------- tracker
class Tracker:
    """One tracking store + experiment. Writes go through ``self.write`` (lock + retry)."""

    def __init__(self, uri: str, experiment: str = "libeamsnet"):
        self.uri, self.experiment = uri, experiment
        self._client = None
        self._experiment_id: str | None = None

    @classmethod
    def open(cls, cfg: TrackingConfig | None = None, start: str | os.PathLike | None = None,
             uri: str | None = None) -> "Tracker":
        """Resolve the URI, check that it is reachable (fast, before any training) and make sure the
        store and the experiment exist."""
        cfg = cfg or TrackingConfig()
        uri = uri or resolve_uri(cfg, start)
        check_reachable(uri)
        t = cls(uri, cfg.experiment)
        _ = t.experiment_id
        return t

    @property
    def client(self):
        if self._client is None:
            self._client = ensure_store(self.uri)
        return self._client

    def write(self, fn: Callable, *args, **kwargs):
        return write(self.uri, fn, *args, **kwargs)

    @property
    def experiment_id(self) -> str:
        if self._experiment_id is None:
            self._experiment_id = self._ensure_experiment()
        return self._experiment_id

    def _ensure_experiment(self) -> str:
        from mlflow.exceptions import MlflowException

        c = self.client

        def get_or_create() -> str:
            exp = c.get_experiment_by_name(self.experiment)
            if exp is None:
                try:
                    return c.create_experiment(self.experiment, artifact_location=artifact_location(self.uri))
                except MlflowException as e:  # created meanwhile (a server, without our lock)
                    exp = c.get_experiment_by_name(self.experiment)
                    if exp is None:
                        raise TrackingError(f"{self.uri}: cannot create experiment {self.experiment!r}: {e}") from e
            if exp.lifecycle_stage == "deleted":
                raise TrackingError(f"{self.uri}: experiment {self.experiment!r} is deleted; restore it "
                                    f"(mlflow experiments restore --experiment-id {exp.experiment_id}) or "
                                    "set tracking.experiment to another name")
            return exp.experiment_id

        return self.write(get_or_create)

    # ------------------------------------------------------------------------------ runs
    def find_parent(self, key: str):
        flt = f"tags.`{TAG_KEY}` = '{key}' and tags.`{TAG_ROLE}` = 'pipeline' and attributes.status = 'RUNNING'"
        runs = with_retry(self.client.search_runs, [self.experiment_id], flt, max_results=100,
                          order_by=["attributes.start_time ASC"])
        return sorted(runs, key=lambda r: (r.info.start_time, r.info.run_id))

    def get_or_create_parent(self, key: str, tags: dict[str, str] | None = None) -> str:
        """The RUNNING parent run tagged ``libeamsnet.pipeline_key=<key>``, created if absent.

        On sqlite, search + create happen under the store lock (no duplicates). On a server, a racing
        process may create a second parent: the earliest one wins and the later one is marked
        ``libeamsnet.role=duplicate`` and KILLED (not deleted)."""
        tags = {**(tags or {}), TAG_KEY: key, TAG_ROLE: "pipeline"}
        source = tags.get(TAG_DATA_SOURCE, "unknown")

        def find_or_create() -> str:
            found = self.find_parent(key)
            if found:
                return found[0].info.run_id
            run = self.client.create_run(self.experiment_id, tags=tags, run_name=f"pipeline-{source}-{key[:8]}")
            return run.info.run_id

        run_id = self.write(find_or_create)
        if sqlite_path(self.uri) is None:  # create-then-dedupe where there is no shared lock
            found = self.find_parent(key)
            winner = found[0].info.run_id if found else run_id
            if winner != run_id:
                self.write(self.client.set_tag, run_id, TAG_ROLE, "duplicate")
                self.write(self.client.set_terminated, run_id, "KILLED")
                run_id = winner
        return run_id

    def start_child_run(self, pattern: str, parent_id: str, params_flat: dict[str, Any],
                        tags: dict[str, str] | None = None) -> str:
        """A child run of ``parent_id`` for one variant, with the params logged; returns its id."""
        from mlflow.entities import Param

        parent = with_retry(self.client.get_run, parent_id)
        inherited = {k: v for k, v in parent.data.tags.items()
                     if k.startswith("libeamsnet.") and k != TAG_ROLE or k in (TAG_DATA_SOURCE, "mlflow.source.git.commit")}
        run_tags = {**inherited, **(tags or {}), PARENT_TAG: parent_id, TAG_ROLE: "variant", TAG_PATTERN: pattern}
        run = self.write(self.client.create_run, self.experiment_id, tags=run_tags, run_name=pattern)
        run_id = run.info.run_id
        params = [Param(str(k)[:250], str(v)[:6000]) for k, v in {**params_flat, "pattern": pattern}.items()]
        for i in range(0, len(params), 100):
            self.write(self.client.log_batch, run_id, params=params[i:i + 100])
        return run_id

    def finish_run(self, run_id: str, status: str = "FINISHED", only_if_running: bool = False) -> bool:
        if only_if_running and with_retry(self.client.get_run, run_id).info.status != "RUNNING":
            return False
        self.write(self.client.set_terminated, run_id, status)
        return True

    def log_metrics(self, run_id: str, metrics: dict[str, float], step: int = 0) -> None:
        from mlflow.entities import Metric

        ts = int(time.time() * 1000)
        items = [Metric(k, float(v), ts, step) for k, v in metrics.items()]
        for i in range(0, len(items), 500):
            self.write(self.client.log_batch, run_id, metrics=items[i:i + 500])

    def log_artifacts(self, run_id: str, paths: Iterable[str | os.PathLike], artifact_path: str = "evaluation") -> list[str]:
        logged = []
        for p in map(Path, paths):
            if p.is_dir():
                self.write(self.client.log_artifacts, run_id, str(p), artifact_path)
            elif p.is_file():
                self.write(self.client.log_artifact, run_id, str(p), artifact_path)
            else:
                continue
            logged.append(str(p))
        return logged

    @contextlib.contextmanager
    def active_run(self, run_id: str) -> Iterator[None]:
        """The fluent API pointed at this store with ``run_id`` active (ended FINISHED on exit)."""
        import mlflow

        previous = mlflow.get_tracking_uri()
        mlflow.set_tracking_uri(self.uri)
        try:
            with mlflow.start_run(run_id=run_id):
                yield
        finally:
            mlflow.set_tracking_uri(previous)

    def log_evaluation(self, run_id: str, metrics: dict, artifacts: Iterable[str | os.PathLike], model,
                       pattern: str, data_source: str, tilt_deg: float = 20.0, split: str = "test",
                       register: bool = True) -> dict:
        """Log one variant's evaluation into its (child) run: metrics, artifacts, the model (logged
        and registered as a version of ``libeamsnet-<pattern>``); the run ends FINISHED.

        A version already registered from this run (the evaluate stage rerun on the same training
        run) is reused, not logged twice. Returns {run_id, metrics, model_uri, registered_model,
        version, test_vaf}."""
        from . import registry, serving

        flat = evaluation_metrics(metrics)
        vaf = (((metrics.get(split) or {}).get("model") or {}).get("vaf"))
        name = registry.model_name(pattern)
        out = {"run_id": run_id, "metrics": flat, "registered_model": name, "version": None, "model_uri": None,
               f"{split}_vaf": vaf}
        with_retry(self.client.get_run, run_id)  # raises if the run is not in this store
        self.log_metrics(run_id, flat)
        self.log_artifacts(run_id, artifacts)
        self.write(self.client.set_tag, run_id, "libeamsnet.evaluated", "true")
        if register:
            existing = registry.find_version(self.client, name, run_id, data_source=data_source, split=split)
            if existing is not None:
                out["version"], out["model_uri"] = existing.version, existing.source
            else:
                # refuse a name held by another pattern before anything is logged
                self.write(registry.ensure_registered_model, self.client, name, pattern)
                sv = serving.serving_from_model(model, tilt_deg)
                with store_lock(self.uri), self.active_run(run_id):
                    info = with_retry(serving.log_model, sv, run_id=run_id,
                                      metadata={"data_source": data_source, "run_id": run_id})
                    mv = registry.register_version(run_id, info.model_uri, pattern, vaf, data_source, split,
                                                   client=self.client)
                out["version"], out["model_uri"] = mv.version, info.model_uri
        self.finish_run(run_id, "FINISHED")
        return out


# --------------------------------------------------------------------------- Lightning logger
_logger_cls = None


def _retrying_logger_class():
    global _logger_cls
    if _logger_cls is None:
        from lightning.pytorch.loggers import MLFlowLogger

        class RetryingMLFlowLogger(MLFlowLogger):
            """MLFlowLogger whose writes take the store lock and retry on "database is locked".
            ``log_hyperparams`` is a no-op: the flattened params.yaml is already logged on the run
            (Lightning's hparams would collide with those keys)."""

            def log_hyperparams(self, params, *args, **kwargs) -> None:
                return None

            def log_metrics(self, metrics, step=None) -> None:
                write(self._tracking_uri, super().log_metrics, metrics, step)

            def finalize(self, status: str = "success") -> None:
                write(self._tracking_uri, super().finalize, status)

        _logger_cls = RetryingMLFlowLogger
    return _logger_cls


def lightning_logger(record: RunRecord):
    """A Lightning ``MLFlowLogger`` writing into the existing run ``record.run_id`` (per-epoch
    ``train_loss`` / ``val_loss`` from the LightningModule's ``self.log``); False if disabled."""
    if not record.enabled or not record.run_id:
        return False
    return _retrying_logger_class()(experiment_name=record.experiment or "libeamsnet",
                                    tracking_uri=record.tracking_uri, run_id=record.run_id)


# ------------------------------------------------------------------------------- stage helpers
@dataclass
class TrainingRun:
    """What ``training_run`` yields: pass ``logger`` to ``train(..., logger=...)``."""

    record: RunRecord
    logger: Any = False
    tracker: Tracker | None = None

    def log_result(self, result: dict | None) -> None:
        """Numeric scalars of train()'s result dict as metrics of the run (best_val_loss, best_epoch,
        samples_per_s, ...). ``train_loss`` / ``val_loss`` / ``epoch`` are left out: the logger already
        holds their per-epoch history."""
        if self.tracker is None or not result:
            return
        nums = {str(k): float(v) for k, v in flatten(result).items()
                if k not in PER_EPOCH and isinstance(v, (int, float)) and not isinstance(v, bool)
                and math.isfinite(float(v))}
        if nums:
            self.tracker.log_metrics(self.record.run_id, nums)


@contextlib.contextmanager
def training_run(pattern: str, params_path: str | os.PathLike = "params.yaml", overrides: list[str] | None = None,
                 out_dir: str | os.PathLike | None = None, windows_dir: str | os.PathLike = "data/windows",
                 cfg: TrackingConfig | None = None) -> Iterator[TrainingRun]:
    """Around the training of one variant (stage ``train@<pattern>``).

    Before training: checks the store (fast error if a server is down), gets/creates the parent run,
    creates the child run and logs the params. After a successful block: writes
    ``<out_dir>/mlflow_run.json`` (also when tracking is disabled: ``{"enabled": false}``, so that
    the DVC output always exists). On an exception the child run is marked FAILED."""
    params = read_params(params_path, overrides)
    cfg = cfg or load_config(params)
    out_dir = Path(out_dir) if out_dir is not None else Path("models") / pattern
    if not cfg.enabled:
        handle = TrainingRun(RunRecord(enabled=False, pattern=pattern))
        yield handle
        handle.record.write(out_dir / RUN_FILE)
        return
    tracker = Tracker.open(cfg)
    data = data_hash(windows_dir)
    tags = pipeline_tags(params, data)
    key = tags[TAG_KEY]
    parent = tracker.get_or_create_parent(key, tags)
    child = tracker.start_child_run(pattern, parent, flatten(params))
    record = RunRecord(enabled=True, run_id=child, parent_run_id=parent, tracking_uri=tracker.uri,
                       experiment_id=tracker.experiment_id, experiment=tracker.experiment, pattern=pattern,
                       pipeline_key=key, data_source=tags[TAG_DATA_SOURCE])
    handle = TrainingRun(record, lightning_logger(record), tracker)
    print(f"mlflow: run {child} (parent {parent}) in {tracker.uri}")
    try:
        yield handle
    except BaseException as e:
        with contextlib.suppress(Exception):
            tracker.finish_run(child, "KILLED" if isinstance(e, KeyboardInterrupt) else "FAILED")
        raise
    record.write(out_dir / RUN_FILE)


def log_evaluation_stage(record_path: str | os.PathLike, metrics: dict, artifacts: Iterable[str | os.PathLike],
                         model, params_path: str | os.PathLike = "params.yaml",
                         overrides: list[str] | None = None) -> dict | None:
    """For stage ``evaluate@<pattern>``: log into the run named by ``models/<pattern>/mlflow_run.json``.
    Returns log_evaluation's dict, or None when tracking is off (in params.yaml or at training)."""
    params = read_params(params_path, overrides)
    cfg = load_config(params)
    if not cfg.enabled:  # no run record needed when nothing is logged
        print("mlflow: tracking disabled (tracking.enabled: false); nothing logged")
        return None
    record = RunRecord.read(record_path)
    if not record.enabled:
        print(f"mlflow: tracking disabled when the model was trained ({record_path}); nothing logged")
        return None
    tracker = Tracker.open(TrackingConfig(enabled=True, uri=record.tracking_uri or "",
                                          experiment=record.experiment or cfg.experiment),
                           uri=record.tracking_uri or None)
    try:
        with_retry(tracker.client.get_run, record.run_id)
    except Exception as e:  # noqa: BLE001
        raise TrackingError(f"{record_path}: run {record.run_id} is not in {tracker.uri} ({type(e).__name__}); "
                            f"retrain to log a new run (dvc repro -f train@{record.pattern}) or set "
                            "tracking.enabled=false") from None
    if metrics.get("pattern") not in (None, record.pattern):
        from .errors import DataError

        raise DataError(record_path, "pattern", f"the run record is for {record.pattern}, the metrics for "
                                                f"{metrics.get('pattern')} (stale models/ folder? rerun dvc repro)")
    source = str((params.get("download") or {}).get("source", record.data_source or "unknown"))
    tilt = float((params.get("synthesize") or {}).get("tilt_deg", 20.0))
    res = tracker.log_evaluation(record.run_id, metrics, artifacts, model, record.pattern or metrics.get("pattern"),
                                 source, tilt_deg=tilt)
    print(f"mlflow: logged run {record.run_id}; {res['registered_model']} version {res['version']}")
    return res
