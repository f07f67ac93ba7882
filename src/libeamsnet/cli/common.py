"""What every command shares: ``--params`` / ``--set``, and one clean error line instead of a traceback."""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from ..errors import ConfigError, LibeamsnetError
from ..patterns import PATTERN_NAMES, get_pattern


def base_parser(description: str, prog: str | None = None) -> argparse.ArgumentParser:
    """--params and --set, shared by every command."""
    p = argparse.ArgumentParser(prog=prog, description=description)
    p.add_argument("--params", default="params.yaml", help="the params file (default: params.yaml)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a params value, e.g. --set download.source=akit (repeatable)",
    )
    return p


def require_named_params(p: argparse.ArgumentParser, a: argparse.Namespace) -> None:
    """For the commands that also run outside a checkout (predict, export), where an absent default
    params.yaml means the defaults (with --set on top): a --params named explicitly must exist."""
    if a.params != p.get_default("params") and not Path(a.params).is_file():
        raise ConfigError(str(a.params), "file", "does not exist (--params names a file that is not there)")


EXIT_TERMINATED = 128 + signal.SIGTERM  # 143, the shell's code for "killed by SIGTERM"


class Terminated(SystemExit):
    """SIGTERM arrived (``dvc`` stopped, a CI timeout, ``kill``): the command stops with 143."""

    def __init__(self):
        super().__init__(EXIT_TERMINATED)


def _on_sigterm(signum, frame):
    raise Terminated()


def run(main: Callable[[Sequence[str] | None], object], argv: Sequence[str] | None = None) -> int:
    """Run a command's main; a LibeamsnetError becomes one clean line on stderr and exit code 2. SIGTERM
    stops it with exit code 143, never 0: Lightning turns SIGTERM into ``SIGTERMException``, a
    ``SystemExit`` without a code (= exit 0), after which DVC would take the stage's outputs as complete
    and the next stage would score a half-trained model. The outputs are written at the end, each
    through a temp file, so an interrupted stage leaves none that look finished."""
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if _main_thread() else None
    try:
        main(argv)
    except LibeamsnetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except SystemExit as e:
        if isinstance(e, Terminated) or type(e).__name__ == "SIGTERMException":
            print("error: terminated (SIGTERM): the outputs of this command are incomplete", file=sys.stderr)
            return EXIT_TERMINATED
        raise
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return 0


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def selected_patterns(params: dict, given: list[str] | None, where: str) -> list[str]:
    """--pattern values, else params.yaml's ``patterns`` (a non-empty list of pattern names)."""
    names = given if given else params.get("patterns", list(PATTERN_NAMES))
    if not isinstance(names, list) or not names:
        raise ConfigError(
            where, "patterns", f"expected a non-empty list of patterns (e.g. [missing-2-4]), got {names!r}"
        )
    out = [get_pattern(str(n)).name for n in names]
    if len(set(out)) != len(out):
        raise ConfigError(where, "patterns", f"lists a pattern twice: {out}")
    return out
