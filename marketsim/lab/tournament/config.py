"""Tournament files: entrants, the seats they take, the backgrounds they face, validated once.

A tournament is read from YAML by ``load_tournament``, validated by the ``TournamentFile``
model (``marketsim.schema``, with the scenario's models for the market and each agent spec),
into a frozen ``Tournament``; every problem is a ``TournamentError`` with the dotted path of
the bad field, as for scenarios (``entrants.pi.params.batch_size: must be >= 1, got 0``):

- unknown keys at every level (with the closest known key suggested),
- wrong types, bad ranges, duplicate seeds or seats, an empty seat list,
- seats the market does not have, backgrounds naming an unknown entrant, an unknown
  ``reference``,
- everything a scenario checks about the market and about each agent spec: the same models
  (``MarketConfig``, ``PlatformConfig``), and every agent is built once against the market's
  real spaces.

The schema (``docs/tournaments.md``)::

    name: baseline_cup                 # names the default output folder
    market: {profile: beijing}         # the scenario market section
    entrants:                          # name -> agent spec, as a scenario platform, plus
      pi: {agent: pi_ddpg, train_episodes: 100}   # training days in each of its matches
    entrants_from: submissions         # and/or: each subfolder with an agent.yaml (a ladder)
    seats: [platform_1, platform_5]    # where the focal entrant sits
    backgrounds:                       # what the other platforms play: a spec, or the name
      low: {agent: fixed_ratio, params: {ratio: 0.3}}   # of a non-learning entrant
    seeds: [0, 1, 2]                   # tournament seeds: training and evaluation days
    eval_episodes: 5                   # greedy evaluation days per match
    reference: always                  # the entrant the ranking is compared with
    threads: 1                         # torch threads of each match (results depend on it)

A match is (entrant, seat, background, seed); ``Tournament.matches`` lists them in the file's
order (entrants, then seats, backgrounds, seeds).

A ladder (``entrants_from: DIR``, relative to the file's folder): every direct subfolder of
DIR holding an ``agent.yaml`` is an entrant named after the folder, after the file's own
entrants, sorted by name (``ladder.entrant_folders``). Its ``agent.yaml`` is an entrant spec
(``EntrantConfig``) validated with its folder as base, so its relative paths resolve there; a
problem in it is ``entrants_from: DIR/<name>/agent.yaml: <field>: <problem>``. The entrant
carries its folder and the folder's hash (``ladder.folder_hash``), taken at load. Entrant specs
and the ladder's reading: ``marketsim.lab.tournament.entrants``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import Field, PrivateAttr, ValidationInfo

from marketsim.lab.configfile import read_yaml
from marketsim.lab.lineup import build_env, check_agent
from marketsim.lab.scenario import (
    EvaluationConfig,
    MarketConfig,
    PlatformConfig,
    Scenario,
    TrainingConfig,
)
from marketsim.lab.tournament.entrants import (
    KEY_SEPARATOR,
    Entrant,
    EntrantConfig,
    LadderEntrant,
    check_entrant_name,
    read_ladder,
    spec_dict,
)
from marketsim.lab.tournament.ladder import AGENT_FILE
from marketsim.schema import (
    Config,
    ConfigError,
    Integer,
    Name,
    Rule,
    Seeds,
    Text,
    base_dir,
    check_text,
    rule_type,
    settle,
    type_name,
    unknown_message,
    validate,
)

REFERENCE_DEFAULT = "always"  # the reference entrant if one has this name
REFERENCE_KIND = "always_accept"  # else the first entrant of this kind, else the first
EVAL_EPISODES_DEFAULT = 5
THREADS_DEFAULT = 1


class TournamentError(ConfigError):
    """An invalid tournament or output folder. ``str(err)`` is ``"<dotted path>: <problem>"``
    (``field``, ``problem`` and ``file`` as for ``ConfigError``; ``field`` is empty when the
    problem concerns the whole file or the output folder).

    The CLI prints it as one line and exits with code 2.
    """


@dataclass(frozen=True, order=True)
class Match:
    """One match: ``entrant`` in ``seat``, the other platforms on ``background``, one seed.

    Its result depends on these four and the tournament only (``matches.play_match``).
    """

    entrant: str
    seat: str
    background: str
    seed: int

    @property
    def key(self) -> str:
        """``<entrant>__<seat>__<background>__<seed>``: unique, and a valid file name."""
        return KEY_SEPARATOR.join((self.entrant, self.seat, self.background, str(self.seed)))


@dataclass(frozen=True)
class Tournament:
    """A validated tournament. Build it with ``load_tournament`` or ``Tournament.from_dict``.

    Attributes:
        name: tournament name (the file stem unless given).
        market: the market every match is played in.
        entrants: the entrants, in the file's order.
        seats: the platforms the focal entrant takes in turn.
        backgrounds: per background name, the policy of every non-focal platform.
        seeds: tournament seeds; seed s fixes the training days, the agents' generators and
            the evaluation days of every match with seed s, whoever the entrant.
        eval_episodes: greedy evaluation days per match (>= 1).
        reference: the entrant the ranking's paired differences are taken against.
        platforms: the market's platforms, in its order (derived from ``market``).
        threads: torch threads of a match (>= 1). Fixed per tournament, not per worker:
            learners' floating-point results depend on it.
        entrants_from: the ladder's folder (absolute), or None; its entrants are those of
            ``entrants`` with a ``folder``.
        source: the file it was read from (not part of equality).
        background_entrants: background name -> the entrant it was named after, for
            backgrounds given by an entrant's name (not part of equality).
        ignored_folders: subfolders of ``entrants_from`` without an ``agent.yaml`` (not part
            of equality).
        not_entered: folders of ``entrants_from`` whose submission does not load, by name,
            with the one-line reason (not part of equality; ``to_dict`` records them).
    """

    name: str
    market: MarketConfig
    entrants: dict[str, Entrant]
    seats: tuple[str, ...]
    backgrounds: dict[str, PlatformConfig]
    seeds: tuple[int, ...]
    platforms: tuple[str, ...]
    eval_episodes: int = EVAL_EPISODES_DEFAULT
    reference: str = ""
    threads: int = THREADS_DEFAULT
    entrants_from: Path | None = None
    source: Path | None = field(default=None, compare=False, repr=False)
    background_entrants: dict[str, str] = field(default_factory=dict, compare=False, repr=False)
    ignored_folders: tuple[Path, ...] = field(default=(), compare=False, repr=False)
    not_entered: dict[str, str] = field(default_factory=dict, compare=False, repr=False)

    def matches(self) -> list[Match]:
        """Every match, in the file's order: entrants, then seats, backgrounds, seeds."""
        return [
            Match(e, s, b, seed)
            for e in self.entrants
            for s in self.seats
            for b in self.backgrounds
            for seed in self.seeds
        ]

    def order(self, match: Match) -> tuple[int, int, int, int]:
        """Sort key of a match: its position in ``matches()``."""
        return (
            list(self.entrants).index(match.entrant),
            self.seats.index(match.seat),
            list(self.backgrounds).index(match.background),
            self.seeds.index(match.seed),
        )

    @property
    def learners(self) -> tuple[str, ...]:
        """The entrants that train in their matches."""
        return tuple(n for n, e in self.entrants.items() if e.learns)

    def scenario(self, match: Match) -> Scenario:
        """The scenario of a match: the entrant in the seat (learning if it learns), the
        background on every other platform, the match seed as root seed."""
        entrant = self.entrants[match.entrant]
        background = self.backgrounds[match.background]
        platforms = {p: entrant.spec if p == match.seat else background for p in self.platforms}
        return Scenario.model_construct(  # of validated parts: nothing to check again
            name=f"{self.name}.{match.key}",
            seed=match.seed,
            market=self.market,
            focal=match.seat,
            platforms=platforms,
            training=TrainingConfig(episodes=entrant.train_episodes, checkpoint_every=0),
            evaluation=EvaluationConfig(episodes=self.eval_episodes),
        )

    def to_dict(self) -> dict[str, Any]:
        """The resolved tournament as plain YAML-ready data (parameters with their defaults,
        paths absolute); ``from_dict`` of it gives it back (a ladder's folders read again).

        A ladder's entrants are not under ``entrants`` but under ``ladder`` (after
        ``entrants_from``), each with its ``folder`` and ``hash``: the record that a rerun
        compares its folders with (``ladder.ladder_changes``); reading the file ignores it.
        """
        market = self.market.to_dict()
        entrants: dict[str, Any] = {}
        ladder: dict[str, Any] = {}
        for name, entrant in self.entrants.items():
            entry = spec_dict(entrant.spec)
            entry["train_episodes"] = entrant.train_episodes
            if entrant.folder is None:
                entrants[name] = entry
            else:
                ladder[name] = {"folder": str(entrant.folder), "hash": entrant.source_hash, **entry}
        found: dict[str, Any] = {"entrants_from": str(self.entrants_from), "ladder": ladder}
        if self.not_entered:
            found["not_entered"] = dict(self.not_entered)
        return {
            "name": self.name,
            "market": market,
            "entrants": entrants,
            **(found if self.entrants_from is not None else {}),
            "seats": list(self.seats),
            "backgrounds": {n: spec_dict(s) for n, s in self.backgrounds.items()},
            "seeds": list(self.seeds),
            "eval_episodes": self.eval_episodes,
            "reference": self.reference,
            "threads": self.threads,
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
    ) -> Tournament:
        """Validate tournament data (as parsed from YAML).

        Args:
            data: the parsed mapping.
            base_dir: folder relative paths (profiles, checkpoints) are resolved against
                (default: the working directory).
            name: default name when ``data`` has none (``load_tournament``: the file stem).
            source: the file the data came from, recorded in ``source`` and in errors.

        Raises:
            TournamentError: naming the dotted path of the first bad field.
        """
        context = {"base_dir": Path(base_dir or Path.cwd())}
        error = lambda path, problem: TournamentError(path, problem, source)  # noqa: E731
        parsed = validate(TournamentFile, data, error=error, context=context)
        return _tournament(parsed, name, source)


