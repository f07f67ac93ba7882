"""The benchmarks' shared harness: the machine, timed rounds, and one result schema.

Every benchmark in bench/ writes one JSON file (default ``bench/results/<name>.json``) of this shape::

    {"benchmark": "latency", "command": "python bench/latency.py ...", "unit": "ms",
     "target": 0.2 | null, "rounds": 10, "min": ..., "median": ..., "max": ...,
     "values": {"<name>": <number>, ...}, "machine": {...}, "git_commit": "<sha>[-dirty]",
     "timestamp": "<UTC ISO 8601>"}

``min`` / ``median`` / ``max`` summarise the benchmark's main figure over its ``rounds``; ``values``
holds the other numbers it reports (flat names, numbers or null). ``machine`` is taken when the
benchmark starts (the load average then says how busy a shared machine was). The file is written
through a temporary file and renamed, so a killed run never leaves half a result.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
KEYS = ("benchmark", "command", "unit", "target", "rounds", "min", "median", "max", "values", "machine")
KEYS += ("git_commit", "timestamp")


def parser(name: str, doc: str | None) -> argparse.ArgumentParser:
    """An argument parser with the two options every benchmark has: ``--tiny`` and ``--out``."""
    ap = argparse.ArgumentParser(description=(doc or name).strip().splitlines()[0])
    ap.add_argument("--tiny", action="store_true", help="seconds-long run on small inputs (the smoke test)")
    ap.add_argument("--out", default=str(RESULTS / f"{name}.json"), help="result file (default: %(default)s)")
    return ap


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict:
    """What the numbers were measured on; call it when the benchmark starts."""
    out = {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": _version("numpy"),
        "torch": _version("torch"),
        "threads": None,
        "loadavg_start": list(os.getloadavg()),
    }
    if out["torch"]:
        import torch

        out["threads"] = torch.get_num_threads()
    return out


def _version(module: str) -> str | None:
    try:
        return __import__(module).__version__
    except ImportError:
        return None


def git_commit() -> str | None:
    """HEAD of the checkout, with ``-dirty`` when tracked files differ from it (the numbers may not be
    reproducible from the commit alone)."""
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO, capture_output=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    return sha.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


def timed(fn: Callable[[], object], rounds: int, warmup: int = 0) -> list[float]:
    """Wall seconds of ``rounds`` calls of ``fn`` after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(rounds):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def flatten(obj, prefix: str = "") -> dict[str, float | None]:
    """Nested dicts / lists of numbers -> {"a.b.0": number}; strings and other non-numbers are dropped."""
    out: dict[str, float | None] = {}
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, (list, tuple)) else None
    if items is None:
        if isinstance(obj, bool):
            return {prefix: int(obj)}
        if isinstance(obj, (int, float)) or obj is None:
            return {prefix: None if obj is None or not math.isfinite(obj) else obj}
        return {}
    for k, v in items:
        out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    return out


def command(argv: list[str] | None = None) -> str:
    script = Path(sys.argv[0]).resolve()
    try:
        script = script.relative_to(REPO)
    except ValueError:
        pass
    return " ".join(["python", str(script), *(sys.argv[1:] if argv is None else argv)])


def record(name: str, unit: str, figures: list[float], *, target: float | None, values: dict, mach: dict, argv=None):
    """The result of one benchmark: its main figure over the rounds, the other numbers in ``values``."""
    if not figures:
        raise ValueError(f"benchmark {name}: no rounds measured")
    return {
        "benchmark": name,
        "command": command(argv),
        "unit": unit,
        "target": target,
        "rounds": len(figures),
        "min": min(figures),
        "median": statistics.median(figures),
        "max": max(figures),
        "values": flatten(values),
        "machine": mach,
        "git_commit": git_commit(),
        "timestamp": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
    }


def validate(res: dict, where: str = "result") -> None:
    """One clear line for a result that does not follow the schema."""
    missing = [k for k in KEYS if k not in res]
    if missing:
        raise ValueError(f"{where}: missing field(s) {missing}; expected {list(KEYS)}")
    for k in ("min", "median", "max"):
        if not isinstance(res[k], (int, float)) or not math.isfinite(res[k]):
            raise ValueError(f"{where}: field {k!r} is {res[k]!r}, expected a finite number")
    if not res["min"] <= res["median"] <= res["max"]:
        raise ValueError(f"{where}: expected min <= median <= max, got {res['min']}, {res['median']}, {res['max']}")
    if res["target"] is not None and not isinstance(res["target"], (int, float)):
        raise ValueError(f"{where}: field 'target' is {res['target']!r}, expected a number or null")
    bad = [k for k, v in res["values"].items() if v is not None and not isinstance(v, (int, float))]
    if bad:
        raise ValueError(f"{where}: values {bad} are not numbers or null")


def write(path: str | Path, res: dict) -> Path:
    """Validate, then write through a temporary file and rename."""
    validate(res, str(path))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(res, indent=2) + "\n")
    tmp.replace(path)
    target = "" if res["target"] is None else f" (target {res['target']} {res['unit']})"
    print(
        f"{res['benchmark']}: median {res['median']:.4g} {res['unit']} "
        f"[min {res['min']:.4g}, max {res['max']:.4g}; {res['rounds']} rounds]{target} -> {path}"
    )
    return path
