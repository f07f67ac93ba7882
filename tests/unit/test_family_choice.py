"""Choosing a pattern's learner on validation (evaluation/families) and the families section of params."""

import math

import pytest

from libeamsnet.config import build
from libeamsnet.errors import ConfigError
from libeamsnet.evaluation.families import choose_on_validation
from libeamsnet.models.families.config import FamiliesConfig


def test_the_lowest_validation_rmse_is_chosen_and_the_next_is_the_runner_up():
    c = choose_on_validation({"libeamsnet": 0.30, "gbt": 0.20, "ridge": 0.25}, mmse_val_rmse=0.4)
    assert c.ranking == [("gbt", 0.20), ("ridge", 0.25), ("libeamsnet", 0.30)]
    assert (c.chosen, c.runner_up, c.mmse_better) == ("gbt", "ridge", False)
    assert [c.role(n) for n in ("gbt", "ridge", "libeamsnet")] == ["chosen", "runner-up", "other"]


def test_a_small_gain_does_not_displace_the_network():
    scores = {"libeamsnet": 0.200, "ridge": 0.197, "gbt": 0.40}  # ridge 1.5 % better: within the margin
    c = choose_on_validation(scores, min_gain=0.05)
    assert (c.chosen, c.runner_up) == ("libeamsnet", "ridge")
    c = choose_on_validation({**scores, "ridge": 0.18}, min_gain=0.05)  # 10 % better: it serves
    assert (c.chosen, c.runner_up) == ("ridge", "libeamsnet")
    assert choose_on_validation(scores, min_gain=0.0).chosen == "ridge"


def test_ties_keep_the_given_order_and_a_missing_score_ranks_last():
    c = choose_on_validation({"libeamsnet": 0.2, "gbt": 0.2, "ridge": math.nan})
    assert [n for n, _ in c.ranking] == ["libeamsnet", "gbt", "ridge"]
    assert choose_on_validation({"libeamsnet": math.nan, "gbt": 0.3}).chosen == "gbt"


def test_mmse_better_than_every_learner_is_said():
    assert choose_on_validation({"libeamsnet": 0.5, "gbt": 0.6}, mmse_val_rmse=0.45).mmse_better
    with pytest.raises(ValueError, match="no learner"):
        choose_on_validation({})


def test_the_families_section_is_checked_key_by_key():
    where = "params.yaml [families]"
    assert build(FamiliesConfig, {"names": ["ridge"]}, where).names == ["ridge"]
    with pytest.raises(ConfigError, match="names: unknown families \\['catboost'\\]"):
        build(FamiliesConfig, {"names": ["catboost"]}, where)
    with pytest.raises(ConfigError, match="gbt.num_leafs: unknown key"):
        build(FamiliesConfig, {"gbt": {"num_leafs": 7}}, where)
    with pytest.raises(ConfigError, match="min_gain: must be a fraction"):
        build(FamiliesConfig, {"min_gain": 1.5}, where)
