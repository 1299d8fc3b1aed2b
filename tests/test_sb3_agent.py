"""``agent: sb3``: a Stable-Baselines3 model in a seat, loaded only when trusted.

The fast tests need no SB3 (trust is checked before it is imported, parameters before the
model is read); the others train a tiny SAC once (net_arch [16], a few hundred steps of a
4-interval day) and are slow: SB3's import alone takes about 2 s.
"""

from __future__ import annotations

import base64
import csv
import io
import json
import os
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from gymnasium import spaces

import agents
from agents.checkpoint import CheckpointError
from marketsim import MarketEnv
from marketsim.lab.scenario import Scenario, ScenarioError, load_scenario
from marketsim.lab.tournament import Tournament, load_tournament, run_tournament

ROOT = Path(__file__).parents[1]
HORIZON = 4
SHENZHEN = ROOT / "scenarios" / "profiles" / "shenzhen.npz"  # 53 cells: other shapes


def scenario_data(platform_1: dict[str, Any], **market: Any) -> dict[str, Any]:
    return {
        "name": "sb3_seat",
        "market": {"horizon": HORIZON, **market},
        "platforms": {"platform_1": platform_1, "default": {"agent": "fixed_ratio"}},
        "training": {"episodes": 1},
        "evaluation": {"episodes": 0},
    }


def boxes(obs_shape: tuple[int, ...] = (12, 7, 7), n: int = 37) -> tuple[spaces.Box, spaces.Box]:
    return (
        spaces.Box(0.0, np.inf, obs_shape, np.float32),
        spaces.Box(0.0, 1.0, (n,), np.float32),
    )


@pytest.fixture
def no_sb3(monkeypatch: pytest.MonkeyPatch) -> None:
    """``import stable_baselines3`` fails, as where the package is not installed."""
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)


@pytest.fixture
def not_a_model(tmp_path: Path) -> Path:
    path = tmp_path / "model.zip"
    path.write_bytes(b"not read unless trusted")
    return path


