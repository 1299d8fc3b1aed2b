"""``python -m marketsim.tournament FILE ...``: the ``marketsim tournament`` verb."""

import sys

from marketsim.tournament.cli import main

sys.exit(main())
