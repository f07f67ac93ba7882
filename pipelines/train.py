"""DVC stage `train@<pattern>`: train LiBeamsNet for one missing-beam pattern (libeamsnet.cli.train; --help lists the options)."""

import sys

from libeamsnet.cli import stage

if __name__ == "__main__":
    sys.exit(stage("train"))
