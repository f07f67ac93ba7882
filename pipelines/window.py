"""DVC stage `window`: pair each DVL sample with its 1 s IMU window -> data/windows/{split}.npz (libeamsnet.cli.window; --help lists the options)."""

import sys

from libeamsnet.cli import stage

if __name__ == "__main__":
    sys.exit(stage("window"))
