"""Model families beside the LiBeamsNet network: plug-ins with one contract (``base``), sharing one
feature module (``features``). ``FAMILIES`` maps a family's name to its module."""

from __future__ import annotations

from pathlib import Path

from ...errors import ConfigError
from . import gbt, ridge
from .base import Fitted, read_meta

FAMILIES = {ridge.NAME: ridge, gbt.NAME: gbt}


def get_family(name: str):
    """The module of family ``name`` (fit, load, space, NAME)."""
    if name not in FAMILIES:
        raise ConfigError("families", name, f"not a model family; choose from {sorted(FAMILIES)}")
    return FAMILIES[name]


def load_fitted(folder: str | Path) -> Fitted:
    """A saved model of any family (its family.json names which)."""
    return get_family(read_meta(folder)["family"]).load(folder)
