"""marketsim: competition between ride-hailing platforms selling through one integrator.

The market core (``marketsim.core``: ``grid``, ``profiles``, ``demand``, ``fleet``,
``integrator``, ``fares``, ``market``) knows nothing of RL; ``MarketEnv`` wraps it as a
PettingZoo ``ParallelEnv`` and ``SingleAgentMarketEnv`` as a Gymnasium env of one platform.
"""

from marketsim.core.grid import HexGrid
from marketsim.core.profiles import Profile, synthetic_profile
from marketsim.env import OBSERVATION_CHANNELS, MarketEnv

__all__ = [
    "OBSERVATION_CHANNELS",
    "HexGrid",
    "MarketEnv",
    "Profile",
    "SingleAgentMarketEnv",
    "load_scenario",
    "make_env",
    "synthetic_profile",
]
__version__ = "0.1.0"


def __getattr__(name: str):
    # Scenario-level helpers import agents; load them on first use to keep the core light.
    if name in ("load_scenario", "make_env"):
        from marketsim import scenario

        return getattr(scenario, name)
    if name == "SingleAgentMarketEnv":
        from marketsim.single import SingleAgentMarketEnv

        return SingleAgentMarketEnv
    raise AttributeError(f"module 'marketsim' has no attribute {name!r}")