def load_tournament(path: str | Path) -> Tournament:
    """Read and validate a tournament YAML file.

    Raises:
        TournamentError: the file is missing or unreadable, is not valid YAML (the message
            gives the line), or a field is invalid (the message gives its dotted path).
    """
    path = Path(path)
    data = read_yaml(path, "tournament", TournamentError)
    return Tournament.from_dict(data, base_dir=path.parent, name=path.stem, source=path)


# --------------------------------------------------------------------------- the file


def _distinct(what: str, item: Callable[[Any], Any], listed_twice: str) -> Callable[[Any], list]:
    """The check of a non-empty list of distinct items, each checked by ``item``; a problem
    names the item's index (``seeds[2]: duplicate seed 0``)."""

    def check(value: Any) -> list:
        if not isinstance(value, list):
            raise ConfigError("", f"must be a list, got {type_name(value)}")
        if not value:
            raise ConfigError("", f"must list at least one {what}")
        out: list = []
        for k, raw in enumerate(value):
            try:
                checked = item(raw)
            except ConfigError as err:
                raise ConfigError(f"[{k}]", err.problem) from None
            if checked in out:
                raise ConfigError(f"[{k}]", listed_twice.format(checked))
            out.append(checked)
        return out

    return check


_background_names = _distinct("background", check_text, "{!r} is listed twice")


