"""DVC stage `train`: train the networks of every pattern in params.yaml at once, as one stack (libeamsnet.cli.train; --help lists the options)."""

import sys

from libeamsnet.cli import stage

if __name__ == "__main__":
    sys.exit(stage("train"))
