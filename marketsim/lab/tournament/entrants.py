"""Who enters a tournament: the entrant spec (``EntrantConfig``: an entry of a tournament
file's ``entrants``, or a ladder folder's ``agent.yaml``), the resolved ``Entrant``, the rule
for entrants' and backgrounds' names, and the entrants of a ladder folder (``read_ladder``).

A ladder (``entrants_from: DIR`` in a tournament file, ``config``): every direct subfolder of
DIR holding an ``agent.yaml`` is an entrant named after the folder, sorted by name
(``ladder.entrant_folders``). Its ``agent.yaml`` is validated with its folder as base, so its
relative paths (a checkpoint, a kind's own paths) resolve there; a problem in it is one
``ConfigError`` at ``entrants_from``: ``<DIR>/<name>/agent.yaml: <field>: <problem>``. The
entrant carries its folder and the folder's hash at load (``ladder.folder_hash``).
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import Field, ValidationInfo

import agents
from marketsim.lab.configfile import read_yaml
from marketsim.lab.lineup import check_agent
from marketsim.lab.scenario import PlatformConfig
from marketsim.lab.tournament.ladder import AGENT_FILE, entrant_folders, folder_hash
from marketsim.schema import ConfigError, Integer, check_name, settle, type_name, validate

# Entrant and background names name files (matches/<key>.json): ``schema.check_name``'s rule,
# and no KEY_SEPARATOR inside.
KEY_SEPARATOR = "__"  # between the parts of a match key; forbidden inside names
LADDER_FIELD = "entrants_from"  # where a ladder entrant's problems are reported


@dataclass(frozen=True)
class Entrant:
    """A policy entered in the tournament.

    Attributes:
        name: its name in the file, or its folder's (rows, plots and file names use it).
        spec: the agent, as a scenario platform entry; ``spec.learn`` says whether it trains.
        train_episodes: training days in each of its matches (>= 1 if it learns, else 0).
        folder: a ladder entrant's folder (absolute); None for an entrant of the file.
        source_hash: a ladder entrant's folder hash at load (``ladder.folder_hash``, hex);
            empty for an entrant of the file (its spec is in ``tournament.yaml``).
    """

    name: str
    spec: PlatformConfig
    train_episodes: int = 0
    folder: Path | None = None
    source_hash: str = ""

    @property
    def learns(self) -> bool:
        """Whether the entrant trains in its matches."""
        return self.spec.learn


class EntrantConfig(PlatformConfig):
    """An entrant: an agent spec, as a scenario platform, plus its training days."""

    train_episodes: Integer(0) = Field(
        0,
        description="training days in each of its matches (>= 1 if it learns, else 0); "
        "`learn` defaults to `true` for a learner kind given training days",
    )

    @classmethod
    def _resolve(cls, cfg: Any, info: ValidationInfo, given: Any) -> Any:
        cfg = super()._resolve(cfg, info, given)  # the kind resolved: a class path's too
        train = cfg.train_episodes
        told = isinstance(given, dict) and "learn" in given
        if not told and train > 0 and agents.agent_class(cfg.agent).learns:
            cfg = settle(cfg, learn=True)  # train_episodes says a learner learns, unless told
        if cfg.learn and train == 0:
            raise ConfigError(
                "train_episodes",
                "learn: true needs train_episodes >= 1 (days of training in each match)",
            )
        if train > 0 and not cfg.learn:
            raise ConfigError(
                "train_episodes",
                f"{train} training days, but the entrant does not learn "
                f"({'learn: false' if told else repr(cfg.agent) + ' is a rule'})",
            )
        return cfg

    def spec(self) -> PlatformConfig:
        """The agent spec alone (what the scenario of a match gives its platform)."""
        return PlatformConfig.model_construct(
            agent=self.agent,
            params=self.params,
            learn=self.learn,
            checkpoint=self.checkpoint,
            trusted=self.trusted,
        )


@dataclass(frozen=True)
class LadderEntrant:
    """An entrant found in a ladder folder: its folder, its hash at load, its spec."""

    folder: Path
    source_hash: str
    config: EntrantConfig


def read_ladder(
    written: str, base: Path, taken: Collection[str], env: Any
) -> tuple[Path, dict[str, LadderEntrant], list[Path], dict[str, str]]:
    """The entrants of a ladder folder, each validated with its own folder as base and built
    once against ``env``'s spaces.

    Args:
        written: ``entrants_from`` as written (relative to ``base``, or absolute).
        base: the tournament file's folder.
        taken: the file's own entrants' names (a folder of the same name is an error).
        env: the tournament's market, to build each agent once.

    Returns:
        The folder (absolute), the entrants by name (sorted), the subfolders without an
        ``agent.yaml``, and the folders not entered, by name: a submission that does not load
        (a bad ``agent.yaml``, a class that does not import, a bot's program missing, ...) is
        left out with its one-line reason, ``entrants_from: <written>/<name>/agent.yaml:
        <field>: <problem>``, so one broken submission does not stop the others.

    Raises:
        ConfigError: at ``entrants_from``: the folder is missing.
    """
    root = (base / Path(written).expanduser()).resolve()
    if not root.is_dir():
        raise ConfigError(LADDER_FIELD, f"folder not found: {root}")
    folders, ignored = entrant_folders(root)
    found: dict[str, LadderEntrant] = {}
    rejected: dict[str, str] = {}
    for folder in folders:
        shown = (Path(written) / folder.name / AGENT_FILE).as_posix()
        try:
            found[folder.name] = _read_entrant(folder, shown, taken, env)
        except ConfigError as err:
            rejected[folder.name] = str(err)
    return root, found, ignored, rejected


def _read_entrant(folder: Path, shown: str, taken: Collection[str], env: Any) -> LadderEntrant:
    def error(path: str, problem: str) -> ConfigError:
        return ConfigError(
            LADDER_FIELD, f"{shown}: {path}: {problem}" if path else f"{shown}: {problem}"
        )

    name = folder.name
    try:
        check_entrant_name(name, "")
    except ConfigError as err:
        raise error("", f"the folder's name is the entrant's name: {err.problem}") from None
    if name in taken:
        raise error("", f"entrant {name!r} is also in entrants (rename the folder or the entry)")
    data = read_yaml(folder / AGENT_FILE, "agent", _file_error)
    if not isinstance(data, dict):
        raise error("", f"must be a mapping (an entrant spec), got {type_name(data)}")
    config = validate(EntrantConfig, data, error=error, context={"base_dir": folder})
    try:
        check_agent(config, "", env.possible_agents[0], env, seed=0)
    except ConfigError as err:
        raise error(err.field, err.problem) from None
    return LadderEntrant(folder, folder_hash(folder), config)


def _file_error(_: str, problem: str, file: Any = None) -> ConfigError:
    """``read_yaml``'s error for an agent.yaml (its problem names the file)."""
    return ConfigError(LADDER_FIELD, problem, file)


def check_entrant_name(name: str, path: str) -> None:
    """An entrant's or a background's name: ``schema.check_name``, and no ``KEY_SEPARATOR``.

    Raises:
        ConfigError: at ``path``.
    """
    try:
        check_name(name)
    except ConfigError as err:
        raise ConfigError(path, err.problem) from None
    if KEY_SEPARATOR in name:
        raise ConfigError(
            path, f"must not hold {KEY_SEPARATOR!r} (it joins a match key's parts), got {name!r}"
        )


def spec_dict(cfg: PlatformConfig) -> dict[str, Any]:
    """An agent spec as plain YAML-ready data (``Tournament.to_dict``)."""
    entry: dict[str, Any] = {"agent": cfg.agent, "params": dict(cfg.params), "learn": cfg.learn}
    if cfg.checkpoint is not None:
        entry["checkpoint"] = cfg.checkpoint
    if cfg.trusted:  # only when set, so the files of tournaments without it stay as they were
        entry["trusted"] = True
    return entry
