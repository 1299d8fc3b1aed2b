"""Scenario files: a market plus a lineup of platform policies, validated once at load.

A scenario is read from YAML by ``load_scenario`` into frozen dataclasses. Everything a run
needs is checked there, so a typo fails before the first episode with the dotted path of the
bad field (``platforms.platform_2.params.ratio: must lie in [0, 1], got 1.5``):

- unknown keys at every level (with the closest known key suggested),
- wrong types (``true`` is not an integer, ``"3"`` is not a number),
- bad ranges (negative episodes, ``patience < 1``, fares <= 0, ...),
- unknown agent kinds and parameters, and parameter values the agent itself rejects: every
  agent is built once against the real observation and action spaces of the scenario's market,
- platform names the market does not have, a focal platform outside the lineup,
- a missing scenario file, YAML syntax errors (with the line), a missing profile or checkpoint.

Relative paths in a scenario (``market.profile`` when it names a ``.npz`` file, each platform's
``checkpoint``) are relative to the folder of the YAML file; ``Scenario.to_dict`` writes them
absolute, so a run's ``config.yaml`` loads from anywhere. ``output.dir`` is relative to the
working directory of the run. The schema, with every default and range, is in
``docs/scenarios.md``.
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from marketsim.fields import (
    ScenarioError,
    as_bool,
    as_int,
    as_mapping,
    as_number,
    as_str,
    read_yaml,
    unknown_message,
)

if TYPE_CHECKING:  # the env imports heavy modules; scenario.py stays importable without it
    from marketsim.env import MarketEnv

DEFAULT_PROFILE = "beijing"
DEFAULT_MATCHING = "priority"
DEFAULT_ENTRY = "default"  # the ``platforms`` entry applied to every platform not listed
TYPE3_BILLING = ("discount", "standard")


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class FaresConfig:
    """Fare overrides (``market.fares``); a None field keeps the profile's value.

    Attributes:
        base: fare of a zero-distance Standard trip, > 0 (normalised so f(1) = 1 by default).
        per_distance: Standard fare per unit of grid distance, > 0.
        discount_factor: Discount fare / Standard fare, in (0, 1].
        type3_on_billing: how a type 3 order served by an option-on driver is billed,
            ``"discount"`` or ``"standard"``.
    """

    base: float | None = None
    per_distance: float | None = None
    discount_factor: float | None = None
    type3_on_billing: str | None = None

    def overrides(self) -> dict[str, Any]:
        """The fields that were set, as keyword arguments of ``marketsim.core.fares.Fares``."""
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


@dataclass(frozen=True)
class MarketConfig:
    """The market: city profile, episode length, integrator rule and fares.

    Attributes:
        profile: a built-in profile name, or the absolute path of a profile ``.npz``.
        horizon: intervals (of the profile's length, 15 minutes in the built-in ones) per
            episode; None = the profile's whole day.
        matching: name of the integrator's matching rule.
        patience: intervals an unmatched order waits before it expires, >= 1.
        fares: fare overrides.
    """

    profile: str = DEFAULT_PROFILE
    horizon: int | None = None
    matching: str = DEFAULT_MATCHING
    patience: int = 1
    fares: FaresConfig = field(default_factory=FaresConfig)


@dataclass(frozen=True)
class PlatformConfig:
    """One platform's policy.

    Attributes:
        agent: agent kind (``agents.kinds()``).
        params: the agent's parameters, with its defaults filled in. Treat as read-only.
        learn: whether the agent explores and learns during the run (learner kinds only).
        checkpoint: absolute path of a saved agent (``Agent.save``) to start from, or None.
    """

    agent: str
    params: dict[str, Any] = field(default_factory=dict)
    learn: bool = False
    checkpoint: str | None = None


@dataclass(frozen=True)
class TrainingConfig:
    """Training budget. Attributes: episodes (>= 0) played by ``marketsim run``;
    checkpoint_every (>= 0, 0 = never): episodes between agent checkpoints."""

    episodes: int = 10
    checkpoint_every: int = 10


@dataclass(frozen=True)
class EvaluationConfig:
    """Evaluation budget. Attributes: episodes (>= 0) of an evaluation without exploration."""

    episodes: int = 5


@dataclass(frozen=True)
class OutputConfig:
    """Where runs go. Attributes: dir, relative to the working directory of the run."""

    dir: str = "runs"


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Build it with ``load_scenario`` or ``Scenario.from_dict``.

    Attributes:
        name: scenario name (the file stem unless given); names the run folder.
        seed: root seed (>= 0) of every random stream of a run.
        market: the market.
        focal: the platform the report and progress bar centre on.
        platforms: every platform of the market, in the market's order, with its policy.
        training: training budget.
        evaluation: evaluation budget.
        output: output location.
        source: the file the scenario was read from (not part of equality).
    """

    name: str
    seed: int
    market: MarketConfig
    focal: str
    platforms: dict[str, PlatformConfig]
    training: TrainingConfig = field(default_factory=TrainingConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    source: Path | None = field(default=None, compare=False, repr=False)

    @property
    def learners(self) -> tuple[str, ...]:
        """The platforms that learn during a run."""
        return tuple(p for p, cfg in self.platforms.items() if cfg.learn)

    def to_dict(self) -> dict[str, Any]:
        """The resolved scenario as plain YAML-ready data; ``from_dict`` of it gives it back."""
        market: dict[str, Any] = {
            "profile": self.market.profile,
            "horizon": self.market.horizon,
            "matching": self.market.matching,
            "patience": self.market.patience,
        }
        fares = self.market.fares.overrides()
        if fares:
            market["fares"] = fares
        platforms: dict[str, Any] = {}
        for name, cfg in self.platforms.items():
            entry: dict[str, Any] = {"agent": cfg.agent, "params": dict(cfg.params)}
            entry["learn"] = cfg.learn
            if cfg.checkpoint is not None:
                entry["checkpoint"] = cfg.checkpoint
            platforms[name] = entry
        return {
            "name": self.name,
            "seed": self.seed,
            "market": market,
            "focal": self.focal,
            "platforms": platforms,
            "training": dataclasses.asdict(self.training),
            "evaluation": dataclasses.asdict(self.evaluation),
            "output": dataclasses.asdict(self.output),
        }

    def to_yaml(self) -> str:
        """``to_dict`` as YAML text."""
        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=False)

    @classmethod
    def from_dict(
        cls,
        data: Any,
        *,
        base_dir: str | Path | None = None,
        name: str | None = None,
        source: str | Path | None = None,
    ) -> Scenario:
        """Validate scenario data (as parsed from YAML).

        Args:
            data: the parsed mapping.
            base_dir: folder relative paths are resolved against (default: the working dir).
            name: default scenario name when ``data`` has none (``load_scenario`` passes the
                file stem).
            source: the file the data came from, recorded in ``Scenario.source`` and errors.

        Raises:
            ScenarioError: naming the dotted path of the first bad field.
        """
        try:
            return _parse(data, Path(base_dir or Path.cwd()), name, source)
        except ScenarioError as err:
            if err.file is None and source is not None:
                err.file = Path(source)
            raise


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario YAML file.

    Raises:
        ScenarioError: the file is missing or unreadable, is not valid YAML (the message gives
            the line), or a field is invalid (the message gives its dotted path).
    """
    path = Path(path)
    data = read_yaml(path, "scenario", ScenarioError)
    return Scenario.from_dict(data, base_dir=path.parent, name=path.stem, source=path)


def make_env(scenario_or_path: Scenario | str | Path, **overrides: Any) -> MarketEnv:
    """The ``MarketEnv`` of a scenario's market.

    Args:
        scenario_or_path: a ``Scenario`` or the path of a scenario file.
        **overrides: ``MarketEnv`` keyword arguments that replace the scenario's
            (``horizon=8``, ``render_mode="rgb_array"``, ...).
    """
    scenario = (
        scenario_or_path
        if isinstance(scenario_or_path, Scenario)
        else load_scenario(scenario_or_path)
    )
    from marketsim.env import MarketEnv

    kwargs = _env_kwargs(scenario.market)
    kwargs.update(overrides)
    return MarketEnv(**kwargs)


def agent_seed(root_seed: int, platform_index: int) -> int:
    """Seed of the agent of the ``platform_index``-th platform (0-based) in a run.

    Derived with ``np.random.SeedSequence(root_seed, spawn_key=(1, platform_index))`` so every
    platform's generators are independent of the others' and of the env's (spawn key 0).
    """
    seq = np.random.SeedSequence(root_seed, spawn_key=(1, platform_index))
    return int(seq.generate_state(1, dtype=np.uint32)[0])


def episode_seed(root_seed: int, episode: int) -> int:
    """Env seed of episode ``episode`` (0-based) in a run: ``SeedSequence(root_seed,
    spawn_key=(0, episode))``. Two runs with one root seed face the same order arrivals in
    episode e whatever their policies (common random numbers)."""
    seq = np.random.SeedSequence(root_seed, spawn_key=(0, episode))
    return int(seq.generate_state(1, dtype=np.uint32)[0])


def evaluation_seed(root_seed: int, day: int) -> int:
    """Env seed of evaluation day ``day`` (0-based): ``SeedSequence(root_seed,
    spawn_key=(2, day))``. Spawn key 2 keeps evaluation days apart from the training episodes
    (key 0) and the agents' streams (key 1), so a policy is never scored on a day it trained on;
    every policy evaluated with one root seed faces the same days (common random numbers)."""
    seq = np.random.SeedSequence(root_seed, spawn_key=(2, day))
    return int(seq.generate_state(1, dtype=np.uint32)[0])


def agent_layout(env: Any) -> Any:
    """The ``agents.ObservationLayout`` of a ``MarketEnv``'s grid observations."""
    from agents import ObservationLayout

    return ObservationLayout.of_env(env)


def build_agent(
    env: Any, platform: str, cfg: PlatformConfig, seed: int | None
) -> Any:  # -> agents.Agent
    """The agent of ``platform`` as configured: restored from ``cfg.checkpoint`` if given,
    otherwise ``agents.make(cfg.agent, ..., seed=seed, layout=..., **cfg.params)``."""
    import agents

    if cfg.checkpoint is not None:
        agent = agents.load(cfg.checkpoint)
        if agent.kind != cfg.agent:
            raise ScenarioError(
                f"platforms.{platform}.checkpoint",
                f"holds a {agent.kind!r} agent, but the platform's agent is {cfg.agent!r}",
            )
        return agent
    return agents.make(
        cfg.agent,
        env.observation_space(platform),
        env.action_space(platform),
        seed=seed,
        layout=agent_layout(env),
        **cfg.params,
    )


# --------------------------------------------------------------------------- parsing


def _known(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls) if f.name != "source")


