"""Scenario files: a market plus a lineup of platform policies, validated once at load.

A scenario is read from YAML by ``load_scenario`` into frozen, typed models
(``marketsim.schema``). Everything a run needs is checked there, so a typo fails before the
first episode with the dotted path of the bad field (``platforms.platform_2.params.ratio: must
lie in [0, 1], got 1.5``):

- unknown keys at every level (with the closest known key suggested),
- wrong types (``true`` is not an integer, ``"3"`` is not a number),
- bad ranges (negative episodes, ``patience < 1``, fares <= 0, ...),
- unknown agent kinds, and each platform's ``params`` by its kind's own model
  (``agents.param_model(kind)``: a union of the registered kinds, discriminated on ``agent``,
  resolved through the registry so a kind registered later joins it); then every agent is
  built once against the real observation and action spaces of the scenario's market,
- platform names the market does not have, a focal platform outside the lineup,
- a missing scenario file, YAML syntax errors (with the line), a missing profile or checkpoint.

Relative paths in a scenario (``market.profile`` when it names a ``.npz`` file, each platform's
``checkpoint``) are relative to the folder of the YAML file; ``Scenario.to_dict`` writes them
absolute, so a run's ``config.yaml`` loads from anywhere. ``output.dir`` is relative to the
working directory of the run. The schema, with every default and range, is in
``docs/scenarios.md``, whose tables are generated from these models
(``python -m marketsim.lab.docs_tables``).

A changed copy is ``scenario.with_({"training.episodes": 3})``: dotted keys as ``marketsim
run --set`` takes them, validated as the file is. Building the env and the agents of a
scenario is ``marketsim.lab.lineup``'s job; the seeds of a run are ``marketsim.lab.seeding``'s.
"""

from __future__ import annotations

from collections.abc import Mapping as MappingOf
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml
from pydantic import Field, PrivateAttr, ValidationInfo

from marketsim.core import profiles
from marketsim.core.fares import BILLING_CHOICES
from marketsim.core.integrator import MATCHERS
from marketsim.env import MarketEnv
from marketsim.lab.configfile import ScenarioError, apply_settings, read_yaml, set_keys
from marketsim.lab.lineup import (  # PlatformConfig: one platform's agent spec
    DEFAULT_ENTRY,
    PlatformConfig,
    build_env,
    env_kwargs,
    resolve_lineup,
)
from marketsim.schema import (
    Choice,
    Config,
    ConfigError,
    Integer,
    Integers,
    Number,
    Text,
    base_dir,
    settle,
    type_name,
    unknown_message,
    validate,
)

DEFAULT_PROFILE = "beijing"
DEFAULT_MATCHING = "priority"


# --------------------------------------------------------------------------- configuration


class FaresConfig(Config):
    """Fare overrides (``market.fares``); a null field keeps the profile's value. The ranges
    are those ``marketsim.core.fares.Fares`` enforces (``tests/test_scenario.py`` checks they
    agree)."""

    base: Number(0, low_open=True, optional=True) = Field(
        None,
        description="Fare of a zero-distance Standard trip",
        json_schema_extra={"shown": "profile's (0.6)"},
    )
    per_distance: Number(0, optional=True) = Field(
        None,
        description="Standard fare per unit of grid distance (f increases with d)",
        json_schema_extra={"shown": "profile's (0.4)"},
    )
    discount_factor: Number(0, 1, low_open=True, optional=True) = Field(
        None,
        description="Discount Express fare / Standard fare",
        json_schema_extra={"shown": "profile's (0.7)"},
    )
    type3_on_billing: Choice(BILLING_CHOICES, optional=True) = Field(
        None,
        description='how an "either" (type 3) order served by a driver with the option on is '
        "billed",
        json_schema_extra={"shown": "profile's (`discount`)"},
    )

    def overrides(self) -> dict[str, Any]:
        """The fields that were set, as keyword arguments of ``marketsim.core.fares.Fares``."""
        return {k: v for k, v in self.model_dump().items() if v is not None}


