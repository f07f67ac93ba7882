"""The training recipes (src/libeamsnet/models/recipes/*.yaml) and their null placeholders in params.yaml."""

from __future__ import annotations

import dataclasses
import shlex
import shutil

import optuna
import pytest
import yaml
from dvc.utils.hydra import apply_overrides

from helpers.paths import REPO
from libeamsnet.cli import command_main
from libeamsnet.cli.common import run
from libeamsnet.errors import ConfigError, DataError
from libeamsnet.hpo import space
from libeamsnet.hpo.config import SearchSpace
from libeamsnet.models import config as mcfg
from libeamsnet.models.config import ModelConfig, TrainConfig, load_model_config, load_recipe, load_train_config

PAPER = {
    "model": {
        "conv_filters": 6,
        "kernel_size": 2,
        "conv_activation": "tanh",
        "hidden": [512, 256, 64],
        "activation": "relu",
        "dropout": 0.2,
        "normalize": False,
        "init": "kaiming_uniform",
        "stats": False,
        "skip": False,
        "fuse_beams": False,
        "pool": 1,
        "norm": "none",
        "stats_clip": 0.0,
        "stats_log": False,
    },
    "train": {
        "epochs": 50,
        "batch_size": 32,
        "lr": 0.01,
        "optimizer": "rmsprop",
        "weight_decay": 0.0,
        "scheduler": "none",
        "warmup_epochs": 0.0,
        "grad_clip": 0.0,
        "patience": 0,
        "skip_init": "default",
        "refit_skip": False,
    },
}
# the default recipe as the Python table models.config.RECIPES["default"] set it on the paper's values
DEFAULT = {
    "model": {
        **PAPER["model"],
        "normalize": True,
        "init": "torch",
        "stats": True,
        "skip": True,
        "fuse_beams": True,
        "pool": 10,
        "activation": "relu",
        "hidden": [256, 128],
        "dropout": 0.0,
    },
    "train": {
        **PAPER["train"],
        "optimizer": "adamw",
        "lr": 1.0e-3,
        "weight_decay": 1.0e-4,
        "batch_size": 64,
        "epochs": 40,
        "scheduler": "cosine",
        "warmup_epochs": 3.0,
        "grad_clip": 1.0,
        "patience": 8,
        "skip_init": "ridge",
        "refit_skip": True,
    },
}


def _params(tmp_path, data: dict):
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _load(path, overrides=None):
    return load_model_config(path, overrides), load_train_config(path, overrides)


def test_the_recipe_files_hold_every_key_paper_is_the_dataclass_defaults_default_the_old_table():
    assert mcfg.recipe_names() == ["default", "paper"]
    assert load_recipe("paper") == PAPER and load_recipe("default") == DEFAULT
    for section, cls in (("model", ModelConfig), ("train", TrainConfig)):
        defaults = dataclasses.asdict(cls())
        assert {k: defaults[k] for k in mcfg.RECIPE_KEYS[section]} == PAPER[section], section
    # every field of ModelConfig is a recipe key but the two set from the windows
    assert set(dataclasses.asdict(ModelConfig())) - set(mcfg.RECIPE_KEYS["model"]) == {"window", "input_gravity"}


def test_null_in_params_is_the_recipes_value_and_a_value_overrides_it(tmp_path):
    for recipe, expected in (("default", DEFAULT), ("paper", PAPER)):
        nulls = {s: dict.fromkeys(keys) for s, keys in mcfg.RECIPE_KEYS.items()}
        with_nulls = _load(_params(tmp_path, {"model": nulls["model"], "train": {**nulls["train"], "recipe": recipe}}))
        assert with_nulls == _load(_params(tmp_path, {"train": {"recipe": recipe}}))
        m, t = with_nulls
        assert {k: getattr(m, k) for k in expected["model"]} == expected["model"] and m.window == 100
        assert {k: getattr(t, k) for k in expected["train"]} == expected["train"]
    m, t = _load(_params(tmp_path, {"train": {"recipe": "default", "lr": 0.005, "epochs": None}, "model": {"pool": 5}}))
    assert (t.lr, t.epochs, m.pool, m.hidden) == (0.005, 40, 5, [256, 128])
    with pytest.raises(ConfigError, match=r"params.yaml \[train\]: seed: expected an integer, got None"):
        load_train_config(_params(tmp_path, {"train": {"seed": None}}))  # a run setting has no recipe value