def _parse(data: Any, base_dir: Path, default_name: str | None, source: Any) -> Scenario:
    top = as_mapping(data, "", _known(Scenario))
    name = as_str(top["name"], "name") if "name" in top else (default_name or "scenario")
    if "/" in name or "\\" in name or name in (".", ".."):
        raise ScenarioError("name", f"must not contain path separators, got {name!r}")
    seed = as_int(top.get("seed", 0), "seed", minimum=0)
    market = _parse_market(top.get("market", {}), base_dir)
    training = _parse_counts(top.get("training", {}), "training", TrainingConfig)
    evaluation = _parse_counts(top.get("evaluation", {}), "evaluation", EvaluationConfig)
    output = _parse_output(top.get("output", {}))

    # The market fixes the platforms and the spaces every agent is checked against.
    env = _build_env(market)
    possible = tuple(env.possible_agents)
    if "platforms" not in top:
        raise ScenarioError(
            "platforms",
            f"missing; give each of {', '.join(possible)} an agent, or a {DEFAULT_ENTRY!r} entry",
        )
    platforms = _parse_platforms(top["platforms"], possible, env, base_dir, seed)

    focal = as_str(top["focal"], "focal") if "focal" in top else possible[0]
    if focal not in platforms:
        raise ScenarioError("focal", unknown_message(focal, list(platforms), "platform"))
    return Scenario(
        name=name,
        seed=seed,
        market=market,
        focal=focal,
        platforms=platforms,
        training=training,
        evaluation=evaluation,
        output=output,
        source=None if source is None else Path(source),
    )


