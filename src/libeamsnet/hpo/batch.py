"""Batched trials (``optuna.batch_trials: N`` > 1): ask N trials, train those whose architecture agrees
as one stack, tell N results (docs/hpo.md "Batched trials").

Trials agree when their samples differ only in ``train.lr`` and ``train.weight_decay``: the stack gives
each network its own learning rate and weight decay (models/lit_stack.py ``members``; Adam and AdamW,
tested equal to the trials trained alone). A group of one, or one with another optimizer, runs alone as
today. In a stack there is no pruning (the networks share the minibatch stream and stop together,
except by early stopping or divergence); a network whose loss diverges fails its trial only.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import threading
import time
import warnings
from contextlib import contextmanager
from pathlib import Path

from .objective import objective_value, val_speed_metrics
from .space import suggest
from .storage import TrialFailed

STACKABLE = ("train.lr", "train.weight_decay")  # the knobs each network of a stack may have its own of
STACK_OPTIMIZERS = ("adam", "adamw")


def arch_key(sample: dict, optimizer: str) -> str | None:
    """What the trials of one stack share (None: this trial cannot be stacked)."""
    if sample.get("train.optimizer", optimizer) not in STACK_OPTIMIZERS:
        return None
    return json.dumps({k: v for k, v in sample.items() if k not in STACKABLE}, sort_keys=True, default=str)


def _tell(study, trial, run) -> None:
    """study.tell of one trial run alone: its value, PRUNED or FAIL."""
    import optuna
    from optuna.trial import TrialState

    try:
        value = run()
    except optuna.TrialPruned:
        study.tell(trial, state=TrialState.PRUNED)
        return
    except TrialFailed:
        study.tell(trial, state=TrialState.FAIL)
        return
    except BaseException:
        study.tell(trial, state=TrialState.FAIL)
        raise
    study.tell(trial, value)


def run_stacked(runner, study, trials: list, samples: list) -> None:
    """Train the trials as one stack, score each on the validation split, tell each."""
    from optuna.trial import TrialState

    from ..models.checkpoint import load_model
    from ..models.training import TrainOutputs, train_patterns

    m_cfg, t_cfg = runner.configs(samples[0])
    members, runs = [], {}
    for trial, sample in zip(trials, samples):
        runner.ran.append(trial.number)
        trial.set_user_attr("worker", runner.worker.as_attr())
        trial.set_user_attr("batched", len(trials))
        _, tc = runner.configs(sample)
        key = f"trial-{trial.number}"
        members.append({"key": key, "pattern": runner.pattern.name, "lr": tc.lr, "weight_decay": tc.weight_decay})
        if runner.tracking is not None:
            runs[key] = runner.tracking.start_trial(
                trial.number, runner.pattern.name, sample, m_cfg, tc, runner.worker.label
            )
            trial.set_user_attr("mlflow_run_id", runs[key])
    out = Path(tempfile.mkdtemp(prefix="trials-", dir=runner.trial_dir))
    callbacks = []
    if runs:
        from ..mlops.publish import epoch_logger

        callbacks.append(epoch_logger(runner.tracking.tracker, runs))
    told: set[int] = set()
    try:
        results = train_patterns(
            [],
            m_cfg,
            t_cfg,
            runner.windows_dir,
            TrainOutputs({m["key"]: out / m["key"] for m in members}, out),
            callbacks=callbacks,
            members=members,
        )
        for trial, m in zip(trials, members):
            res, key = results[m["key"]], m["key"]
            outcome = {"state": "FAIL", "result": res, "final": {}, "error": None}
            if "diverged_epoch" in res:
                outcome["error"] = f"training loss became NaN/inf in epoch {res['diverged_epoch']}"
                study.tell(trial, state=TrialState.FAIL)
            else:
                try:  # one network's undefined score fails its trial only, as a trial run alone
                    outcome["final"] = val_speed_metrics(
                        load_model(out / key / "model.ckpt", runner.pattern.name), runner.val
                    )
                    value = objective_value(outcome["final"], runner.cfg.objective)
                except TrialFailed as e:
                    outcome["error"] = str(e)
                    study.tell(trial, state=TrialState.FAIL)
                else:
                    outcome["state"] = "COMPLETE"
                    trial.set_user_attr("best_epoch", res.get("best_epoch"))
                    trial.set_user_attr("epochs_run", res.get("epochs_run"))
                    study.tell(trial, value)
            told.add(trial.number)
            runner._end(runs.get(key), outcome)
    except BaseException as e:  # the whole stack failed: every trial not yet told fails, and so does the study
        for trial, m in zip(trials, members):
            if trial.number not in told:
                study.tell(trial, state=TrialState.FAIL)
                runner._end(
                    runs.get(m["key"]),
                    {"state": "FAIL", "result": {}, "final": {}, "error": f"{type(e).__name__}: {e}"},
                )
        raise
    finally:
        shutil.rmtree(out, ignore_errors=True)


def optimize_batched(study, runner, n_trials: int, timeout_s: float, batch: int) -> None:
    """The study loop of ``optuna.batch_trials``: ``n_trials`` (0: until ``timeout_s``), ``batch`` at a time."""
    t0, done = time.monotonic(), 0
    while (n_trials == 0 or done < n_trials) and not (timeout_s and time.monotonic() - t0 >= timeout_s):
        k = batch if n_trials == 0 else min(batch, n_trials - done)
        trials = []
        try:
            for trial in _ask(study, k):
                trials.append(trial)
                # owned at once, so a dead worker's trials are found (storage.fail_dead_local_trials)
                trial.set_user_attr("worker", runner.worker.as_attr())
            with heartbeats(study, trials):
                _run_batch(study, runner, trials)
        except BaseException:  # interrupted: no trial of this batch may stay RUNNING
            _fail_untold(study, trials)
            raise
        done += k


def _ask(study, k: int):
    """What study.optimize does before each trial (fail the stale trials of dead workers on RDB storages),
    then ``k`` asks; their heartbeats are ``heartbeats()``'s, so Optuna's warnings that only optimize beats
    (and that fail_stale_trials is "experimental", since 2.9) are silenced."""
    import optuna

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)
    for _ in range(k):
        with warnings.catch_warnings():  # not around the yield: the filters are global
            warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed to be used with Study.optimize")
            trial = study.ask()
        yield trial


def _run_batch(study, runner, trials: list) -> None:
    samples = [suggest(t, runner.cfg.space) for t in trials]
    groups: dict[str, list[int]] = {}
    for i, s in enumerate(samples):
        key = arch_key(s, runner.train_cfg.optimizer)
        groups.setdefault(key if key is not None else f"alone-{i}", []).append(i)
    for idx in groups.values():
        if len(idx) == 1:
            i = idx[0]
            _tell(study, trials[i], lambda: runner.run(trials[i], samples[i]))  # noqa: B023 (called at once)
        else:
            run_stacked(runner, study, [trials[i] for i in idx], [samples[i] for i in idx])


@contextmanager
def heartbeats(study, trials: list):
    """Optuna records a trial's heartbeat only inside ``study.optimize``; the batched loop asks its trials
    itself, so it keeps them alive here (RDB storages with ``heartbeat_s``; nothing on a journal). Without
    it the trials of a worker that died on another host would never be failed. Optuna has no public
    accessor for a study's storage or a trial's id: ``_storage`` / ``_trial_id`` (as its own
    HeartbeatThread uses them)."""
    storage = study._storage
    interval = storage.get_heartbeat_interval() if hasattr(storage, "get_heartbeat_interval") else None
    if not interval:
        yield
        return
    stop = threading.Event()

    def beat() -> None:
        while True:
            for t in trials:
                try:
                    storage.record_heartbeat(t._trial_id)
                except Exception:  # noqa: BLE001 - a missed beat is retried at the next interval
                    pass
            if stop.wait(timeout=interval):
                return

    thread = threading.Thread(target=beat, name="optuna-batch-heartbeat", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


def _fail_untold(study, trials: list) -> None:
    from optuna.trial import TrialState

    for trial in trials:
        try:
            study.tell(trial, state=TrialState.FAIL, skip_if_finished=True)
        except Exception:  # noqa: BLE001 - the original error is the one to raise
            pass
