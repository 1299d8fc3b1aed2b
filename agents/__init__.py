"""Who acts in the market: rule-based policies and learners behind one interface.

``agents.make(kind, env=env, platform=p, seed=None, **params)`` builds an agent for a
platform of a ``MarketEnv`` (its spaces and grid layout), ``agents.make(kind,
observation_space, action_space, layout=..., **params)`` for spaces of your own;
``agents.load(path)`` restores a saved one. See ``agents.base.Agent`` for the interface.
A kind is a registered name, an installed package's (entry-point group ``marketsim.agents``)
or a class of your own, ``package.module:ClassName`` or ``path/to/file.py:ClassName``
(``agents.user``).
"""

from agents import (
    rules,  # noqa: F401  (registers the rule kinds; learners load on first use)
    user,  # noqa: F401  (classes by module or file path, installed packages' kinds)
)
from agents.base import (
    Agent,
    AgentParams,
    Fault,
    ObservationLayout,
    ParamsError,
    agent_class,
    kinds,
    load,
    make,
    param_defaults,
    param_model,
    param_names,
    presets,
)
from agents.user import resolve_kind

__all__ = [
    "Agent",
    "AgentParams",
    "Fault",
    "ObservationLayout",
    "ParamsError",
    "agent_class",
    "kinds",
    "load",
    "make",
    "param_defaults",
    "param_model",
    "param_names",
    "presets",
    "resolve_kind",
]
