"""The agent interface (SPEC section 7) and the registry behind ``agents.make``.

An agent maps one platform's observation to one action. It never sees the environment object;
what it knows of the grid comes in through its constructor (``layout``), so the same agent class
works on ``MarketEnv`` grid observations and on any flat Box observation.
"""

from __future__ import annotations

import importlib
import inspect
import pickle
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces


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


class Agent:
    """Base class of every policy. Subclasses override ``act`` and, if they learn, ``observe``.

    Args:
        observation_space: the platform's observation space.
        action_space: a Box; actions are returned inside its bounds.
        seed: seed of the agent's own generators (exploration, initialisation).
        layout: grid layout for (C, H, W) observations; None for flat observations.
    """

    kind: ClassVar[str] = ""
    learns: ClassVar[bool] = False
    # Named sets of parameter values (``preset: NAME`` among an agent's parameters): the
    # preset's values replace the constructor's defaults; parameters given explicitly win.
    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {}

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
    ) -> None:
        if not isinstance(action_space, spaces.Box):
            raise TypeError(f"{self.kind}: action space must be a Box, got {action_space}")
        self.observation_space = observation_space
        self.action_space = action_space
        self.seed = seed
        self.layout = layout
        self.params: dict[str, Any] = {}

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

    def save(self, path: str | Path) -> None:
        """Write everything needed to restore this agent with ``agents.load``."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as fh:
            pickle.dump({"kind": self.kind, "agent": self}, fh)
        tmp.replace(path)

    def _constant(self, value: float | np.ndarray) -> np.ndarray:
        """An action of the action space's shape, clipped to its bounds."""
        low, high = self.action_space.low, self.action_space.high
        action = np.broadcast_to(np.asarray(value, dtype=np.float32), self.action_space.shape)
        return np.clip(action, low, high).astype(self.action_space.dtype)


_REGISTRY: dict[str, Callable[..., Agent]] = {}
# Kinds whose module imports torch are registered when first asked for, so that rule-based
# runs, scenario checks and the CLI's start do not pay for importing torch.
_LAZY: dict[str, str] = {"ddpg": "agents.ddpg", "pi_ddpg": "agents.pi_ddpg"}


def register(kind: str) -> Callable[[type[Agent]], type[Agent]]:
    """Class decorator: make ``kind`` available to ``agents.make``."""

    def deco(cls: type[Agent]) -> type[Agent]:
        if kind in _REGISTRY:
            raise ValueError(f"agent kind {kind!r} registered twice")
        cls.kind = kind
        _REGISTRY[kind] = cls
        return cls

    return deco


def kinds() -> tuple[str, ...]:
    """The available agent kinds."""
    return tuple(sorted(set(_REGISTRY) | set(_LAZY)))


def agent_class(kind: str) -> type[Agent]:
    """The class behind ``kind``; ValueError naming the known kinds if unknown."""
    if kind not in _REGISTRY and kind in _LAZY:
        importlib.import_module(_LAZY[kind])
    try:
        return _REGISTRY[kind]  # type: ignore[return-value]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown agent kind {kind!r}; known kinds: {', '.join(kinds())}"
        ) from None


_COMMON = frozenset({"self", "observation_space", "action_space", "seed", "layout"})


def presets(kind: str) -> dict[str, dict[str, Any]]:
    """The named parameter presets of ``kind`` (``Agent.PRESETS``), e.g. DDPG's ``paper``."""
    return agent_class(kind).PRESETS


def param_defaults(kind: str, preset: str | None = None) -> dict[str, Any]:
    """The parameters ``agents.make(kind, ...)`` accepts beyond the common ones, with their
    defaults (``inspect.Parameter.empty`` for a required one), or with ``preset``'s values
    where it sets them. A kind with presets also accepts ``preset`` (default None).

    A constructor that ends in ``**kwargs`` passes them to its base class (pi-DDPG adds the
    refiner's parameters to DDPG's), so the base classes' parameters count too.

    Raises:
        ValueError: ``preset`` is not one of the kind's presets.
    """
    defaults: dict[str, Any] = {}
    named = presets(kind)
    if named:
        defaults["preset"] = None
    if preset is not None and preset not in named:
        raise ValueError(
            f"{kind}: unknown preset {preset!r}; known: {', '.join(sorted(named)) or 'none'}"
        )
    for cls in agent_class(kind).__mro__:
        init = cls.__dict__.get("__init__")
        if init is None:
            continue
        params = inspect.signature(init).parameters
        for name, p in params.items():
            if name in _COMMON or p.kind in (p.VAR_KEYWORD, p.VAR_POSITIONAL):
                continue
            defaults.setdefault(name, p.default)
        if not any(p.kind is p.VAR_KEYWORD for p in params.values()):
            break
    if preset is not None:
        defaults.update(named[preset])
    return defaults


def param_names(kind: str) -> tuple[str, ...]:
    """The parameters ``agents.make(kind, ...)`` accepts beyond the common ones."""
    return tuple(param_defaults(kind))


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
    """Build an agent of ``kind``. Unknown parameters are a ValueError naming them.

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
    unknown = sorted(set(params) - set(param_names(kind)))
    if unknown:
        raise ValueError(
            f"{kind}: unknown parameter(s) {', '.join(unknown)}; "
            f"known: {', '.join(param_names(kind)) or 'none'}"
        )
    preset = params.pop("preset", None)
    if preset is not None:
        if not isinstance(preset, str) or preset not in cls.PRESETS:
            raise ValueError(
                f"{kind}: preset must be one of {', '.join(sorted(cls.PRESETS))}, got {preset!r}"
            )
        params = {**cls.PRESETS[preset], **params}
    return cls(observation_space, action_space, seed=seed, layout=layout, **params)


def load(path: str | Path) -> Agent:
    """Restore an agent written by ``Agent.save``."""
    path = Path(path)
    if path.is_dir():
        loader = getattr(agent_class(_dir_kind(path)), "load_dir", None)
        if loader is None:
            raise ValueError(f"{path}: not an agent checkpoint")
        return loader(path)
    with open(path, "rb") as fh:
        blob = pickle.load(fh)
    if not isinstance(blob, dict) or "agent" not in blob:
        raise ValueError(f"{path}: not an agent checkpoint")
    return blob["agent"]


def _dir_kind(path: Path) -> str:
    meta = path / "kind.txt"
    if not meta.exists():
        raise ValueError(f"{path}: not an agent checkpoint (no kind.txt)")
    return meta.read_text().strip()
