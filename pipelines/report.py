"""DVC stage `report`: docs/results.md, the README's figure and metrics/headline.json from the metrics files (libeamsnet.cli.report; --help lists the options)."""

import sys

from libeamsnet.cli import stage

if __name__ == "__main__":
    sys.exit(stage("report"))
