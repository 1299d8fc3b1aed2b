"""Tournament files: entrants, the seats they take, the backgrounds they face, validated once.

A tournament is read from YAML by ``load_tournament`` into frozen dataclasses; every problem
is a ``TournamentError`` with the dotted path of the bad field, as for scenarios
(``entrants.pi.params.batch_size: must be >= 1, got 0``):

- unknown keys at every level (with the closest known key suggested),
- wrong types, bad ranges, duplicate seeds or seats, an empty seat list,
- seats the market does not have, backgrounds naming an unknown entrant, an unknown
  ``reference``,
- everything a scenario checks about the market and about each agent spec: both go through
  ``marketsim.scenario.Scenario.from_dict`` (every agent is built once against the market's
  real spaces), and its errors come back with the tournament's path.

The schema (``docs/tournaments.md``)::

    name: baseline_cup                 # names the default output folder
    market: {profile: beijing}         # the scenario market section
    entrants:                          # name -> agent spec, as a scenario platform, plus
      pi: {agent: pi_ddpg, train_episodes: 100}   # training days in each of its matches
    seats: [platform_1, platform_5]    # where the focal entrant sits
    backgrounds:                       # what the other platforms play: a spec, or the name
      low: {agent: fixed_ratio, params: {ratio: 0.3}}   # of a non-learning entrant
    seeds: [0, 1, 2]                   # tournament seeds: training and evaluation days
    eval_episodes: 5                   # greedy evaluation days per match
    reference: always                  # the entrant the ranking is compared with
    threads: 1                         # torch threads of each match (results depend on it)

A match is (entrant, seat, background, seed); ``Tournament.matches`` lists them in the file's
order (entrants, then seats, backgrounds, seeds).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from marketsim.fields import (  # the scenario's field checkers: one wording for both files
    ConfigError,
    as_int,
    as_mapping,
    as_str,
    read_yaml,
    type_name,
    unknown_message,
)
from marketsim.scenario import (
    DEFAULT_ENTRY,
    EvaluationConfig,
    MarketConfig,
    PlatformConfig,
    Scenario,
    ScenarioError,
    TrainingConfig,
)

# Characters of entrant and background names: they name files (matches/<key>.json).
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
KEY_SEPARATOR = "__"  # between the parts of a match key; forbidden inside names
REFERENCE_DEFAULT = "always"  # the reference entrant if one has this name
REFERENCE_KIND = "always_accept"  # else the first entrant of this kind, else the first
TOP_KEYS = (
    "name",
    "market",
    "entrants",
    "seats",
    "backgrounds",
    "seeds",
    "eval_episodes",
    "reference",
    "threads",
)
SPEC_KEYS = ("agent", "params", "learn", "checkpoint")
ENTRANT_KEYS = (*SPEC_KEYS, "train_episodes")
EVAL_EPISODES_DEFAULT = 5
THREADS_DEFAULT = 1


class TournamentError(ConfigError):
    """An invalid tournament or output folder. ``str(err)`` is ``"<dotted path>: <problem>"``
    (``field``, ``problem`` and ``file`` as for ``ConfigError``; ``field`` is empty when the
    problem concerns the whole file or the output folder).

    The CLI prints it as one line and exits with code 2.
    """


@dataclass(frozen=True)
class Entrant:
    """A policy entered in the tournament.

    Attributes:
        name: its name in the file (rows, plots and file names use it).
        spec: the agent, as a scenario platform entry; ``spec.learn`` says whether it trains.
        train_episodes: training days in each of its matches (>= 1 if it learns, else 0).
    """

    name: str
    spec: PlatformConfig
    train_episodes: int = 0

    @property
    def learns(self) -> bool:
        """Whether the entrant trains in its matches."""
        return self.spec.learn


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
        source: the file it was read from (not part of equality).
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
    source: Path | None = field(default=None, compare=False, repr=False)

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
        return Scenario(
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
        paths absolute); ``from_dict`` of it gives it back."""
        market = _market_section(self.market)
        entrants = {}
        for name, entrant in self.entrants.items():
            entry = _spec_dict(entrant.spec)
            entry["train_episodes"] = entrant.train_episodes
            entrants[name] = entry
        return {
            "name": self.name,
            "market": market,
            "entrants": entrants,
            "seats": list(self.seats),
            "backgrounds": {n: _spec_dict(s) for n, s in self.backgrounds.items()},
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
        try:
            return _parse(data, Path(base_dir or Path.cwd()), name, source)
        except ScenarioError as err:  # from the scenario's own checkers: same path scheme
            raise TournamentError(err.field, err.problem, source) from None
        except TournamentError as err:
            if err.file is None and source is not None:
                err.file = Path(source)
            raise


def load_tournament(path: str | Path) -> Tournament:
    """Read and validate a tournament YAML file.

    Raises:
        TournamentError: the file is missing or unreadable, is not valid YAML (the message
            gives the line), or a field is invalid (the message gives its dotted path).
    """
    path = Path(path)
    data = read_yaml(path, "tournament", TournamentError)
    return Tournament.from_dict(data, base_dir=path.parent, name=path.stem, source=path)


# --------------------------------------------------------------------------- parsing


def _parse(data: Any, base_dir: Path, default_name: str | None, source: Any) -> Tournament:
    top = as_mapping(data, "", TOP_KEYS)
    name = as_str(top["name"], "name") if "name" in top else (default_name or "tournament")
    if not NAME_PATTERN.match(name):
        raise TournamentError("name", f"letters, digits, '_', '.', '-' only, got {name!r}")

    # The market through a scenario: the same checks, the same paths (market.horizon, ...).
    probe = _probe({"market": top.get("market", {})}, base_dir)
    market = probe.market
    possible = tuple(probe.platforms)

    for key in ("entrants", "seats", "backgrounds", "seeds"):
        if key not in top:
            raise TournamentError(key, "missing")
    # The cheap checks first: building the entrants' agents may import torch.
    seats = _parse_names(top["seats"], "seats", possible, "platform")
    seeds = _parse_seeds(top["seeds"])
    eval_episodes = as_int(
        top.get("eval_episodes", EVAL_EPISODES_DEFAULT), "eval_episodes", minimum=1
    )
    threads = as_int(top.get("threads", THREADS_DEFAULT), "threads", minimum=1)
    entrants = _parse_entrants(top["entrants"], market, possible, base_dir)
    backgrounds = _parse_backgrounds(top["backgrounds"], entrants, market, possible, base_dir)
    if "reference" in top:
        reference = as_str(top["reference"], "reference")
        if reference not in entrants:
            raise TournamentError(
                "reference", unknown_message(reference, list(entrants), "entrant")
            )
    else:
        reference = _default_reference(entrants)
    return Tournament(
        name=name,
        market=market,
        entrants=entrants,
        seats=seats,
        backgrounds=backgrounds,
        seeds=seeds,
        platforms=possible,
        eval_episodes=eval_episodes,
        reference=reference,
        threads=threads,
        source=None if source is None else Path(source),
    )


def _probe(data: dict[str, Any], base_dir: Path, remap: tuple[str, str] | None = None) -> Scenario:
    """``Scenario.from_dict`` of a lineup, its error paths rewritten from the scenario's
    (``platforms.default.params.ratio``) to the tournament's (``backgrounds.low.params.ratio``)."""
    data = {"platforms": {DEFAULT_ENTRY: {"agent": "fixed_ratio"}}, **data}
    try:
        return Scenario.from_dict(data, base_dir=base_dir)
    except ScenarioError as err:
        where = err.field
        if remap is not None and (where == remap[0] or where.startswith(remap[0] + ".")):
            where = remap[1] + where[len(remap[0]) :]
        raise TournamentError(where, err.problem) from None


def _market_section(market: MarketConfig) -> dict[str, Any]:
    """The resolved ``market`` section of a market config (as a scenario writes it)."""
    probe = Scenario(name="probe", seed=0, market=market, focal="", platforms={})
    return probe.to_dict()["market"]


def _parse_entrants(
    value: Any, market: MarketConfig, possible: tuple[str, ...], base_dir: Path
) -> dict[str, Entrant]:
    section = as_mapping(value, "entrants")
    if not section:
        raise TournamentError("entrants", "must name at least one entrant")
    entrants = {}
    for name, raw in section.items():
        path = f"entrants.{name}"
        _check_name(name, path)
        entry = as_mapping(raw, path, ENTRANT_KEYS)
        train = as_int(entry.get("train_episodes", 0), f"{path}.train_episodes", minimum=0)
        spec = {k: v for k, v in entry.items() if k != "train_episodes"}
        if "learn" not in spec:  # train_episodes says a learner learns, unless told otherwise
            spec["learn"] = train > 0 and _is_learner(entry.get("agent"))
        cfg = _parse_spec(spec, path, market, possible, base_dir)
        if cfg.learn and train == 0:
            raise TournamentError(
                f"{path}.train_episodes",
                "learn: true needs train_episodes >= 1 (days of training in each match)",
            )
        if train > 0 and not cfg.learn:
            raise TournamentError(
                f"{path}.train_episodes",
                f"{train} training days, but the entrant does not learn "
                f"({'learn: false' if 'learn' in entry else repr(cfg.agent) + ' is a rule'})",
            )
        entrants[name] = Entrant(name=name, spec=cfg, train_episodes=train)
    return entrants


def _parse_spec(
    spec: dict[str, Any],
    path: str,
    market: MarketConfig,
    possible: tuple[str, ...],
    base_dir: Path,
) -> PlatformConfig:
    """One agent spec, checked as the first platform of a scenario in this market (so the
    agent is built once against the market's spaces)."""
    first = possible[0]
    data = {
        "market": _market_section(market),
        "platforms": {first: spec, DEFAULT_ENTRY: {"agent": "fixed_ratio"}},
    }
    return _probe(data, base_dir, (f"platforms.{first}", path)).platforms[first]


def _is_learner(kind: Any) -> bool:
    import agents

    try:
        return isinstance(kind, str) and agents.agent_class(kind).learns
    except ValueError:  # an unknown kind: the spec check names it
        return False


def _parse_backgrounds(
    value: Any,
    entrants: dict[str, Entrant],
    market: MarketConfig,
    possible: tuple[str, ...],
    base_dir: Path,
) -> dict[str, PlatformConfig]:
    if isinstance(value, list):  # shorthand: a list of entrant names
        names = _parse_names(value, "backgrounds", tuple(entrants), "entrant")
        value = dict(zip(names, names, strict=True))
    section = as_mapping(value, "backgrounds")
    if not section:
        raise TournamentError("backgrounds", "must name at least one background")
    backgrounds = {}
    for name, raw in section.items():
        path = f"backgrounds.{name}"
        _check_name(name, path)
        if isinstance(raw, str):  # the name of an entrant: play its policy, without learning
            if raw not in entrants:
                raise TournamentError(path, unknown_message(raw, list(entrants), "entrant"))
            entrant = entrants[raw]
            if entrant.learns:
                raise TournamentError(
                    path,
                    f"entrant {raw!r} learns in its matches; a background does not train "
                    "(give a spec with a checkpoint instead)",
                )
            backgrounds[name] = entrant.spec
            continue
        entry = as_mapping(raw, path, SPEC_KEYS)
        if entry.get("learn") is True:
            raise TournamentError(
                f"{path}.learn", "backgrounds do not learn in a tournament (only the entrant does)"
            )
        backgrounds[name] = _parse_spec(entry, path, market, possible, base_dir)
    return backgrounds


def _parse_names(value: Any, path: str, known: tuple[str, ...], what: str) -> tuple[str, ...]:
    if not isinstance(value, list):
        raise TournamentError(path, f"must be a list, got {type_name(value)}")
    if not value:
        raise TournamentError(path, f"must list at least one {what}")
    names: list[str] = []
    for k, item in enumerate(value):
        where = f"{path}[{k}]"
        item = as_str(item, where)
        if item not in known:
            raise TournamentError(where, unknown_message(item, list(known), what))
        if item in names:
            raise TournamentError(where, f"{item!r} is listed twice")
        names.append(item)
    return tuple(names)


def _parse_seeds(value: Any) -> tuple[int, ...]:
    if not isinstance(value, list):
        raise TournamentError("seeds", f"must be a list of integers, got {type_name(value)}")
    if not value:
        raise TournamentError("seeds", "must list at least one seed")
    seeds: list[int] = []
    for k, item in enumerate(value):
        seed = as_int(item, f"seeds[{k}]", minimum=0)
        if seed in seeds:
            raise TournamentError(f"seeds[{k}]", f"duplicate seed {seed}")
        seeds.append(seed)
    return tuple(seeds)


def _check_name(name: str, path: str) -> None:
    if not NAME_PATTERN.match(name) or KEY_SEPARATOR in name:
        raise TournamentError(
            path,
            f"names may hold letters, digits, '_', '.', '-' (not '{KEY_SEPARATOR}'), got {name!r}",
        )


def _default_reference(entrants: dict[str, Entrant]) -> str:
    if REFERENCE_DEFAULT in entrants:
        return REFERENCE_DEFAULT
    for name, entrant in entrants.items():
        if entrant.spec.agent == REFERENCE_KIND:
            return name
    return next(iter(entrants))


def _spec_dict(cfg: PlatformConfig) -> dict[str, Any]:
    entry: dict[str, Any] = {"agent": cfg.agent, "params": dict(cfg.params), "learn": cfg.learn}
    if cfg.checkpoint is not None:
        entry["checkpoint"] = cfg.checkpoint
    return entry