def test_a_bad_recipe_file_or_params_key_names_the_file_and_the_key(tmp_path, monkeypatch):
    recipes = tmp_path / "recipes"
    shutil.copytree(mcfg.RECIPE_DIR, recipes)
    monkeypatch.setattr(mcfg, "RECIPE_DIR", recipes)
    params = _params(tmp_path, {"train": {"recipe": "default"}})
    good = yaml.safe_load((recipes / "default.yaml").read_text())
    cases = [
        ({**good, "model": {**good["model"], "widths": [8]}}, r"default.yaml \[model\]: widths: unknown key"),
        ({**good, "train": {**good["train"], "lr": None}}, r"default.yaml \[train\]: lr: has no value"),
        (
            {**good, "train": {k: v for k, v in good["train"].items() if k != "patience"}},
            r"\[train\]: patience: has no",
        ),
        ({**good, "train": {**good["train"], "lr": "fast"}}, r"default.yaml \[train\]: lr: expected a number"),
        ({**good, "model": {**good["model"], "norm": "batch"}}, r"default.yaml \[model\]: norm: must be one of"),
        ({"model": good["model"]}, r"default.yaml: file: expected the sections \['model', 'train'\]"),
    ]
    for bad, message in cases:
        (recipes / "default.yaml").write_text(yaml.safe_dump(bad))
        with pytest.raises(ConfigError, match=message):
            _load(params)
    (recipes / "default.yaml").write_text(yaml.safe_dump(good))
    with pytest.raises(ConfigError, match=r"params.yaml \[model\]: widths: unknown key"):
        load_model_config(_params(tmp_path, {"train": {"recipe": "default"}, "model": {"widths": [8]}}))
    with pytest.raises(ConfigError, match=r"params.yaml \[train\]: recipe: must be one of \['default', 'paper'\]"):
        load_train_config(_params(tmp_path, {"train": {"recipe": "fancy"}}))


def test_the_committed_params_file_lists_every_recipe_key_as_null():
    raw = yaml.safe_load((REPO / "params.yaml").read_text())
    for section, keys in mcfg.RECIPE_KEYS.items():
        assert {k: raw[section].get(k, "absent") for k in keys} == dict.fromkeys(keys), section
    assert set(raw["model"]) == set(mcfg.RECIPE_KEYS["model"])  # nothing else: window comes from window.length


def _every_tuned_key_sample() -> dict:
    """A sample with every key ``suggest`` and ``consistent`` can emit (skip false: the ridge keys too)."""
    full = SearchSpace(stats_clip=[0.0, 0.01], stats_log=[True, False], skip=[False], stats=[True])
    sample = space.suggest(optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0)).ask(), full)
    assert {"train.skip_init", "train.refit_skip", "model.stats_clip", "train.lr", "model.hidden"} <= set(sample)
    return sample


def test_tune_apply_flags_are_accepted_by_dvc_and_by_the_loader(tmp_path, capsys):
    """``eval "dvc exp run $(libeamsnet tune --apply best.yaml)"``: DVC's -S only overrides keys that exist
    in params.yaml; this applies the printed flags the way ``dvc exp run`` does (dvc.utils.hydra)."""
    values = {**_every_tuned_key_sample(), "train.weight_decay": 1e-05}
    best = space.write_best_params(tmp_path / "best.yaml", values, ["test"])
    assert run(command_main("tune"), ["--apply", str(best)]) == 0
    words = shlex.split(capsys.readouterr().out)
    assert words[::2] == ["-S"] * len(values)
    params = tmp_path / "params.yaml"
    shutil.copy(REPO / "params.yaml", params)
    apply_overrides(params, words[1::2])  # raises "Key ... is not in struct" for a key params.yaml lacks
    m, t = _load(params)
    for key, value in values.items():
        section, name = key.split(".")
        assert getattr({"model": m, "train": t}[section], name) == value, key
    assert t.recipe == "default" and t.epochs == 40  # the keys not tuned: still the recipe's
    best.write_text("model.hiden: [64]\n")  # a typo: refused here, not later by dvc exp run
    with pytest.raises(DataError, match=r"best.yaml: model.hiden: model has no key 'hiden'"):
        space.read_best_params(best)


def test_dvc_exp_run_can_set_a_recipe_value(tmp_path):
    params = tmp_path / "params.yaml"
    shutil.copy(REPO / "params.yaml", params)
    apply_overrides(params, ["train.epochs=2", "train.warmup_epochs=0"])
    t = load_train_config(params)
    assert (t.epochs, t.warmup_epochs, t.lr) == (2, 0.0, 1.0e-3)
    apply_overrides(params, ["train.epochs=1", "train.warmup_epochs=null"])  # back to the recipe's 3 epochs
    with pytest.raises(ConfigError, match=r"warmup_epochs: must be in \[0, epochs=1\).*-S train.warmup_epochs=0"):
        load_train_config(params)
