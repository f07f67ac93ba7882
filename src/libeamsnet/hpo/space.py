"""How a trial's sample becomes model/train configs, and the best-parameters file.

The best-parameters file (``optuna/best-<pattern>.yaml``) is a flat mapping of dotted params.yaml keys,
so ``libeamsnet tune --apply`` turns it into ``dvc exp run -S`` flags. DVC's ``-S`` only overrides a key
that params.yaml has: every tuned key is a recipe key, which params.yaml lists (``null``: the recipe's value).
"""

from __future__ import annotations

import dataclasses
import shlex
from pathlib import Path
from typing import Any

import yaml

from ..config import SECTIONS, section_class
from ..errors import DataError, config_section
from ..io import write_text
from .config import SearchSpace


def suggest(trial, space: SearchSpace) -> dict[str, Any]:
    """Sample one point; returns {dotted params.yaml key: value} (only the tuned keys).

    Optuna parameter names are the dotted keys too (``model.hidden.0`` for the first hidden layer),
    so the study's plots and the dashboard name params.yaml keys."""
    out: dict[str, Any] = {}
    for key, r in (
        ("train.lr", space.lr),
        ("train.weight_decay", space.weight_decay),
        ("model.dropout", space.dropout),
    ):
        if r is not None:
            out[key] = float(trial.suggest_float(key, r.low, r.high, log=r.log))
    for key, choices in (
        ("train.batch_size", space.batch_size),
        ("model.conv_filters", space.conv_filters),
        ("train.optimizer", space.optimizer),
        ("model.normalize", space.normalize),
        ("model.stats", space.stats),
        ("model.skip", space.skip),
        ("model.pool", space.pool),
        ("train.scheduler", space.scheduler),
        ("model.norm", space.norm),
        ("model.stats_clip", space.stats_clip),
        ("model.stats_log", space.stats_log),
    ):
        if choices is not None:
            out[key] = trial.suggest_categorical(key, list(choices))
    if space.hidden is not None:
        out["model.hidden"] = [
            int(trial.suggest_categorical(f"model.hidden.{i}", list(c))) for i, c in enumerate(space.hidden)
        ]
    return consistent(out)


def consistent(sample: dict[str, Any]) -> dict[str, Any]:
    """The values a sample implies (in place): a trial and its best-parameters file train the same."""
    if sample.get("model.stats") is False:  # nothing to clip or log without the statistics branch (even
        sample.update({"model.stats_clip": 0.0, "model.stats_log": False})  # where params.yaml sets them)
    if sample.get("model.skip") is False:  # the ridge start initialises the skip path and the refit refits it:
        sample.update({"train.skip_init": "default", "train.refit_skip": False})  # neither without it
    return sample


def apply_sample(sample: dict[str, Any], model_cfg, train_cfg, **train_fixed):
    """(model_cfg, train_cfg) with the sampled values (``dataclasses.replace``) and ``train_fixed``
    (epochs cap, progress bar ...) applied to the train config; both are checked."""
    by_section: dict[str, dict[str, Any]] = {"model": {}, "train": {}}
    for key, value in sample.items():
        section, name = key.split(".", 1)
        by_section[section][name] = value
    m = dataclasses.replace(model_cfg, **by_section["model"])
    t = dataclasses.replace(train_cfg, **{**by_section["train"], **train_fixed})
    for cfg, section in ((m, "model"), (t, "train")):
        with config_section(f"[{section}] (trial sample)"):
            cfg.check()
    return m, t


def sample_from_params(params: dict[str, Any]) -> dict[str, Any]:
    """Optuna's ``trial.params`` (``model.hidden.0`` ...) -> dotted params.yaml keys (``model.hidden``),
    with the values the sample implies (``consistent``), as the trial trained."""
    out: dict[str, Any] = {}
    hidden: dict[int, int] = {}
    for key, value in params.items():
        if key.startswith("model.hidden."):
            hidden[int(key.rsplit(".", 1)[1])] = int(value)
        else:
            out[key] = value
    if hidden:
        out["model.hidden"] = [hidden[i] for i in sorted(hidden)]
    return consistent(out)


# ---------------------------------------------------------------------------------- best params
def format_value(value: Any) -> str:
    """One value as YAML flow text that both ``--set`` (PyYAML) and ``dvc exp run -S`` parse back to
    the same value: floats always carry a '.' (PyYAML reads ``1e-05`` as a string), lists as ``[a, b]``."""
    text = yaml.safe_dump(value, default_flow_style=True, width=1_000_000).strip()
    return text.removesuffix("...").strip()


def best_params_text(values: dict[str, Any], header: list[str]) -> str:
    lines = [f"# {h}" if h else "#" for h in header]
    lines += [f"{k}: {format_value(v)}" for k, v in values.items()]
    return "\n".join(lines) + "\n"


def write_best_params(path: str | Path, values: dict[str, Any], header: list[str]) -> Path:
    """Write the flat {dotted key: value} mapping atomically; returns the path."""
    path = Path(path)
    write_text(path, best_params_text(values, header))
    return path


def read_best_params(path: str | Path) -> dict[str, Any]:
    """A best-parameters file -> {dotted key: value}; DataError if missing or malformed."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "file", "does not exist (run a study first: libeamsnet tune --pattern ...)")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise DataError(path, "file", f"is not valid YAML: {e}") from e
    except UnicodeDecodeError as e:
        raise DataError(path, "file", f"is not UTF-8 text ({e.reason} at byte {e.start})") from None
    if not isinstance(data, dict) or not data:
        raise DataError(path, "file", "expected a mapping of dotted params keys, e.g. 'train.lr: 0.003'")
    for k in data:
        if not (isinstance(k, str) and k.count(".") >= 1 and k.split(".", 1)[0] in SECTIONS):
            raise DataError(path, str(k), "expected a dotted params key like train.lr or model.hidden")
        section, name = k.split(".")[:2]
        known = [f.name for f in dataclasses.fields(section_class(section))]
        if name not in known:  # a typo would fail later in dvc exp run, far from this file
            raise DataError(path, k, f"{section} has no key {name!r} (known: {known})")
    return data


def overrides_from(values: dict[str, Any]) -> list[str]:
    """{dotted key: value} -> ["train.lr=0.003", "model.hidden=[512, 256, 64]", ...] (for --set / -S)."""
    return [f"{k}={format_value(v)}" for k, v in values.items()]


def dvc_flags(values: dict[str, Any]) -> str:
    """The ``-S`` flags of ``dvc exp run``, shell-quoted (use with ``eval``)."""
    return " ".join(f"-S {shlex.quote(o)}" for o in overrides_from(values))


def set_flags(values: dict[str, Any]) -> str:
    """The ``--set`` flags of a pipelines/ script (train.py ...), shell-quoted (use with ``eval``)."""
    return " ".join(f"--set {shlex.quote(o)}" for o in overrides_from(values))
