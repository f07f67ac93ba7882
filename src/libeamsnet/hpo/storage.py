"""Optuna studies: storages, workers and the trials of dead workers; sampler and pruner.

* ``storage_location`` / ``check_storage`` / ``open_storage``: ``""`` = Optuna's ``JournalStorage`` on
  ``<repo>/optuna/journal.log`` (``JournalFileBackend``: several processes on one host),
  ``journal:PATH``, or an RDB URL (``sqlite:///``, ``postgresql://``, ``mysql://``) opened with a trial
  heartbeat, so that the trials of a worker that died are failed by the others.
* ``Worker``: who runs a trial (host, pid, boot id, process start time), stored as the trial's user
  attribute ``worker``; ``fail_dead_local_trials`` fails the RUNNING trials of dead workers on this
  host (also for the journal storage, which has no heartbeat).
* ``make_sampler``: TPE reseeded per trial from (seed, trial number); ``make_pruner``.

Optuna is imported inside the functions.
"""

from __future__ import annotations

import dataclasses
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import LibeamsnetError
from ..uris import redact, scheme
from .config import OptunaConfig

DEFAULT_JOURNAL = "optuna/journal.log"
RDB_SCHEMES = ("sqlite", "postgresql", "mysql")


class HPOError(LibeamsnetError):
    """A study cannot start or continue (unreachable storage, a study of another objective ...)."""


class TrialFailed(LibeamsnetError):
    """An expected failure of one trial (diverged, undefined metric): the trial is FAIL, the study goes on."""


# ---------------------------------------------------------------------------------------- workers
def _boot_id() -> str:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return ""


def _start_ticks(pid: int) -> int | None:
    """Process start time (clock ticks since boot) from /proc: tells a reused pid from the original."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    try:
        return int(stat.rsplit(")", 1)[1].split()[19])
    except (IndexError, ValueError):
        return None


@dataclass(frozen=True)
class Worker:
    host: str
    pid: int
    boot: str = ""
    start: int | None = None

    @classmethod
    def current(cls) -> Worker:
        return cls(socket.gethostname(), os.getpid(), _boot_id(), _start_ticks(os.getpid()))

    @property
    def label(self) -> str:
        return f"{self.host}:{self.pid}"

    def as_attr(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def is_dead_local(self, me: Worker) -> bool:
        """True only when this worker ran on ``me``'s machine (same host and boot) and its process is gone."""
        if self.host != me.host or not self.boot or self.boot != me.boot:
            return False
        if self.pid == me.pid and self.start == me.start:
            return False
        start = _start_ticks(self.pid)
        return start is None or (self.start is not None and start != self.start)


def worker_of(trial) -> Worker | None:
    w = trial.user_attrs.get("worker")
    if not isinstance(w, dict):
        return None
    try:
        return Worker(str(w["host"]), int(w["pid"]), str(w.get("boot") or ""), w.get("start"))
    except (KeyError, TypeError, ValueError):
        return None


# ---------------------------------------------------------------------------------------- storage
def storage_location(storage: str, root: str | os.PathLike) -> tuple[str, str]:
    """("journal", absolute file) or ("rdb", URL) of ``optuna.storage`` / ``--storage``."""
    s = storage.strip()
    if not s or s.startswith("journal:"):
        path = Path(s.split(":", 1)[1].strip() if s else DEFAULT_JOURNAL).expanduser()
        return "journal", str(path if path.is_absolute() else (Path(root) / path).resolve())
    if scheme(s) in RDB_SCHEMES:
        return "rdb", s
    raise HPOError(f"storage {redact(s)!r}: expected journal:PATH or a sqlite:///, postgresql://, mysql:// URL")


def check_storage(storage: str, root: str | os.PathLike, timeout_s: float = 5.0) -> str:
    """Fail fast (one HPOError naming the storage) if it cannot be used; returns its display form."""
    kind, where = storage_location(storage, root)
    if kind == "journal":
        folder = Path(where).parent
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise HPOError(f"optuna storage journal:{where}: cannot create {folder} ({e})") from None
        if not os.access(folder, os.W_OK) or (Path(where).exists() and not os.access(where, os.W_OK)):
            raise HPOError(f"optuna storage journal:{where}: not writable")
        return f"journal:{where}"
    from ..mlops.store import database_unreachable

    problem = database_unreachable(where, timeout_s)
    if problem:
        raise HPOError(
            f"optuna storage {redact(where)} is not reachable ({problem}); "
            "start the database or pass another --storage (empty: the journal file "
            f"{DEFAULT_JOURNAL})"
        )
    return redact(where)


