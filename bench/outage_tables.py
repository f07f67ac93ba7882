"""The outage tables of the README and docs/ekf.md from the outage stage's summary.json.

    python bench/outage_tables.py [--summary metrics/outage/summary.json]
                                  [--methods ekf,ins,hold,mmse,libeamsnet] [--durations 5,30,120] [--indent 0]
    python bench/outage_tables.py --auto-check   # auto against the best single method, per cell

One row per pattern, one column per (duration, method): the speed RMSE [m/s] over the test outages'
pings, "—" where a method does not run for the pattern. ``--auto-check`` prints, for every pattern and
duration, auto's RMSE over the best of ekf, hybrid, history and libeamsnet (#13: within 5 %).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

SINGLE = ("ekf", "hybrid", "history", "libeamsnet")  # what auto chooses among


def cell(summary: dict, method: str, pattern: str, duration: str) -> float | None:
    return summary.get(method, {}).get(pattern, {}).get(duration, {}).get("rmse")


def table(summary: dict, methods: list[str], durations: list[str]) -> list[str]:
    patterns = [p for p in summary["ekf"] if p != "none"]  # none: no outage (a separate line in the README)
    head = [f"{m} {d} s" for d in durations for m in methods]
    lines = ["| Pattern | " + " | ".join(head) + " |", "|---|" + "---:|" * len(head)]
    for p in patterns:
        vals = [cell(summary, m, p, d) for d in durations for m in methods]
        lines.append(f"| {p} | " + " | ".join("—" if v is None else f"{v:.3f}" for v in vals) + " |")
    return lines


def auto_check(summary: dict) -> list[str]:
    """Per cell auto / the best single method; the count within 5 % last."""
    out, within, n = [], 0, 0
    for p, by_d in summary["auto"].items():
        if p == "none":  # no outage: nothing to choose
            continue
        for d, m in by_d.items():
            best = min(v for v in (cell(summary, s, p, d) for s in SINGLE) if v is not None)
            ratio = m["rmse"] / best
            n, within = n + 1, within + (ratio <= 1.05)
            out.append(f"{p:16s} {d:>4s} s  auto {m['rmse']:.4f}  best single {best:.4f}  ratio {ratio:.3f}")
    return out + [f"within 5 % of the best single method: {within} of {n} cells"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--summary", default="metrics/outage/summary.json")
    ap.add_argument("--methods", default="ekf,ins,hold,mmse,libeamsnet")
    ap.add_argument("--durations", default="5,30,120")
    ap.add_argument("--indent", type=int, default=0, help="spaces before each line (a table inside a list item)")
    ap.add_argument("--auto-check", action="store_true")
    a = ap.parse_args()
    summary = json.loads(Path(a.summary).read_text())
    lines = auto_check(summary) if a.auto_check else table(summary, a.methods.split(","), a.durations.split(","))
    print("\n".join(" " * a.indent + line for line in lines))


if __name__ == "__main__":
    main()
