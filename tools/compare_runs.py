"""Compare two learners seed by seed: greedy evaluation and training days, paired.

    .venv/bin/python tools/compare_runs.py A_DIR B_DIR [--label-a pi_ddpg] [--label-b ddpg] \
        [--episodes 100] [--figure curves.png]

A_DIR and B_DIR each hold ``seed-<k>/`` run folders (``marketsim run --seeds``, or
``tools/seed_table.py``) of the same scenario with another learner in the same seat. For each
seed both hold, the runs share their training days (episode e of seed k has the same orders
whatever the policies) and their evaluation days, so the differences pair day by day:

- evaluation: A's trained policy minus B's on the same evaluation days, as a share of
  always-accept's revenue on those days (both runs' always-accept days are checked to match);
- training: per episode, A's gain over always-accept minus B's, on the same training day
  (``always_accept_revenue`` of ``metrics.csv``), over the first ``--episodes`` episodes.

Printed: a per-seed table and the means over seeds with 95% t intervals (seeds as the unit),
the seeds on which A is ahead, and the share of training episodes A is ahead on average.
``--figure PATH`` draws the training gains: each learner's gain over always-accept per
episode (mean over seeds, a moving average over ``--window`` episodes) and A - B.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from marketsim.lab.evaluation import BASELINE, read_evaluation  # noqa: E402
from marketsim.lab.reports.over_seeds import mean_interval  # noqa: E402
from marketsim.lab.rundir import REFERENCE_COLUMN, platform_metrics, read_metrics  # noqa: E402
from marketsim.plots import new_figure, save_figure  # noqa: E402


def seeds_in(folder: Path) -> dict[int, Path]:
    return {int(p.name.split("-", 1)[1]): p for p in folder.glob("seed-*") if p.is_dir()}


def evaluation_days(run: Path) -> tuple[str, dict[int, float], dict[int, float]]:
    """(seat, trained revenue by env seed, always-accept revenue by env seed)."""
    evaluation = read_evaluation(run)
    seat = evaluation["seat"].iloc[0]
    mine = evaluation[evaluation["seat"] == seat]

    def by_day(policy: str) -> dict[int, float]:
        days = mine[mine["policy"] == policy]
        return dict(zip(days["env_seed"].astype(int), days["revenue"].astype(float), strict=True))

    return seat, by_day("trained"), by_day(BASELINE)


def training_gains(run: Path, seat: str, episodes: int) -> list[float]:
    """Per training episode, the seat's revenue over always-accept's on the same day, %."""
    mine = platform_metrics(read_metrics(run), seat)
    gains = 100 * (mine["revenue"] / mine[REFERENCE_COLUMN] - 1)
    return [float(g) for g in gains][:episodes]


def moving_average(values: Sequence[float], window: int) -> np.ndarray:
    """Trailing mean over up to ``window`` values (shorter at the start)."""
    cum = np.concatenate(([0.0], np.cumsum(values)))
    k = np.arange(1, len(values) + 1)
    lo = np.maximum(0, k - window)
    return (cum[k] - cum[lo]) / (k - lo)


def curves_figure(
    gains: dict[str, list[list[float]]], labels: tuple[str, str], window: int, path: Path
) -> Path:
    """Both learners' training gains (mean over seeds, over the episodes all runs have) and
    their difference, drawn into ``path``."""
    la, lb = labels
    n = min(len(g) for runs in gains.values() for g in runs)
    mean = {k: np.mean([g[:n] for g in runs], axis=0) for k, runs in gains.items()}
    episodes = np.arange(1, n + 1)
    fig = new_figure(9.0, 6.0)
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(2, 1))
    for label, colour in ((la, "tab:blue"), (lb, "tab:orange")):
        top.plot(episodes, mean[label], color=colour, alpha=0.2, linewidth=0.6)
        top.plot(episodes, moving_average(mean[label], window), color=colour, label=label)
    top.axhline(0, color="black", linewidth=0.8)
    top.set_ylabel("revenue over always-accept, %")
    top.legend(loc="lower right")
    seeds = len(gains[la])
    top.set_title(
        f"Training days against always-accept on the same day ({seeds} seed(s); lines: "
        f"moving averages over {window})"
    )
    diff = mean[la] - mean[lb]
    bottom.plot(episodes, diff, color="grey", alpha=0.3, linewidth=0.6)
    bottom.plot(episodes, moving_average(diff, window), color="black")
    bottom.axhline(0, color="black", linewidth=0.8)
    bottom.set_ylabel(f"{la} - {lb}, points")
    bottom.set_xlabel("training episode (day)")
    return save_figure(fig, path)


def summary(values: Sequence[float]) -> str:
    mean, lo, hi = mean_interval(values)
    if len(values) < 2:
        return f"{mean:+.2f} (one seed: no interval)"
    return f"{mean:+.2f} (95% CI {lo:+.2f} to {hi:+.2f})"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path)
    parser.add_argument("b", type=Path)
    parser.add_argument("--label-a", default="A")
    parser.add_argument("--label-b", default="B")
    parser.add_argument("--episodes", type=int, default=100, help="training episodes compared")
    parser.add_argument("--figure", type=Path, help="draw the training gains into this PNG")
    parser.add_argument("--window", type=int, default=10, help="moving average of the figure")
    args = parser.parse_args(argv)
    a_runs, b_runs = seeds_in(args.a), seeds_in(args.b)
    seeds = sorted(set(a_runs) & set(b_runs))
    if not seeds:
        parser.error("no seed-<k> folder in both")
    la, lb = args.label_a, args.label_b
    print(f"| seed | eval: {la} vs always-accept | {lb} vs always-accept | {la} - {lb} "
          f"| days {la} ahead | training: {la} - {lb} (mean over episodes) "
          f"| episodes {la} ahead |")  # fmt: skip
    print("|---:|---:|---:|---:|---:|---:|---:|")
    eval_diff, train_diff, ahead_share = [], [], []
    gains: dict[str, list[list[float]]] = {la: [], lb: []}
    for seed in seeds:
        seat, a_days, a_base = evaluation_days(a_runs[seed])
        seat_b, b_days, b_base = evaluation_days(b_runs[seed])
        days = sorted(a_days)
        if seat != seat_b or sorted(b_days) != days:
            raise SystemExit(f"seed {seed}: the two runs' evaluation seats or days differ")
        if max(abs(a_base[d] - b_base[d]) for d in days) > 1e-6:
            raise SystemExit(
                f"seed {seed}: always-accept's evaluation days differ (another market?)"
            )
        level = statistics.fmean(a_base[d] for d in days)
        a_gain = 100 * statistics.fmean(a_days[d] - a_base[d] for d in days) / level
        b_gain = 100 * statistics.fmean(b_days[d] - b_base[d] for d in days) / level
        wins = sum(a_days[d] > b_days[d] for d in days)
        ta = training_gains(a_runs[seed], seat, args.episodes)
        tb = training_gains(b_runs[seed], seat, args.episodes)
        n = min(len(ta), len(tb))
        gains[la].append(ta[:n])
        gains[lb].append(tb[:n])
        per_episode = [x - y for x, y in zip(ta[:n], tb[:n], strict=True)]
        eval_diff.append(a_gain - b_gain)
        train_diff.append(statistics.fmean(per_episode))
        ahead_share.append(sum(d > 0 for d in per_episode) / n)
        print(f"| {seed} | {a_gain:+.2f}% | {b_gain:+.2f}% | {a_gain - b_gain:+.2f} points "
              f"| {wins}/{len(days)} | {train_diff[-1]:+.2f} points over {n} | "
              f"{100 * ahead_share[-1]:.0f}% |")  # fmt: skip
    print()
    print(
        f"Over {len(seeds)} seeds: evaluation {la} - {lb} {summary(eval_diff)} points, "
        f"{la} ahead on {sum(d > 0 for d in eval_diff)} of {len(seeds)} seeds; training "
        f"days 1-{args.episodes}: {summary(train_diff)} points, {la} ahead on "
        f"{100 * statistics.fmean(ahead_share):.0f}% of episodes on average."
    )
    if args.figure:
        curves_figure(gains, (la, lb), args.window, args.figure)
        print(f"figure: {args.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