def _backgrounds(value: Any) -> Any:
    if isinstance(value, list):  # shorthand: a list of entrant names
        return _background_names(value)
    if not isinstance(value, dict):
        raise ConfigError("", f"must be a mapping, got {type_name(value)}")
    if not value:
        raise ConfigError("", "must name at least one background")
    return value


Seats = rule_type(
    Rule("list of strings", "", _distinct("platform", check_text, "{!r} is listed twice")),
    list[str],
)
Backgrounds = rule_type(Rule("mapping or list", "", _backgrounds), Any)


class TournamentFile(Config):
    """A tournament file's keys (the schema above); ``Tournament`` is what it resolves to."""

    name: Name(optional=True) = Field(
        None,
        description="names the default output folder",
        json_schema_extra={"shown": "the file's stem"},
    )
    market: MarketConfig = Field(
        default_factory=MarketConfig, description="the scenario's market section"
    )
    entrants: dict[Name(), EntrantConfig] = Field(
        default_factory=dict,
        description="name -> agent spec, as a scenario platform, plus `train_episodes`. "
        f"Entrants' and backgrounds' names are written as `name` is, without `{KEY_SEPARATOR}`; "
        "at least one entrant here or in `entrants_from`",
        json_schema_extra={"shown": "none"},
    )
    entrants_from: Text(optional=True) = Field(
        None,
        description=f"a folder (relative to the file's): each subfolder holding an `{AGENT_FILE}` "
        "(an entrant spec, its paths relative to its folder) is an entrant named after the "
        "folder, after `entrants`, sorted by name (a ladder)",
        json_schema_extra={"shown": "none"},
    )
    seats: Seats = Field(description="the platforms the focal entrant takes in turn")
    backgrounds: Backgrounds = Field(
        description="what the other platforms play: name -> a spec (no `learn`), or the name "
        "of a non-learning entrant; or a list of entrant names"
    )
    seeds: Seeds() = Field(description="tournament seeds: training and evaluation days")
    eval_episodes: Integer(1) = Field(
        EVAL_EPISODES_DEFAULT, description="greedy evaluation days per match"
    )
    reference: Text(optional=True) = Field(
        None,
        description="the entrant the ranking is compared with",
        json_schema_extra={"shown": f"`{REFERENCE_DEFAULT}`, else the first `{REFERENCE_KIND}`"},
    )
    threads: Integer(1) = Field(
        THREADS_DEFAULT, description="torch threads of each match (results depend on it)"
    )

    # Written by the harness into a folder's tournament.yaml (``Tournament.to_dict``,
    # ``play.prepare_out_dir``); a ladder's folders are read again instead.
    EXTRA_KEYS = ("ladder", "removed", "not_entered")
    _ladder: dict[str, LadderEntrant] = PrivateAttr(default_factory=dict)
    _ignored: tuple[Path, ...] = PrivateAttr(default=())
    _not_entered: dict[str, str] = PrivateAttr(default_factory=dict)
    _named: dict[str, str] = PrivateAttr(default_factory=dict)  # background -> entrant
    _root: Path | None = PrivateAttr(default=None)  # entrants_from, resolved

    @classmethod
    def _prepare(cls, data: dict[str, Any]) -> dict[str, Any]:
        for key in cls.EXTRA_KEYS:  # a ladder's record; without a ladder, a misplaced key
            if key in data and "entrants_from" not in data:
                raise ConfigError(key, unknown_message(key, tuple(cls.model_fields), "key"))
        return {k: v for k, v in data.items() if k not in cls.EXTRA_KEYS}

    @classmethod
    def _resolve(cls, parsed: Any, info: ValidationInfo, given: Any) -> Any:
        env = build_env(parsed.market)
        possible = tuple(env.possible_agents)
        for k, seat in enumerate(parsed.seats):
            if seat not in possible:
                raise ConfigError(f"seats[{k}]", unknown_message(seat, possible, "platform"))
        for name, entrant in parsed.entrants.items():
            check_entrant_name(name, f"entrants.{name}")
            check_agent(entrant, f"entrants.{name}", possible[0], env, seed=0)
        if parsed.entrants_from is not None:
            root, ladder, ignored, rejected = read_ladder(
                parsed.entrants_from, base_dir(info), parsed.entrants, env
            )
            parsed._root, parsed._ladder, parsed._ignored = root, ladder, tuple(ignored)
            parsed._not_entered = rejected
            settle(parsed, entrants={**parsed.entrants, **{n: e.config for n, e in ladder.items()}})
        if not parsed.entrants:
            where = "entrants_from" if parsed.entrants_from is not None else "entrants"
            raise ConfigError(where, "must name at least one entrant")
        backgrounds = parsed.backgrounds
        if isinstance(backgrounds, list):
            for k, item in enumerate(backgrounds):
                if item not in parsed.entrants:
                    raise ConfigError(
                        f"backgrounds[{k}]", unknown_message(item, list(parsed.entrants), "entrant")
                    )
            backgrounds = dict(zip(backgrounds, backgrounds, strict=True))
        resolved: dict[str, PlatformConfig] = {}
        for name, raw in backgrounds.items():
            path = f"backgrounds.{name}"
            check_entrant_name(name, path)
            if isinstance(raw, str):  # the name of an entrant: play its policy, without learning
                if raw not in parsed.entrants:
                    raise ConfigError(path, unknown_message(raw, list(parsed.entrants), "entrant"))
                entrant = parsed.entrants[raw]
                if entrant.learn:
                    raise ConfigError(
                        path,
                        f"entrant {raw!r} learns in its matches; a background does not train "
                        "(give a spec with a checkpoint instead)",
                    )
                resolved[name] = entrant.spec()
                parsed._named[name] = raw
                continue
            if isinstance(raw, dict) and raw.get("learn") is True:
                raise ConfigError(
                    f"{path}.learn",
                    "backgrounds do not learn in a tournament (only the entrant does)",
                )
            spec = validate(PlatformConfig, raw, context=info.context, prefix=path)
            check_agent(spec, path, possible[0], env, seed=0)
            resolved[name] = spec
        if parsed.reference is not None and parsed.reference not in parsed.entrants:
            raise ConfigError(
                "reference", unknown_message(parsed.reference, list(parsed.entrants), "entrant")
            )
        return settle(parsed, backgrounds=resolved)


