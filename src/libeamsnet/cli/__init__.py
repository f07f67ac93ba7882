"""The ``libeamsnet`` command: ``libeamsnet <command> [args]``.

Every command is package code (``libeamsnet.cli.<command>.main``), so the installed command works
anywhere, not only inside a checkout; the DVC stages in ``pipelines/`` are thin calls into the same
functions.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

from .common import run

# command -> one line of help (the module libeamsnet.cli.<command> has main(argv))
COMMANDS = {
    "download": "fetch (or simulate) the recordings -> data/raw (DVC stage)",
    "synthesize": "beams from the DVL velocity with the error model -> data/beams (DVC stage)",
    "window": "pair each DVL sample with its 1 s IMU window -> data/windows (DVC stage)",
    "train": "train one pattern's LiBeamsNet (DVC stage train@<pattern>)",
    "evaluate": "score one pattern's model against LS-4, MMSE, the IMU ablation (DVC stage evaluate@<pattern>)",
    "summarize": "one table of every pattern's metrics (DVC stage)",
    "promote": "move the registry's champion/challenger aliases (DVC stage)",
    "train_history": "the history networks (regress missing beams from the past): -> history_models (DVC stage)",
    "outage": "contiguous beam outages: the INS/DVL filter and the references on them (DVC stage)",
    "predict": "velocity for every DVL sample of a recording, whatever beams it lost",
    "export": "a pattern's champion as TorchScript + JSON for a vehicle computer",
    "tune": "Optuna hyperparameter study of one or more patterns",
}


def usage() -> str:
    width = max(map(len, COMMANDS))
    lines = [
        "usage: libeamsnet <command> [args]   (libeamsnet <command> --help for a command's options)",
        "",
        "commands:",
    ]
    lines += [f"  {name.ljust(width)}  {text}" for name, text in COMMANDS.items()]
    return "\n".join(lines)


def command_main(name: str):
    """The ``main(argv)`` of one command."""
    return importlib.import_module(f"{__name__}.{name}").main


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0
    if argv[0] not in COMMANDS:
        print(f"libeamsnet: unknown command {argv[0]!r}\n\n{usage()}", file=sys.stderr)
        return 2
    sys.argv = [f"libeamsnet {argv[0]}", *argv[1:]]
    return run(command_main(argv[0]), argv[1:])


def stage(name: str) -> int:
    """What ``pipelines/<name>.py`` runs: the command with the script's own arguments."""
    return run(command_main(name), sys.argv[1:])
