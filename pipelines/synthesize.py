"""DVC stage `synthesize`: beams from the reference DVL velocity with the error model (paper eq. 4) (libeamsnet.cli.synthesize; --help lists the options)."""

import sys

from libeamsnet.cli import stage

if __name__ == "__main__":
    sys.exit(stage("synthesize"))
