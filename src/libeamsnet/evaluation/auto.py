"""The ``auto`` estimator of the outage benchmark: per pattern and time since the outage began, the method
the validation split's outages show best (nav/rule.py holds the rule; predict --method auto applies it).

The rule is chosen on the validation split's longest outages (their error-vs-time curves, binned at the
benchmark's durations: [0, 5), [5, 10), [10, 30), [30, 60), [60, inf) s by default) among the methods
``predict`` can run; the test split then scores it like every other estimator, so its numbers are
out of sample.
"""

from __future__ import annotations

import math

import numpy as np

from ..nav.rule import Rule
from ..nav.segment import FULL

CANDIDATES = ("ekf", "hybrid", "history", "libeamsnet")  # ties go to the earlier (the simpler) method
BENCH_NAME = {"ls": "ls4"}  # predict's method -> the benchmark's estimator where they differ


def intervals(durations: list[float]) -> list[tuple[float, float | None]]:
    """[(lo, hi)] from the durations: 0 .. d1 .. d(n-1), the last open-ended."""
    edges = sorted(float(d) for d in durations)[:-1]
    lows = [0.0, *edges]
    return list(zip(lows, [*edges, None]))


def _rms(values: np.ndarray) -> float:
    values = values[np.isfinite(values)]
    return math.sqrt(float(np.mean(values**2))) if len(values) else math.nan


def derive_rule(curves: dict, summary: dict, durations: list[float], chosen_on: str) -> Rule:
    """``curves`` {pattern: {estimator: (seconds, rms)}} and ``summary`` (for the no-outage pings) of the
    validation split -> the rule."""
    table = {}
    for pattern, by_est in curves.items():
        steps = []
        for lo, hi in intervals(durations):
            scores = {}
            for m in CANDIDATES:
                if m in by_est:
                    c, r = (np.asarray(x, dtype=float) for x in by_est[m])
                    s = _rms(r[(c >= lo) & (c < (math.inf if hi is None else hi))])
                    if math.isfinite(s):
                        scores[m] = s
            if scores:
                steps.append({"until_s": hi, "method": min(scores, key=scores.get), "rmse": scores})
        if steps:
            table[pattern] = steps
    full = {m: summary.get(BENCH_NAME.get(m, m), {}).get("none", {}).get("all", {}).get("rmse") for m in ("ekf", "ls")}
    full = {m: v for m, v in full.items() if v is not None}
    if full:
        table[FULL] = [{"until_s": None, "method": min(full, key=full.get), "rmse": full}]
    return Rule(table, "ekf", chosen_on)


def auto_velocity(rule: Rule, pattern: str, since: np.ndarray, est: dict) -> np.ndarray:
    """(len(since), 3): per outage ping the rule's method's estimate (NaN where that method gave none)."""
    chosen = rule.choose(np.full(len(since), pattern), since)
    out = np.full((len(since), 3), np.nan)
    for m in np.unique(chosen):
        v = est.get(BENCH_NAME.get(m, m))
        if v is not None:
            out[chosen == m] = v[chosen == m]
    return out