class _Payload:
    """Unpickling this runs ``touch MARKER`` (as tests/test_checkpoint_safety.py's)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def payload_zip(marker: Path) -> bytes:
    """An SB3 zip whose ``data`` holds a cloudpickled object, as SB3 stores its spaces."""
    serialized = base64.b64encode(pickle.dumps(_Payload(marker))).decode()
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("data", json.dumps({"observation_space": {":serialized:": serialized}}))
    return buffer.getvalue()


def planted(tmp_path: Path, where: str) -> tuple[Path, Path]:
    """(the file or saved folder holding a payload zip, the marker its unpickling creates)."""
    marker = tmp_path / "ran"
    if where == "zip":
        path = tmp_path / "model.zip"
        path.write_bytes(payload_zip(marker))
    else:  # an sb3 agent's saved folder, as a run's checkpoint holds it
        path = tmp_path / "saved"
        obs, act = boxes()
        config = {
            "seed": 0,
            "params": {"algo": "SAC", "deterministic": True},
            "observation_space": obs,
            "action_space": act,
            "layout": None,
        }
        blob = np.frombuffer(payload_zip(marker), dtype=np.uint8)
        agents.checkpoint.write(path, "sb3", config, {"model_zip": blob})
    return path, marker


def load_planted(path: Path, trusted: bool | None) -> agents.Agent:
    if path.is_dir():
        return agents.load(path, trusted=trusted)
    return agents.make("sb3", *boxes(), checkpoint=path, trusted=trusted)


# --------------------------------------------------------------------------- without SB3


@pytest.mark.parametrize("where", ["zip", "saved folder"])
def test_a_payload_in_an_untrusted_model_never_runs(
    where: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("MARKETSIM_TRUST_CHECKPOINTS", raising=False)
    path, marker = planted(tmp_path, where)
    with pytest.raises(CheckpointError, match="can run code when loaded.*trusted: true"):
        load_planted(path, trusted=None)
    with pytest.raises(CheckpointError, match="can run code"):
        load_planted(path, trusted=False)
    assert not marker.exists()


def test_an_untrusted_model_is_refused_before_sb3_is_imported(
    not_a_model: Path, no_sb3: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("MARKETSIM_TRUST_CHECKPOINTS", raising=False)
    obs, act = boxes()
    with pytest.raises(CheckpointError) as caught:
        agents.make("sb3", obs, act, checkpoint=not_a_model, algo="SAC")
    message = str(caught.value)
    assert message.startswith(f"{not_a_model}: a Stable-Baselines3 model")
    assert "can run code" in message and "trusted: true" in message and "\n" not in message

    data = scenario_data({"agent": "sb3", "checkpoint": str(not_a_model)})
    with pytest.raises(ScenarioError) as caught:
        Scenario.from_dict(data)
    assert caught.value.field == "platforms.platform_1.checkpoint"
    assert "trusted: true" in str(caught.value) and "\n" not in str(caught.value)


@pytest.mark.parametrize("how", ["flag", "environment"])
def test_trust_reaches_the_loader_and_a_missing_sb3_is_one_line(
    how: str, not_a_model: Path, no_sb3: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    entry: dict[str, Any] = {"agent": "sb3", "checkpoint": str(not_a_model)}
    if how == "flag":
        monkeypatch.delenv("MARKETSIM_TRUST_CHECKPOINTS", raising=False)
        entry["trusted"] = True
    else:
        monkeypatch.setenv("MARKETSIM_TRUST_CHECKPOINTS", "1")
    with pytest.raises(ScenarioError) as caught:
        Scenario.from_dict(scenario_data(entry))
    assert caught.value.field == "platforms.platform_1"
    assert caught.value.problem == (
        "needs Stable-Baselines3, which is not installed: pip install 'marketsim[sb3]'"
    )


def test_the_parameters_and_the_checkpoint_are_checked(not_a_model: Path) -> None:
    bad = {"agent": "sb3", "checkpoint": str(not_a_model), "params": {"algo": "DQN"}}
    with pytest.raises(ScenarioError) as caught:
        Scenario.from_dict(scenario_data(bad))
    assert caught.value.field == "platforms.platform_1.params.algo"
    assert "must be one of A2C, DDPG, PPO, SAC, TD3, got 'DQN'" in caught.value.problem

    with pytest.raises(ScenarioError) as caught:
        Scenario.from_dict(scenario_data({"agent": "sb3", "trusted": True}))
    assert caught.value.field == "platforms.platform_1"
    assert "needs `checkpoint`: the model zip" in caught.value.problem

    with pytest.raises(ScenarioError) as caught:
        Scenario.from_dict(scenario_data({"agent": "sb3", "learn": True}))
    assert caught.value.field == "platforms.platform_1.learn"


def test_trusted_on_a_spec_trusts_an_old_marketsim_checkpoint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("MARKETSIM_TRUST_CHECKPOINTS", raising=False)
    env = MarketEnv(horizon=HORIZON)
    rule = agents.make("fixed_ratio", env=env, platform="platform_1", ratio=0.6)
    old = tmp_path / "rule.pkl"  # format 1: a rule agent pickled whole
    old.write_bytes(pickle.dumps({"kind": "fixed_ratio", "agent": rule}))
    entry = {"agent": "fixed_ratio", "checkpoint": str(old)}
    with pytest.raises(ScenarioError, match="old checkpoint format"):
        Scenario.from_dict(scenario_data(entry))
    with pytest.warns(agents.checkpoint.UntrustedCheckpointWarning):
        scenario = Scenario.from_dict(scenario_data({**entry, "trusted": True}))
    assert scenario.platforms["platform_1"].trusted is True
    assert scenario.to_dict()["platforms"]["platform_1"]["trusted"] is True
    # Written only when set: a resolved scenario without it is what it was before the flag.
    assert "trusted" not in scenario.to_dict()["platforms"]["platform_2"]


def test_a_tournament_entrant_carries_trusted(tmp_path: Path) -> None:
    env = MarketEnv(horizon=HORIZON)
    old = tmp_path / "rule.pkl"
    rule = agents.make("fixed_ratio", env=env, platform="platform_1", ratio=0.6)
    old.write_bytes(pickle.dumps({"kind": "fixed_ratio", "agent": rule}))
    data = {
        "market": {"horizon": HORIZON},
        "entrants": {
            "old": {"agent": "fixed_ratio", "checkpoint": str(old), "trusted": True},
            "always": {"agent": "always_accept"},
        },
        "seats": ["platform_1"],
        "backgrounds": {"low": {"agent": "fixed_ratio"}},
        "seeds": [0],
        "eval_episodes": 1,
    }
    with pytest.warns(agents.checkpoint.UntrustedCheckpointWarning):
        tournament = Tournament.from_dict(data)
    assert tournament.entrants["old"].spec.trusted is True
    assert tournament.entrants["always"].spec.trusted is False
    entrants = tournament.to_dict()["entrants"]
    assert entrants["old"]["trusted"] is True and "trusted" not in entrants["always"]


# --------------------------------------------------------------------------- with SB3


@pytest.fixture(scope="module")
def sac_zip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny SAC trained briefly on platform_1's seat of a 4-interval market."""
    sb3 = pytest.importorskip("stable_baselines3")
    import torch

    from marketsim.lab.single import SingleAgentMarketEnv

    torch.set_num_threads(1)
    scenario = Scenario.from_dict(scenario_data({"agent": "always_accept"}))
    env = SingleAgentMarketEnv(scenario, "platform_1")
    model = sb3.SAC(
        "MlpPolicy",
        env,
        policy_kwargs={"net_arch": [16]},
        learning_starts=100,
        batch_size=32,
        seed=0,
        device="cpu",
    )
    model.learn(total_timesteps=200)
    path = tmp_path_factory.mktemp("sb3") / "model.zip"
    model.save(path)
    return path