class MarketConfig(Config):
    """The market: city profile, episode length, integrator rule and fares.

    ``profile`` is resolved at validation: a built-in name stays, a ``.npz`` path becomes
    absolute (relative to the YAML file's folder) and is read once to check it.
    """

    profile: Text() = Field(
        DEFAULT_PROFILE,
        description="a built-in profile name (`beijing`: synthetic, 37 H3 cells of resolution "
        "6, 5 platforms, about 39,000 orders a day; `beijing_sparse`: the same cells at a tenth "
        "of the volume, docs/model.md), or the path of a profile `.npz` file "
        "(`marketsim.profiles.save`), **relative to the YAML file's folder**. The profile fixes "
        "the cells, the demand, the supply and the platforms' names",
    )
    horizon: Integer(1, optional=True) = Field(
        None,
        description="at most the profile's day (96). Intervals per episode (of the profile's "
        "length, 15 minutes in the built-in ones); `null` = the whole day",
    )
    matching: Choice(tuple(sorted(MATCHERS))) = Field(
        DEFAULT_MATCHING, description="the integrator's matching rule (`docs/model.md`)"
    )
    patience: Integer(1) = Field(
        1, description="intervals an unmatched order waits before it expires"
    )
    fares: FaresConfig = Field(
        default_factory=FaresConfig,
        description="overrides, each key optional; the others keep the profile's values",
        json_schema_extra={"shown": "the profile's fares"},
    )

    @classmethod
    def _resolve(cls, market: Any, info: ValidationInfo, given: Any) -> Any:
        profile = _resolve_profile(market.profile, base_dir(info))
        day = profiles.get(profile).n_intervals
        if market.horizon is not None and market.horizon > day:
            raise ConfigError(
                "horizon", f"must lie in [1, {day}] (the profile's day), got {market.horizon}"
            )
        return settle(market, profile=profile)

    def to_dict(self) -> dict[str, Any]:
        """The section as a resolved scenario writes it (fares only where overridden)."""
        section = self.model_dump(exclude={"fares"})
        fares = self.fares.overrides()
        if fares:
            section["fares"] = fares
        return section


class TrainingConfig(Config):
    """Training budget."""

    episodes: Integer(0) = Field(
        10, description="episodes (days) `marketsim run` plays; `--episodes N` overrides it"
    )
    checkpoint_every: Integer(0) = Field(
        10,
        description="episodes between checkpoints (`checkpoints/ep-<E>/`, every platform's agent "
        "and the runner's state); 0 = only after the last episode and on SIGINT / SIGTERM. "
        "`--checkpoint-every N` overrides it. See `docs/training.md`",
    )
    keep_checkpoints: Integers(1, empty=True) = Field(
        default_factory=list,
        description="episodes whose checkpoints are also written and kept beside the newest "
        "two, e.g. `[10, 20, 50]` for the refiner's gain at those points of training "
        "(`marketsim experiment`'s `refiner_gain`)",
        json_schema_extra={"shown": "`[]`"},
    )


class EvaluationConfig(Config):
    """Evaluation budget."""

    episodes: Integer(0) = Field(
        5,
        description="days of the greedy evaluation (`evaluation.csv`) at the end of `marketsim "
        "run` when a platform learns; 0 = skip it. The default of `marketsim evaluate "
        "--episodes`",
    )


class OutputConfig(Config):
    """Where runs go."""

    dir: Text() = Field(
        "runs",
        description="parent of run folders, relative to the **working directory** of the run: a "
        "run goes to `<dir>/<name>/<YYYYmmdd-HHMMSS>/` unless `--out` names its folder",
    )


