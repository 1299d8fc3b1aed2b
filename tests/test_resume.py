"""Checkpoints and ``--resume``: a run killed (even with SIGKILL) and resumed equals one that
never stopped, byte for byte; SIGINT / SIGTERM checkpoint and exit 130; a crash while saving
leaves the previous checkpoint usable; bad resumes are one-line errors."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

import agents
from agents.checkpoint import kind_of
from marketsim.lab.checkpoints import (
    due,
    list_checkpoints,
    newest_checkpoint,
    prune,
    write_checkpoint,
)
from marketsim.lab.rundir import REFERENCE_COLUMN
from marketsim.lab.runs import run_scenario
from marketsim.lab.scenario import load_scenario, make_env
from marketsim.lab.signals import StopRequests

ROOT = Path(__file__).parents[1]
EPISODES = 8  # the full run
SHORT = 6  # the scenario's own budget (extended to EPISODES by --resume --episodes)
LEARNER = {  # tiny networks and buffer: a training interval takes milliseconds
    "batch_size": 8,
    "learning_starts": 8,
    "hidden_channels": 4,
    "buffer_size": 500,
    "noise_decay_episodes": 10,
    "refine_steps_max": 2,
}
pytestmark = pytest.mark.skipif(os.name != "posix", reason="needs POSIX signals")


def tiny_learning_scenario(folder: Path, **changes: object) -> Path:
    data = {
        "name": "tiny_learning",
        "seed": 11,
        "market": {"horizon": 6},
        "focal": "platform_1",
        "platforms": {
            "platform_1": {"agent": "pi_ddpg", "learn": True, "params": dict(LEARNER)},
            "default": {"agent": "fixed_ratio", "params": {"ratio": 0.3}},
        },
        "training": {"episodes": SHORT, "checkpoint_every": 2},
        "evaluation": {"episodes": 1},
    }
    data.update(changes)
    path = folder / "tiny_learning.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def command(*args: str | Path) -> list[str]:
    # One torch thread: bit-for-bit results at a fixed thread count, and fast on a busy machine.
    return [sys.executable, "-m", "marketsim", *map(str, args)]


def marketsim(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        command(*args), cwd=cwd, capture_output=True, text=True, timeout=300, check=False
    )


def start(*args: str | Path, cwd: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        command(*args),
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # A child of a non-interactive shell may inherit SIGINT ignored; restore the default.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def wait_for(predicate, proc: subprocess.Popen[str], what: str, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        if proc.poll() is not None:
            pytest.fail(f"the run ended (code {proc.returncode}) before {what}")
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"no {what} within {timeout} s")


def results(run: Path) -> dict[str, bytes]:
    """What must not depend on interruptions: the metrics, the evaluation, the action logs
    and the traces (bytes of the CSVs; arrays of the .npy / .npz, which embed no times)."""
    out = {name: (run / name).read_bytes() for name in ("metrics.csv", "evaluation.csv")}
    out["actions"] = np.load(run / "actions" / "platform_1.npy").tobytes()
    with np.load(run / "traces.npz") as traces:
        for key in sorted(traces.files):
            out[f"traces.{key}"] = traces[key].tobytes()
    return out


def assert_one_line_error(result: subprocess.CompletedProcess[str], *words: str) -> None:
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("marketsim: error: ")
    for word in words:
        assert word in lines[0], lines[0]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("resume")
    tiny_learning_scenario(folder)
    return folder


@pytest.fixture(scope="module")
def reference(workdir: Path) -> Path:
    """An uninterrupted run of EPISODES episodes."""
    out = workdir / "reference"
    done = marketsim(
        "run",
        "tiny_learning.yaml",
        "--episodes",
        EPISODES,
        "--out",
        out,
        "--threads",
        "1",
        "--no-progress",
        cwd=workdir,
    )
    assert done.returncode == 0, done.stderr
    return out


def test_a_run_checkpoints_every_platform_and_keeps_the_last_two(reference: Path) -> None:
    kept = list_checkpoints(reference)
    assert [c.episodes for c in kept] == [6, 8]  # every 2 episodes and at the end; last two
    newest = kept[-1].path
    assert kind_of(newest / "platform_1") == "pi_ddpg"
    for k in range(2, 6):
        assert kind_of(newest / f"platform_{k}") == "fixed_ratio"  # a folder, as every agent
    state = json.loads((newest / "runner.json").read_text())
    assert state["episodes_done"] == EPISODES and state["threads"] == 1
    assert not list((reference / "checkpoints").glob("*.tmp-*"))
    # The learner's statistics are in metrics.csv, with the always-accept level beside them.
    with open(reference / "metrics.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["platform"] == "platform_1"]
    assert len(rows) == EPISODES
    for column in ("critic_loss", "noise_sigma", "q_actor", "q_refined", REFERENCE_COLUMN):
        assert rows[-1][column] != "", column
    assert float(rows[0]["noise_sigma"]) > float(rows[-1]["noise_sigma"])  # sigma declines
    actions = np.load(reference / "actions" / "platform_1.npy")
    assert actions.shape == (EPISODES, 6, 37) and actions.dtype == np.float16


def test_kept_checkpoints_outlive_the_newest_two_and_a_resume_from_before_them(
    tmp_path: Path,
) -> None:
    kept = {2, 3}
    assert [e for e in range(1, 9) if due(e, 4, kept)] == [2, 3, 4, 8]
    assert [e for e in range(1, 9) if due(e, 0, kept)] == [2, 3]
    for episodes in range(1, 7):
        write_checkpoint(tmp_path, episodes, lambda folder: None, {}, kept=kept)
    assert [c.episodes for c in list_checkpoints(tmp_path)] == [2, 3, 5, 6]
    prune(tmp_path, newer_than=3, kept=kept)  # a resume from episode 3: 5 and 6 are stale
    assert [c.episodes for c in list_checkpoints(tmp_path)] == [2, 3]
    write_checkpoint(tmp_path, 4, lambda folder: None, {})  # not told: the newest two only
    assert [c.episodes for c in list_checkpoints(tmp_path)] == [3, 4]


def test_sigkill_then_resume_equals_an_uninterrupted_run(workdir: Path, reference: Path) -> None:
    out = workdir / "killed"
    args = ("run", "tiny_learning.yaml", "--episodes", EPISODES, "--out", out)
    proc = start(*args, "--threads", "1", "--no-progress", cwd=workdir)
    first = out / "checkpoints" / "ep-000002" / "runner.json"
    wait_for(first.exists, proc, "first checkpoint")
    proc.send_signal(signal.SIGKILL)  # no handler, no clean-up: as a power cut to the process
    proc.communicate(timeout=30)
    newest = newest_checkpoint(out)
    assert newest is not None and newest.episodes < EPISODES

    resumed = marketsim("run", "--out", out, "--resume", "--no-progress", cwd=workdir)
    assert resumed.returncode == 0, resumed.stderr
    assert f"resumed from the checkpoint after episode {newest.episodes}" in resumed.stdout
    assert results(out) == results(reference)
    assert (out / "report.md").is_file()


def test_rows_after_the_checkpoint_are_replaced_and_a_crash_while_saving_is_harmless(
    workdir: Path, reference: Path
) -> None:
    out = workdir / "crashed"
    shutil.copytree(reference, out)
    (out / "evaluation.csv").unlink()
    checkpoints = out / "checkpoints"
    # A crash while writing the checkpoint after episode 8: its temporary folder is left, and
    # (on a file system without atomic renames) a final-named folder without runner.json.
    shutil.copytree(checkpoints / "ep-000006", checkpoints / "ep-000008.tmp-99999")
    shutil.rmtree(checkpoints / "ep-000008")
    shutil.copytree(checkpoints / "ep-000006", checkpoints / "ep-000008")
    (checkpoints / "ep-000008" / "runner.json").unlink()
    assert newest_checkpoint(out).episodes == 6
    # metrics.csv and the action log still hold episodes 6 and 7, which will be replayed.
    assert len(np.load(out / "actions" / "platform_1.npy")) == EPISODES

    resumed = marketsim("run", "--out", out, "--resume", "--no-progress", cwd=workdir)
    assert resumed.returncode == 0, resumed.stderr
    assert "after episode 6: played 2 episode(s)" in resumed.stdout
    assert results(out) == results(reference)
    assert sorted(p.name for p in checkpoints.iterdir()) == ["ep-000006", "ep-000008"]


# Slow lane (CI's `make test-slow`): 40 s of subprocess runs; resume itself stays in the fast lane
@pytest.mark.slow
def test_resume_extends_a_finished_run_and_says_when_it_is_complete(
    workdir: Path, reference: Path
) -> None:
    out = workdir / "short"
    done = marketsim(
        "run", "tiny_learning.yaml", "--out", out, "--threads", "1", "--no-progress", cwd=workdir
    )
    assert done.returncode == 0, done.stderr
    assert newest_checkpoint(out).episodes == SHORT

    again = marketsim("run", "--out", out, "--resume", cwd=workdir)
    assert again.returncode == 0, again.stderr
    assert "is complete" in again.stdout and f"{SHORT} of {SHORT}" in again.stdout

    # The SCENARIO may be given with --resume if it is the run's (the budget aside).
    extended = marketsim(
        "run", "tiny_learning.yaml", "--out", out, "--resume", "--episodes", EPISODES, cwd=workdir
    )
    assert extended.returncode == 0, extended.stderr
    assert results(out) == results(reference)
    assert load_scenario(out / "config.yaml").training.episodes == EPISODES


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_finishes_the_episode_checkpoints_and_exits_130(
    workdir: Path, sig: signal.Signals
) -> None:
    out = workdir / f"signal_{sig.name}"
    proc = start(
        "run",
        "tiny_learning.yaml",
        "--episodes",
        "100000",
        "--checkpoint-every",
        "0",
        "--out",
        out,
        "--threads",
        "1",
        "--no-progress",
        cwd=workdir,
    )
    metrics = out / "metrics.csv"
    wait_for(lambda: metrics.exists() and len(metrics.read_text().splitlines()) > 5, proc, "rows")
    proc.send_signal(sig)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("marketsim: interrupted after")
    assert f"resume with: marketsim run --out {out} --resume" in last

    with open(metrics, newline="") as fh:
        episodes = {int(r["episode"]) for r in csv.DictReader(fh)}
    assert episodes == set(range(len(episodes)))
    newest = newest_checkpoint(out)
    assert newest is not None and newest.episodes == len(episodes)  # nothing to replay
    assert f"{len(episodes)} episode(s) recorded" in (out / "report.md").read_text()

    if sig == signal.SIGINT:  # and it goes on from there
        more = marketsim(
            "run",
            "--out",
            out,
            "--resume",
            "--episodes",
            len(episodes) + 1,
            "--no-progress",
            cwd=workdir,
        )
        assert more.returncode == 0, more.stderr
        assert newest_checkpoint(out).episodes == len(episodes) + 1


def test_two_platforms_learn_at_once_each_with_its_own_checkpoint(tmp_path: Path) -> None:
    scenario = load_scenario(tiny_learning_scenario(tmp_path))
    data = scenario.to_dict()
    data["platforms"]["platform_2"] = {
        "agent": "ddpg",
        "learn": True,
        "params": {k: v for k, v in LEARNER.items() if k != "refine_steps_max"},
    }
    data["evaluation"] = {"episodes": 0}
    path = tmp_path / "two.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    out = run_scenario(path, episodes=3, out_dir=tmp_path / "two", progress=False, threads=1)
    with open(out / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    for platform, agent in (("platform_1", "pi_ddpg"), ("platform_2", "ddpg")):
        mine = [r for r in rows if r["platform"] == platform]
        assert [r["agent"] for r in mine] == [agent] * 3
        assert mine[-1]["critic_loss"] != "" and mine[-1][REFERENCE_COLUMN] != ""
        assert (out / "actions" / f"{platform}.npy").is_file()
        assert kind_of(out / "checkpoints" / "ep-000003" / platform) == agent
    assert all(r["q_refined"] == "" for r in rows if r["platform"] == "platform_2")
    assert not (out / "evaluation.csv").exists()  # evaluation.episodes: 0 skips it


def test_a_per_cell_learner_trains_through_the_runner_on_the_cells_fares(tmp_path: Path) -> None:
    """``per_cell_credit: true`` in a scenario: the runner hands the env's revenue_by_cell to
    the learner, whose replay then holds each interval's fares per cell."""
    scenario = load_scenario(tiny_learning_scenario(tmp_path))
    data = scenario.to_dict()
    data["platforms"]["platform_1"]["params"]["per_cell_credit"] = True
    data["evaluation"] = {"episodes": 0}
    path = tmp_path / "per_cell.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    out = run_scenario(path, episodes=3, out_dir=tmp_path / "pc", progress=False, threads=1)
    with open(out / "metrics.csv", newline="") as fh:
        mine = [r for r in csv.DictReader(fh) if r["platform"] == "platform_1"]
    assert len(mine) == 3 and mine[-1]["critic_loss"] != ""
    learner = agents.load(out / "checkpoints" / "ep-000003" / "platform_1")
    assert learner.params["per_cell_credit"] is True
    stored = learner.replay.state_dict()["data"]
    assert stored["reward_cells"].shape == (3 * 6, 37)  # every interval of the 3 days, in order
    # Cell by cell: replay the days in a fresh env with the actions the replay holds (the
    # rules play as in the run) and read each interval's revenue_by_cell, so a permutation of
    # the cells (which keeps their sum) fails.
    env = make_env(load_scenario(out / "config.yaml"))
    rules = {p: agents.load(out / "checkpoints" / "ep-000003" / p) for p in env.possible_agents}
    expected = []
    for row in mine:
        obs, _ = env.reset(seed=int(row["env_seed"]))
        while env.agents:
            t = len(expected)
            actions = {p: rules[p].act(obs[p]) for p in env.agents}
            actions["platform_1"] = stored["action"][t]
            obs, _, _, _, infos = env.step(actions)
            expected.append(infos["platform_1"]["revenue_by_cell"])
    expected = np.array(expected, dtype=np.float32)
    assert np.count_nonzero(expected.any(axis=0)) > 10  # fares in many cells: not vacuous
    np.testing.assert_array_equal(stored["reward_cells"], expected)
    np.testing.assert_allclose(
        stored["reward_cells"].sum(axis=1), stored["reward"], rtol=1e-5, atol=1e-3
    )


