"""``python -m marketsim``: the ``marketsim`` command line."""

import sys

from marketsim.cli import main

sys.exit(main())
