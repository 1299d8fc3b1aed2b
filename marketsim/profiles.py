"""``marketsim.profiles``: the public path of ``marketsim.core.profiles`` (what a market profile
holds, the built-in ones, ``synthetic_profile``, ``load`` and ``save``); the same module."""

import sys

from marketsim.core import profiles as _profiles

sys.modules[__name__] = _profiles