# Slow lane (CI's `make test-slow`): 30 s of subprocesses, one per bad resume
@pytest.mark.slow
def test_bad_resumes_are_one_line_errors(workdir: Path, reference: Path, tmp_path: Path) -> None:
    scenario = workdir / "tiny_learning.yaml"
    empty = tmp_path / "empty"
    empty.mkdir()
    assert_one_line_error(marketsim("run", "--out", empty, "--resume", cwd=tmp_path), "no run")
    assert_one_line_error(marketsim("run", scenario, "--resume", cwd=tmp_path), "--out DIR")

    # A run folder without a checkpoint (it stopped before its first one).
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(reference / "config.yaml", bare / "config.yaml")
    assert_one_line_error(
        marketsim("run", "--out", bare, "--resume", cwd=tmp_path), "no checkpoint"
    )

    other = yaml.safe_load(scenario.read_text())
    other["market"]["patience"] = 2
    changed = tmp_path / "changed.yaml"
    changed.write_text(yaml.safe_dump(other))
    assert_one_line_error(
        marketsim("run", changed, "--out", reference, "--resume", cwd=tmp_path),
        "market.patience",
        "2 given, 1 recorded",
    )
    assert_one_line_error(
        marketsim("run", "--out", reference, "--resume", "--seed", "12", cwd=tmp_path),
        "--seed 12",
    )
    assert_one_line_error(
        marketsim("run", "--out", reference, "--resume", "--episodes", "3", cwd=tmp_path),
        "already has 8",
    )
    # Without --resume an existing run is refused, and the error says how to continue it.
    assert_one_line_error(
        marketsim("run", scenario, "--out", reference, cwd=tmp_path),
        "already holds a run",
        "--resume",
    )


