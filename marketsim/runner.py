"""Play a scenario: one env, one agent per platform, episodes written as they finish.

A run folder holds (``docs/outputs.md`` documents every column and array):

- ``config.yaml``: the resolved scenario, written first; ``marketsim run config.yaml`` repeats
  the run.
- ``metrics.csv``: one row per episode and platform, appended and flushed after each episode,
  so an interruption loses only the episode in progress.
- ``traces.npz``: per-interval curves (supply, orders, match rates, the focal platform's
  action), averaged over the episodes so far, and the focal action of the last episode;
  rewritten after each episode.
- ``report.md`` and its PNG figures (``marketsim.report``), written at the end.

Seeds (``marketsim.scenario.episode_seed`` and ``agent_seed``): the env of episode e is reset
with a seed drawn from ``SeedSequence(seed, spawn_key=(0, e))``; the agent of the k-th platform
gets ``SeedSequence(seed, spawn_key=(1, k))``. Episode e therefore shows the same order
arrivals to every scenario with the same root seed, whatever its policies (common random
numbers), and a platform's generators do not depend on what the others draw.

The run is a ``Runner`` with one method per step of an episode (``play_episode``,
``record``), so checkpointing and resuming can hook in between episodes.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import os
from collections.abc import Iterable, Mapping
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from tqdm import tqdm

from marketsim.scenario import (
    Scenario,
    agent_seed,
    build_agent,
    episode_seed,
    load_scenario,
    make_env,
)

CONFIG_FILE = "config.yaml"
METRICS_FILE = "metrics.csv"
TRACES_FILE = "traces.npz"
REPORT_FILE = "report.md"
RUN_FILES = (CONFIG_FILE, METRICS_FILE, TRACES_FILE, REPORT_FILE)

# Columns every row has, in order; agents' statistics follow, in the order they first appear.
METRIC_COLUMNS = (
    "episode",
    "platform",
    "agent",
    "learn",
    "env_seed",
    "reward",
    "revenue",
    "revenue_standard",
    "revenue_discount",
    "matched_1",
    "matched_2",
    "matched_3",
    "idle_drivers",
    "option_on",
    "online_drivers",
    "match_rate",
    "share",
    "orders_1",
    "orders_2",
    "orders_3",
    "served_1",
    "served_2",
    "served_3",
    "service_rate",
    "gini",
)
# Per-platform infos summed over the day.
SUMMED = (
    "revenue",
    "revenue_standard",
    "revenue_discount",
    "matched_1",
    "matched_2",
    "matched_3",
    "idle_drivers",
)
# Per-platform infos averaged over the intervals (they are levels, not flows).
AVERAGED = ("option_on", "online_drivers")
ORDER_TYPES = (1, 2, 3)


class RunDirError(ValueError):
    """The output folder cannot take a new run (it already holds one, or is a file)."""


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C during a run, after the finished episodes were written.

    Attributes:
        run_dir: the run folder.
        episodes_done: episodes fully written to ``metrics.csv``.
    """

    def __init__(self, run_dir: Path, episodes_done: int) -> None:
        super().__init__(f"interrupted after {episodes_done} episode(s); results in {run_dir}")
        self.run_dir = run_dir
        self.episodes_done = episodes_done


@dataclasses.dataclass
class EpisodeResult:
    """What one episode produced.

    Attributes:
        episode: 0-based episode index.
        env_seed: the seed the env was reset with.
        rows: one ``metrics.csv`` row per platform, in platform order.
        traces: per-interval arrays of this episode (see ``TraceAccumulator``).
    """

    episode: int
    env_seed: int
    rows: list[dict[str, Any]]
    traces: dict[str, np.ndarray]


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
            self._rewrite(old + [_formatted(r) for r in rows])
            return
        with open(self.path, "a", newline="", encoding="utf-8") as fh:
            writer = csv.DictWriter(fh, fieldnames=self.columns, restval="")
            writer.writerows(_formatted(r) for r in rows)
            fh.flush()
            os.fsync(fh.fileno())

    def _rewrite(self, rows: list[dict[str, Any]]) -> None:
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=self.columns, restval="", lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        _write_atomic(self.path, buffer.getvalue())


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
        tmp = path.with_name(f".{path.name}.tmp")
        with open(tmp, "wb") as fh:  # a file object: np.savez would otherwise add ".npz"
            np.savez_compressed(fh, **self.arrays())
        tmp.replace(path)


