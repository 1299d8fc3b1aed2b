"""What the lab does for agents that run outside its process (``agents.process``): their log
files, their faults as table rows, and their release.

The contract is ``agents.Agent``'s (``bind``, ``pop_faults``, ``disqualified``, ``close``); an
in-process agent inherits no-ops, so none of this changes what a run of in-process agents
writes. An agent is *out of process* when its class overrides ``bind``: only then does the lab
create a ``logs/`` folder and give the agent a file in it.

- ``bind_agents`` gives every out-of-process agent of a lineup its stderr log,
  ``<logs>/<platform><role>.stderr.log`` (``role`` tells apart the copies a run builds of
  one platform: the training lineup's, a reference day's, the evaluation's), and optionally
  the policy that plays its faulted intervals.
- ``take_faults`` pops every agent's faults after a day, as rows (``FAULT_COLUMNS`` and the
  caller's context: the phase, the day, the seat and policy of an evaluation).
- ``close_agents`` closes every agent, all of them even if one raises.
- ``FaultLog`` is a run folder's ``faults.csv``: appended as days finish, cut back on resume,
  its evaluation rows replaced by each evaluation; it exists only once there is a fault.

``docs/outputs.md`` documents ``faults.csv`` and ``logs/``.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import agents
from marketsim.files import read_table, write_text_atomic

if TYPE_CHECKING:
    import pandas as pd

FAULTS_FILE = "faults.csv"
LOGS_DIR = "logs"
LOG_SUFFIX = ".stderr.log"
FAULTS_COLUMN = "faults"  # metrics.csv / evaluation.csv: faults of the platform that day
DISQUALIFIED = "disqualified"  # the fault kind an agent records once, when disqualified
# Phases of a run's days: a training episode, its reference days (``training.References``),
# the greedy evaluation (``marketsim.lab.evaluation``).
TRAIN, REFERENCE, EVAL = "train", "reference", "eval"
# One row per fault. ``day``: the training episode (train, reference) or the evaluation day
# (eval), 0-based; ``seat`` and ``policy``: the evaluated seat and policy (eval only);
# ``interval``: 0-based, -1 outside an act (start-up, a day's start or end).
FAULT_COLUMNS = ("phase", "day", "seat", "policy", "platform", "interval", "kind", "message")
# The columns of ``take_faults``' rows (its caller adds the context).
FAULT_FIELDS = ("platform", "interval", "kind", "message")


def out_of_process(agent: Any) -> bool:
    """Whether ``agent`` runs outside the lab's process: its class overrides ``Agent.bind``."""
    bind = getattr(type(agent), "bind", None)
    return bind is not None and bind is not agents.Agent.bind


def any_out_of_process(players: Mapping[str, Any]) -> bool:
    """Whether any agent of ``players`` runs out of process (its rows then count faults)."""
    return any(out_of_process(agent) for agent in players.values())


def log_path(logs: Path, platform: str, role: str = "") -> Path:
    """``<logs>/<platform><role>.stderr.log``."""
    return logs / f"{platform}{role}{LOG_SUFFIX}"


def bind_agents(
    players: Mapping[str, Any],
    logs: Path | None,
    *,
    role: str = "",
    fallbacks: Mapping[str, Any] | None = None,
) -> None:
    """Bind every out-of-process agent of ``players``: its stderr log in ``logs`` (created
    here, only if such an agent is bound; None: no log) and its fallback (``fallbacks`` by
    platform; None: the agent's own default). In-process agents are left alone.

    Args:
        players: the agents, by platform.
        logs: the folder of the log files.
        role: part of the file name between platform and suffix (``.reference``, ...).
        fallbacks: the policy of a platform's faulted intervals.
    """
    for platform, agent in players.items():
        if not out_of_process(agent):
            continue
        log_file = None
        if logs is not None:
            logs.mkdir(parents=True, exist_ok=True)
            log_file = log_path(logs, platform, role)
        fallback = (fallbacks or {}).get(platform)
        agent.bind(log_file=log_file, fallback=fallback)


def take_faults(players: Mapping[str, Any], **context: Any) -> list[dict[str, Any]]:
    """Every agent's faults since the last call (``Agent.pop_faults``), in platform order,
    as rows: ``context`` (e.g. ``phase``, ``day``), then ``FAULT_FIELDS``."""
    rows = []
    for platform, agent in players.items():
        pop = getattr(agent, "pop_faults", None)
        for fault in pop() if pop is not None else ():
            rows.append(
                {
                    **context,
                    "platform": platform,
                    "interval": int(fault.interval),
                    "kind": str(fault.kind),
                    "message": str(fault.message),
                }
            )
    return rows