def test_a_second_signal_stops_at_once() -> None:
    notices: list[str] = []
    stop = StopRequests(enabled=False, notice=notices.append)
    stop._handle(2, None)  # the first asks the loop to stop after the episode in flight
    assert stop.requested == 2 and "Ctrl-C again" in notices[0]
    with pytest.raises(KeyboardInterrupt):
        stop._handle(2, None)


# Slow lane (CI's `make test-slow`): 25 s; the same lock on a tournament folder
# is tested in the fast lane (test_tournament.py)
@pytest.mark.slow
def test_a_folder_in_use_by_another_process_is_a_one_line_error(workdir: Path) -> None:
    out = workdir / "busy"
    proc = start(
        "run", "tiny_learning.yaml", "--episodes", "100000", "--checkpoint-every", "1",
        "--out", out, "--threads", "1", "--no-progress", cwd=workdir,
    )  # fmt: skip
    try:
        wait_for(lambda: newest_checkpoint(out) is not None, proc, "a checkpoint")
        for args in (("run", "--out", out, "--resume"), ("evaluate", out)):
            busy = marketsim(*args, "--no-progress", cwd=workdir)
            assert_one_line_error(busy, str(out), "in use by another marketsim process")
            assert f"(pid {proc.pid})" in busy.stderr
    finally:
        proc.kill()
        proc.communicate(timeout=30)
    # Killed, the process holds nothing: the folder resumes.
    more = newest_checkpoint(out).episodes + 1
    resumed = marketsim("run", "--out", out, "--resume", "--episodes", more, "--no-progress",
                        cwd=workdir)  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr


# --------------------------------------------------------------------------- damaged checkpoints


@pytest.fixture(scope="module")
def short_run(workdir: Path) -> Path:
    """The scenario's own budget (SHORT episodes): checkpoints after 4 and 6 episodes."""
    out = workdir / "short_for_damage"
    done = marketsim(
        "run", "tiny_learning.yaml", "--out", out, "--threads", "1", "--no-progress", cwd=workdir
    )
    assert done.returncode == 0, done.stderr
    assert [c.episodes for c in list_checkpoints(out)] == [SHORT - 2, SHORT]
    return out


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _zero(path: Path) -> None:
    path.write_bytes(bytes(path.stat().st_size))


def _flip_a_bit(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x10
    path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    ("damage", "file"),
    [  # two kinds of damage in the fast lane, the other two in the slow one (15 s each)
        (_truncate, "platform_1/networks.pt"),
        pytest.param(_zero, "platform_1/arrays.npz", marks=pytest.mark.slow),
        pytest.param(_flip_a_bit, "platform_1/networks.pt", marks=pytest.mark.slow),
        (_flip_a_bit, "runner.npz"),
    ],
    ids=["truncated-networks", "zeroed-arrays", "bit-flipped-networks", "bit-flipped-runner"],
)
def test_a_damaged_newest_checkpoint_is_skipped_and_the_result_unchanged(
    damage, file: str, workdir: Path, reference: Path, short_run: Path
) -> None:
    out = workdir / f"damaged-{damage.__name__}-{file.replace('/', '-')}"
    shutil.copytree(short_run, out)
    damaged = out / "checkpoints" / f"ep-{SHORT:06d}" / file
    damage(damaged)
    resumed = marketsim(
        "run", "--out", out, "--resume", "--episodes", EPISODES, "--no-progress", cwd=workdir
    )
    assert resumed.returncode == 0, resumed.stderr
    warnings = [line for line in resumed.stderr.splitlines() if "warning" in line]
    assert len(warnings) == 1 and str(damaged) in warnings[0], resumed.stderr
    assert "Traceback" not in resumed.stderr
    assert f"resumed from the checkpoint after episode {SHORT - 2}" in resumed.stdout
    assert results(out) == results(reference)


def test_evaluate_on_a_damaged_checkpoint_is_a_one_line_error_naming_the_file(
    workdir: Path, short_run: Path
) -> None:
    out = workdir / "damaged-for-evaluate"
    shutil.copytree(short_run, out)
    damaged = out / "checkpoints" / f"ep-{SHORT:06d}" / "platform_1" / "networks.pt"
    _truncate(damaged)
    result = marketsim("evaluate", out, "--episodes", "1", "--no-progress", cwd=workdir)
    assert_one_line_error(result, str(damaged), "damaged")
