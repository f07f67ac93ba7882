"""`python -m libeamsnet.cli <command>`: the same as the installed `libeamsnet` command."""

import sys

from . import main

sys.exit(main())