def day_observations(seed: int = 3) -> list[np.ndarray]:
    env = MarketEnv(horizon=HORIZON)
    obs, _ = env.reset(seed=seed)
    seen = [obs["platform_1"]]
    while env.agents:
        obs, *_ = env.step({p: np.full(37, 0.5, np.float32) for p in env.agents})
        if env.agents:
            seen.append(obs["platform_1"])
    return seen


@pytest.mark.slow
def test_act_is_the_models_greedy_predict_and_survives_save_and_load(
    sac_zip: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from stable_baselines3 import SAC

    monkeypatch.delenv("MARKETSIM_TRUST_CHECKPOINTS", raising=False)
    model = SAC.load(sac_zip, device="cpu")
    env = MarketEnv(horizon=HORIZON)
    agent = agents.make(
        "sb3", env=env, platform="platform_1", checkpoint=sac_zip, trusted=True, algo="SAC"
    )
    assert agent.params == {"algo": "SAC", "deterministic": True}
    observations = day_observations()
    for obs in observations:
        action = agent.act(obs)
        expected, _ = model.predict(obs, deterministic=True)
        assert action.dtype == np.float32 and action.shape == (37,)
        np.testing.assert_array_equal(action, np.clip(expected, 0.0, 1.0).astype(np.float32))

    agent.save(tmp_path / "saved")  # the zip's bytes, in a data-only folder
    with pytest.raises(CheckpointError, match="can run code.*trusted: true"):
        agents.load(tmp_path / "saved")
    back = agents.load(tmp_path / "saved", trusted=True)
    assert back.model_zip() == sac_zip.read_bytes()
    for obs in observations:
        np.testing.assert_array_equal(back.act(obs), agent.act(obs))

    # A model in memory needs no file and no trust (benchmarks/bench_sb3.py's path).
    held = agents.make("sb3", env=env, platform="platform_1", model=model)
    np.testing.assert_array_equal(held.act(observations[0]), agent.act(observations[0]))
    held.save(tmp_path / "held")  # saved through SB3's own save, to bytes
    again = agents.load(tmp_path / "held", trusted=True)
    np.testing.assert_array_equal(again.act(observations[0]), agent.act(observations[0]))
    with pytest.raises(agents.ParamsError, match="not both"):
        agents.make("sb3", env=env, platform="platform_1", model=model, checkpoint=sac_zip)


@pytest.mark.slow
def test_a_stochastic_predict_draws_from_the_agents_own_generator(
    sac_zip: Path, tmp_path: Path
) -> None:
    import torch

    env = MarketEnv(horizon=HORIZON)

    def make(seed: int) -> agents.Agent:
        return agents.make(
            "sb3",
            env=env,
            platform="platform_1",
            seed=seed,
            checkpoint=sac_zip,
            trusted=True,
            deterministic=False,
        )

    obs = day_observations()[0]
    first, again, other = make(1), make(1), make(2)
    torch.manual_seed(123)
    global_state = torch.get_rng_state()
    a = [first.act(obs) for _ in range(3)]
    assert torch.equal(torch.get_rng_state(), global_state)  # torch's stream is left alone
    torch.manual_seed(999)  # and does not reach the agents
    b = [again.act(obs) for _ in range(3)]
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], other.act(obs))
    assert not np.array_equal(a[0], a[1])  # it samples

    first.save(tmp_path / "mid")  # the generator's state goes with it: a resume is exact
    back = agents.load(tmp_path / "mid", trusted=True)
    np.testing.assert_array_equal(back.act(obs), first.act(obs))