class DayLog:
    """The per-interval figures of one episode, and the day totals made from them.

    Args:
        platforms: platform names, in the env's order.
        horizon: intervals in the day.
        n_cells: cells of the grid.
        focal: the platform whose action is traced per cell.
    """

    def __init__(self, platforms: list[str], horizon: int, n_cells: int, focal: str) -> None:
        self.platforms = platforms
        self.horizon = horizon
        self.focal = focal
        m = len(platforms)
        self.per_platform = {k: np.zeros((horizon, m)) for k in (*SUMMED, *AVERAGED, "reward")}
        self.orders = np.zeros((horizon, 3))
        self.served = np.zeros((horizon, 3))
        self.focal_action = np.zeros((horizon, n_cells), dtype=np.float32)
        self.gini = math.nan
        self.steps = 0
        self.stats: dict[str, dict[str, list[float]]] = {p: {} for p in platforms}

    def add_step(
        self,
        actions: Mapping[str, np.ndarray],
        rewards: Mapping[str, float],
        infos: Mapping[str, Mapping[str, Any]],
    ) -> None:
        """Record one ``env.step``: its actions, rewards and infos."""
        t = self.steps
        if t >= self.horizon:
            raise RuntimeError(f"env ran past its horizon of {self.horizon} intervals")
        for k, p in enumerate(self.platforms):
            info = infos.get(p)
            if info is None:
                continue
            for key in (*SUMMED, *AVERAGED):
                self.per_platform[key][t, k] = float(info[key])
            self.per_platform["reward"][t, k] = float(rewards.get(p, 0.0))
        market = next(iter(infos.values()))["market"]  # one market dict shared by all infos
        self.orders[t] = [float(market[f"orders_{j}"]) for j in ORDER_TYPES]
        self.served[t] = [float(market[f"served_{j}"]) for j in ORDER_TYPES]
        self.gini = float(market["gini"])  # of the day's earnings so far: the last is the day's
        if self.focal in actions:
            action = np.asarray(actions[self.focal], dtype=np.float32)
            self.focal_action[t] = np.clip(action, 0.0, 1.0)
        self.steps += 1

    def add_stats(self, platform: str, stats: Mapping[str, float] | None) -> None:
        """Record the statistics a learner's ``observe`` returned."""
        for key, value in (stats or {}).items():
            self.stats[platform].setdefault(key, []).append(float(value))

    def mean_stats(self, platform: str) -> dict[str, float]:
        """Each ``observe`` statistic of ``platform``, averaged over the day."""
        return {key: float(np.mean(v)) for key, v in self.stats[platform].items() if v}

    def matched(self) -> np.ndarray:
        """(T, M) matches per interval and platform, all order types."""
        return sum(self.per_platform[f"matched_{j}"] for j in ORDER_TYPES)

    def day_rows(self) -> list[dict[str, Any]]:
        """Per platform, the day's figures of ``metrics.csv`` from ``reward`` to ``gini``."""
        steps = self.steps
        matched = self.matched()[:steps]
        all_matched = float(matched.sum())
        day_orders = self.orders[:steps].sum(axis=0)
        day_served = self.served[:steps].sum(axis=0)
        total_orders = float(day_orders.sum())
        rows = []
        for k in range(len(self.platforms)):
            row: dict[str, Any] = {"reward": float(self.per_platform["reward"][:steps, k].sum())}
            for key in SUMMED:
                total = float(self.per_platform[key][:steps, k].sum())
                row[key] = total if key.startswith("revenue") else int(round(total))
            for key in AVERAGED:
                column = self.per_platform[key][:steps, k]
                row[key] = float(column.mean()) if steps else math.nan
            own = float(matched[:, k].sum())
            idle = row["idle_drivers"]
            row["match_rate"] = own / idle if idle > 0 else math.nan  # the day's, not a mean
            row["share"] = own / all_matched if all_matched > 0 else math.nan
            for j in ORDER_TYPES:
                row[f"orders_{j}"] = int(day_orders[j - 1])
            for j in ORDER_TYPES:
                row[f"served_{j}"] = int(day_served[j - 1])
            served = float(day_served.sum())
            row["service_rate"] = served / total_orders if total_orders > 0 else math.nan
            row["gini"] = self.gini
            rows.append(row)
        return rows

    def traces(self) -> dict[str, np.ndarray]:
        """The per-interval arrays ``TraceAccumulator.add`` takes."""
        return {
            "online_drivers": self.per_platform["online_drivers"],
            "idle_drivers": self.per_platform["idle_drivers"],
            "matched": self.matched(),
            "option_on": self.per_platform["option_on"],
            "revenue": self.per_platform["revenue"],
            "orders": self.orders,
            "served": self.served,
            "focal_action": self.focal_action,
        }


