"""What every command shares: ``--params`` / ``--set``, and one clean error line instead of a traceback."""

from __future__ import annotations

import argparse
import sys
from typing import Callable, Sequence

from ..errors import LibeamsnetError


def base_parser(description: str, prog: str | None = None) -> argparse.ArgumentParser:
    """--params and --set, shared by every command."""
    p = argparse.ArgumentParser(prog=prog, description=description)
    p.add_argument("--params", default="params.yaml", help="the params file (default: params.yaml)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a params value, e.g. --set download.source=akit (repeatable)")
    return p


def run(main: Callable[[Sequence[str] | None], object], argv: Sequence[str] | None = None) -> int:
    """Run a command's main; a LibeamsnetError becomes one clean line on stderr and exit code 2."""
    try:
        main(argv)
    except LibeamsnetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0
