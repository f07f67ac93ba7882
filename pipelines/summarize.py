"""DVC stage `summarize`: one table of every variant's metrics (test split; val too in the CSV) (libeamsnet.cli.summarize; --help lists the options)."""

import sys

from libeamsnet.cli import stage

if __name__ == "__main__":
    sys.exit(stage("summarize"))
