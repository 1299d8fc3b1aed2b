"""``marketsim experiment``: a tiny experiment run, interrupted, resumed and reported."""

from __future__ import annotations

import importlib.util
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from marketsim.lab.checkpoints import list_checkpoints
from marketsim.lab.experiment import ExperimentError, load_experiment, run_experiment
from marketsim.lab.experiment.report import RESULT_COLUMNS, read_refiner_gain, read_results

ROOT = Path(__file__).parents[1]
HAS_RAY = importlib.util.find_spec("ray") is not None
LEARNER = {"batch_size": 8, "learning_starts": 8, "hidden_channels": 4, "buffer_size": 400}
EPISODES = 3
SEEDS = [0, 1]


def write_experiment(folder: Path, **changes: object) -> Path:
    """A base scenario (pi-DDPG on platform 1, 8 intervals a day) and an experiment of two
    variants, pi-DDPG at another learning rate and DDPG, on two seeds."""
    base = {
        "name": "base",
        "seed": 3,
        "market": {"horizon": 8},
        "focal": "platform_1",
        "platforms": {
            "platform_1": {
                "agent": "pi_ddpg",
                "learn": True,
                "params": {**LEARNER, "refine_steps_max": 2},
            },
            "default": {"agent": "fixed_ratio", "params": {"ratio": 0.3}},
        },
        "training": {"episodes": 1, "checkpoint_every": 1},
        "evaluation": {"episodes": 1},
    }
    (folder / "base.yaml").write_text(yaml.safe_dump(base, sort_keys=False))
    data = {
        "name": "tiny",
        "scenario": "base.yaml",
        "variants": {
            "pi": {"platforms.platform_1.params.actor_lr": 1e-3},
            "ddpg": {"platforms.platform_1": {"agent": "ddpg", "learn": True, "params": LEARNER}},
        },
        "budgets": {"quick": {"seeds": SEEDS, "episodes": EPISODES, "evaluation": 1}},
        "compare": [["pi", "ddpg"]],
        **changes,
    }
    path = folder / "exp.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def marketsim(*args: str | Path, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "marketsim", *map(str, args)],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # A child of a non-interactive shell may inherit SIGINT ignored; restore the default.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("exp")
    path = write_experiment(folder)
    proc = marketsim("experiment", path, "--out", folder / "out", "--no-progress", cwd=folder)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    return folder / "out"


def test_an_experiment_trains_every_variant_on_every_seed_and_reports(uninterrupted: Path):
    results = read_results(uninterrupted)
    assert list(results.columns) == list(RESULT_COLUMNS)
    assert len(results) == 2 * len(SEEDS) * EPISODES
    assert (
        results.groupby(["variant", "seed"])["episode"].apply(list).tolist()
        == [list(range(EPISODES))] * 4
    )
    # Variants meet the same days: always-accept's revenue on a (seed, day) is the same.
    ref = results.pivot_table(index=["seed", "episode"], columns="variant",
                              values="always_accept_revenue")  # fmt: skip
    assert (ref["pi"] == ref["ddpg"]).all()
    assert results.loc[results["variant"] == "ddpg", "q_refined"].isna().all()
    assert results.loc[results["variant"] == "pi", "q_refined"].notna().all()
    evaluation = pd.read_csv(uninterrupted / "evaluation.csv")
    assert sorted(zip(evaluation["variant"], evaluation["seed"], strict=True)) == sorted(
        (v, s) for v in ("pi", "ddpg") for s in SEEDS
    )
    report = (uninterrupted / "report.md").read_text()
    for figure in ("curves.png", "gain.png", "improvement.png", "operations.png", "policy.png"):
        assert f"]({figure})" in report
        assert (uninterrupted / figure).read_bytes().startswith(b"\x89PNG")
    # Each variant is an ordinary run over seeds, with its own resolved scenario.
    scenario = yaml.safe_load((uninterrupted / "scenarios" / "pi.yaml").read_text())
    assert scenario["platforms"]["platform_1"]["params"]["actor_lr"] == 1e-3
    assert scenario["training"]["episodes"] == EPISODES
    assert (uninterrupted / "runs" / "ddpg" / "seed-1" / "evaluation.csv").is_file()