def open_storage(storage: str, root: str | os.PathLike, heartbeat_s: int = 30, on_stale=None):
    """The Optuna storage object (after ``check_storage``)."""
    import optuna
    from optuna.storages.journal import JournalFileBackend

    kind, where = storage_location(storage, root)
    if kind == "journal":
        return optuna.storages.JournalStorage(JournalFileBackend(where))
    engine_kwargs: dict[str, Any] = {"pool_pre_ping": True}
    if scheme(where) in ("postgresql", "mysql"):
        engine_kwargs["connect_args"] = {"connect_timeout": 10}
    import warnings

    for attempt in range(5):
        try:
            with warnings.catch_warnings():  # heartbeat_interval is "experimental" since Optuna 2.9
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                return optuna.storages.RDBStorage(
                    where,
                    engine_kwargs=engine_kwargs,
                    heartbeat_interval=heartbeat_s,
                    grace_period=2 * heartbeat_s,
                    heartbeat_stale_trial_callback=on_stale,
                )
        except Exception as e:  # noqa: BLE001 - workers starting at once on an empty database race to
            import sqlalchemy.exc  # create Optuna's tables; the loser finds them on the next try

            if attempt == 4 or not isinstance(e, sqlalchemy.exc.SQLAlchemyError):
                raise HPOError(
                    f"optuna storage {redact(where)}: {type(e).__name__}: {(str(e).splitlines() or [''])[0][:300]}"
                ) from e
            time.sleep(0.5 + attempt)


# --------------------------------------------------------------------------------- sampler, pruner
def make_sampler(cfg: OptunaConfig):
    """TPE whose random state is derived from (seed, trial number) for each trial."""
    import optuna

    class TrialSeededTPE(optuna.samplers.BaseSampler):
        def __init__(self, seed: int, n_startup_trials: int):
            self.seed, self.n_startup_trials = seed, n_startup_trials
            self._by_trial: dict[int, optuna.samplers.TPESampler] = {}

        def _for(self, trial):
            s = self._by_trial.get(trial.number)
            if s is None:
                seed = (self.seed * 1_000_003 + trial.number) % (2**32)
                s = self._by_trial[trial.number] = optuna.samplers.TPESampler(
                    seed=seed, n_startup_trials=self.n_startup_trials, constant_liar=True
                )
            return s

        def infer_relative_search_space(self, study, trial):
            return self._for(trial).infer_relative_search_space(study, trial)

        def sample_relative(self, study, trial, search_space):
            return self._for(trial).sample_relative(study, trial, search_space)

        def sample_independent(self, study, trial, param_name, param_distribution):
            return self._for(trial).sample_independent(study, trial, param_name, param_distribution)

        def before_trial(self, study, trial):
            self._for(trial).before_trial(study, trial)

        def after_trial(self, study, trial, state, values):
            s = self._by_trial.pop(trial.number, None)
            if s is not None:
                s.after_trial(study, trial, state, values)

        def reseed_rng(self) -> None:  # the per-trial seeds are the point; nothing to reseed
            pass

    return TrialSeededTPE(cfg.sampler_seed, cfg.tpe_startup_trials)


def make_pruner(cfg: OptunaConfig):
    import optuna

    if cfg.pruner == "median":
        return optuna.pruners.MedianPruner(
            n_startup_trials=cfg.n_startup_trials, n_warmup_steps=cfg.n_warmup_steps, interval_steps=cfg.interval_steps
        )
    if cfg.pruner == "hyperband":
        return optuna.pruners.HyperbandPruner(
            min_resource=cfg.hyperband_min_resource,
            max_resource=cfg.epochs,
            reduction_factor=cfg.hyperband_reduction_factor,
        )
    return optuna.pruners.NopPruner()


def fail_dead_local_trials(study, me: Worker, tracking=None) -> list[int]:
    """Fail the RUNNING trials whose worker ran on this machine and is gone (killed, crashed)."""
    from optuna.trial import TrialState

    failed = []
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        w = worker_of(t)
        if w is None or not w.is_dead_local(me):
            continue
        study.tell(t.number, state=TrialState.FAIL, skip_if_finished=True)
        failed.append(t.number)
        print(f"optuna: trial {t.number} of {study.study_name} failed: its worker {w.label} is gone")
    return failed
