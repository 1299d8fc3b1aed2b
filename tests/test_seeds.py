"""Runs over several seeds (``marketsim run SCENARIO --seeds``, ``marketsim.lab.seed_runs``):
one run folder per seed, learners trained as populations, a report over seeds; SIGKILL and
resume give the uninterrupted result byte for byte."""

from __future__ import annotations

import csv
import json
import shutil
import signal
from pathlib import Path

import pytest
from test_resume import (
    assert_one_line_error,
    marketsim,
    results,
    start,
    tiny_learning_scenario,
    wait_for,
)

from marketsim.lab.checkpoints import list_checkpoints

EPISODES = 6
SEEDS = "0-1"


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("seeds")
    tiny_learning_scenario(folder)
    return folder


def run_args(out: Path, *extra: str | int) -> tuple:
    return (
        "run",
        "tiny_learning.yaml",
        "--seeds",
        SEEDS,
        "--episodes",
        EPISODES,
        "--out",
        out,
        "--threads",
        "1",
        "--no-progress",
        *extra,
    )


@pytest.fixture(scope="module")
def reference(workdir: Path) -> Path:
    """An uninterrupted run over seeds 0 and 1."""
    out = workdir / "reference"
    done = marketsim(*run_args(out), cwd=workdir)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"report: {out / 'report.md'}"
    return out


def revenues(run: Path) -> list[float]:
    with open(run / "metrics.csv", newline="") as fh:
        return [float(r["revenue"]) for r in csv.DictReader(fh) if r["platform"] == "platform_1"]


def test_one_run_folder_per_seed_and_a_report_over_seeds(workdir: Path, reference: Path):
    assert json.loads((reference / "seeds.json").read_text())["seeds"] == [0, 1]
    for seed in (0, 1):
        run = reference / f"seed-{seed}"
        assert (run / "config.yaml").read_text().count(f"seed: {seed}\n") == 1
        assert [c.episodes for c in list_checkpoints(run)] == [4, 6]
        assert (run / "evaluation.csv").is_file() and (run / "report.md").is_file()
    report = (reference / "report.md").read_text()
    assert "| 0 |" in report and "| 1 |" in report
    assert "above always-accept on" in report and "Over 2 seed(s)" in report
    assert (reference / "curves.png").stat().st_size > 0


def test_each_seed_is_the_single_run_of_that_seed(workdir: Path, reference: Path):
    """Seed 1 of the population run plays the days ``--seed 1`` alone plays: the same
    revenue (its learner's arithmetic is batched, equal up to float rounding)."""
    solo = workdir / "solo-1"
    done = marketsim(
        "run",
        "tiny_learning.yaml",
        "--seed",
        1,
        "--episodes",
        EPISODES,
        "--out",
        solo,
        "--threads",
        "1",
        "--no-progress",
        cwd=workdir,
    )
    assert done.returncode == 0, done.stderr
    assert revenues(reference / "seed-1") == pytest.approx(revenues(solo), abs=0.02)
    # A seed's folder is an ordinary run: it extends on its own.
    alone = workdir / "seed-1-alone"
    shutil.copytree(reference / "seed-1", alone)
    extended = marketsim(
        "run",
        "--out",
        alone,
        "--resume",
        "--episodes",
        EPISODES + 1,
        "--no-progress",
        cwd=workdir,
    )
    assert extended.returncode == 0, extended.stderr
    assert len(revenues(alone)) == EPISODES + 1


# Slow lane (CI's `make test-slow`): 30 s; the single run's SIGKILL-and-resume test stays
# in the fast lane
@pytest.mark.slow
def test_sigkill_then_resume_equals_an_uninterrupted_run(workdir: Path, reference: Path):
    out = workdir / "killed"
    proc = start(*run_args(out, "--checkpoint-every", 1), cwd=workdir)
    second = out / "seed-1" / "checkpoints" / "ep-000002" / "runner.json"
    wait_for(second.exists, proc, "the second checkpoint of seed 1")
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    resumed = marketsim("run", "--out", out, "--resume", "--no-progress", cwd=workdir)
    assert resumed.returncode == 0, resumed.stderr
    assert "resumed 2 seeds from their checkpoint after episode" in resumed.stdout
    for seed in (0, 1):
        assert results(out / f"seed-{seed}") == results(reference / f"seed-{seed}"), seed
    again = marketsim("run", "--out", out, "--resume", "--no-progress", cwd=workdir)
    assert again.returncode == 0 and "is complete" in again.stdout


# Slow lane (CI's `make test-slow`): 17 s of subprocess runs and evaluations
@pytest.mark.slow
def test_evaluate_takes_a_folder_of_seeds(workdir: Path, reference: Path):
    done = marketsim("evaluate", reference, "--episodes", 2, "--no-progress", cwd=workdir)
    assert done.returncode == 0, done.stderr
    assert (reference / "report.md").read_text().count("/2 |") == 2  # days won of 2


def test_bad_runs_over_seeds_are_one_line_errors(workdir: Path, reference: Path):
    both = marketsim("run", "tiny_learning.yaml", "--seeds", "0-1", "--seed", "3", cwd=workdir)
    assert_one_line_error(both, "--seed and --seeds")
    backwards = marketsim("run", "tiny_learning.yaml", "--seeds", "3-1", cwd=workdir)
    assert_one_line_error(backwards, "--seeds", "3-1")
    taken = marketsim(*run_args(reference), cwd=workdir)
    assert_one_line_error(taken, "already holds a run over seeds")
    given = marketsim("run", "tiny_learning.yaml", "--out", reference, "--resume", cwd=workdir)
    assert_one_line_error(given, "run over seeds", "--resume alone")


# Slow lane (CI's `make test-slow`): 35 s; the single run's signal tests stay in the fast lane
@pytest.mark.slow
def test_ctrl_c_finishes_the_day_on_every_seed_checkpoints_and_resumes(workdir: Path):
    out = workdir / "interrupted"
    args = ("run", "tiny_learning.yaml", "--seeds", SEEDS, "--episodes", 100_000)
    proc = start(
        *args, "--checkpoint-every", 0, "--out", out, "--threads", 1, "--no-progress", cwd=workdir
    )
    metrics = out / "seed-1" / "metrics.csv"
    wait_for(lambda: metrics.exists() and len(metrics.read_text().splitlines()) > 5, proc, "rows")
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    last = stderr.strip().splitlines()[-1]
    assert f"resume with: marketsim run --out {out} --resume" in last
    done = {len(revenues(out / f"seed-{s}")) for s in (0, 1)}
    assert len(done) == 1  # both seeds finished the same days
    (episodes,) = done
    for seed in (0, 1):
        assert [c.episodes for c in list_checkpoints(out / f"seed-{seed}")][-1] == episodes
    assert (out / "report.md").is_file()
    more = marketsim(
        "run", "--out", out, "--resume", "--episodes", episodes + 1, "--no-progress", cwd=workdir
    )
    assert more.returncode == 0, more.stderr
    assert {len(revenues(out / f"seed-{s}")) for s in (0, 1)} == {episodes + 1}
