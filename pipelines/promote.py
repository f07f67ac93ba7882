"""DVC stage `promote`: move the registry aliases champion / challenger of every variant's model (libeamsnet.cli.promote; --help lists the options)."""

import sys

from libeamsnet.cli import stage

if __name__ == "__main__":
    sys.exit(stage("promote"))
