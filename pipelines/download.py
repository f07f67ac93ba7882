"""DVC stage `download`: fetch (or simulate) the recordings -> data/raw/{train,val,test}.npz, meta.json (libeamsnet.cli.download; --help lists the options)."""

import sys

from libeamsnet.cli import stage

if __name__ == "__main__":
    sys.exit(stage("download"))