def count_by_platform(rows: Iterable[Mapping[str, Any]]) -> dict[str, int]:
    """Faults per platform in ``rows``."""
    counts: dict[str, int] = {}
    for row in rows:
        counts[row["platform"]] = counts.get(row["platform"], 0) + 1
    return counts


def close_agents(players: Iterable[Any]) -> None:
    """``close()`` every agent (each once per call; ``Agent.close`` is safe twice). Every one
    is closed even if another raises; the first error is raised after."""
    first: BaseException | None = None
    seen: set[int] = set()
    for agent in players:
        if id(agent) in seen:
            continue
        seen.add(id(agent))
        close = getattr(agent, "close", None)
        if close is None:
            continue
        try:
            close()
        except Exception as err:  # noqa: BLE001 - the others still get closed
            first = first or err
    if first is not None:
        raise first


class FaultLog:
    """A run folder's ``faults.csv``: one row per fault (``FAULT_COLUMNS``), in the order the
    days were played. The file is created with the first fault: a run without faults has none.

    Args:
        path: ``<run>/faults.csv``.
    """

    def __init__(self, path: Path) -> None:
        self.path = path

    def append(self, rows: list[dict[str, Any]]) -> None:
        """Add rows, flushed to disk (as ``metrics.csv``'s)."""
        if not rows:
            return
        if not self.path.exists():
            self._rewrite(rows)
            return
        with open(self.path, "a", newline="", encoding="utf-8") as fh:
            writer = _writer(fh)
            writer.writerows(rows)
            fh.flush()
            os.fsync(fh.fileno())

    def cut_back(self, episodes: int) -> None:
        """Resume: keep the training and reference rows of the first ``episodes`` episodes
        (and the evaluation's, which the next evaluation replaces)."""
        rows = self._read()
        kept = [r for r in rows if r["phase"] == EVAL or int(r["day"]) < episodes]
        if kept != rows:
            self._rewrite(kept)

    def replace_evaluation(self, rows: list[dict[str, Any]]) -> None:
        """The evaluation's rows replaced by ``rows`` (an evaluation rewrites its table)."""
        held = [r for r in self._read() if r["phase"] != EVAL]
        if not held and not rows and not self.path.exists():
            return
        self._rewrite([*held, *rows])

    def _read(self) -> list[dict[str, str]]:
        if not self.path.exists():
            return []
        with open(self.path, newline="", encoding="utf-8") as fh:
            return list(csv.DictReader(fh))

    def _rewrite(self, rows: list[dict[str, Any]]) -> None:
        if not rows:
            self.path.unlink(missing_ok=True)
            return
        buffer = io.StringIO()
        writer = _writer(buffer)
        writer.writeheader()
        writer.writerows(rows)
        write_text_atomic(self.path, buffer.getvalue())


def _writer(fh: Any) -> csv.DictWriter:
    return csv.DictWriter(
        fh, fieldnames=FAULT_COLUMNS, restval="", extrasaction="ignore", lineterminator="\n"
    )


def read_faults(run_dir: str | Path) -> pd.DataFrame:
    """A run's ``faults.csv`` (``files.read_table``); an empty frame with ``FAULT_COLUMNS``
    if it has none (no agent faulted)."""
    return read_table(Path(run_dir) / FAULTS_FILE, FAULT_COLUMNS)


def fault_summary(run_dir: str | Path) -> str | None:
    """One line on a run folder's faults for the command's last words, or None without
    any: ``3 fault(s) of out-of-process agents (platform_1: start 1, disqualified 1); their
    intervals were played by a fallback: see <run>/faults.csv and <run>/logs/``."""
    path = Path(run_dir) / FAULTS_FILE
    if not path.is_file():
        return None
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return None
    kinds: dict[str, dict[str, int]] = {}
    for row in rows:
        mine = kinds.setdefault(row["platform"], {})
        mine[row["kind"]] = mine.get(row["kind"], 0) + 1
    parts = "; ".join(
        f"{p}: " + ", ".join(f"{k} {n}" for k, n in counts.items()) for p, counts in kinds.items()
    )
    return (
        f"{len(rows)} fault(s) of out-of-process agents ({parts}); their intervals were played "
        f"by a fallback: see {path} and {Path(run_dir) / LOGS_DIR}/"
    )