class Runner:
    """Plays a scenario's episodes and writes them to a run folder.

    Args:
        scenario: the validated scenario (its ``training.episodes`` is the default budget).
        run_dir: the run folder; must not already hold a run.
        progress: show a tqdm progress bar on stderr.
    """

    def __init__(self, scenario: Scenario, run_dir: str | Path, *, progress: bool = True) -> None:
        self.scenario = scenario
        self.run_dir = Path(run_dir)
        self.progress = progress
        self.episodes_done = 0
        self.env: Any = None
        self.agents: dict[str, Any] = {}
        self.metrics: MetricsWriter | None = None
        self.traces: TraceAccumulator | None = None

    # --- set-up -----------------------------------------------------------------------------

    def prepare(self) -> None:
        """Check and create the run folder, write ``config.yaml``, build the env and agents."""
        check_run_dir(self.run_dir)
        # Env and agents first: if one fails (a checkpoint of the wrong kind), no folder is left
        # behind to block the next attempt.
        self.env = make_env(self.scenario)
        for index, platform in enumerate(self.env.possible_agents):
            cfg = self.scenario.platforms[platform]
            seed = agent_seed(self.scenario.seed, index)
            self.agents[platform] = build_agent(self.env, platform, cfg, seed)

        self.run_dir.mkdir(parents=True, exist_ok=True)
        header = (
            f"# Resolved scenario of the run in this folder ({datetime.now():%Y-%m-%d %H:%M:%S}).\n"
            "# `marketsim run config.yaml --out NEW_DIR` repeats it.\n"
        )
        _write_atomic(self.run_dir / CONFIG_FILE, header + self.scenario.to_yaml())
        self.metrics = MetricsWriter(self.run_dir / METRICS_FILE)
        grid = self.env.grid
        self.traces = TraceAccumulator(
            {
                "platforms": np.array(self.env.possible_agents),
                "focal": np.array(self.scenario.focal),
                "cells": np.array(grid.cells),
                "ring": np.asarray(grid.ring),
                "interval_minutes": np.array(self.env.interval_minutes),
                "hours": np.arange(self.env.horizon) * self.env.interval_minutes / 60.0,
            }
        )

    # --- one episode ------------------------------------------------------------------------

    def play_episode(self, episode: int) -> EpisodeResult:
        """Play episode ``episode`` (0-based): learners explore and learn, the rest just act."""
        env, scenario = self.env, self.scenario
        learn = {p: cfg.learn for p, cfg in scenario.platforms.items()}
        seed = episode_seed(scenario.seed, episode)
        obs, _ = env.reset(seed=seed)
        for agent in self.agents.values():
            agent.begin_episode()
        log = DayLog(list(env.possible_agents), int(env.horizon), env.grid.n_cells, scenario.focal)
        while env.agents:
            live = list(env.agents)
            actions = {p: self.agents[p].act(obs[p], explore=learn[p]) for p in live}
            next_obs, rewards, terms, truncs, infos = env.step(actions)
            for p in live:
                if learn[p]:
                    stats = self.agents[p].observe(
                        obs[p],
                        actions[p],
                        float(rewards[p]),
                        next_obs.get(p, obs[p]),  # the env may drop finished agents' obs
                        bool(terms[p]),
                        bool(truncs[p]),
                    )
                    log.add_stats(p, stats)
            log.add_step(actions, rewards, infos)
            obs = next_obs

        rows = []
        for p, row in zip(env.possible_agents, log.day_rows(), strict=True):
            cfg = scenario.platforms[p]
            head = {"episode": episode, "platform": p, "agent": cfg.agent, "learn": cfg.learn}
            row = {**head, "env_seed": seed, **row}
            stats = log.mean_stats(p)
            stats.update(self.agents[p].end_episode() or {})
            for key, value in stats.items():
                # An agent's statistic never overwrites a market column.
                row[key if key not in METRIC_COLUMNS else f"agent_{key}"] = _scalar(value)
            rows.append(row)
        return EpisodeResult(episode=episode, env_seed=seed, rows=rows, traces=log.traces())

    def record(self, result: EpisodeResult) -> None:
        """Append the episode's rows to ``metrics.csv`` and refresh ``traces.npz``."""
        assert self.metrics is not None and self.traces is not None
        self.metrics.append(result.rows)
        self.traces.add(result.traces)
        self.traces.save(self.run_dir / TRACES_FILE)
        self.episodes_done += 1

    # --- the loop ---------------------------------------------------------------------------

    def run(self, episodes: int, start: int = 0) -> Path:
        """Play and record episodes ``start`` .. ``start + episodes - 1``.

        Raises:
            RunInterrupted: on Ctrl-C; the episodes finished before it are written.
        """
        if self.env is None:
            self.prepare()
        focal = self.scenario.focal
        bar = tqdm(
            total=episodes,
            desc=self.scenario.name,
            unit="episode",
            disable=not self.progress,
            dynamic_ncols=True,
        )
        revenues: list[float] = []
        try:
            for episode in range(start, start + episodes):
                result = self.play_episode(episode)
                self.record(result)
                revenue = next(r["revenue"] for r in result.rows if r["platform"] == focal)
                revenues.append(revenue)
                bar.set_postfix_str(
                    f"{focal} revenue {revenue:.1f} (mean {np.mean(revenues):.1f})", refresh=False
                )
                bar.update()
        except KeyboardInterrupt:
            raise RunInterrupted(self.run_dir, self.episodes_done) from None
        finally:
            bar.close()
        return self.run_dir