@pytest.mark.slow
def test_a_model_of_other_shapes_or_another_algo_is_a_one_line_error(sac_zip: Path) -> None:
    obs, act = boxes((3,), 2)
    with pytest.raises(CheckpointError) as caught:
        agents.make("sb3", obs, act, checkpoint=sac_zip, trusted=True)
    assert str(caught.value) == (
        f"{sac_zip}: made for observations of shape (12, 7, 7), the platform has (3,)"
    )

    entry = {"agent": "sb3", "checkpoint": str(sac_zip), "trusted": True}
    with pytest.raises(ScenarioError) as caught:
        Scenario.from_dict(scenario_data(entry, profile=str(SHENZHEN)))
    assert caught.value.field == "platforms.platform_1.checkpoint"
    assert "made for observations of shape (12, 7, 7)" in caught.value.problem
    assert "\n" not in str(caught.value)

    with pytest.raises(CheckpointError) as caught:
        agents.make("sb3", *boxes(), checkpoint=sac_zip, trusted=True, algo="PPO")
    assert str(caught.value).startswith(f"{sac_zip}: not a Stable-Baselines3 PPO model (")
    assert "\n" not in str(caught.value)


@pytest.mark.slow
@pytest.mark.parametrize("where", ["zip", "saved folder"])
def test_trust_is_what_stands_between_a_zip_and_its_code(where: str, tmp_path: Path) -> None:
    """The planted zip does run its payload once trusted: the refusal above is the guard."""
    pytest.importorskip("stable_baselines3")
    path, marker = planted(tmp_path, where)
    with pytest.raises(CheckpointError, match="not a Stable-Baselines3 SAC model"):
        load_planted(path, trusted=True)
    assert marker.exists()


@pytest.mark.slow
def test_the_algos_are_those_sb3_exports() -> None:
    import stable_baselines3
    from stable_baselines3.common.base_class import BaseAlgorithm

    from agents.sb3 import ALGOS

    for algo in ALGOS:
        assert issubclass(getattr(stable_baselines3, algo), BaseAlgorithm)


def write_scenario(folder: Path, platform_1: dict[str, Any]) -> Path:
    path = folder / "seat.yaml"
    path.write_text(yaml.safe_dump(scenario_data(platform_1), sort_keys=False))
    return path


