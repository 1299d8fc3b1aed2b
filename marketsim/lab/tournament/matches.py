"""One match of a tournament: train the entrant in its seat if it learns, then evaluate it.

``play_match(tournament, match)`` is a pure function of the tournament and the match's
(entrant, seat, background, seed): a worker process, a Ray task or the main process all return
the same record, in any order. Seeds (``marketsim.lab.scenario``), all from the match seed s:

- training day e: ``episode_seed(s, e)``; the agent of the k-th platform:
  ``agent_seed(s, k)``;
- evaluation day d: ``evaluation_seed(s, d)`` (spawn key 2, never a training day).

None depends on the entrant, so every entrant of a seed is evaluated on the same days against
the same order arrivals (common random numbers): the difference of two entrants' revenue on
one (seat, background, seed, day) is a paired difference.

Training is ``marketsim.lab.training.Trainer.play_episode`` (explore, one update per interval,
and the always-accept reference day) on a lineup in memory: no folder is written, a match's
lasting output is its record. Evaluation is ``marketsim.lab.evaluation.evaluate``: the entrant
in its seat against the background, greedy days of ``marketsim.lab.engine.play_day``, the
trained entrant as training left it.

A record (``MatchRecord``) holds one row per evaluation day (``RESULT_COLUMNS``, documented in
``docs/tournaments.md``) and, for a learning entrant, one row per training day
(``TRAINING_COLUMNS``). ``write_record`` stores it as ``matches/<key>.json``, atomically and
fsynced; ``read_records`` reads back the finished matches.

Out-of-process agents (``marketsim.lab.faults``): every one is bound before the first day, its
stderr to ``<logs>/<platform>.stderr.log`` (``logs``: the tournament folder's
``logs/<match key>/``, given by ``play.py``); the focal entrant's faulted intervals are played
by the seat's background policy (an agent built from the match's background spec, when that
runs in process; else the entrant's own default). Their faults after each day (training,
reference and evaluation days) are the record's ``faults`` (``MATCH_FAULT_COLUMNS``; the key
is left out of a record without any), counted per evaluation day in ``focal_faults``, and
``focal_disqualified`` says whether the entrant was disqualified by that day's end. Every
agent of the match is closed when it ends, however it ends.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from marketsim.files import read_table, write_atomic
from marketsim.lab.daystats import AVERAGED, ORDER_TYPES, SUMMED
from marketsim.lab.engine import Group, Lineup, build_lineup, set_torch_threads
from marketsim.lab.evaluation import evaluate
from marketsim.lab.faults import (
    DISQUALIFIED,
    EVAL,
    FAULTS_FILE,
    bind_agents,
    close_agents,
    out_of_process,
)
from marketsim.lab.lineup import build_agent
from marketsim.lab.rundir import REFERENCE_COLUMN
from marketsim.lab.scenario import make_env
from marketsim.lab.seeding import agent_seed, evaluation_seed
from marketsim.lab.tournament.config import Match, Tournament
from marketsim.lab.training import Trainer

if TYPE_CHECKING:  # the play path does without pandas; only the report reads results back
    import pandas as pd

TOURNAMENT_FILE = "tournament.yaml"  # the resolved tournament, written first
RESULTS_FILE = "results.csv"  # one row per evaluation day of every recorded match
MATCHES_DIR = "matches"
RECORD_VERSION = 1
# Day figures of the focal platform (metrics.csv columns of the same name, prefixed focal_).
FOCAL_COLUMNS = (*SUMMED, "match_rate", "share", *AVERAGED)
# The focal entrant's faults of the day, and whether it was disqualified by the day's end.
FOCAL_FAULT_COLUMNS = ("focal_faults", "focal_disqualified")
RESULT_COLUMNS = (
    "entrant",
    "seat",
    "background",
    "seed",
    "episode",
    "env_seed",
    "agent",
    "entrant_hash",
    "background_agent",
    "train_episodes",
    *(f"focal_{c}" for c in FOCAL_COLUMNS),
    "background_revenue",
    "market_revenue",
    *(f"market_orders_{j}" for j in ORDER_TYPES),
    *(f"market_served_{j}" for j in ORDER_TYPES),
    "market_service_rate",
    "market_gini",
    *FOCAL_FAULT_COLUMNS,
)
# A record's faults: the day's phase (train, reference, eval), the day (training episode or
# evaluation day), the platform, and the fault (``agents.Fault``).
MATCH_FAULT_COLUMNS = ("phase", "day", "platform", "interval", "kind", "message")
# The tournament folder's faults.csv: each record's faults, with the match they come from.
TOURNAMENT_FAULT_COLUMNS = ("match", "entrant", "seat", "background", "seed", *MATCH_FAULT_COLUMNS)
TRAINING_COLUMNS = (
    "episode",
    "env_seed",
    "revenue",
    "always_accept_revenue",
    "mean_action",
    "market_revenue",
    "market_service_rate",
)


@dataclass
class MatchRecord:
    """What a match produced.

    Attributes:
        match: the match.
        rows: one ``RESULT_COLUMNS`` row per evaluation day, in day order.
        training: one ``TRAINING_COLUMNS`` row per training day (empty for a rule).
        seconds: wall time of the match (not part of the results).
        faults: one ``MATCH_FAULT_COLUMNS`` row per fault of any platform, in the order the
            days were played (empty for in-process agents).
    """

    match: Match
    rows: list[dict[str, Any]]
    training: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0
    faults: list[dict[str, Any]] = field(default_factory=list)

    def to_json(self) -> str:
        data = {
            "version": RECORD_VERSION,
            "match": asdict(self.match),
            "rows": self.rows,
            "training": self.training,
            "seconds": self.seconds,
        }
        if self.faults:  # a record without faults reads as before (and as older ones)
            data["faults"] = self.faults
        return json.dumps(data, indent=1, allow_nan=True)

    def result_rows(self) -> list[dict[str, Any]]:
        """The evaluation rows with the focal entrant's faults of each day
        (``focal_faults``) and whether it was disqualified by the day's end
        (``focal_disqualified``: in training, or on this or an earlier evaluation day)."""
        seat = self.match.seat
        mine = [f for f in self.faults if f["platform"] == seat]
        out = []
        for row in self.rows:
            day = row["episode"]
            today = [f for f in mine if f["phase"] == EVAL and f["day"] == day]
            out_by = any(
                f["kind"] == DISQUALIFIED and (f["phase"] != EVAL or f["day"] <= day) for f in mine
            )
            out.append({**row, "focal_faults": len(today), "focal_disqualified": out_by})
        return out

    @classmethod
    def from_json(cls, text: str) -> MatchRecord:
        data = json.loads(text)
        if data.get("version") != RECORD_VERSION:
            raise ValueError(f"record version {data.get('version')!r}, not {RECORD_VERSION}")
        return cls(
            match=Match(**data["match"]),
            rows=list(data["rows"]),
            training=list(data.get("training", [])),
            seconds=float(data.get("seconds", 0.0)),
            faults=list(data.get("faults", [])),
        )


def play_match(tournament: Tournament, match: Match, logs: Path | None = None) -> MatchRecord:
    """Play one match: the entrant trains in its seat if it learns, then every platform
    plays ``tournament.eval_episodes`` greedy days.

    The caller sets torch's threads (``backends.init_worker``); the result depends on them for
    learners, so a tournament fixes them (``Tournament.threads``).

    Args:
        tournament: the tournament.
        match: the match.
        logs: the folder of the match's out-of-process agents' stderr logs (created only if
            one is bound); None: no logs.
    """
    start = time.perf_counter()
    scenario = tournament.scenario(match)
    entrant = tournament.entrants[match.entrant]
    training: list[dict[str, Any]] = []
    faults: list[dict[str, Any]] = []
    held: list[Any] = []  # every agent built, closed however the match ends
    try:
        if entrant.learns:  # before the learner is built, as a run does
            set_torch_threads(scenario, tournament.threads)
        lineup = build_lineup(scenario)
        held += lineup.agents.values()
        fallback = None
        if out_of_process(lineup.agents[match.seat]):
            fallback = _background_fallback(tournament, match, lineup.env)
            held.append(fallback)
        bind_agents(lineup.agents, logs, fallbacks={match.seat: fallback})
        if entrant.learns:
            training = _train(scenario, lineup, match.seat, logs, faults)
        players = lineup.agents
        background = Lineup(make_env(scenario), players, match.seat)
        env_seeds = [evaluation_seed(match.seed, day) for day in range(tournament.eval_episodes)]
        days = evaluate(players[match.seat], match.seat, background, env_seeds, faults=faults)
    finally:
        close_agents(agent for agent in held if agent is not None)
    rows = [
        {
            "entrant": match.entrant,
            "seat": match.seat,
            "background": match.background,
            "seed": match.seed,
            "episode": day["day"],
            "env_seed": day["env_seed"],
            "agent": entrant.spec.agent,
            "entrant_hash": entrant.source_hash,  # a ladder folder's; empty for the file's
            "background_agent": tournament.backgrounds[match.background].agent,
            "train_episodes": entrant.train_episodes,
            **_market_row(day),
        }
        for day in days
    ]
    return MatchRecord(match, rows, training, time.perf_counter() - start, faults)


def _background_fallback(tournament: Tournament, match: Match, env: Any) -> Any:
    """The seat's background policy, for the focal entrant's faulted intervals: built from
    the match's background spec in the seat, with the seed the seat's platform has. None if
    that policy itself runs out of process (the entrant then falls back on its own
    default): a fallback must answer at once."""
    spec = tournament.backgrounds[match.background]
    k = list(env.possible_agents).index(match.seat)
    fallback = build_agent(env, match.seat, spec, agent_seed(match.seed, k))
    if out_of_process(fallback):
        fallback.close()
        return None
    return fallback


def _market_row(day: dict[str, Any]) -> dict[str, Any]:
    """The focal platform's and the market's figures of one day (``evaluate``'s row)."""
    row: dict[str, Any] = {f"focal_{c}": day[c] for c in FOCAL_COLUMNS}
    row["background_revenue"] = day["background_revenue"]
    row["market_revenue"] = day["market_revenue"]
    for j in ORDER_TYPES:  # market-wide columns are the same in every platform's figures
        row[f"market_orders_{j}"] = day[f"orders_{j}"]
    for j in ORDER_TYPES:
        row[f"market_served_{j}"] = day[f"served_{j}"]
    row["market_service_rate"] = day["service_rate"]
    row["market_gini"] = day["gini"]
    return row


def _train(
    scenario: Any,
    lineup: Lineup,
    seat: str,
    logs: Path | None,
    faults: list[dict[str, Any]],
) -> list[dict[str, Any]]:
    """Train the seat's learner of ``lineup`` for ``scenario.training.episodes`` days, in
    memory; returns one training row per day and adds the days' faults to ``faults``."""
    trainer = Trainer(Group([lineup]), [scenario])
    k = list(lineup.env.possible_agents).index(seat)
    training = []
    try:
        trainer.bind_references([logs])
        for episode in range(scenario.training.episodes):
            (result,) = trainer.play_episode(episode)
            faults += result.faults
            mine = result.rows[k]
            training.append(
                {
                    "episode": episode,
                    "env_seed": result.env_seed,
                    "revenue": mine["revenue"],
                    "always_accept_revenue": mine[REFERENCE_COLUMN],
                    "mean_action": float(result.actions[seat].mean()),
                    "market_revenue": float(sum(r["revenue"] for r in result.rows)),
                    "market_service_rate": mine["service_rate"],
                }
            )
    finally:
        trainer.close()  # its reference days' agents; the lineup is the match's
    return training


# --------------------------------------------------------------------------- records


def record_path(out_dir: str | Path, match: Match) -> Path:
    """``<out_dir>/matches/<key>.json``."""
    return Path(out_dir) / MATCHES_DIR / f"{match.key}.json"


def write_record(out_dir: str | Path, record: MatchRecord) -> Path:
    """Store a finished match: written to a temporary file, fsynced, renamed, and the folder
    fsynced, so after a crash the record is either whole or absent."""
    path = record_path(out_dir, record.match)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = record.to_json().encode("utf-8")
    return write_atomic(path, lambda fh: fh.write(text), durable=True)


def read_records(out_dir: str | Path, tournament: Tournament) -> dict[Match, MatchRecord]:
    """The finished matches of ``tournament`` recorded in ``out_dir``, by match.

    A record whose file cannot be read (a half-written temporary file is never one; a file
    edited by hand may be) is ignored, so its match is played again.
    """
    folder = Path(out_dir) / MATCHES_DIR
    found: dict[Match, MatchRecord] = {}
    if not folder.is_dir():
        return found
    for match in tournament.matches():
        path = record_path(out_dir, match)
        if not path.is_file():
            continue
        try:
            record = MatchRecord.from_json(path.read_text(encoding="utf-8"))
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if record.match == match and len(record.rows) == tournament.eval_episodes:
            found[match] = record
    return found


def sorted_rows(tournament: Tournament, records: Mapping[Match, MatchRecord]) -> list[dict]:
    """Every evaluation row, sorted by the matches' order in the file, then by day."""
    rows = []
    for match in sorted(records, key=tournament.order):
        rows.extend(sorted(records[match].result_rows(), key=lambda r: r["episode"]))
    return rows


def sorted_faults(tournament: Tournament, records: Mapping[Match, MatchRecord]) -> list[dict]:
    """Every record's faults (``TOURNAMENT_FAULT_COLUMNS``), in the matches' order in the
    file, each match's in the order its days were played."""
    rows = []
    for match in sorted(records, key=tournament.order):
        head = {"match": match.key, **asdict(match)}
        rows.extend({**head, **fault} for fault in records[match].faults)
    return rows


def read_results(out: str | Path) -> pd.DataFrame:
    """``results.csv`` of a tournament folder as a DataFrame (``files.read_table``): one row
    per evaluation day of every recorded match, the ``RESULT_COLUMNS`` documented in
    ``docs/tournaments.md`` ("results.csv columns"); empty cells NaN. No file: an empty
    frame with those columns.
    """
    return read_table(Path(out) / RESULTS_FILE, RESULT_COLUMNS)


def read_faults(out: str | Path) -> pd.DataFrame:
    """``faults.csv`` of a tournament folder (``TOURNAMENT_FAULT_COLUMNS``): one row per fault
    of every recorded match; no file (no agent faulted): an empty frame with those columns."""
    return read_table(Path(out) / FAULTS_FILE, TOURNAMENT_FAULT_COLUMNS)
