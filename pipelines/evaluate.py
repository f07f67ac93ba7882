"""DVC stage `evaluate`: score every pattern's network against LS-4, MMSE and an IMU ablation (libeamsnet.cli.evaluate; --help lists the options)."""

import sys

from libeamsnet.cli import stage

if __name__ == "__main__":
    sys.exit(stage("evaluate"))
