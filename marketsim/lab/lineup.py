"""Building what a scenario describes: the env of its market and the agent of each platform.

``PlatformConfig`` is one platform's agent spec (a scenario's ``platforms`` entry, a
tournament's entrant or background): the kind, resolved (a class of a user's file made
absolute), its params validated by the kind's model. ``marketsim.lab.scenario`` validates a
scenario with these (every agent is built once against the market's real spaces, so what only
the spaces can show fails at load); runs, evaluations and tournaments build their lineups with
them. They take any market and platform spec with the fields of ``scenario.MarketConfig`` and
``PlatformConfig`` (``MarketSpec``, ``AgentSpec``), so this module sits below the models that
use it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

from pydantic import Field, ValidationInfo

import agents
from agents import ObservationLayout
from agents.checkpoint import CheckpointError
from marketsim.core import profiles
from marketsim.env import MarketEnv
from marketsim.lab.configfile import ScenarioError
from marketsim.lab.seeding import agent_seed
from marketsim.schema import (
    Config,
    ConfigError,
    Flag,
    Mapping,
    Text,
    base_dir,
    settle,
    unknown_message,
    validate,
)

DEFAULT_ENTRY = "default"  # the ``platforms`` entry applied to every platform not listed


class MarketSpec(Protocol):
    """A validated market section (``scenario.MarketConfig``)."""

    profile: str
    horizon: int | None
    matching: str
    patience: int
    fares: Any  # has ``overrides()``: the fare fields set


class AgentSpec(Protocol):
    """A validated platform entry (``scenario.PlatformConfig``)."""

    agent: str
    params: dict[str, Any]
    checkpoint: str | None
    trusted: bool


class PlatformConfig(Config):
    """One platform's policy. ``params`` is validated by the kind's own model
    (``agents.param_model(agent)``) and holds every parameter, defaults filled in.

    Attributes:
        agent: agent kind (``agents.kinds()``), or a class path (``module:Class``, or
            ``file.py:Class`` with the file's path absolute).
        params: the agent's parameters, resolved. Treat as read-only.
        learn: whether the agent explores and learns during the run (learner kinds only).
        checkpoint: absolute path of a saved agent (``Agent.save``) to start from, or None.
        trusted: whether a checkpoint that can run code while it loads may be loaded.
    """

    agent: Text() = Field(
        description="an agent kind: `always_accept`, `fixed_ratio`, `threshold`, `ddpg`, "
        "`pi_ddpg`, or an installed package's (`marketsim agents` lists them); or a class of "
        "your own, `package.module:ClassName` or `path/to/file.py:ClassName` (**relative to "
        "the YAML file's folder**; `docs/agents.md`)"
    )
    params: Mapping() = Field(
        default_factory=dict,
        description="the kind's parameters (below; `agents.param_names(kind)`), checked by the "
        "kind's model; unknown names are an error. The agent is then built once at load "
        "against the market's real observation and action spaces. The resolved scenario lists "
        "every parameter, defaults filled in",
        json_schema_extra={"shown": "`{}`"},
    )
    learn: Flag() = Field(
        False,
        description="`true` only for learner kinds (`ddpg`, `pi_ddpg`, a class of your own "
        "that learns): the agent explores "
        "(`act(obs, explore=True)`) and learns (`observe(...)`) during the run. Otherwise it "
        "only acts",
    )
    checkpoint: Text(optional=True) = Field(
        None,
        description="path of a saved agent (`Agent.save`, a file or folder), relative to the "
        "YAML file's folder; must exist. The run restores this agent instead of building a "
        "fresh one; it must be of kind `agent`, and `params` is then ignored. For `sb3`, the "
        "model zip (SB3's `model.save`), loaded with `params`",
        json_schema_extra={"shown": "none"},
    )
    trusted: Flag() = Field(
        False,
        description="load a checkpoint that can run code: an SB3 zip, or an old pickle-based "
        "marketsim checkpoint; only for files you trust (`--trust-checkpoints` trusts every "
        "one of a command)",
    )

    @classmethod
    def _prepare(cls, data: dict[str, Any]) -> dict[str, Any]:
        if "agent" not in data:
            raise ConfigError("agent", f"missing; known kinds: {', '.join(agents.kinds())}")
        kind = data["agent"]  # a class path is resolved once the file's folder is known
        if isinstance(kind, str) and kind.strip() and ":" not in kind:
            if kind not in agents.kinds():
                message = unknown_message(kind, agents.kinds(), "agent kind")
                raise ConfigError("agent", f"{message}; or a class: {agents.user.CLASS_PATHS}")
        return data

    @classmethod
    def _resolve(cls, cfg: Any, info: ValidationInfo, given: Any) -> Any:
        """The validated entry with its kind resolved (a class's file made absolute), its
        params by the kind's model, its checkpoint made absolute (``given``: the raw entry)."""
        try:
            kind = agents.resolve_kind(cfg.agent, base_dir(info))
            agent_class = agents.agent_class(kind)
        except ValueError as err:
            raise ConfigError("agent", str(err)) from None
        params = validate(  # the context gives a kind's own paths their base folder
            agent_class.Params, cfg.params, context=info.context, prefix="params"
        )
        if cfg.learn and not agent_class.learns:
            learners = [k for k in agents.kinds(plugins=False) if agents.agent_class(k).learns]
            raise ConfigError(
                "learn",
                f"{kind!r} does not learn; learn: true needs a learner kind "
                f"({', '.join(learners) or 'none registered'})",
            )
        checkpoint = cfg.checkpoint
        if checkpoint is not None:
            resolved = (base_dir(info) / Path(checkpoint).expanduser()).resolve()
            if not resolved.exists():
                raise ConfigError("checkpoint", f"checkpoint not found: {resolved}")
            checkpoint = str(resolved)
        params = params.model_dump(mode="json")
        return settle(cfg, agent=kind, params=params, checkpoint=checkpoint)


def env_kwargs(market: MarketSpec) -> dict[str, Any]:
    """``MarketEnv`` keyword arguments of a market section."""
    profile = profiles.get(market.profile)  # built-ins are cached; files are read each time
    overrides = market.fares.overrides()
    return {
        "profile": profile,
        "horizon": market.horizon,
        "matching": market.matching,
        "fares": profile.fares.replace(**overrides) if overrides else None,
        "patience": market.patience,
    }


def build_env(market: MarketSpec) -> MarketEnv:
    """The market's env; every value it takes was checked by ``MarketConfig``, so what it
    still rejects (fares the profile's own make impossible, say) concerns the market as a
    whole.

    Raises:
        ConfigError: under ``market``.
    """
    try:
        return MarketEnv(**env_kwargs(market))
    except (ValueError, TypeError) as err:
        raise ConfigError("market", str(err)) from None


def agent_layout(env: Any) -> Any:
    """The ``agents.ObservationLayout`` of a ``MarketEnv``'s grid observations."""
    return ObservationLayout.of_env(env)


def trust(cfg: AgentSpec) -> bool | None:
    """What a spec says of checkpoints that can run code: True with ``trusted: true``, else
    None (``agents.load``'s default: ``MARKETSIM_TRUST_CHECKPOINTS``, ``--trust-checkpoints``)."""
    return True if cfg.trusted else None


def restores(cfg: AgentSpec) -> bool:
    """Whether the spec's agent is restored by ``agents.load`` from ``cfg.checkpoint``; not
    when there is none, nor for a kind that reads its own file (``Agent.own_checkpoint``)."""
    return cfg.checkpoint is not None and not agents.agent_class(cfg.agent).own_checkpoint


def build_agent(env: Any, platform: str, cfg: AgentSpec, seed: int | None) -> Any:
    """The agent (an ``agents.Agent``) of ``platform`` as configured: restored from
    ``cfg.checkpoint`` if given (``load_checked``), otherwise ``agents.make(cfg.agent, ...,
    seed=seed, layout=..., **cfg.params)``; a kind that reads its own file
    (``Agent.own_checkpoint``, ``sb3``) is made with ``checkpoint=`` and ``trusted=`` too."""
    if restores(cfg):
        try:
            return load_checked(cfg.checkpoint, cfg.agent, env, platform, trusted=trust(cfg))
        except ValueError as err:
            raise ScenarioError(f"platforms.{platform}.checkpoint", str(err)) from None
    try:
        return make_agent(env, platform, cfg, seed)
    except CheckpointError as err:  # a kind's own file (sb3's zip) changed since the check
        raise ScenarioError(f"platforms.{platform}.checkpoint", str(err)) from None


def make_agent(env: Any, platform: str, cfg: AgentSpec, seed: int | None) -> Any:
    """``agents.make`` of a spec that is not restored (``restores``)."""
    own = {}
    if agents.agent_class(cfg.agent).own_checkpoint:
        own = {"checkpoint": cfg.checkpoint, "trusted": trust(cfg)}
    agent = agents.make(
        cfg.agent,
        env.observation_space(platform),
        env.action_space(platform),
        seed=seed,
        layout=agent_layout(env),
        **own,
        **cfg.params,
    )
    return seated(agent, env, platform)


def seated(agent: Any, env: Any, platform: str) -> Any:
    """``agent``, told its seat in ``env`` (``Agent.describe_market``: a process agent's
    ``init`` message says it)."""
    agent.describe_market(
        platform=platform, horizon=int(env.horizon), interval_minutes=env.interval_minutes
    )
    return agent


def load_checked(
    path: str | Path, kind: str, env: Any, platform: str, *, trusted: bool | None = None
) -> Any:
    """``agents.load(path, trusted=trusted)``, checked against what will use it: the agent
    ``kind`` and the platform's observation and action shapes in ``env``.

    Raises:
        agents.checkpoint.CheckpointError: one line naming the file: damaged, not a
            checkpoint, an old format not trusted, another kind, or other shapes.
    """
    agent = agents.load(path, trusted=trusted)
    if agent.kind != kind:
        raise CheckpointError(f"{path}: holds a {agent.kind!r} agent, expected {kind!r}")
    for what, mine, theirs in (
        ("observation", agent.observation_space, env.observation_space(platform)),
        ("action", agent.action_space, env.action_space(platform)),
    ):
        if tuple(mine.shape) != tuple(theirs.shape):
            raise CheckpointError(
                f"{path}: made for {what}s of shape {tuple(mine.shape)}, {platform} has "
                f"{tuple(theirs.shape)}"
            )
    return seated(agent, env, platform)


def resolve_lineup(given: dict[str, Any], env: Any, seed: int) -> dict[str, Any]:
    """Every platform of the market (``env.possible_agents``, in its order) with its entry of
    ``given`` (``DEFAULT_ENTRY`` for those not listed), each agent built once against the
    market's spaces with the seed a run gives it.

    Raises:
        ConfigError: a platform the market does not have, one without an entry, or an agent
            that cannot be built (under ``platforms.<entry>``).
    """
    possible = tuple(env.possible_agents)
    for key in given:
        if key not in possible and key != DEFAULT_ENTRY:
            raise ConfigError(
                f"platforms.{key}",
                unknown_message(key, possible, "platform") + f", or {DEFAULT_ENTRY!r} for the rest",
            )
    missing = [p for p in possible if p not in given]
    if missing and DEFAULT_ENTRY not in given:
        raise ConfigError(
            "platforms",
            f"no agent for {', '.join(missing)}; list them or add a {DEFAULT_ENTRY!r} entry",
        )
    platforms: dict[str, Any] = {}
    for index, platform in enumerate(possible):
        key = platform if platform in given else DEFAULT_ENTRY
        cfg = given[key]
        check_agent(cfg, f"platforms.{key}", platform, env, agent_seed(seed, index))
        platforms[platform] = cfg
    return platforms


def check_agent(cfg: AgentSpec, path: str, platform: str, env: Any, seed: int) -> None:
    """Build the agent once, so what only the market's spaces can show fails at load.

    Raises:
        ConfigError: under ``path`` (``path.params.<name>`` for a bad parameter,
            ``path.checkpoint`` for a checkpoint that does not fit).
    """
    try:
        if restores(cfg):  # restored, not built: integrity, kind and shapes
            load_checked(cfg.checkpoint, cfg.agent, env, platform, trusted=trust(cfg))
            return
        make_agent(env, platform, cfg, seed)
    except agents.ParamsError as err:
        raise ConfigError(
            f"{path}.params.{err.field}" if err.field else path, err.problem
        ) from None
    except (ValueError, TypeError, KeyError) as err:
        message = str(err.args[0]) if isinstance(err, KeyError) and err.args else str(err)
        where = f"{path}.checkpoint" if cfg.checkpoint is not None else path
        raise ConfigError(where, message) from None
