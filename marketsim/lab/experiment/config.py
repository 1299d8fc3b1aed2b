"""Experiment files: a base scenario, its variants, the budgets to run them on, validated once.

An experiment is read from YAML by ``load_experiment``, validated by the ``ExperimentFile``
model (``marketsim.schema``) into a frozen ``Experiment`` whose every variant is already a
validated ``Scenario``: a bad key anywhere, in the file or in a variant's scenario, is an
``ExperimentError`` with its dotted path (``variants.lr_fast.platforms.platform_1.params.
actor_lr: must be > 0, got -1.0``), before anything runs.

The schema (``docs/reproduction.md``)::

    name: actor_lr                     # names the default output folder (default: file stem)
    scenario: ../scenarios/five_platforms_paper.yaml   # the base, relative to this file
    variants:                          # name -> the keys it changes, as `run --set` takes them
      lr_1e-3: {platforms.platform_1.params.actor_lr: 1.0e-3}
      lr_1e-4: {platforms.platform_1.params.actor_lr: 1.0e-4}
    budgets:                           # name -> seeds and training episodes per variant
      quick: {seeds: 0-2, episodes: 30, evaluation: 5}
      paper: {seeds: 0-9, episodes: 1000}
    compare: [[lr_1e-4, lr_1e-3]]      # pairs whose per-episode improvement is drawn
    threads: 1                         # torch threads of each variant's run
    refiner_gain:                      # optional: pi-DDPG's Q gain per decision by K
      variant: lr_1e-4                 # whose run (its first seed, or `seed:`) is scored
      checkpoints: [10, 20, 50]        # the training episodes whose checkpoints are kept
      steps: [5, 10, 20]               # K, all scored on the same critic and states
      days: 1                          # fresh days per checkpoint

Every variant is trained on the budget's seeds as one ``marketsim run --seeds`` run (its
learners batched as populations), so variant ``a`` and ``b`` meet the same days on each seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import Field, ValidationInfo

from marketsim.lab.configfile import read_yaml, set_keys
from marketsim.lab.scenario import Scenario, ScenarioError
from marketsim.schema import (
    Config,
    ConfigError,
    Integer,
    Integers,
    Mapping,
    Name,
    Rule,
    Seeds,
    Text,
    rule_type,
    type_name,
    unknown_message,
    validate,
)

THREADS_DEFAULT = 1


class ExperimentError(ConfigError):
    """An invalid experiment file or output folder; ``str(err)`` is ``"<dotted path>:
    <problem>"``, printed by the CLI as one line (exit code 2)."""


def _pairs(value: Any) -> list[tuple[str, str]]:
    if value is None:
        return []
    if not isinstance(value, list):
        raise ConfigError("", f"must be a list of [a, b] variant pairs, got {type_name(value)}")
    out = []
    for k, pair in enumerate(value):
        names = isinstance(pair, list) and len(pair) == 2
        if not (names and all(isinstance(v, str) for v in pair)):
            raise ConfigError(f"[{k}]", f"must be a pair of variant names [a, b], got {pair!r}")
        out.append((pair[0], pair[1]))
    return out


Pairs = rule_type(Rule("list of [a, b] pairs", "variant names", _pairs), list)


class BudgetConfig(Config):
    """How much of an experiment to run."""

    seeds: Seeds() = Field(description="seeds every variant is trained on")
    episodes: Integer(1) = Field(description="training episodes (days) of each seed's run")
    evaluation: Integer(0, optional=True) = Field(
        None,
        description="greedy evaluation days after training (0: none)",
        json_schema_extra={"shown": "the scenario's `evaluation.episodes`"},
    )


class RefinerGainConfig(Config):
    """The refiner's Q gain per decision at points of one run's training (``refiner_gain``)."""

    variant: Text() = Field(description="the variant whose pi-DDPG is scored")
    checkpoints: Integers(1) = Field(
        description="training episodes after which the run's checkpoint is kept and scored "
        "(those past the budget's episodes are left out)"
    )
    steps: Integers(0) = Field(
        default_factory=lambda: [5, 10, 20],
        description="the refinement steps K scored at each checkpoint, on the same states",
        json_schema_extra={"shown": "`[5, 10, 20]`"},
    )
    days: Integer(1) = Field(1, description="fresh days played per checkpoint (96 decisions each)")
    seed: Integer(0, optional=True) = Field(
        None,
        description="the seed whose run is scored",
        json_schema_extra={"shown": "the budget's first seed"},
    )


class ExperimentFile(Config):
    """An experiment file's keys (the schema above); ``Experiment`` is what it resolves to."""

    name: Name(optional=True) = Field(
        None,
        description="names the default output folder",
        json_schema_extra={"shown": "the file's stem"},
    )
    scenario: Text() = Field(description="the base scenario file, relative to this file")
    variants: dict[Name(), Mapping()] = Field(
        description="name -> the scenario keys it changes (dotted paths, as `run --set`); "
        "variants' and budgets' names are written as `name` is"
    )
    budgets: dict[Name(), BudgetConfig] = Field(description="name -> seeds and episodes (below)")
    compare: Pairs = Field(
        default_factory=list, description="variant pairs [a, b]: a's per-episode gain over b"
    )
    threads: Integer(1) = Field(
        THREADS_DEFAULT, description="torch threads of each variant's run (results depend on it)"
    )
    refiner_gain: RefinerGainConfig | None = Field(
        None, description="the refiner's Q gain per decision at kept checkpoints (boxplots by K)"
    )

    @classmethod
    def _resolve(cls, parsed: Any, info: ValidationInfo, given: Any) -> Any:
        if not parsed.variants:
            raise ConfigError("variants", "must name at least one variant")
        if not parsed.budgets:
            raise ConfigError("budgets", "must name at least one budget (quick, paper, ...)")
        for k, pair in enumerate(parsed.compare):
            for j, name in enumerate(pair):
                if name not in parsed.variants:
                    where = f"compare[{k}][{j}]"
                    raise ConfigError(where, unknown_message(name, parsed.variants, "variant"))
        gain = parsed.refiner_gain
        if gain is not None and gain.variant not in parsed.variants:
            message = unknown_message(gain.variant, parsed.variants, "variant")
            raise ConfigError("refiner_gain.variant", message)
        return parsed


