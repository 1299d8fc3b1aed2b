"""Tests of ``cell_bandit`` (agents/bandit.py): what it learns, its exact refit, its state."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from gymnasium import spaces

import agents
from agents.bandit import CellBandit, CellFeatures
from agents.base import ObservationLayout
from marketsim.core.grid import HexGrid
from marketsim.env import OBSERVATION_CHANNELS, MarketEnv

CHANNELS = OBSERVATION_CHANNELS


def small_grid() -> tuple[spaces.Box, spaces.Box, ObservationLayout, np.ndarray]:
    """A 7-cell disk: spaces, layout, and an observation whose even cells hold type 2 orders."""
    grid = HexGrid.disk(radius=1)
    ij = np.asarray(grid.ij)
    layout = ObservationLayout(CHANNELS, ij, grid.shape)
    obs_space = spaces.Box(0.0, np.inf, shape=(len(CHANNELS), *grid.shape), dtype=np.float32)
    act_space = spaces.Box(0.0, 1.0, (grid.n_cells,), np.float32)
    obs = np.zeros(obs_space.shape, np.float32)
    busy = np.arange(grid.n_cells) % 2 == 0
    obs[CHANNELS.index("mask"), ij[:, 0], ij[:, 1]] = 1.0
    obs[CHANNELS.index("idle_on"), ij[:, 0], ij[:, 1]] = 3.0
    obs[CHANNELS.index("orders_2"), ij[:, 0], ij[:, 1]] = np.where(busy, 4.0, 0.0)
    return obs_space, act_space, layout, obs


def train_on_fares(credit, days: int = 30, intervals: int = 8, seed: int = 1) -> np.ndarray:
    """A bandit trained on days whose cell i pays 1 - 2 |a_i - best_i| (best 0.75 where the
    cell holds orders, 0.25 elsewhere), each cell's fares passed as ``credit(fares)``; its
    greedy action afterwards."""
    obs_space, act_space, layout, obs = small_grid()
    busy = np.arange(len(layout.cell_ij)) % 2 == 0
    best = np.where(busy, 0.75, 0.25)
    agent = agents.make("cell_bandit", obs_space, act_space, seed=seed, layout=layout)
    for _ in range(days):
        agent.begin_episode()
        for _ in range(intervals):
            action = agent.act(obs, explore=True)
            fares = 1.0 - 2.0 * np.abs(action - best)
            agent.observe(obs, action, float(fares.sum()), obs, False, False, credit(fares))
        agent.end_episode()
    return agent.act(obs)


def test_it_learns_each_cells_best_ratio_from_its_own_fares_and_not_from_a_neighbours():
    busy = np.arange(7) % 2 == 0
    best = np.where(busy, 0.75, 0.25)
    np.testing.assert_array_equal(train_on_fares(lambda fares: fares), best)
    # Broken credit: each cell is paid its neighbour's fares (which its own ratio does not
    # change). The bandit then cannot find the cells' best ratios.
    wrong = train_on_fares(lambda fares: np.roll(fares, 1))
    assert (wrong != best).sum() >= 3, wrong


def test_the_refit_is_the_ridge_solution_on_the_stacked_design():
    """The per-arm statistics give the same weights as ridge least squares on the design
    [phi, phi 1{arm 0}, ..., phi 1{arm K-2}] built row by row."""
    env = MarketEnv("beijing", horizon=8)
    agent = agents.make("cell_bandit", env=env, platform="platform_1", seed=3)
    obs, _ = env.reset(seed=5)
    X_rows, arms_played, ys = [], [], []
    agent.begin_episode()
    rival = np.full(env.grid.n_cells, 0.3, np.float32)
    while env.agents:
        o = obs["platform_1"]
        action = agent.act(o, explore=True)
        obs, rewards, term, trunc, infos = env.step(
            {**dict.fromkeys(env.agents, rival), "platform_1": action}
        )
        fares = infos["platform_1"]["revenue_by_cell"]
        agent.observe(o, action, rewards["platform_1"], obs["platform_1"], False, False, fares)
        X_rows.append(agent.features(o))
        arms_played.append(np.abs(action[:, None] - agent.arms).argmin(1))
        ys.append(fares)
    agent.end_episode()
    X, a, y = np.vstack(X_rows), np.concatenate(arms_played), np.concatenate(ys)
    K, F = len(agent.arms), X.shape[1]
    D = np.hstack([X] + [X * (a == k)[:, None] for k in range(K - 1)])
    G = D.T @ D
    scale = np.mean(np.diag(G))
    penalty = np.full(K * F, agent.config.arm_ridge * scale)
    penalty[:F] = agent.config.ridge * scale
    w = np.linalg.solve(G + np.diag(penalty), D.T @ y).reshape(K, F)
    expected = np.column_stack([w[0] + w[k + 1] for k in range(K - 1)] + [w[0]])
    np.testing.assert_allclose(agent.weights, expected, rtol=1e-8, atol=1e-10)


def test_before_it_has_learned_anything_greedy_is_always_accept_and_exploring_is_uniform():
    obs_space, act_space, layout, obs = small_grid()
    agent = agents.make("cell_bandit", obs_space, act_space, seed=0, layout=layout)
    np.testing.assert_array_equal(agent.act(obs), np.ones(7, np.float32))
    agent.begin_episode()
    explored = np.concatenate([agent.act(obs, explore=True) for _ in range(200)])
    counts = np.array([np.sum(explored == arm) for arm in agent.arms])
    assert counts.sum() == explored.size and counts.min() > 200, counts


def test_after_the_warm_up_it_explores_an_epsilon_share_of_cells():
    agent_args = dict(seed=0, warmup_days=1, epsilon=0.2)
    obs_space, act_space, layout, obs = small_grid()
    agent = agents.make("cell_bandit", obs_space, act_space, layout=layout, **agent_args)
    shares = []
    for _ in range(3):
        agent.begin_episode()
        for _ in range(50):
            action = agent.act(obs, explore=True)
            agent.observe(obs, action, 0.0, obs, False, False, action.astype(np.float64))
        shares.append(agent.end_episode()["explored"])
    assert shares[0] == 1.0
    assert 0.12 < shares[2] < 0.28, shares


def test_a_checkpoint_round_trips_and_the_restored_agent_continues_identically(tmp_path: Path):
    obs_space, act_space, layout, obs = small_grid()
    agent = agents.make("cell_bandit", obs_space, act_space, seed=4, layout=layout)
    for _ in range(3):
        agent.begin_episode()
        for _ in range(5):
            a = agent.act(obs, explore=True)
            agent.observe(obs, a, 0.0, obs, False, False, 1.0 - np.abs(a - 0.5))
        agent.end_episode()
    agent.save(tmp_path / "bandit")
    restored = agents.load(tmp_path / "bandit")
    assert isinstance(restored, CellBandit) and restored.days == 3 and restored.fitted
    for name in ("gram", "moments", "weights"):
        np.testing.assert_array_equal(getattr(restored, name), getattr(agent, name))
    for copy in (agent, restored):
        copy.begin_episode()
    for _ in range(5):
        np.testing.assert_array_equal(restored.act(obs, explore=True), agent.act(obs, explore=True))


def test_bad_parameters_and_missing_fares_are_errors_that_name_them():
    obs_space, act_space, layout, obs = small_grid()
    make = lambda **p: agents.make("cell_bandit", obs_space, act_space, layout=layout, **p)  # noqa: E731
    with pytest.raises(ValueError, match=r"arms\[1\].*\[0, 1\]"):
        make(arms=[0.0, 1.5])
    with pytest.raises(ValueError, match="arms.*at least two"):
        make(arms=[0.5])
    with pytest.raises(ValueError, match="arms.*repeat"):
        make(arms=[0.5, 0.5, 1.0])
    with pytest.raises(ValueError, match="epsilon"):
        make(epsilon=2)
    with pytest.raises(ValueError, match="needs the grid layout"):
        agents.make("cell_bandit", obs_space, act_space)
    agent = make(arms=[1.0, 0.0])
    assert list(agent.arms) == [0.0, 1.0]
    with pytest.raises(ValueError, match="reward_by_cell"):
        agent.observe(obs, agent.act(obs), 0.0, obs, False, False)


def test_features_read_the_neighbours_and_the_rings_of_the_grid():
    grid = HexGrid.disk(radius=2)
    layout = ObservationLayout(CHANNELS, np.asarray(grid.ij), grid.shape)
    features = CellFeatures(layout)
    np.testing.assert_array_equal(features.rings.sum(axis=0), [6, 12])  # ring 1, ring 2
    obs = np.zeros((len(CHANNELS), *grid.shape), np.float32)
    centre = int(np.flatnonzero(features.rings.sum(axis=1) == 0)[0])
    i, j = grid.ij[centre]
    obs[CHANNELS.index("orders_1"), i, j] = np.e - 1.0  # log1p = 1
    X = features(obs)
    around = X[:, 6]  # log1p of the neighbours' type 1 orders
    assert around[centre] == 0.0
    np.testing.assert_allclose(np.sort(around)[-6:], np.log1p(np.e - 1.0))
    assert (around > 0).sum() == 6


def _bandit_scenario(folder: Path) -> Path:
    data = {
        "name": "tiny_bandit",
        "seed": 3,
        "market": {"horizon": 8},
        "focal": "platform_1",
        "platforms": {
            "platform_1": {"agent": "cell_bandit", "learn": True, "params": {"warmup_days": 1}},
            "default": {"agent": "fixed_ratio", "params": {"ratio": 0.3}},
        },
        "training": {"episodes": 4, "checkpoint_every": 2},
        "evaluation": {"episodes": 2},
    }
    path = folder / "tiny_bandit.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _marketsim(*args: object, cwd: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "marketsim", *map(str, args), "--no-progress"],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, done.stderr


def test_a_resumed_run_equals_the_uninterrupted_one(tmp_path: Path):
    _bandit_scenario(tmp_path)
    _marketsim("run", "tiny_bandit.yaml", "--out", "whole", cwd=tmp_path)
    _marketsim("run", "tiny_bandit.yaml", "--out", "cut", "--episodes", 2, cwd=tmp_path)
    _marketsim("run", "--out", "cut", "--resume", "--episodes", 4, cwd=tmp_path)
    for name in ("metrics.csv", "evaluation.csv"):
        assert (tmp_path / "cut" / name).read_bytes() == (tmp_path / "whole" / name).read_bytes()
    whole = np.load(tmp_path / "whole" / "actions" / "platform_1.npy")
    np.testing.assert_array_equal(np.load(tmp_path / "cut" / "actions" / "platform_1.npy"), whole)


def test_the_cell_features_encoder_reads_what_the_bandit_reads():
    """``encoder: cell_features`` (the study of the deep learners' encoder) computes, from the
    learner's scaled history, the bandit's features of the newest observation (rescaled)."""
    import torch

    env = MarketEnv("beijing", horizon=6)
    learner = agents.make(
        "pi_ddpg", env=env, platform="platform_1", seed=0, encoder="cell_features",
        action_echo=False, hidden_channels=4,
    )  # fmt: skip
    obs, _ = env.reset(seed=2)
    rival = np.full(env.grid.n_cells, 0.3, np.float32)
    learner.begin_episode()
    for _ in range(3):
        action = learner.act(obs["platform_1"], explore=True)
        obs, *_ = env.step({**dict.fromkeys(env.agents, rival), "platform_1": action})
    learner.act(obs["platform_1"])
    got = learner.critic.encoder.features(torch.from_numpy(learner._history[None]))
    c = CellFeatures(learner.layout)(obs["platform_1"])[:, 1:]  # without the constant
    expected = np.column_stack(
        [c[:, 0], c[:, 1] / 10, c[:, 2:12], np.log1p(c[:, 12:14]), c[:, 14:16] / 10, c[:, 16:]]
    )
    np.testing.assert_allclose(got[:, :, 0].numpy().T, expected, atol=1e-5)
    assert learner.critic.encode(torch.from_numpy(learner._history[None])).shape == (4, 37, 1)
