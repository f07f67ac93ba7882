"""The ``libeamsnet`` command: ``libeamsnet <stage> [args]`` runs ``pipelines/<stage>.py``.

The pipeline entry points stay thin scripts (one per DVC stage, as dvc.yaml calls them); this command
only makes them reachable from anywhere inside the repository checkout.
"""

from __future__ import annotations

import argparse
import runpy
import sys
from pathlib import Path
from typing import Callable, Sequence

from .errors import LibeamsnetError


def base_parser(description: str) -> argparse.ArgumentParser:
    """--params and --set, shared by every stage."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--params", default="params.yaml", help="the params file (default: params.yaml)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a params value, e.g. --set download.source=akit (repeatable)")
    return p


def run(main: Callable[[Sequence[str] | None], object], argv: Sequence[str] | None = None) -> int:
    """Run a stage's main; a LibeamsnetError becomes one clean line on stderr and exit code 2."""
    try:
        main(argv)
    except LibeamsnetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


def _pipelines_dir() -> Path:
    for base in (Path.cwd(), *Path.cwd().parents, Path(__file__).resolve().parents[2]):
        if (base / "pipelines").is_dir() and (base / "dvc.yaml").is_file():
            return base / "pipelines"
    raise SystemExit("libeamsnet: run this inside a libeamsnet checkout (no pipelines/ folder found)")


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    folder = _pipelines_dir()
    stages = sorted(p.stem for p in folder.glob("*.py") if not p.stem.startswith("_"))
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in stages:
        print(f"usage: libeamsnet {{{','.join(stages)}}} [args]   (libeamsnet <stage> --help for a stage)")
        return 0 if not argv or argv[0] in ("-h", "--help") else 2
    sys.argv = [f"libeamsnet {argv[0]}", *argv[1:]]
    runpy.run_path(str(folder / f"{argv[0]}.py"), run_name="__main__")
    return 0
