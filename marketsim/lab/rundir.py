"""What a run folder holds: its files' names, the columns of ``metrics.csv`` and
``evaluation.csv``, and the writers that fill them as episodes finish.

``marketsim.lab.runner`` drives these writers (a day's statistics in memory are
``marketsim.lab.daystats``); ``marketsim.lab.reports.run`` and
``marketsim.lab.evaluation`` read what they wrote, through the readers at the end of this
module. ``docs/outputs.md`` documents every column and array.
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Iterable, Mapping
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from marketsim.files import csv_cells, read_table, write_atomic, write_text_atomic
from marketsim.lab.checkpoints import CHECKPOINTS_DIR
from marketsim.lab.daystats import DAY_COLUMNS
from marketsim.lab.faults import FAULTS_COLUMN, FAULTS_FILE, LOGS_DIR
from marketsim.lab.scenario import Scenario

if TYPE_CHECKING:
    import pandas as pd


class ResumeError(ValueError):
    """A run folder cannot be resumed (no checkpoint, a different scenario, a shorter budget)."""


CONFIG_FILE = "config.yaml"
METRICS_FILE = "metrics.csv"
TRACES_FILE = "traces.npz"
REPORT_FILE = "report.md"
EVALUATION_FILE = "evaluation.csv"
ACTIONS_DIR = "actions"
RUN_FILES = (
    CONFIG_FILE,
    METRICS_FILE,
    TRACES_FILE,
    REPORT_FILE,
    EVALUATION_FILE,
    ACTIONS_DIR,
    CHECKPOINTS_DIR,
    FAULTS_FILE,
    LOGS_DIR,
)
# metrics.csv column of learning platforms: revenue of always_accept in the seat, same seed.
REFERENCE_COLUMN = "always_accept_revenue"
# metrics.csv columns of runs with two or more learners, every platform's row: its revenue and
# the market's service rate on the same episode seed in the all-0.3 market (every platform
# fixed_ratio 0.3, nobody learning), which the several-learners report section compares with.
ALL_FIXED_RATIO = 0.3
ALL_FIXED_COLUMNS = ("all_0.3_revenue", "all_0.3_service_rate")

# Columns every row has, in order; agents' statistics follow, in the order they first appear.
METRIC_COLUMNS = ("episode", "platform", "agent", "learn", "env_seed", "reward", *DAY_COLUMNS)
# Every column the runner writes (the rest of metrics.csv are the agents' statistics);
# FAULTS_COLUMN only in runs with an out-of-process agent (``marketsim.lab.faults``).
RUNNER_COLUMNS = (*METRIC_COLUMNS, REFERENCE_COLUMN, *ALL_FIXED_COLUMNS, FAULTS_COLUMN)


class MetricsWriter:
    """``metrics.csv``: append rows, flushed to disk after each call.

    The header is the union of the columns seen so far. A row with a new column (a statistic
    an agent starts reporting later) rewrites the file with the wider header, atomically;
    cells of absent columns are empty.
    """

    def __init__(self, path: Path, columns: Iterable[str] = METRIC_COLUMNS) -> None:
        self.path = path
        self.columns: list[str] = list(columns)
        if path.exists():  # continuing a file: keep its columns (and their order)
            with open(path, newline="", encoding="utf-8") as fh:
                header = next(csv.reader(fh), [])
            self.columns = header + [c for c in self.columns if c not in header]
        else:
            self._rewrite([])

    def append(self, rows: list[dict[str, Any]]) -> None:
        """Add rows; any new key becomes a column."""
        new = [k for row in rows for k in row if k not in self.columns]
        if new:
            self.columns.extend(dict.fromkeys(new))
            with open(self.path, newline="", encoding="utf-8") as fh:
                old = list(csv.DictReader(fh))
            self._rewrite(old + [csv_cells(r) for r in rows])
            return
        with open(self.path, "a", newline="", encoding="utf-8") as fh:
            # The same line ending as _rewrite: a file cut back on resume and rewritten must
            # equal, byte for byte, one that was only appended to.
            writer = csv.DictWriter(fh, fieldnames=self.columns, restval="", lineterminator="\n")
            writer.writerows(csv_cells(r) for r in rows)
            fh.flush()
            os.fsync(fh.fileno())

    def truncate(self, episodes: int, rows_per_episode: int, columns: Iterable[str]) -> None:
        """Cut the file back to its first ``episodes`` episodes, with the header ``columns``.

        Used on resume: rows written after the checkpoint are dropped, and the header is the
        one the checkpoint recorded (columns that first appeared later are dropped too, and
        reappear when their statistics do), so the file equals the one at checkpoint time.

        Raises:
            ResumeError: the file holds fewer rows than the checkpoint's episodes.
        """
        with open(self.path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
        keep = episodes * rows_per_episode
        kept = rows[:keep]
        try:
            held = [int(r["episode"]) for r in kept]
        except (TypeError, ValueError):
            held = []
        expected = [e for e in range(episodes) for _ in range(rows_per_episode)]
        if held != expected:
            raise ResumeError(
                f"{self.path} holds {len(rows)} row(s), fewer than the {keep} of the "
                f"checkpoint's {episodes} episode(s); it was edited or truncated"
            )
        self.columns = list(columns)
        buffer = io.StringIO()
        writer = csv.DictWriter(
            buffer, fieldnames=self.columns, restval="", extrasaction="ignore", lineterminator="\n"
        )
        writer.writeheader()
        writer.writerows(kept)
        write_text_atomic(self.path, buffer.getvalue())

    def _rewrite(self, rows: list[dict[str, Any]]) -> None:
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=self.columns, restval="", lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        write_text_atomic(self.path, buffer.getvalue())


class TraceAccumulator:
    """Per-interval curves of a run, averaged over its episodes.

    Arrays (T = intervals per episode, M = platforms, N = cells), each the mean over episodes:
    ``online_drivers``, ``idle_drivers``, ``matched``, ``option_on``, ``revenue`` (T, M);
    ``orders``, ``served`` (T, 3); ``focal_action`` (T, N). ``match_rate`` (T, M) is pooled:
    matched / idle drivers, both summed over episodes. ``focal_action_last`` (T, N) is the last
    episode's focal action.
    """

    MEANS = (
        "online_drivers",
        "idle_drivers",
        "matched",
        "option_on",
        "revenue",
        "orders",
        "served",
        "focal_action",
    )

    def __init__(self, meta: dict[str, np.ndarray]) -> None:
        self.meta = meta
        self.sums: dict[str, np.ndarray] = {}
        self.last_focal_action: np.ndarray | None = None
        self.episodes = 0

    def add(self, traces: Mapping[str, np.ndarray]) -> None:
        for name in self.MEANS:
            value = np.asarray(traces[name], dtype=np.float64)
            self.sums[name] = self.sums.get(name, 0.0) + value
        self.last_focal_action = np.asarray(traces["focal_action"], dtype=np.float32)
        self.episodes += 1

    def arrays(self) -> dict[str, np.ndarray]:
        out = dict(self.meta)
        n = max(self.episodes, 1)
        for name, total in self.sums.items():
            out[name] = (total / n).astype(np.float32)
        if self.sums:
            idle = self.sums["idle_drivers"]
            out["match_rate"] = np.divide(
                self.sums["matched"], idle, out=np.full_like(idle, np.nan), where=idle > 0
            ).astype(np.float32)
        if self.last_focal_action is not None:
            out["focal_action_last"] = self.last_focal_action
        out["episodes"] = np.array(self.episodes)
        return out

    def save(self, path: Path) -> None:
        arrays = self.arrays()  # to a file object: np.savez would otherwise add ".npz"
        write_atomic(path, lambda fh: np.savez_compressed(fh, **arrays))

    def save_state(self, path: Path) -> None:
        """Write the running sums (float64, exact) for ``load_state``, into a checkpoint."""
        state = {f"sum_{name}": total for name, total in self.sums.items()}
        if self.last_focal_action is not None:
            state["last_focal_action"] = self.last_focal_action
        with open(path, "wb") as fh:
            np.savez(fh, episodes=np.array(self.episodes), **state)

    def load_state(self, path: Path) -> None:
        """Restore the running sums written by ``save_state``."""
        with np.load(path, allow_pickle=False) as data:
            self.sums = {k[4:]: np.array(data[k]) for k in data.files if k.startswith("sum_")}
            last = data["last_focal_action"] if "last_focal_action" in data.files else None
            self.last_focal_action = None if last is None else np.array(last)
            self.episodes = int(data["episodes"])


class ActionLog:
    """The actions learning platforms played, per episode, interval and cell.

    One file per platform, ``actions/<platform>.npy``: float16 (episodes, T, N), N cells in
    action order (as ``traces.npz``'s ``cells``). float16 keeps 1,000 days of 96 intervals and
    37 cells at 7 MB and resolves a ratio in [0, 1] to better than 0.0005. Rewritten
    atomically after each episode, so the file always holds whole episodes.

    Args:
        folder: the ``actions`` folder of the run.
        platforms: the learning platforms.
        shape: (T, N) of one episode.
    """

    def __init__(self, folder: Path, platforms: Iterable[str], shape: tuple[int, int]) -> None:
        self.folder = folder
        self.shape = shape
        self.actions: dict[str, list[np.ndarray]] = {p: [] for p in platforms}

    def path(self, platform: str) -> Path:
        return self.folder / f"{platform}.npy"

    def add(self, actions: Mapping[str, np.ndarray]) -> None:
        """Add one episode's (T, N) actions of every tracked platform."""
        for platform, log in self.actions.items():
            log.append(np.asarray(actions[platform], dtype=np.float16))

    def save(self) -> None:
        if not self.actions:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        for platform, log in self.actions.items():
            stacked = np.stack(log) if log else np.zeros((0, *self.shape), dtype=np.float16)
            write_atomic(self.path(platform), lambda fh, a=stacked: np.save(fh, a))

    def truncate(self, episodes: int) -> None:
        """Keep the first ``episodes`` episodes of the files on disk (resume).

        Raises:
            ResumeError: a file holds fewer episodes.
        """
        for platform in self.actions:
            path = self.path(platform)
            held = (
                np.load(path, allow_pickle=False)
                if path.exists()
                else np.zeros((0, *self.shape), np.float16)
            )
            if len(held) < episodes:
                raise ResumeError(
                    f"{path} holds {len(held)} episode(s), fewer than the checkpoint's {episodes}"
                )
            self.actions[platform] = list(held[:episodes])
        self.save()


def write_config(run_dir: Path, scenario: Scenario) -> None:
    """Write ``config.yaml``: the resolved scenario, with a header saying how to repeat it."""
    header = (
        f"# Resolved scenario of the run in this folder ({datetime.now():%Y-%m-%d %H:%M:%S}).\n"
        "# `marketsim run config.yaml --out NEW_DIR` repeats it; "
        "`marketsim run --out THIS_DIR --resume` continues it.\n"
    )
    write_text_atomic(run_dir / CONFIG_FILE, header + scenario.to_yaml())


def read_config(run_dir: str | Path) -> dict[str, Any]:
    """The resolved scenario of a run folder, as a plain mapping."""
    with open(Path(run_dir) / CONFIG_FILE, encoding="utf-8") as fh:
        return yaml.safe_load(fh)


# --- a run over seeds (marketsim.lab.seed_runs) -----------------------------------------

SEEDS_FILE = "seeds.json"
SEEDS_VERSION = 1


def seed_dir(out: str | Path, seed: int) -> Path:
    """The run folder of seed ``seed`` in a seeds folder."""
    return Path(out) / f"seed-{seed}"


def is_seeds_dir(path: str | Path) -> bool:
    """Whether ``path`` is a folder of runs over several seeds (it holds ``seeds.json``)."""
    return (Path(path) / SEEDS_FILE).is_file()


def read_seeds(out: str | Path) -> list[int]:
    """The seeds of a seeds folder.

    Raises:
        ResumeError: no readable ``seeds.json``.
    """
    path = Path(out) / SEEDS_FILE
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        seeds = [int(s) for s in data["seeds"]]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ResumeError(f"{path}: not a readable list of seeds ({err})") from None
    if data.get("version") != SEEDS_VERSION or not seeds:
        raise ResumeError(f"{path}: unsupported version {data.get('version')!r} or no seeds")
    return seeds


# --- readers ---------------------------------------------------------------------------


def read_metrics(run_dir: str | Path) -> pd.DataFrame:
    """A run's ``metrics.csv`` (``files.read_table``): one row per episode and platform, the
    columns ``METRIC_COLUMNS``, ``REFERENCE_COLUMN`` for runs with learners, then the agents'
    statistics (``docs/outputs.md``); an empty frame if no episode has finished."""
    return read_table(Path(run_dir) / METRICS_FILE, METRIC_COLUMNS)


def platform_metrics(metrics: pd.DataFrame, platform: str) -> pd.DataFrame:
    """One platform's rows of ``read_metrics``, in episode order."""
    return metrics[metrics["platform"] == platform].sort_values("episode", kind="stable")


def read_traces(run_dir: str | Path) -> dict[str, np.ndarray] | None:
    """The arrays of a run's ``traces.npz``, or None if it has none yet."""
    path = Path(run_dir) / TRACES_FILE
    if not path.exists():
        return None
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def read_actions(run_dir: str | Path, platform: str) -> np.ndarray | None:
    """A learning platform's actions (episodes, T, N) from ``actions/<platform>.npy``, or None."""
    path = Path(run_dir) / ACTIONS_DIR / f"{platform}.npy"
    if not path.exists():
        return None
    return np.load(path, allow_pickle=False)