def _parse_market(value: Any, base_dir: Path) -> MarketConfig:
    section = as_mapping(value, "market", _known(MarketConfig))
    profile = _parse_profile(section.get("profile", DEFAULT_PROFILE), base_dir)
    horizon = section.get("horizon")
    if horizon is not None:
        horizon = as_int(horizon, "market.horizon", minimum=1)
    matching = as_str(section.get("matching", DEFAULT_MATCHING), "market.matching")
    patience = as_int(section.get("patience", 1), "market.patience", minimum=1)
    fares = _parse_fares(section.get("fares", {}))
    return MarketConfig(profile, horizon, matching, patience, fares)


def _parse_profile(value: Any, base_dir: Path) -> str:
    profile = as_str(value, "market.profile")
    builtin = _builtin_profiles()
    if profile in builtin:
        return profile
    looks_like_path = profile.endswith(".npz") or "/" in profile or "\\" in profile
    if not looks_like_path:
        raise ScenarioError(
            "market.profile",
            unknown_message(profile, list(builtin), "built-in profile")
            + "; or give the path of a profile .npz file",
        )
    path = (base_dir / Path(profile).expanduser()).resolve()
    if not path.is_file():
        raise ScenarioError("market.profile", f"profile file not found: {path}")
    from marketsim.core import profiles

    try:
        profiles.load(path)
    except profiles.ProfileError as err:
        raise ScenarioError("market.profile", str(err)) from None
    return str(path)


