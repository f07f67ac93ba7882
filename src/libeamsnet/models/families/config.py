"""params.yaml section ``families``: which model families compete with the network, and their params."""

from __future__ import annotations

from dataclasses import dataclass, field

from ...config import require


@dataclass
class FamiliesConfig:
    names: list[str] = field(default_factory=lambda: ["gbt", "ridge"])  # [] = the network alone
    seed: int = 0  # the families' fits (LightGBM's bagging); the network has train.seed
    min_gain: float = 0.05  # another family displaces the network only if >= this much better on validation
    gbt: dict = field(default_factory=dict)  # keys of families.gbt.DEFAULTS over its defaults
    ridge: dict = field(default_factory=dict)  # alphas, features

    def check(self) -> None:
        from . import FAMILIES

        require(0.0 <= self.min_gain < 1.0, "min_gain", f"must be a fraction in [0, 1), got {self.min_gain}")
        unknown = [n for n in self.names if n not in FAMILIES]
        require(not unknown, "names", f"unknown families {unknown}; choose from {sorted(FAMILIES)}")
        require(len(set(self.names)) == len(self.names), "names", f"names a family twice: {self.names}")
        for name, fam in FAMILIES.items():
            extra = sorted(set(self.params(name)) - set(fam.PARAM_KEYS))
            require(not extra, f"{name}.{extra[0]}" if extra else name, f"unknown key (known: {list(fam.PARAM_KEYS)})")

    def params(self, name: str) -> dict:
        return dict(getattr(self, name, None) or {})
