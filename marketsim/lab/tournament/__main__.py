"""``python -m marketsim.lab.tournament FILE ...``: the ``marketsim tournament`` verb."""

import sys

from marketsim.lab.tournament.cli import main

sys.exit(main())