def _builtin_profiles() -> tuple[str, ...]:
    """Names of the profiles shipped with the package."""
    from marketsim.core import profiles

    return tuple(profiles.BUILTIN)


def _parse_fares(value: Any) -> FaresConfig:
    section = as_mapping(value, "market.fares", _known(FaresConfig))
    given: dict[str, Any] = {}
    for key in ("base", "per_distance"):
        if key in section:
            given[key] = as_number(section[key], f"market.fares.{key}")
            if given[key] <= 0:
                raise ScenarioError(f"market.fares.{key}", f"must be > 0, got {given[key]}")
    if "discount_factor" in section:
        factor = as_number(section["discount_factor"], "market.fares.discount_factor")
        if not 0.0 < factor <= 1.0:
            raise ScenarioError("market.fares.discount_factor", f"must lie in (0, 1], got {factor}")
        given["discount_factor"] = factor
    if "type3_on_billing" in section:
        billing = as_str(section["type3_on_billing"], "market.fares.type3_on_billing")
        if billing not in TYPE3_BILLING:
            raise ScenarioError(
                "market.fares.type3_on_billing",
                f"must be one of {', '.join(TYPE3_BILLING)}, got {billing!r}",
            )
        given["type3_on_billing"] = billing
    return FaresConfig(**given)


def _parse_counts(value: Any, path: str, cls: type) -> Any:
    section = as_mapping(value, path, _known(cls))
    defaults = cls()
    counts = {
        key: as_int(section.get(key, getattr(defaults, key)), f"{path}.{key}", minimum=0)
        for key in _known(cls)
    }
    return cls(**counts)


def _parse_output(value: Any) -> OutputConfig:
    section = as_mapping(value, "output", _known(OutputConfig))
    return OutputConfig(dir=as_str(section.get("dir", OutputConfig.dir), "output.dir"))


def _env_kwargs(market: MarketConfig) -> dict[str, Any]:
    """``MarketEnv`` keyword arguments of a market config."""
    from marketsim.core import profiles

    profile = profiles.get(market.profile)  # built-ins are cached; files are read each time
    return {
        "profile": profile,
        "horizon": market.horizon,
        "matching": market.matching,
        "fares": _fares(market.fares, profile),
        "patience": market.patience,
    }


def _fares(fares: FaresConfig, profile: Any) -> Any:
    """The profile's ``Fares`` with the scenario's overrides applied, or None if there are none."""
    overrides = fares.overrides()
    if not overrides:
        return None
    return dataclasses.replace(profile.fares, **overrides)


def _build_env(market: MarketConfig) -> Any:
    from marketsim.env import MarketEnv

    try:
        return MarketEnv(**_env_kwargs(market))
    except (ValueError, TypeError, KeyError) as err:
        message = _message(err)
        # Point at the market key the env complains about, if its message names one.
        lowered = message.lower()
        named = [(lowered.find(k), k) for k in _known(MarketConfig) if k in lowered]
        key = min(named)[1] if named else None
        raise ScenarioError(f"market.{key}" if key else "market", message) from None


def _parse_platforms(
    value: Any, possible: tuple[str, ...], env: Any, base_dir: Path, seed: int
) -> dict[str, PlatformConfig]:
    section = as_mapping(value, "platforms")
    for key in section:
        if key not in possible and key != DEFAULT_ENTRY:
            raise ScenarioError(
                f"platforms.{key}",
                unknown_message(key, possible, "platform") + f", or {DEFAULT_ENTRY!r} for the rest",
            )
    missing = [p for p in possible if p not in section]
    if missing and DEFAULT_ENTRY not in section:
        raise ScenarioError(
            "platforms",
            f"no agent for {', '.join(missing)}; list them or add a {DEFAULT_ENTRY!r} entry",
        )
    platforms: dict[str, PlatformConfig] = {}
    for index, platform in enumerate(possible):
        key = platform if platform in section else DEFAULT_ENTRY
        path = f"platforms.{key}"
        cfg = _parse_platform(section[key], path, base_dir)
        _check_agent(cfg, path, platform, env, agent_seed(seed, index))
        platforms[platform] = cfg
    return platforms


