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
import time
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
            runs[key] = runner.tracking.start_trial(trial.number, runner.pattern.name, sample, m_cfg, tc,
                                                    runner.worker.label)
            trial.set_user_attr("mlflow_run_id", runs[key])
    out = Path(tempfile.mkdtemp(prefix="trials-", dir=runner.trial_dir))
    callbacks = []
    if runs:
        from ..mlops.publish import epoch_logger

        callbacks.append(epoch_logger(runner.tracking.tracker, runs))
    told: set[int] = set()
    try:
        results = train_patterns([], m_cfg, t_cfg, runner.windows_dir,
                                 TrainOutputs({m["key"]: out / m["key"] for m in members}, out),
                                 callbacks=callbacks, members=members)
        for trial, m in zip(trials, members):
            res, key = results[m["key"]], m["key"]
            outcome = {"state": "FAIL", "result": res, "final": {}, "error": None}
            if "diverged_epoch" in res:
                outcome["error"] = f"training loss became NaN/inf in epoch {res['diverged_epoch']}"
                study.tell(trial, state=TrialState.FAIL)
            else:
                outcome["final"] = val_speed_metrics(load_model(out / key / "model.ckpt", runner.pattern.name), runner.val)
                outcome["state"] = "COMPLETE"
                trial.set_user_attr("best_epoch", res.get("best_epoch"))
                trial.set_user_attr("epochs_run", res.get("epochs_run"))
                study.tell(trial, objective_value(outcome["final"], runner.cfg.objective))
            told.add(trial.number)
            runner._end(runs.get(key), outcome)
    except BaseException as e:  # the whole stack failed: every trial not yet told fails, and so does the study
        for trial, m in zip(trials, members):
            if trial.number not in told:
                study.tell(trial, state=TrialState.FAIL)
                runner._end(runs.get(m["key"]), {"state": "FAIL", "result": {}, "final": {},
                                                 "error": f"{type(e).__name__}: {e}"})
        raise
    finally:
        shutil.rmtree(out, ignore_errors=True)


def optimize_batched(study, runner, n_trials: int, timeout_s: float, batch: int) -> None:
    """The study loop of ``optuna.batch_trials``: ``n_trials`` (0: until ``timeout_s``), ``batch`` at a time."""
    t0, done = time.monotonic(), 0
    while (n_trials == 0 or done < n_trials) and not (timeout_s and time.monotonic() - t0 >= timeout_s):
        k = batch if n_trials == 0 else min(batch, n_trials - done)
        trials = [study.ask() for _ in range(k)]
        samples = [suggest(t, runner.cfg.space) for t in trials]
        groups: dict[str, list[int]] = {}
        for i, s in enumerate(samples):
            key = arch_key(s, runner.train_cfg.optimizer)
            groups.setdefault(key if key is not None else f"alone-{i}", []).append(i)
        for idx in groups.values():
            if len(idx) == 1:
                i = idx[0]
                _tell(study, trials[i], lambda: runner.run(trials[i], samples[i]))
            else:
                run_stacked(runner, study, [trials[i] for i in idx], [samples[i] for i in idx])
        done += k