def _tournament(parsed: TournamentFile, default_name: str | None, source: Any) -> Tournament:
    ladder = parsed._ladder
    entrants = {
        name: Entrant(
            name=name,
            spec=e.spec(),
            train_episodes=e.train_episodes,
            folder=ladder[name].folder if name in ladder else None,
            source_hash=ladder[name].source_hash if name in ladder else "",
        )
        for name, e in parsed.entrants.items()
    }
    platforms = tuple(build_env(parsed.market).possible_agents)
    return Tournament(
        name=parsed.name or default_name or "tournament",
        market=parsed.market,
        entrants=entrants,
        seats=tuple(parsed.seats),
        backgrounds=dict(parsed.backgrounds),
        seeds=tuple(parsed.seeds),
        platforms=platforms,
        eval_episodes=parsed.eval_episodes,
        reference=parsed.reference or _default_reference(entrants),
        threads=parsed.threads,
        entrants_from=parsed._root,
        source=None if source is None else Path(source),
        background_entrants=dict(parsed._named),
        ignored_folders=parsed._ignored,
        not_entered=dict(parsed._not_entered),
    )


def _default_reference(entrants: dict[str, Entrant]) -> str:
    if REFERENCE_DEFAULT in entrants:
        return REFERENCE_DEFAULT
    for name, entrant in entrants.items():
        if entrant.spec.agent == REFERENCE_KIND:
            return name
    return next(iter(entrants))