class Scenario(Config):
    """A validated scenario. Build it with ``load_scenario`` or ``Scenario.from_dict``; change
    a copy with ``scenario.with_({"training.episodes": 3})``, which validates the change as
    the file is (``model_copy(update=...)`` would not).

    Attributes:
        name: scenario name (the file stem unless given); names the run folder.
        seed: root seed (>= 0) of every random stream of a run.
        market: the market.
        focal: the platform the report and progress bar centre on.
        platforms: every platform of the market, in the market's order, with its policy
            (the file's ``default`` entry given to every platform it does not list).
        training: training budget.
        evaluation: evaluation budget.
        output: output location.
        source: the file the scenario was read from (not part of equality).
    """

    name: Text(optional=True) = Field(
        None,
        description="names the run folder `runs/<name>/...`; no `/`",
        json_schema_extra={"shown": "the file's stem"},
    )
    seed: Integer(0) = Field(0, description="root of every random stream of a run (see below)")
    market: MarketConfig = Field(default_factory=MarketConfig, description="the market, below")
    focal: Text(optional=True) = Field(
        None,
        description="one of the market's platforms; the report and the progress bar centre on it",
        json_schema_extra={"shown": "the first platform (`platform_1`)"},
    )
    platforms: dict[str, PlatformConfig] = Field(
        description="the lineup, below: a platform name or `default` (every platform not "
        "listed) -> its policy"
    )
    training: TrainingConfig = Field(default_factory=TrainingConfig, description="below")
    evaluation: EvaluationConfig = Field(default_factory=EvaluationConfig, description="below")
    output: OutputConfig = Field(default_factory=OutputConfig, description="below")

    _source: Path | None = PrivateAttr(None)

    @property
    def source(self) -> Path | None:
        """The file the scenario was read from, if any."""
        return self._source

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Scenario) and self.__dict__ == other.__dict__

    __hash__ = None  # type: ignore[assignment]  (params are dicts)

    @classmethod
    def _prepare(cls, data: dict[str, Any]) -> dict[str, Any]:
        if "platforms" not in data:
            raise ConfigError(
                "platforms",
                f"missing; give each platform an agent, or a {DEFAULT_ENTRY!r} entry",
            )
        platforms = data["platforms"]
        if platforms is None:
            return {**data, "platforms": {}}
        if not isinstance(platforms, dict):
            raise ConfigError("platforms", f"must be a mapping, got {type_name(platforms)}")
        return data

    @classmethod
    def _resolve(cls, scenario: Any, info: ValidationInfo, given: Any) -> Any:
        context = info.context or {}
        name = scenario.name or context.get("name") or "scenario"
        if "/" in name or "\\" in name or name in (".", ".."):
            raise ConfigError("name", f"must not contain path separators, got {name!r}")
        # The market fixes the platforms and the spaces every agent is checked against.
        env = build_env(scenario.market)
        platforms = resolve_lineup(scenario.platforms, env, scenario.seed)
        focal = scenario.focal or env.possible_agents[0]
        if focal not in platforms:
            raise ConfigError("focal", unknown_message(focal, list(platforms), "platform"))
        return settle(scenario, name=name, platforms=platforms, focal=focal)

    @property
    def learners(self) -> tuple[str, ...]:
        """The platforms that learn during a run."""
        return tuple(p for p, cfg in self.platforms.items() if cfg.learn)

    def to_dict(self) -> dict[str, Any]:
        """The resolved scenario as plain YAML-ready data; ``from_dict`` of it gives it back."""
        market = self.market.to_dict()
        platforms: dict[str, Any] = {}
        for name, cfg in self.platforms.items():
            entry = cfg.model_dump(exclude_none=True)
            entry["params"] = dict(cfg.params)
            if not cfg.trusted:  # written only when set, as files without it have it
                del entry["trusted"]
            platforms[name] = entry
        return {
            "name": self.name,
            "seed": self.seed,
            "market": market,
            "focal": self.focal,
            "platforms": platforms,
            "training": self.training.model_dump(),
            "evaluation": self.evaluation.model_dump(),
            "output": self.output.model_dump(),
        }

    def to_yaml(self) -> str:
        """``to_dict`` as YAML text."""
        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=False)

    def with_(self, changes: MappingOf[str, Any] | None = None, /, **keys: Any) -> Scenario:
        """A copy with each dotted key set to its value, validated as a file is.

        The keys are those of ``marketsim run --set`` (``"training.episodes"``,
        ``"platforms.platform_1.params.actor_lr"``), set in the resolved scenario
        (``to_dict``, what a run's ``config.yaml`` holds) before the whole is validated again:
        the copy is what loading that file edited by hand gives. So a parameter is checked by
        its platform's kind's model, with the platform's other parameters as resolved; to
        change a platform's kind, set its whole entry (``{"platforms.platform_2": {"agent":
        "ddpg", "learn": True}}``). Relative paths in the values are relative to the folder of
        ``source``, as in the file.

        Args:
            changes: dotted key -> value (``{"training.episodes": 3, "seed": 1}``).
            **keys: more of them, for keys that are Python names (``seed=1``).

        Raises:
            ScenarioError: the dotted path of the first bad field (``training.episodes: must be
                >= 0, got -1``), or a key that runs through a value that is not a section.
        """
        pairs = [*(changes or {}).items(), *keys.items()]
        if not pairs:
            return self
        data = set_keys(self.to_dict(), pairs, ScenarioError)
        base = None if self.source is None else self.source.parent
        return Scenario.from_dict(data, base_dir=base, name=self.name, source=self.source)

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
        context = {"base_dir": Path(base_dir or Path.cwd()), "name": name}
        error = lambda field, problem: ScenarioError(field, problem, source)  # noqa: E731
        scenario = validate(cls, data, error=error, context=context)
        scenario._source = None if source is None else Path(source)
        return scenario


def load_scenario(path: str | Path, settings: Sequence[str] = ()) -> Scenario:
    """Read and validate a scenario YAML file.

    Args:
        path: the file.
        settings: ``KEY=VALUE`` changes applied to the file's data before it is validated
            (``marketsim run --set``; ``configfile.apply_settings``).

    Raises:
        ScenarioError: the file is missing or unreadable, is not valid YAML (the message gives
            the line), a setting is malformed, or a field is invalid (the message gives its
            dotted path).
    """
    path = Path(path)
    data = read_yaml(path, "scenario", ScenarioError)
    if settings:
        data = apply_settings(data, settings, ScenarioError)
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
    kwargs = env_kwargs(scenario.market)
    kwargs.update(overrides)
    return MarketEnv(**kwargs)


# --------------------------------------------------------------------------- resolving


def _resolve_profile(profile: str, base_dir: Path) -> str:
    """A built-in profile name as it is, or a profile file's absolute path (read once)."""
    builtin = tuple(profiles.BUILTIN)
    if profile in builtin:
        return profile
    looks_like_path = profile.endswith(".npz") or "/" in profile or "\\" in profile
    if not looks_like_path:
        raise ConfigError(
            "profile",
            unknown_message(profile, list(builtin), "built-in profile")
            + "; or give the path of a profile .npz file",
        )
    path = (base_dir / Path(profile).expanduser()).resolve()
    if not path.is_file():
        raise ConfigError("profile", f"profile file not found: {path}")
    try:
        profiles.load(path)
    except profiles.ProfileError as err:
        raise ConfigError("profile", str(err)) from None
    return str(path)
