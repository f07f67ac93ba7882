"""The ten missing-beam patterns: six with two beams missing, four with three missing.

A pattern is named by the beams it lacks (1-based, as in the paper): ``missing-2-4`` has beams 1 and 3,
``missing-1-2-3`` has only beam 4.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from typing import TYPE_CHECKING

from .errors import ConfigError

if TYPE_CHECKING:
    import numpy as np


@dataclass(frozen=True)
class Pattern:
    missing: tuple[int, ...]  # 1-based beam numbers, sorted

    @property
    def name(self) -> str:
        return "missing-" + "-".join(str(b) for b in self.missing)

    @property
    def available(self) -> tuple[int, ...]:
        return tuple(b for b in (1, 2, 3, 4) if b not in self.missing)

    @property
    def missing_idx(self) -> list[int]:
        """0-based column indices into a (N, 4) beam array."""
        return [b - 1 for b in self.missing]

    @property
    def available_idx(self) -> list[int]:
        return [b - 1 for b in self.available]


ALL_PATTERNS: tuple[Pattern, ...] = tuple(Pattern(m) for k in (2, 3) for m in combinations((1, 2, 3, 4), k))
PATTERN_NAMES: tuple[str, ...] = tuple(p.name for p in ALL_PATTERNS)


def get_pattern(name: str) -> Pattern:
    for p in ALL_PATTERNS:
        if p.name == name:
            return p
    raise ConfigError("pattern", name, f"not one of the ten missing-beam patterns {list(PATTERN_NAMES)}")


# every name ``labels`` gives: no beam missing, one, the ten patterns, all four
LABELS = (
    "missing-none",
    *("missing-" + "-".join(str(i) for i in c) for k in range(1, 5) for c in combinations(range(1, 5), k)),
)


def labels(beams) -> np.ndarray:
    """Per ping of ``beams`` (N, 4), NaN = absent, the name of the beams it lacks: ``missing-none``,
    ``missing-2``, ``missing-2-4``, ... (the ten patterns' names where they apply)."""
    import numpy as np

    present = np.isfinite(np.asarray(beams, dtype=np.float64))
    names = ["missing-" + ("-".join(str(i + 1) for i in range(4) if not row[i]) or "none") for row in present]
    return np.array(names, dtype="<U16")
