"""``python -m marketsim``: the ``marketsim`` command line."""

import sys

from marketsim.lab.cli import main

sys.exit(main())
