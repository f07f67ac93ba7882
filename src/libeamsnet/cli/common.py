"""What every command shares: ``--params`` / ``--set``, and one clean error line instead of a traceback."""

from __future__ import annotations

import argparse
import errno
import os
import signal
import sys
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path

from ..errors import ConfigError, LibeamsnetError
from ..patterns import PATTERN_NAMES, get_pattern
from ..uris import redact

# options that name what a command writes / reads (by argparse dest); an output may never be an input
OUTPUT_DESTS = ("out", "summary", "plots", "estimates", "headline", "figure")
INPUT_DESTS = ("input", "dvl", "raw", "beams", "windows", "models", "history", "params", "prior", "rule")


def _overlap(out: Path, given: Path) -> bool:
    """``out`` is ``given`` (also through a link) or a folder above it (whose replacement would delete it)."""
    if not given.exists():
        return False
    if out.exists() and os.path.samefile(out, given):
        return True
    return out.resolve() in given.resolve().parents


def _unwritable_place(out: Path) -> str | None:
    """Why nothing can be written at ``out`` (a file or a folder to be made), None if it can."""
    from ..io import unwritable_folder

    bad = unwritable_folder(out.absolute())
    if bad is None:
        return None
    above, why = bad
    if why == "file":
        return f"{above} is a file, so {out} cannot be made under it"
    return f"{above} cannot be written (read-only or no permission), so {out} cannot"


class Parser(argparse.ArgumentParser):
    """parse_args also refuses, before any work, an output option that names one of the inputs or a place
    that cannot be written (a download or a training must not run for minutes first)."""

    def parse_args(self, args=None, namespace=None):
        a = super().parse_args(args, namespace)
        outs = {d: getattr(a, d) for d in OUTPUT_DESTS if isinstance(getattr(a, d, None), str)}
        ins = {d: getattr(a, d) for d in INPUT_DESTS if isinstance(getattr(a, d, None), str)}
        for o, out in outs.items():
            for i, given in ins.items():
                if _overlap(Path(out), Path(given)):
                    raise ConfigError(
                        out, f"--{o}", f"is (or holds) the input --{i} {given}: the output would overwrite it"
                    )
            if (why := _unwritable_place(Path(out))) is not None:
                raise ConfigError(out, f"--{o}", why)
        return a


def base_parser(description: str, prog: str | None = None) -> argparse.ArgumentParser:
    """--params and --set, shared by every command."""
    p = Parser(prog=prog, description=description)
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


# OSError numbers that a user's setup causes, not a bug: one line naming the path instead of a traceback
EXPECTED_ERRNOS = {
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted (an immutable file or folder?)",
    errno.EROFS: "read-only file system",
    errno.ENOSPC: "no space left on the device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EISDIR: "is a directory, not a file",
    errno.ENOTDIR: "a part of the path is a file, not a folder",
    errno.ENAMETOOLONG: "file name too long",
    errno.EFBIG: "file too large for the file system",
}
# sqlite3 / SQLAlchemy messages of a store file that cannot be used
DATABASE_PROBLEMS = ("file is not a database", "readonly database", "unable to open database file", "disk is full")


def expected_failure(e: BaseException) -> str | None:
    """The one-line reason of an operating-system failure in ``e`` or its chain, None for anything else
    (a programming error keeps its traceback)."""
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno in EXPECTED_ERRNOS:
            where = e.filename2 or e.filename
            return f"{where}: {EXPECTED_ERRNOS[e.errno]}" if where else EXPECTED_ERRNOS[e.errno]
        text = str(e).lower()
        if type(e).__name__ in ("DatabaseError", "OperationalError") and any(m in text for m in DATABASE_PROBLEMS):
            return f"the tracking store cannot be used: {redact(' '.join(str(e).split())[:300])}"
        e = e.__cause__ or e.__context__
    return None


def option_for(path: str, argv: Sequence[str]) -> str | None:
    """The command-line option whose value is ``path`` or a folder above it (`--out`, `--set key=...`)."""
    target = Path(path).absolute()
    best, best_len = None, -1
    args = list(argv)
    for i, tok in enumerate(args):
        if not tok.startswith("-"):
            continue
        opt, _, value = tok.partition("=")
        if not value and i + 1 < len(args):
            value = args[i + 1]
        if opt == "--set" and "=" in value:
            opt, value = value.split("=", 1)
        if not value or value.startswith("-"):
            continue
        cand = Path(value).expanduser().absolute()
        if (cand == target or cand in target.parents) and len(str(cand)) > best_len:
            best, best_len = opt, len(str(cand))
    return best


def _report_expected(reason: str, argv: Sequence[str]) -> None:
    path = reason.split(": ", 1)[0]
    opt = option_for(path, argv) if path.startswith(("/", ".")) or "/" in path else None
    print(f"error: {reason}" + (f" (chosen by {opt})" if opt else ""), file=sys.stderr)
    print("(libeamsnet --debug <command> ... shows the full error)", file=sys.stderr)


def run(main: Callable[[Sequence[str] | None], object], argv: Sequence[str] | None = None) -> int:
    """Run a command's main; a LibeamsnetError becomes one clean line on stderr and exit code 2. SIGTERM
    stops it with exit code 143, never 0: Lightning turns SIGTERM into ``SIGTERMException``, a
    ``SystemExit`` without a code (= exit 0), after which DVC would take the stage's outputs as complete
    and the next stage would score a half-trained model. The outputs are written at the end, each
    through a temp file, so an interrupted stage leaves none that look finished."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv or os.environ.get("LIBEAMSNET_DEBUG") == "1"
    argv = [a for a in argv if a != "--debug"]
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if _main_thread() else None
    try:
        main(argv)
    except LibeamsnetError as e:
        if debug:
            traceback.print_exc()
        print(f"error: {e}", file=sys.stderr)
        return 2
    except Exception as e:
        reason = expected_failure(e)
        if reason is None or debug:
            raise
        _report_expected(reason, argv)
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
