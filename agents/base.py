"""The agent interface (SPEC section 7) and the registry behind ``agents.make``.

An agent maps one platform's observation to one action. It never sees the environment object;
what it knows of the grid comes in through its constructor (``layout``), so the same agent class
works on ``MarketEnv`` grid observations and on any flat Box observation.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces

from agents import checkpoint, legacy
from marketsim.schema import Config, ConfigError, unknown_message, validate


@dataclass(frozen=True)
class ObservationLayout:
    """What an agent may know about a grid observation of shape (C, H, W).

    Attributes:
        channels: channel names in order (``MarketEnv.observation_channels``).
        cell_ij: (n_cells, 2) row and column of each action index in the matrix.
        shape: (H, W) of the matrix.
    """

    channels: tuple[str, ...]
    cell_ij: np.ndarray
    shape: tuple[int, int]

    @classmethod
    def of_env(cls, env: Any) -> ObservationLayout:
        """The layout of a ``MarketEnv``'s grid observations (any env with
        ``observation_channels`` and a ``grid`` with ``ij`` and ``shape``)."""
        return cls(
            channels=tuple(env.observation_channels), cell_ij=env.grid.ij, shape=env.grid.shape
        )

    def channel(self, name: str) -> int:
        """Index of a named channel; KeyError naming the known ones if absent."""
        try:
            return self.channels.index(name)
        except ValueError:
            raise KeyError(f"no observation channel {name!r}; channels: {self.channels}") from None

    def per_cell(self, obs: np.ndarray, name: str) -> np.ndarray:
        """The values of channel ``name`` at each cell, in action order (..., n_cells)."""
        plane = np.asarray(obs)[..., self.channel(name), :, :]
        return plane[..., self.cell_ij[:, 0], self.cell_ij[:, 1]]


@dataclass(frozen=True)
class Fault:
    """Something an agent did wrong, for which the host played a fallback action instead.

    Attributes:
        kind: what went wrong, one word: ``start``, ``timeout``, ``day_limit``, ``crash``,
            ``malformed``, ``bounds``, ``disqualified`` (``agents.process``).
        interval: the interval of the day it happened in (0-based); -1 outside an act (at
            start-up, at the start or the end of a day).
        message: one line, for the results and the report.
    """

    kind: str
    interval: int
    message: str


class ParamsError(ConfigError):
    """An agent parameter ``agents.make`` (or the agent's constructor) rejects.
    ``str(err)`` is ``"<kind>: <parameter>: <problem>"``; ``field`` and ``problem`` as for
    ``ConfigError``, so a scenario reports it under ``platforms.<p>.params.<parameter>``."""

    def __init__(self, kind: str, field: str, problem: str) -> None:
        super().__init__(field, problem)
        self.kind = kind
        self.args = (f"{kind}: {field}: {problem}" if field else f"{kind}: {problem}",)


class AgentParams(Config):
    """Base of an agent kind's parameter model (``Agent.Params``): the parameters
    ``agents.make(kind, ...)`` takes beyond the spaces, the seed and the layout, each with its
    rule and default (``marketsim.schema``).

    ``PRESETS`` names sets of values; a model with presets declares a ``preset`` field, and
    ``preset: NAME`` then stands in the preset's values for the defaults of the parameters
    not given (given ones win). The validated model keeps ``preset`` as given.
    """

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {}

    @classmethod
    def _prepare(cls, data: dict[str, Any]) -> dict[str, Any]:
        preset = data.get("preset")
        if preset is None or not cls.PRESETS:
            return data
        if not isinstance(preset, str) or preset not in cls.PRESETS:
            shown = preset if isinstance(preset, str) else repr(preset)
            raise ConfigError("preset", unknown_message(shown, tuple(cls.PRESETS), "preset"))
        return {**cls.PRESETS[preset], **data}


class Agent:
    """Base class of every policy. Subclasses override ``act`` and, if they learn, ``observe``.

    Args:
        observation_space: the platform's observation space.
        action_space: a Box; actions are returned inside its bounds.
        seed: seed of the agent's own generators (exploration, initialisation).
        layout: grid layout for (C, H, W) observations; None for flat observations.
        **params: the kind's parameters, validated by its ``Params`` model; the validated
            values are ``self.config`` (the model) and ``self.params`` (a plain dict).
    """

    kind: ClassVar[str] = ""
    learns: ClassVar[bool] = False
    Params: ClassVar[type[AgentParams]] = AgentParams
    # True for a kind that reads a file of its own (``sb3``: a model zip): a spec's
    # ``checkpoint`` is then given to its constructor as ``checkpoint=path`` with the spec's
    # ``trusted`` flag (``trusted=``), instead of being restored by ``agents.load``.
    own_checkpoint: ClassVar[bool] = False

    @property
    def uses_reward_by_cell(self) -> bool:
        """Whether ``observe`` wants ``reward_by_cell``; the runner passes it only then, so an
        agent written to the six-argument ``observe`` keeps working."""
        return False

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        seed: int | None = None,
        layout: ObservationLayout | None = None,
        **params: Any,
    ) -> None:
        if not isinstance(action_space, spaces.Box):
            raise TypeError(f"{self.kind}: action space must be a Box, got {action_space}")
        self.observation_space = observation_space
        self.action_space = action_space
        self.seed = seed
        self.layout = layout
        self.config = validate_params(self.kind, type(self).Params, params)
        self.params: dict[str, Any] = self.config.model_dump(mode="json")

    def act(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        """The action for ``obs``; ``explore`` adds the learner's exploration noise."""
        raise NotImplementedError

    def observe(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
        reward_by_cell: np.ndarray | None = None,
    ) -> dict[str, float]:
        """Store a transition and learn from it. Returns training statistics (may be empty).

        ``reward_by_cell`` is the reward per action dimension (``infos[p]["revenue_by_cell"]``),
        for learners that assign credit per cell; others ignore it.
        """
        return {}

    def begin_episode(self) -> None:
        """Called before the first ``act`` of an episode."""

    def end_episode(self) -> dict[str, float]:
        """Called after the last ``observe`` of an episode. Returns the episode's statistics."""
        return {}

    def bind(self, *, log_file: Path | None = None, fallback: Agent | None = None) -> None:
        """What a host gives an agent that runs outside its process (``agents.process``): the
        file its stderr goes to, and the policy that plays the intervals it faults on (None:
        the agent's own default). In-process agents ignore it."""

    def describe_market(
        self,
        *,
        platform: str | None = None,
        horizon: int | None = None,
        interval_minutes: float | None = None,
    ) -> None:
        """What a host tells an agent of its seat beyond the spaces: the platform, the day's
        intervals and their length (``agents.make(kind, env=..., platform=...)`` and the lab
        call it; a process agent's ``init`` message carries it). Others ignore it."""

    def pop_faults(self) -> list[Fault]:
        """The faults since the last call (``Fault``), oldest first; the host records them
        after each day. In-process agents have none."""
        return []

    @property
    def disqualified(self) -> bool:
        """Whether the agent faulted too often and its fallback plays the rest of the match."""
        return False

    def close(self) -> None:
        """Release what the agent holds outside Python (a child process). Safe to call twice;
        the lab calls it when a run, an evaluation or a match ends."""

    def save(self, path: str | Path) -> None:
        """Write everything needed to restore this agent with ``agents.load``: a checkpoint
        folder of data only (``agents.checkpoint``), replacing one at ``path``."""
        checkpoint.write(path, self.kind, self.checkpoint_config(), self.checkpoint_state())

    def checkpoint_config(self) -> dict[str, Any]:
        """What the constructor needs: seed, params, spaces and layout."""
        return {
            "seed": self.seed,
            "params": self.params,
            "observation_space": self.observation_space,
            "action_space": self.action_space,
            "layout": self.layout,
        }

    def checkpoint_state(self) -> dict[str, Any]:
        """What changes as the agent acts and learns (nothing, for a rule)."""
        return {}

    @classmethod
    def from_checkpoint(cls, saved: checkpoint.Saved, *, trusted: bool | None = None) -> Agent:
        """The agent a checkpoint describes: built from its config, then its state restored
        (``restore_state``). ``trusted`` is ``agents.load``'s: whether the caller trusts
        content that can run code; a checkpoint of data only ignores it (a kind whose state
        holds a pickle, ``sb3``'s model zip, refuses to load without it)."""
        c = saved.config
        layout = None if c["layout"] is None else ObservationLayout(**c["layout"])
        agent = cls(
            c["observation_space"],
            c["action_space"],
            seed=c["seed"],
            layout=layout,
            **c["params"],
        )
        agent.restore_state(saved)
        return agent

    def restore_state(self, saved: checkpoint.Saved) -> None:
        """Take the state of a checkpoint (nothing, for a rule)."""

    def _constant(self, value: float | np.ndarray) -> np.ndarray:
        """An action of the action space's shape, clipped to its bounds."""
        low, high = self.action_space.low, self.action_space.high
        action = np.broadcast_to(np.asarray(value, dtype=np.float32), self.action_space.shape)
        return np.clip(action, low, high).astype(self.action_space.dtype)


_REGISTRY: dict[str, Callable[..., Agent]] = {}
# Kinds whose module imports torch are registered when first asked for, so that rule-based
# runs, scenario checks and the CLI's start do not pay for importing torch.
_LAZY: dict[str, str] = {
    "ddpg": "agents.ddpg",
    "pi_ddpg": "agents.pi_ddpg",
    "sb3": "agents.sb3",
    "process": "agents.process",  # no torch; kept off the light path all the same
    "cell_bandit": "agents.bandit",  # no torch either
}


def register(kind: str) -> Callable[[type[Agent]], type[Agent]]:
    """Class decorator: make ``kind`` available to ``agents.make``."""

    def deco(cls: type[Agent]) -> type[Agent]:
        if kind in _REGISTRY:
            raise ValueError(f"agent kind {kind!r} registered twice")
        cls.kind = kind
        _REGISTRY[kind] = cls
        return cls

    return deco


# Kinds beyond the registry: classes named ``module:Class`` or ``file.py:Class`` and the entry
# points of installed packages (``agents.user``, which builds on this module and so installs
# them here with ``use_external`` when the package loads).
def _no_class(kind: str) -> type[Agent] | None:
    return None


_find_external: Callable[[str], type[Agent] | None] = _no_class
_external_kinds: Callable[[], tuple[str, ...]] = tuple


def use_external(
    find: Callable[[str], type[Agent] | None], names: Callable[[], tuple[str, ...]]
) -> None:
    """Where ``agent_class`` looks for a kind it has not registered (``find``: its class, or
    None if it is not one of them) and what ``kinds`` adds (``names``): ``agents.user``."""
    global _find_external, _external_kinds
    _find_external, _external_kinds = find, names


def is_registered(cls: type) -> bool:
    """Whether ``cls`` is registered (``register``) under its ``kind``."""
    return _REGISTRY.get(getattr(cls, "kind", "")) is cls


def kinds(*, plugins: bool = True) -> tuple[str, ...]:
    """The available agent kinds: the registered ones and, with ``plugins``, those of
    installed packages (entry-point group ``marketsim.agents``, ``agents.user``). A class
    named by module or file (``module:Class``, ``file.py:Class``) is accepted too."""
    names = set(_REGISTRY) | set(_LAZY)
    if plugins:
        names |= set(_external_kinds())
    return tuple(sorted(names))


def agent_class(kind: str) -> type[Agent]:
    """The class behind ``kind``: a registered kind, an installed package's kind, or a class
    named ``module:Class`` or ``path/file.py:Class`` (``agents.user``; a relative path is
    relative to the working directory).

    Raises:
        ValueError: one line: an unknown kind (naming the known ones), or why the class
            cannot be had (a missing file, an import error, no such class, no ``act``).
    """
    if kind not in _REGISTRY and kind in _LAZY:
        importlib.import_module(_LAZY[kind])
    if isinstance(kind, str) and kind in _REGISTRY:
        return _REGISTRY[kind]  # type: ignore[return-value]
    found = _find_external(kind) if isinstance(kind, str) else None
    if found is None:
        raise ValueError(
            f"unknown agent kind {kind!r}; known kinds: {', '.join(kinds())}; or a class: "
            "package.module:ClassName or path/to/file.py:ClassName"  # agents.user.CLASS_PATHS
        )
    return found


def presets(kind: str) -> dict[str, dict[str, Any]]:
    """The named parameter presets of ``kind`` (``Params.PRESETS``), e.g. DDPG's ``paper``."""
    return agent_class(kind).Params.PRESETS


def param_model(kind: str) -> type[AgentParams]:
    """The parameter model of ``kind`` (its class's ``Params``)."""
    return agent_class(kind).Params


def param_defaults(kind: str, preset: str | None = None) -> dict[str, Any]:
    """The parameters ``agents.make(kind, ...)`` accepts beyond the common ones, with their
    defaults, or with ``preset``'s values where it sets them.

    Raises:
        ValueError: ``preset`` is not one of the kind's presets.
    """
    model = param_model(kind)
    if preset is not None and preset not in model.PRESETS:
        known = ", ".join(sorted(model.PRESETS)) or "none"
        raise ValueError(f"{kind}: unknown preset {preset!r}; known: {known}")
    defaults = model.defaults()
    if preset is not None:
        defaults.update(model.PRESETS[preset], preset=preset)
    return defaults


def param_names(kind: str) -> tuple[str, ...]:
    """The parameters ``agents.make(kind, ...)`` accepts beyond the common ones."""
    return tuple(param_model(kind).model_fields)


def validate_params(kind: str, model: type[AgentParams], params: dict[str, Any]) -> AgentParams:
    """``params`` validated by ``model``; a ``ParamsError`` naming the parameter otherwise."""
    return validate(model, params, error=lambda field, problem: ParamsError(kind, field, problem))


def make(
    kind: str,
    observation_space: spaces.Space | None = None,
    action_space: spaces.Box | None = None,
    seed: int | None = None,
    *,
    env: Any = None,
    platform: str | None = None,
    **params: Any,
) -> Agent:
    """Build an agent of ``kind``, its parameters validated by the kind's model
    (``param_model(kind)``): an unknown name, a wrong type or a value out of range is a
    ``ParamsError`` (a ValueError) naming the parameter.

    ``agents.make(kind, env=env, platform=p)`` takes the platform's spaces and the grid
    layout from a ``MarketEnv``: what the paper's learners need. Otherwise give the spaces,
    and ``layout`` (an ``ObservationLayout``) among ``params`` for grid observations.
    ``preset`` (a name in ``presets(kind)``) sets the preset's values of the parameters not
    given.
    """
    cls = agent_class(kind)
    if env is not None:
        if platform is None or observation_space is not None or action_space is not None:
            raise ValueError(
                f"{kind}: with env=, give platform= and no spaces (they come from the env)"
            )
        observation_space = env.observation_space(platform)
        action_space = env.action_space(platform)
        params.setdefault("layout", ObservationLayout.of_env(env))
    elif observation_space is None or action_space is None:
        raise ValueError(f"{kind}: give observation_space and action_space, or env= and platform=")
    layout = params.pop("layout", None)
    agent = cls(observation_space, action_space, seed=seed, layout=layout, **params)
    if env is not None:
        agent.describe_market(
            platform=platform,
            horizon=getattr(env, "horizon", None),
            interval_minutes=getattr(env, "interval_minutes", None),
        )
    return agent


def load(path: str | Path, *, trusted: bool | None = None) -> Agent:
    """Restore an agent written by ``Agent.save``.

    A checkpoint of the current format is data only and is checked against its manifest
    before it is read (``agents.checkpoint``). An older, pickle-based one can run code while
    it loads: it is refused unless ``trusted`` is true (default: the
    ``MARKETSIM_TRUST_CHECKPOINTS`` environment variable, which ``--trust-checkpoints`` sets),
    and then loads with a one-line warning. The same trust is asked of a current-format
    folder whose state holds a pickle: an ``sb3`` agent's, which carries its model zip.

    Raises:
        agents.checkpoint.CheckpointError: not a checkpoint, a damaged file (named), an old
            format not trusted, or an unknown kind.
    """
    path = Path(path)
    if checkpoint.is_legacy(path):
        if not (checkpoint.trusted_by_default() if trusted is None else trusted):
            checkpoint.read(path)  # raises the message that says how to trust it
        checkpoint.warn_legacy(path)
        return _load_legacy(path)
    saved = checkpoint.read(path)
    try:
        cls = agent_class(saved.kind)
    except ValueError as err:
        raise checkpoint.CheckpointError(f"{path}: {err}") from None
    return cls.from_checkpoint(saved, trusted=trusted)


def _load_legacy(path: Path) -> Agent:
    """An agent of format 2 or before (pickles; only for trusted files: ``agents.legacy``)."""
    if path.is_dir():
        return legacy.load_legacy_dir(agent_class(checkpoint.kind_of(path)), path)
    return legacy.load_legacy_file(path)
