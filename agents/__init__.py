"""Who acts in the market: rule-based policies and learners behind one interface.

``agents.make(kind, env=env, platform=p, seed=None, **params)`` builds an agent for a
platform of a ``MarketEnv`` (its spaces and grid layout), ``agents.make(kind,
observation_space, action_space, layout=..., **params)`` for spaces of your own;
``agents.load(path)`` restores a saved one. See ``agents.base.Agent`` for the interface.
"""

from agents import rules  # noqa: F401  (registers the rule kinds; learners load on first use)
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
]