def marketsim(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "marketsim", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_marketsim_run_refuses_an_untrusted_model_in_one_line(
    tmp_path: Path, not_a_model: Path
) -> None:
    scenario = write_scenario(tmp_path, {"agent": "sb3", "checkpoint": "model.zip"})
    result = marketsim("run", scenario, "--out", tmp_path / "out", cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith(f"marketsim: error: {scenario}: platforms.platform_1.checkpoint: ")
    assert "can run code" in line and "trusted: true" in line
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_a_trusted_model_plays_in_marketsim_run_and_the_run_resumes(
    sac_zip: Path, tmp_path: Path
) -> None:
    (tmp_path / "model.zip").write_bytes(sac_zip.read_bytes())  # relative to the YAML
    entry = {"agent": "sb3", "checkpoint": "model.zip", "params": {"algo": "SAC"}}
    scenario = write_scenario(tmp_path, {**entry, "trusted": True})
    out = tmp_path / "out"
    first = marketsim("run", scenario, "--out", out, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    more = marketsim("run", "--out", out, "--resume", "--episodes", "2", cwd=tmp_path)
    assert more.returncode == 0, more.stderr
    with open(out / "metrics.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["platform"] == "platform_1"]
    assert [(r["episode"], r["agent"]) for r in rows] == [("0", "sb3"), ("1", "sb3")]
    assert all(float(r["revenue"]) > 0 for r in rows)
    assert load_scenario(out / "config.yaml").platforms["platform_1"].trusted is True
    # The focal sb3 seat, restored from the run's checkpoint (its own copy of the zip).
    evaluated = marketsim("evaluate", out, "--episodes", "1", cwd=tmp_path)
    assert evaluated.returncode == 0, evaluated.stderr
    with open(out / "evaluation.csv", newline="") as fh:
        policies = {r["policy"] for r in csv.DictReader(fh)}
    assert "always_accept" in policies and len(policies) > 1


@pytest.mark.slow
def test_the_kit_trains_a_model_that_enters_a_tournament_from_yaml(tmp_path: Path) -> None:
    """examples/agents/sb3: train.py writes model.zip; agent.yaml, as it is, is an entrant."""
    kit = ROOT / "examples" / "agents" / "sb3"
    trained = subprocess.run(
        [sys.executable, kit / "train.py", "--steps", "120", "--horizon", str(HORIZON)]
        + ["--out", tmp_path / "model.zip"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert trained.returncode == 0, trained.stderr
    assert "trained SAC for 120 steps" in trained.stdout
    spec = yaml.safe_load((kit / "agent.yaml").read_text())
    assert spec == {
        "agent": "sb3",
        "checkpoint": "model.zip",
        "params": {"algo": "SAC"},
        "trusted": True,
    }
    data = {
        "market": {"horizon": HORIZON},
        "entrants": {"always": {"agent": "always_accept"}, "sac": spec},
        "seats": ["platform_1"],
        "backgrounds": {"low": {"agent": "fixed_ratio"}},
        "seeds": [0],
        "eval_episodes": 1,
    }
    path = tmp_path / "cup.yaml"  # beside model.zip, as agent.yaml is in the kit
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    tournament = load_tournament(path)
    assert tournament.entrants["sac"].spec.checkpoint == str(tmp_path / "model.zip")
    outcome = run_tournament(tournament, tmp_path / "out", workers=1, progress=False)
    assert outcome.played == 2 and not outcome.failed
    with open(tmp_path / "out" / "results.csv", newline="") as fh:
        rows = {r["entrant"]: r for r in csv.DictReader(fh)}
    assert rows["sac"]["agent"] == "sb3" and float(rows["sac"]["focal_revenue"]) > 0


def test_every_load_of_a_zip_in_the_module_comes_after_its_trust_check() -> None:
    """In agents/sb3.py, SB3's ``.load`` (which unpickles) is called only by ``load_model``,
    and every function calling ``load_model`` calls ``_check_trusted`` before it."""
    import ast

    tree = ast.parse((ROOT / "agents" / "sb3.py").read_text(encoding="utf-8"))
    loads, callers = [], {}
    for fn in ast.walk(tree):
        if not isinstance(fn, ast.FunctionDef):
            continue
        calls = [n for n in ast.walk(fn) if isinstance(n, ast.Call)]
        names = [
            (c.lineno, c.func.attr if isinstance(c.func, ast.Attribute) else c.func.id)
            for c in calls
            if isinstance(c.func, ast.Attribute | ast.Name)
        ]
        loads += [fn.name for _, name in names if name == "load"]
        model_loads = [line for line, name in names if name == "load_model"]
        if model_loads:
            checks = [line for line, name in names if name == "_check_trusted"]
            callers[fn.name] = bool(checks) and min(checks) < min(model_loads)
    assert loads == ["load_model"]
    assert callers == {"__init__": True, "from_checkpoint": True}