# Slow lane (CI's `make test-slow`), both signals: about a minute of training subprocesses
# each; test_resume.py sends SIGINT and SIGTERM to a single run in the fast lane.
@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_ctrl_c_stops_every_run_at_its_checkpoint_and_the_rerun_ends_the_same(
    uninterrupted: Path, tmp_path: Path, sig: signal.Signals
):
    path = write_experiment(tmp_path)
    out = tmp_path / "out"
    proc = marketsim("experiment", path, "--out", out, "--workers", "1", cwd=tmp_path)
    first = out / "runs" / "pi" / "seed-0" / "checkpoints" / "ep-000001"
    deadline = time.time() + 300
    while not first.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    assert first.exists(), "the first checkpoint never appeared"
    proc.send_signal(sig)  # to the experiment only: it stops its runs
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert "continue with: marketsim experiment" in err
    assert not (out / "runs" / "ddpg" / "report.md").exists()  # one variant at a time: not begun
    again = marketsim("experiment", path, "--out", out, "--resume", cwd=tmp_path)
    _, err = again.communicate(timeout=600)
    assert again.returncode == 0, err
    assert (out / "results.csv").read_bytes() == (uninterrupted / "results.csv").read_bytes()
    assert (out / "evaluation.csv").read_bytes() == (uninterrupted / "evaluation.csv").read_bytes()


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"variants": {"pi": {"platforms.platform_1.params.actor_lrr": 1e-3}}, "compare": []},
         ["variants.pi.platforms.platform_1.params.actor_lrr", "did you mean 'actor_lr'"]),
        ({"variants": {"pi": {"platforms.platform_1.params.actor_lr": -1}}, "compare": []},
         ["variants.pi.platforms.platform_1.params.actor_lr", "> 0"]),
        ({"compare": [["pi", "dpdg"]]}, ["compare[0][1]", "did you mean 'ddpg'"]),
        ({"budgets": {"quick": {"seeds": "0-x", "episodes": 1}}}, ["budgets.quick.seeds"]),
        ({"budgets": {"quick": {"seeds": [0, 0], "episodes": 1}}},
         ["budgets.quick.seeds[1]: duplicate seed 0"]),
        ({"name": ".."}, ["name: must be a name of", "(a letter or digit first), got '..'"]),
        ({"budgets": {"quick run": {"seeds": [0], "episodes": 1}}},
         ["budgets.quick run: must be a name of letters"]),
        ({"variants": {"pi/2": {}}, "compare": []}, ["variants.pi/2: must be a name of"]),
        ({"budgets": {"quick": {"seeds": [0], "episodes": 0}}}, ["budgets.quick.episodes", ">= 1"]),
        ({"scenario": "missing.yaml"}, ["scenario file not found"]),
        ({"variant": {}}, ["unknown key 'variant'", "did you mean 'variants'"]),
        ({"refiner_gain": {"variant": "dpdg", "checkpoints": [1]}},
         ["refiner_gain.variant", "did you mean 'ddpg'"]),
        ({"refiner_gain": {"variant": "pi", "checkpoints": [0]}},
         ["refiner_gain.checkpoints", ">= 1"]),
        ({"refiner_gain": {"variant": "ddpg", "checkpoints": [1]}},
         ["refiner_gain.variant", "does not play pi_ddpg"]),
        ({"refiner_gain": {"variant": "pi", "checkpoints": [1], "seed": 7}},
         ["refiner_gain.seed", "not among budget 'quick'"]),
    ],
)  # fmt: skip
def test_a_bad_experiment_file_is_one_line_naming_the_field(
    tmp_path: Path, change: dict, words: list[str]
):
    path = write_experiment(tmp_path, **change)
    with pytest.raises(ExperimentError) as caught:
        load_experiment(path)
    assert "\n" not in str(caught.value)
    for word in words:
        assert word in str(caught.value)


