"""DVC stage `outage` (libeamsnet.cli.outage; --help lists the options)."""

import sys

from libeamsnet.cli import stage

if __name__ == "__main__":
    sys.exit(stage("outage"))