def run_scenario(
    scenario: Scenario | str | Path,
    *,
    episodes: int | None = None,
    seed: int | None = None,
    out_dir: str | Path | None = None,
    progress: bool = True,
    report: bool = True,
) -> Path:
    """Play a scenario and write its run folder.

    Args:
        scenario: a ``Scenario`` or the path of a scenario file.
        episodes: episodes to play (default: ``training.episodes``); recorded in config.yaml.
        seed: root seed replacing the scenario's; recorded in config.yaml.
        out_dir: the run folder; default ``<output.dir>/<name>/<YYYYmmdd-HHMMSS>``.
        progress: show a progress bar.
        report: write ``report.md`` and its figures at the end.

    Returns:
        The run folder.

    Raises:
        ScenarioError: invalid scenario.
        RunDirError: ``out_dir`` already holds a run (nothing in it is touched).
        RunInterrupted: Ctrl-C; finished episodes are written, and reported if ``report``.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    if episodes is not None:
        if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 0:
            raise ValueError(f"episodes must be an integer >= 0, got {episodes!r}")
        training = dataclasses.replace(scenario.training, episodes=episodes)
        scenario = dataclasses.replace(scenario, training=training)
    if seed is not None:
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        scenario = dataclasses.replace(scenario, seed=seed)
    run_dir = Path(out_dir) if out_dir is not None else default_run_dir(scenario)

    runner = Runner(scenario, run_dir, progress=progress)
    runner.prepare()
    try:
        runner.run(scenario.training.episodes)
    except RunInterrupted:
        if report and runner.episodes_done:
            _report(run_dir)
        raise
    if report:
        _report(run_dir)
    return run_dir


def default_run_dir(scenario: Scenario, now: datetime | None = None) -> Path:
    """``<output.dir>/<name>/<YYYYmmdd-HHMMSS>``, with ``-2``, ``-3``... if that exists."""
    stamp = (now or datetime.now()).strftime("%Y%m%d-%H%M%S")
    base = Path(scenario.output.dir) / scenario.name / stamp
    candidate, k = base, 1
    while candidate.exists():
        k += 1
        candidate = base.with_name(f"{stamp}-{k}")
    return candidate


def check_run_dir(path: Path) -> None:
    """Refuse a folder that already holds a run: its results would be overwritten.

    An empty or unrelated existing folder is fine; only the run's own file names matter.
    """
    if path.exists() and not path.is_dir():
        raise RunDirError(f"{path} exists and is not a folder")
    if path.is_dir():
        held = [name for name in RUN_FILES if (path / name).exists()]
        if held:
            raise RunDirError(
                f"{path} already holds a run ({', '.join(held)}); "
                "choose another output folder, nothing was changed"
            )


def _report(run_dir: Path) -> None:
    from marketsim.report import write_report

    write_report(run_dir)


def _scalar(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    return value


def _formatted(row: Mapping[str, Any]) -> dict[str, Any]:
    """CSV cells: floats to 12 significant digits, NaN as empty."""
    out: dict[str, Any] = {}
    for key, value in row.items():
        if isinstance(value, float):
            out[key] = "" if math.isnan(value) else format(float(value), ".12g")
        else:
            out[key] = value
    return out


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def read_config(run_dir: str | Path) -> dict[str, Any]:
    """The resolved scenario of a run folder, as a plain mapping."""
    with open(Path(run_dir) / CONFIG_FILE, encoding="utf-8") as fh:
        return yaml.safe_load(fh)