# Slow lane (CI's `make test-slow`): 23 s of subprocesses, one per bad input
@pytest.mark.slow
def test_the_cli_refuses_bad_input_in_one_line(tmp_path: Path):
    path = write_experiment(tmp_path)
    for args, word in [
        (["--budget", "papr"], "unknown budget 'papr'"),
        (["--resume", "--out", tmp_path / "none"], "holds no experiment to continue"),
        (["--out", tmp_path], "is not an experiment's folder"),
    ]:
        proc = marketsim("experiment", path, *args, cwd=tmp_path)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 2, err
        assert len(err.strip().splitlines()) == 1 and word in err, err


def test_a_folder_holding_another_experiment_is_refused(uninterrupted: Path, tmp_path: Path):
    path = write_experiment(tmp_path, budgets={"quick": {"seeds": [0], "episodes": 1}})
    with pytest.raises(ExperimentError, match="holds another experiment or budget"):
        run_experiment(load_experiment(path), "quick", uninterrupted, progress=False)


def test_the_refiner_gain_scores_every_k_on_the_same_kept_checkpoints(tmp_path: Path):
    steps = [0, 1, 3]
    path = write_experiment(
        tmp_path,
        variants={"pi": {"training.checkpoint_every": 0}},  # only the kept ones and the end
        compare=[],
        budgets={"quick": {"seeds": [1], "episodes": EPISODES, "evaluation": 0}},
        refiner_gain={"variant": "pi", "checkpoints": [1, 2, 9], "steps": steps, "days": 2},
    )
    out = tmp_path / "out"
    run_experiment(load_experiment(path), "quick", out, progress=False)
    held = [c.episodes for c in list_checkpoints(out / "runs" / "pi" / "seed-1")]
    assert held == [1, 2, EPISODES]  # 1 kept beside the newest two; 9 is past the budget

    gains = read_refiner_gain(out)
    horizon = 8
    assert len(gains) == 2 * len(steps) * 2 * horizon  # checkpoints x K x days x decisions
    assert set(gains["episode"]) == {1, 2} and set(gains["steps"]) == set(steps)
    # Every K meets the same states and actor's actions: one q_actor per decision.
    per_decision = gains.groupby(["episode", "day", "interval"])["q_actor"].nunique()
    assert (per_decision == 1).all()
    still = gains[gains["steps"] == 0]
    assert (still["q_refined"] == still["q_actor"]).all() and (still["gain"] == 0).all()
    gain = (gains["q_refined"] - gains["q_actor"]) / gains["q_actor"].abs()
    assert np.allclose(gains["gain"], gain)
    by_k = gains.groupby("steps")["gain"].median()
    assert 0 < by_k[1] < by_k[3]  # gradient ascent on the critic: more steps, more Q
    assert (out / "refiner_steps.png").is_file()
    assert "![Refiner's gain by K](refiner_steps.png)" in (out / "report.md").read_text()
    # A rerun keeps the table (its checkpoints have not changed) and reports the same.
    before = (out / "refiner_gain.csv").read_bytes()
    run_experiment(load_experiment(path), "quick", out, progress=False)
    assert (out / "refiner_gain.csv").read_bytes() == before


@pytest.mark.slow
@pytest.mark.skipif(not HAS_RAY, reason="ray is not installed")
def test_ray_gives_the_results_of_the_local_backend(uninterrupted: Path, tmp_path: Path):
    path = write_experiment(tmp_path)
    proc = marketsim(
        "experiment", path, "--out", tmp_path / "ray", "--backend", "ray", "--workers", "2",
        "--no-progress", cwd=tmp_path,
    )  # fmt: skip
    _, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err
    assert (tmp_path / "ray" / "results.csv").read_bytes() == (
        uninterrupted / "results.csv"
    ).read_bytes()


@pytest.mark.parametrize(
    "path", sorted((ROOT / "experiments").glob("*.yaml")), ids=lambda p: p.stem
)
def test_every_shipped_experiment_loads_with_a_quick_and_a_paper_budget(path: Path):
    experiment = load_experiment(path)
    assert {"quick", "paper"} <= set(experiment.budgets)
    quick, paper = experiment.budget("quick"), experiment.budget("paper")
    assert quick.episodes <= paper.episodes and len(quick.seeds) <= len(paper.seeds)
    assert all(s.learners for s in experiment.scenarios.values())