@dataclass(frozen=True)
class Budget:
    """A budget: the seeds and the training episodes of every variant's run."""

    name: str
    seeds: tuple[int, ...]
    episodes: int
    evaluation: int | None


@dataclass(frozen=True)
class RefinerGain:
    """Where and how the refiner's gain is scored (``RefinerGainConfig``, validated)."""

    variant: str
    checkpoints: tuple[int, ...]
    steps: tuple[int, ...]
    days: int
    seed: int | None

    def seed_of(self, budget: Budget) -> int:
        return budget.seeds[0] if self.seed is None else self.seed

    def checkpoints_of(self, budget: Budget) -> tuple[int, ...]:
        """The listed checkpoints a budget's training reaches."""
        return tuple(e for e in self.checkpoints if e <= budget.episodes)


@dataclass(frozen=True)
class Experiment:
    """A validated experiment: every variant a ``Scenario`` ready to run.

    Attributes:
        name: names the default output folder.
        scenarios: variant name -> its scenario (the base with the variant's keys), in the
            file's order.
        settings: variant name -> the keys it changes, as given.
        budgets: budget name -> ``Budget``.
        compare: variant pairs (a, b) whose per-episode improvement is drawn.
        threads: torch threads of each variant's run.
        source: the file, if read from one.
        base: the base scenario's file.
        refiner_gain: the refiner's gain to score at kept checkpoints, or None.
    """

    name: str
    scenarios: dict[str, Scenario]
    settings: dict[str, dict[str, Any]]
    budgets: dict[str, Budget]
    compare: tuple[tuple[str, str], ...]
    threads: int
    source: Path | None
    base: Path
    refiner_gain: RefinerGain | None = None

    @property
    def variants(self) -> list[str]:
        return list(self.scenarios)

    def budget(self, name: str) -> Budget:
        """The budget called ``name``.

        Raises:
            ExperimentError: the file has no such budget (the message lists those it has).
        """
        if name not in self.budgets:
            raise ExperimentError("budget", unknown_message(name, self.budgets, "budget"))
        return self.budgets[name]

    def focal(self, variant: str) -> str:
        return self.scenarios[variant].focal


def load_experiment(path: str | Path) -> Experiment:
    """Read and validate an experiment file (and every variant's scenario).

    Raises:
        ExperimentError: the file, its base scenario or a variant is invalid; the message
            gives the dotted path (a variant's scenario errors under ``variants.<name>.``).
    """
    path = Path(path)
    data = read_yaml(path, "experiment", ExperimentError)
    error = lambda field, problem: ExperimentError(field, problem, path)  # noqa: E731
    parsed = validate(ExperimentFile, data, error=error)
    base = (path.parent / parsed.scenario).resolve()
    base_data = read_yaml(base, "scenario", ExperimentError)
    scenarios = {}
    for variant, settings in parsed.variants.items():
        name = f"{parsed.name or path.stem}-{variant}"
        try:
            changed = set_keys(base_data, list(settings.items()), ScenarioError)
            scenarios[variant] = Scenario.from_dict(
                {**changed, "name": name}, base_dir=base.parent, name=name, source=base
            )
        except ScenarioError as err:
            where = f"variants.{variant}" + (f".{err.field}" if err.field else "")
            raise ExperimentError(where, err.problem, path) from None
    budgets = {
        name: Budget(name, tuple(b.seeds), b.episodes, b.evaluation)
        for name, b in parsed.budgets.items()
    }
    gain = parsed.refiner_gain
    if gain is not None:
        for name, b in budgets.items():
            if gain.seed is not None and gain.seed not in b.seeds:
                problem = f"seed {gain.seed} is not among budget {name!r}'s seeds {list(b.seeds)}"
                raise ExperimentError("refiner_gain.seed", problem, path)
        if scenarios[gain.variant].platforms[scenarios[gain.variant].focal].agent != "pi_ddpg":
            problem = f"variant {gain.variant!r}'s focal platform does not play pi_ddpg"
            raise ExperimentError("refiner_gain.variant", problem, path)
    return Experiment(
        name=parsed.name or path.stem,
        scenarios=scenarios,
        settings={v: dict(s) for v, s in parsed.variants.items()},
        budgets=budgets,
        compare=tuple(parsed.compare),
        threads=parsed.threads,
        source=path,
        base=base,
        refiner_gain=None
        if gain is None
        else RefinerGain(
            gain.variant, tuple(gain.checkpoints), tuple(gain.steps), gain.days, gain.seed
        ),
    )