def _parse_platform(value: Any, path: str, base_dir: Path) -> PlatformConfig:
    import agents

    entry = as_mapping(value, path, _known(PlatformConfig))
    if "agent" not in entry:
        raise ScenarioError(f"{path}.agent", f"missing; known kinds: {', '.join(agents.kinds())}")
    kind = as_str(entry["agent"], f"{path}.agent")
    if kind not in agents.kinds():
        raise ScenarioError(f"{path}.agent", unknown_message(kind, agents.kinds(), "agent kind"))
    params = _parse_params(entry.get("params", {}), f"{path}.params", kind)
    learn = as_bool(entry.get("learn", False), f"{path}.learn")
    if learn and not agents.agent_class(kind).learns:
        learners = [k for k in agents.kinds() if agents.agent_class(k).learns]
        raise ScenarioError(
            f"{path}.learn",
            f"{kind!r} does not learn; learn: true needs a learner kind "
            f"({', '.join(learners) or 'none registered'})",
        )
    checkpoint = entry.get("checkpoint")
    if checkpoint is not None:
        resolved = (
            base_dir / Path(as_str(checkpoint, f"{path}.checkpoint")).expanduser()
        ).resolve()
        if not resolved.exists():
            raise ScenarioError(f"{path}.checkpoint", f"checkpoint not found: {resolved}")
        checkpoint = str(resolved)
    return PlatformConfig(agent=kind, params=params, learn=learn, checkpoint=checkpoint)


# Values a parameter may take, judged by the type of its default in the agent's constructor.
_PARAM_CHECKS: tuple[tuple[type, Callable[[Any, str], Any]], ...] = (
    (bool, as_bool),
    (int, as_int),
    (float, as_number),
    (str, as_str),
)


def _parse_params(value: Any, path: str, kind: str) -> dict[str, Any]:
    import agents

    names = tuple(agents.param_defaults(kind))
    given = as_mapping(value, path, names)
    preset = given.get("preset")
    if preset is not None:
        preset = as_str(preset, f"{path}.preset")
        known = agents.presets(kind)
        if preset not in known:
            raise ScenarioError(f"{path}.preset", unknown_message(preset, tuple(known), "preset"))
    # A preset's values stand in for the defaults; the resolved params keep its name too.
    defaults = agents.param_defaults(kind, preset)
    params: dict[str, Any] = {}
    for name in names:
        default = defaults[name]
        if name in given:
            params[name] = _check_param(given[name], f"{path}.{name}", default)
        elif _plain(default):
            # Resolved: config.yaml shows every value the agent runs with.
            params[name] = list(default) if isinstance(default, tuple) else default
    return params


def _check_param(value: Any, path: str, default: Any) -> Any:
    if default is inspect.Parameter.empty or default is None:
        return value
    for kind, check in _PARAM_CHECKS:
        if isinstance(default, kind):
            return check(value, path)
    return value


def _plain(value: Any) -> bool:
    """Whether ``value`` writes to YAML and reads back equal."""
    if value is None or isinstance(value, bool | int | float | str):
        return value is not inspect.Parameter.empty
    if isinstance(value, list | tuple):
        return all(_plain(v) for v in value)
    if isinstance(value, Mapping):
        return all(isinstance(k, str) and _plain(v) for k, v in value.items())
    return False


def _check_agent(cfg: PlatformConfig, path: str, platform: str, env: Any, seed: int) -> None:
    """Build the agent once, so values its constructor rejects fail at load, with their path."""
    if cfg.checkpoint is not None:
        return  # restored, not built; the kind is checked when the run loads it
    try:
        build_agent(env, platform, cfg, seed)
    except (ValueError, TypeError, KeyError) as err:
        message = _message(err)
        # Agents word their errors "<kind>: <param> <problem>"; point at the parameter.
        prefix = f"{cfg.agent}: "
        if message.startswith(prefix):
            message = message[len(prefix) :]
        first, _, rest = message.partition(" ")
        if first in cfg.params and rest:
            raise ScenarioError(f"{path}.params.{first}", rest) from None
        raise ScenarioError(f"{path}.params" if cfg.params else f"{path}.agent", message) from None


def _message(err: BaseException) -> str:
    # KeyError's str() adds quotes around its message.
    return str(err.args[0]) if isinstance(err, KeyError) and err.args else str(err)
