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
    # The harness (yaml, pydantic, agents) loads on first use (PEP 562), so that importing
    # the world (`marketsim.core`) or the env does not pull it in.
    if name in ("load_scenario", "make_env"):
        from marketsim.lab import scenario  # the harness, on first use

        return getattr(scenario, name)
    if name == "SingleAgentMarketEnv":
        from marketsim.lab.single import SingleAgentMarketEnv  # as above: it reads scenarios

        return SingleAgentMarketEnv
    raise AttributeError(f"module 'marketsim' has no attribute {name!r}")
