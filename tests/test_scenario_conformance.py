"""PettingZoo conformance and full-day determinism on the market of every shipped scenario."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils.conversions import parallel_to_aec

from marketsim import load_scenario as load
from marketsim import make_env

SCENARIOS = sorted((Path(__file__).resolve().parents[1] / "scenarios").glob("*.yaml"))
NEEDS_NODE = {"open_competition"}  # seats the Node starter bot: its load checks node is there


def load_scenario(path: Path):  # noqa: ANN201 (the scenario)
    if path.stem in NEEDS_NODE and shutil.which("node") is None:
        pytest.skip(f"{path.name} seats a Node bot and node is not on PATH (CI installs it)")
    return load(path)


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_pettingzoo_conformance(path: Path) -> None:
    scenario = load_scenario(path)
    parallel_api_test(make_env(scenario, horizon=12), num_cycles=20)
    api_test(parallel_to_aec(make_env(scenario, horizon=12)), num_cycles=20)


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_full_day_determinism(path: Path) -> None:
    """Same seed and actions: identical outputs at every step of a whole day."""
    scenario = load_scenario(path)
    envs = [make_env(scenario), make_env(scenario)]
    outs = [env.reset(seed=5) for env in envs]
    rng = np.random.default_rng(0)
    step = 0
    while envs[0].agents:
        for agent in envs[0].agents:
            assert np.array_equal(outs[0][0][agent], outs[1][0][agent]), f"step {step}: obs"
        actions = {
            a: rng.random(envs[0].action_space(a).shape).astype(np.float32) for a in envs[0].agents
        }
        outs = [env.step(actions) for env in envs]
        assert outs[0][1] == outs[1][1], f"step {step}: rewards"
        assert outs[0][2] == outs[1][2], f"step {step}: terminations"
        # Infos hold arrays (revenue_by_cell): compared value by value, exactly.
        assert data_equivalence(outs[0][4], outs[1][4], exact=True), f"step {step}: infos"
        step += 1
    assert step == envs[0].horizon
    assert not envs[1].agents
