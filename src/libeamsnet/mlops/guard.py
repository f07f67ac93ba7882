"""The promotion guard: which versions may become champion (``PromoteConfig``, ``blocked_reason``) and the
choice among them (``choose``: the highest test VAF of the eligible; a tie keeps the incumbent)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..config import require

BLOCKED_TAG = "promotion_blocked"


@dataclass
class PromoteConfig:
    """params.yaml section ``promote`` (the guard of the module docstring)."""

    guard: bool = True
    max_rmse_increase: float = 0.05  # a new champion's test RMSE may exceed the incumbent's by this fraction

    def check(self) -> None:
        require(
            math.isfinite(self.max_rmse_increase) and self.max_rmse_increase >= 0,
            "max_rmse_increase",
            f"must be a fraction >= 0, got {self.max_rmse_increase}",
        )


def vaf(v) -> float:
    try:
        x = float(v.tags.get("test_vaf", "nan"))
    except ValueError:
        return -math.inf
    return x if math.isfinite(x) else -math.inf


def _tag(v, key: str) -> float | None:
    try:
        x = float(v.tags.get(key, "nan"))
    except ValueError:
        return None
    return x if math.isfinite(x) else None


def blocked_reason(v, incumbent, cfg: PromoteConfig) -> str | None:
    """Why version ``v`` may not become champion (None: it may). ``incumbent``: the champion's version."""
    if not cfg.guard:
        return None
    rmse, mmse = _tag(v, "test_rmse"), _tag(v, "test_mmse_rmse")
    if rmse is not None and mmse is not None and rmse > mmse:
        return f"test RMSE {rmse:.4f} m/s is worse than the MMSE reference's {mmse:.4f} m/s"
    if incumbent is not None and str(incumbent.version) != str(v.version):
        inc = _tag(incumbent, "test_rmse")
        if rmse is not None and inc is not None and rmse > inc * (1 + cfg.max_rmse_increase):
            return (
                f"test RMSE {rmse:.4f} m/s is more than {100 * cfg.max_rmse_increase:g} % worse than champion "
                f"v{incumbent.version}'s {inc:.4f} m/s"
            )
    return None


def mark_blocked(client, name: str, v, reason: str) -> bool:
    from .store import with_retry

    if v.tags.get(BLOCKED_TAG) == reason:
        return False
    with_retry(client.set_model_version_tag, name, str(v.version), BLOCKED_TAG, reason)
    return True


def _verdict(v, incumbent, cfg: PromoteConfig) -> str | None:
    """blocked_reason, and a block recorded by an earlier promote stands: judged against the champion of
    its time, a version must not come back once a weaker champion followed (promote stays idempotent and
    the guard cannot be walked around in small steps). A re-evaluation takes the tag back (refresh_scores)."""
    reason = blocked_reason(v, incumbent, cfg)
    held = incumbent is not None and str(incumbent.version) == str(v.version)
    if reason is None and cfg.guard and not held:
        reason = v.tags.get(BLOCKED_TAG) or None
    return reason


def choose(mine: list, incumbent, cfg: PromoteConfig) -> tuple[object | None, dict[str, str]]:
    """(the champion among ``mine``, {version: reason} of the blocked ones)."""
    blocked = {str(v.version): r for v in mine if (r := _verdict(v, incumbent, cfg))}
    eligible = [v for v in mine if str(v.version) not in blocked]
    if not eligible:
        return None, blocked
    best_vaf = max(vaf(v) for v in eligible)
    tied = [v for v in eligible if vaf(v) == best_vaf]
    keep = incumbent is not None and any(str(v.version) == str(incumbent.version) for v in tied)
    return (incumbent if keep else tied[0]), blocked
