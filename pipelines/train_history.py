"""DVC stage `train_history` (libeamsnet.cli.train_history; --help lists the options)."""

import sys

from libeamsnet.cli import stage

if __name__ == "__main__":
    sys.exit(stage("train_history"))
