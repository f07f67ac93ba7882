"""DVC stage `evaluate@<pattern>`: score one LiBeamsNet variant against LS-4, MMSE and an IMU ablation (libeamsnet.cli.evaluate; --help lists the options)."""

import sys

from libeamsnet.cli import stage

if __name__ == "__main__":
    sys.exit(stage("evaluate"))
