"""Train a scenario's learner on several seeds, two at a time, and tabulate the result.

    .venv/bin/python tools/seed_table.py scenarios/five_platforms.yaml --seeds 0-4 \\
        --out runs/seeds/five_platforms --reference
    .venv/bin/python tools/seed_table.py scenarios/five_platforms.yaml --seeds 0-4 \\
        --out runs/seeds/five_platforms --table-only        # re-read finished runs

Each seed s is one ordinary run, ``marketsim run SCENARIO --seed s --out OUT/seed-s --threads
1``, then ``marketsim evaluate OUT/seed-s --episodes E`` (greedy, on E fresh days of that seed,
beside always-accept, fixed 0.3 and threshold in the seat), each a command of
``marketsim.lab.backends`` with its output in ``OUT/seed-s.log``. ``--jobs`` runs side by side
(2 on a 2-core machine, one torch thread each); the evaluations follow the runs. Ctrl-C (or
SIGTERM) stops every running seed at its checkpoint. A seed whose run folder already holds an
evaluation of its last checkpoint is not run again; a cut run resumes from its newest checkpoint
(``marketsim run --resume``). ``marketsim run SCENARIO --seeds 0-4`` does the same in one
process, its learners trained as one batched population, with a report over seeds; on a
2-core machine two solo runs side by side, as here, are faster (``docs/performance.md``).
The seed table and its rows are ``marketsim.lab.reports.over_seeds``'s.

``--budgets 10,20,40,100`` trains each seed in steps: to 10 days, evaluate, then on (``--resume
--episodes``, which continues bit for bit as one uninterrupted run would) to 20, evaluate, and
so on; each step's evaluation is kept as ``seed-s/evaluations/ep-<E>.csv`` and tabulated in
``OUT/table-ep-<E>.md``. The training is the last budget's run: the noise and replay schedules
are the scenario's, not fitted to each budget, so "after 20 days" is the first 20 days of the
longest run.

The table (printed, and written to ``OUT/table.md`` and ``OUT/table.json``): per seed the
trained policy's gain over always-accept on its evaluation days with the 95% interval and the
days won, and threshold's on the same days; then the mean gain over seeds with its t interval
(seeds as the unit) and the count of seeds above always-accept. With ``--reference`` the
per-cell reference (``tools/percell_reference.py``, fitted once on its own 100 random days) is
played on every seed's evaluation days too, as the bar a learner is measured against; its
always-accept days are checked against the evaluation's, so the two pair.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
from collections.abc import Hashable, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from marketsim.lab.backends import Command, CommandResult, run_tasks  # noqa: E402
from marketsim.lab.cliargs import SigtermAsInterrupt  # noqa: E402
from marketsim.lab.evaluation import read_evaluation  # noqa: E402
from marketsim.lab.reports.over_seeds import seed_row  # noqa: E402
from marketsim.lab.reports.over_seeds import seeds_table as table  # noqa: E402
from marketsim.lab.rundir import CONFIG_FILE, seed_dir  # noqa: E402
from marketsim.lab.scenario import load_scenario  # noqa: E402
from marketsim.lab.stats import paired_difference  # noqa: E402
from marketsim.schema import parse_seeds  # noqa: E402

MARKETSIM = [sys.executable, "-m", "marketsim"]


def finished(run_dir: Path, episodes: int, eval_days: int) -> bool:
    """Whether ``run_dir`` holds an evaluation of ``eval_days`` days after ``episodes``."""
    evaluation = read_evaluation(run_dir)
    return (
        not evaluation.empty
        and bool((evaluation["checkpoint_episodes"] == episodes).all())
        and evaluation["day"].nunique() == eval_days
    )


def train_command(scenario: Path, seed: int, out: Path, episodes: int | None) -> Command:
    """``marketsim run`` of one seed, or ``--resume`` if it has a checkpoint to go on from."""
    run_dir = seed_dir(out, seed)
    common = ["--threads", "1", "--no-progress"]
    if (run_dir / CONFIG_FILE).exists() and (run_dir / "checkpoints").is_dir():
        cmd = [*MARKETSIM, "run", "--out", str(run_dir), "--resume", *common]
    else:
        if run_dir.exists():
            shutil.rmtree(run_dir)  # started but nothing to resume from
        cmd = [*MARKETSIM, "run", str(scenario), "--seed", str(seed), "--out", str(run_dir)]
        cmd += common
    if episodes is not None:
        cmd += ["--episodes", str(episodes)]
    return Command(seed, tuple(cmd), out / f"seed-{seed}.log", cwd=ROOT)


def evaluate_command(seed: int, out: Path, eval_days: int) -> Command:
    """``marketsim evaluate`` of one trained seed on ``eval_days`` days."""
    evaluate = [*MARKETSIM, "evaluate", str(seed_dir(out, seed)), "--episodes", str(eval_days)]
    return Command(
        seed, (*evaluate, "--threads", "1", "--no-progress"), out / f"seed-{seed}.log", cwd=ROOT
    )


def run_seeds(scenario: Path, seeds: list[int], out: Path, args: argparse.Namespace) -> None:
    """Train (or resume) the seeds, ``args.jobs`` side by side, then evaluate those whose run
    did not already evaluate on ``args.eval_days`` days: commands of ``marketsim.lab.backends``,
    so Ctrl-C or SIGTERM stops each run at its checkpoint."""
    seconds = dict.fromkeys(seeds, 0.0)
    to_evaluate: list[int] = []

    def log(seed: int) -> Path:
        return out / f"seed-{seed}.log"

    def report(seed: int, verb: str, result: CommandResult) -> bool:
        seconds[seed] += result.seconds
        if result.returncode != 0:
            print(
                f"seed {seed}: marketsim {verb} failed (exit {result.returncode}; log {log(seed)})",
                file=sys.stderr,
                flush=True,
            )
        return result.returncode == 0

    def done(seed: int) -> None:
        print(
            f"seed {seed}: trained and evaluated in {seconds[seed]:.0f} s (log {log(seed)})",
            flush=True,
        )

    def trained(seed: Hashable, result: CommandResult) -> None:
        if not report(seed, "run", result):
            return
        run_dir = seed_dir(out, seed)
        episodes = args.episodes or load_scenario(run_dir / CONFIG_FILE).training.episodes
        if finished(run_dir, episodes, args.eval_days):  # the run's own evaluation may do
            done(seed)
        else:
            to_evaluate.append(seed)

    def evaluated(seed: Hashable, result: CommandResult) -> None:
        if report(seed, "evaluate", result):
            done(seed)

    training = [train_command(scenario, s, out, args.episodes) for s in seeds]
    run_tasks(training, trained, workers=args.jobs)
    evaluations = [evaluate_command(s, out, args.eval_days) for s in sorted(to_evaluate)]
    run_tasks(evaluations, evaluated, workers=args.jobs)


def add_reference(rows: list[dict[str, Any]], profile: str) -> None:
    """Fit the per-cell reference once and play it on every seed's evaluation days."""
    import percell_reference

    reference = percell_reference.fit(profile)
    for row in rows:
        result = percell_reference.evaluate(reference, profile, row["env_seeds"])
        always = [d["revenue"] for d in result["always_days"]]
        if max(abs(a - b) for a, b in zip(always, row["always_accept_days"], strict=True)) > 1e-6:
            raise SystemExit(
                f"seed {row['seed']}: the reference's always-accept days differ from the "
                "evaluation's (another market or rivals?); the reference would not pair"
            )
        mine = [d["revenue"] for d in result["reference_days"]]
        vs = paired_difference(mine, always)
        level = statistics.fmean(always)
        row["reference"] = {
            "gain": vs.mean,
            "pct": 100 * vs.mean / level,
            "low_pct": 100 * vs.low / level,
            "high_pct": 100 * vs.high / level,
            "wins": vs.wins,
        }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("scenario", type=Path)
    parser.add_argument("--seeds", default="0-4", help="e.g. 0-4 or 0,3,7 (default 0-4)")
    parser.add_argument("--out", type=Path, required=True, help="folder of the seeds' runs")
    parser.add_argument("--jobs", type=int, default=2, help="runs side by side (default 2)")
    parser.add_argument("--episodes", type=int, default=None, help="training days per seed")
    parser.add_argument("--eval-days", type=int, default=10, help="evaluation days per seed")
    parser.add_argument("--reference", action="store_true", help="add the per-cell reference")
    parser.add_argument("--table-only", action="store_true", help="run nothing, tabulate")
    parser.add_argument(
        "--budgets",
        default=None,
        help="train in steps, evaluating after each: e.g. 10,20,40,100 (the last is the run's)",
    )
    args = parser.parse_args(argv)
    if args.budgets is not None:
        try:
            budgets = sorted(parse_seeds(args.budgets))
        except ValueError as err:
            parser.error(f"--budgets: {err}")
        if not budgets or budgets[0] < 1:
            parser.error("--budgets must be episode counts >= 1")
        code = 0
        for budget in budgets:
            if _kept(args.out, parse_seeds(args.seeds), budget):
                continue  # done on an earlier call (the runs may have gone beyond it)
            step = [*(argv if argv is not None else sys.argv[1:])]
            step = _without(step, "--budgets")
            step = _without(step, "--episodes") + ["--episodes", str(budget)]
            code = main(step)
            if code != 0:
                return code
            _keep_step(args.out, parse_seeds(args.seeds), budget)
        return code
    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as err:
        parser.error(str(err))
    if args.jobs < 1 or args.eval_days < 1:
        parser.error("--jobs and --eval-days must be >= 1")
    scenario = load_scenario(args.scenario)
    episodes = args.episodes or scenario.training.episodes
    args.out.mkdir(parents=True, exist_ok=True)

    todo = [s for s in seeds if not finished(seed_dir(args.out, s), episodes, args.eval_days)]
    if todo and not args.table_only:
        print(f"running seeds {', '.join(map(str, todo))}, {args.jobs} at a time", flush=True)
        try:
            with SigtermAsInterrupt():
                run_seeds(args.scenario.resolve(), todo, args.out, args)
        except KeyboardInterrupt:
            print(
                "interrupted: every running seed stopped at its checkpoint; rerun the same "
                "command to continue",
                file=sys.stderr,
            )
            return 130
    missing = [s for s in seeds if not finished(seed_dir(args.out, s), episodes, args.eval_days)]
    if missing:
        print(f"not finished: seeds {', '.join(map(str, missing))}", file=sys.stderr)
        return 1

    rows = [seed_row(seed_dir(args.out, s), s) for s in seeds]
    if args.reference:
        add_reference(rows, scenario.market.profile)
    title = (
        f"{scenario.name}: {episodes} training days, seeds {args.seeds}, "
        f"{args.eval_days} evaluation days each"
    )
    text, summary = table(rows, title)
    print(text)
    (args.out / "table.md").write_text(text, encoding="utf-8")
    data = {"title": title, "rows": rows, "summary": summary}
    (args.out / "table.json").write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    return 0


def _without(argv: list[str], flag: str) -> list[str]:
    """``argv`` without ``flag`` and its value (``--flag V`` or ``--flag=V``)."""
    out: list[str] = []
    skip = False
    for arg in argv:
        if skip:
            skip = False
        elif arg == flag:
            skip = True
        elif not arg.startswith(flag + "="):
            out.append(arg)
    return out


def _kept(out: Path, seeds: list[int], budget: int) -> bool:
    """Whether every seed's evaluation after ``budget`` days is kept already."""
    name = f"ep-{budget:06d}.csv"
    return all((seed_dir(out, seed) / "evaluations" / name).is_file() for seed in seeds)


def _keep_step(out: Path, seeds: list[int], budget: int) -> None:
    """Keep each seed's evaluation after ``budget`` days, and the table, beside the run."""
    for seed in seeds:
        folder = seed_dir(out, seed) / "evaluations"
        folder.mkdir(exist_ok=True)
        shutil.copyfile(seed_dir(out, seed) / "evaluation.csv", folder / f"ep-{budget:06d}.csv")
    for name in ("table.md", "table.json"):
        shutil.copyfile(out / name, out / name.replace("table", f"table-ep-{budget:06d}"))


if __name__ == "__main__":
    sys.exit(main())
