"""DVC stage `families`: fit the model families beside the network and choose on validation (libeamsnet.cli.families; --help lists the options)."""

import sys

from libeamsnet.cli import stage

if __name__ == "__main__":
    sys.exit(stage("families"))
