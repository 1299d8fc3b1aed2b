"""Tests of the learners ``ddpg`` and ``pi_ddpg`` (agents.ddpg, agents.pi_ddpg, agents.noise).

The learning tests use a one-step problem with a known optimum: every episode is a single
interval, reward = 1 - sum_i |a_i - a*_i|, terminated after it. The V-shaped reward (rather
than a quadratic) gives the critic an argmax it can locate to +-0.01 within ~1,500 updates, so
the threshold tests the learner, not the critic's curve fitting. Since every episode ends after
one interval, Q of the optimum is 1; a learner that bootstrapped past ``terminated`` would
drift towards 1 / (1 - gamma) = 100 instead.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from gymnasium import spaces

import agents
from agents.base import ObservationLayout
from agents.checkpoint import kind_of
from agents.ddpg import DDPG
from agents.noise import DecayingGaussianNoise
from agents.pi_ddpg import PiDDPG
from marketsim.core.grid import HexGrid
from marketsim.env import OBSERVATION_CHANNELS

CHANNELS = OBSERVATION_CHANNELS  # the market's grid observation
LEARNERS = ("ddpg", "pi_ddpg")
SMALL_GRID = dict(hidden_channels=4, batch_size=8, learning_starts=4, buffer_size=64)


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py


def run_grid(agent: agents.Agent, pool: np.ndarray, steps: int, start: int = 0, day: int = 6):
    """``steps`` intervals of days of ``day`` intervals; returns the executed actions."""
    actions = []
    for k in range(start, start + steps):
        t = k % day
        if t == 0:
            agent.begin_episode()
        obs, nxt = pool[k % len(pool)], pool[(k + 1) % len(pool)]
        action = agent.act(obs, explore=True)
        reward = float(action[:5].sum() + obs[0].sum() * 0.01)
        agent.observe(obs, action, reward, nxt, terminated=t == day - 1, truncated=False)
        if t == day - 1:
            agent.end_episode()
        actions.append(action)
    return np.array(actions)


def parameters(agent: DDPG) -> list[torch.Tensor]:
    nets = (agent.actor, agent.critic, agent.actor_target, agent.critic_target)
    return [p.detach().clone() for net in nets for p in net.parameters()]


# --- construction and parameters ----------------------------------------------------------


@pytest.mark.parametrize("kind", LEARNERS)
def test_unknown_parameter_is_a_value_error_naming_it(kind: str):
    obs, act = spaces.Box(-1, 1, (3,)), spaces.Box(0, 1, (2,))
    with pytest.raises(ValueError, match="actr_lr"):
        agents.make(kind, obs, act, actr_lr=1e-3)


@pytest.mark.parametrize(
    "param, value",
    [("gamma", 1.5), ("tau", 0.0), ("batch_size", 0), ("hidden_sizes", []), ("noise_sigma", -1)],
)
def test_bad_parameter_values_are_value_errors_naming_them(param: str, value):
    obs, act = spaces.Box(-1, 1, (3,)), spaces.Box(0, 1, (2,))
    with pytest.raises(ValueError, match=param):
        agents.make("ddpg", obs, act, **{param: value})
    with pytest.raises(ValueError, match="refine_lr"):
        agents.make("pi_ddpg", obs, act, refine_lr=-0.1)


def test_kinds_are_registered_with_their_parameters():
    assert {"ddpg", "pi_ddpg"} <= set(agents.kinds())
    assert agents.agent_class("pi_ddpg") is PiDDPG and issubclass(PiDDPG, DDPG)
    names = agents.param_names("pi_ddpg")
    refiner = {"refiner", "refine_steps_max", "refine_lr", "refine_bound"}
    refiner |= {"refine_grid", "refine_sweeps"}  # refiner: grid
    assert set(agents.param_names("ddpg")) | refiner == set(names)


# --- the grid observation -----------------------------------------------------------------


@pytest.mark.parametrize("kind", LEARNERS)
def test_grid_observation_smoke(kind: str, market):
    obs_space, act_space, layout, pool = market
    agent = agents.make(kind, obs_space, act_space, seed=0, layout=layout, **SMALL_GRID)
    assert agent.grid
    agent.begin_episode()
    action = agent.act(pool[0], explore=True)
    assert action.shape == (37,) and action.dtype == np.float32
    assert np.all((action >= 0) & (action <= 1))
    stats = {}
    for k in range(6):
        a = agent.act(pool[k], explore=True)
        stats = agent.observe(pool[k], a, 10.0, pool[k + 1], terminated=k == 5, truncated=False)
    assert np.isfinite(stats["critic_loss"]) and agent.updates == 6 - 4 + 1
    episode = agent.end_episode()
    assert {"critic_loss", "noise_sigma", "q_actor"} <= set(episode)
    assert ("q_refined" in episode) == (kind == "pi_ddpg")
    assert np.isfinite(episode["q_actor"])
    agent.begin_episode()
    agent.act(pool[0], explore=False)  # greedy decisions are not training statistics
    assert np.isnan(agent.end_episode()["q_actor"])
    with pytest.raises(ValueError, match="shape"):
        agent.act(pool[0][:5])


def test_layout_must_match_the_observation(market):
    obs_space, act_space, layout, _ = market
    wrong = ObservationLayout(CHANNELS[:-1], layout.cell_ij, layout.shape)
    with pytest.raises(ValueError, match="channels"):
        agents.make("ddpg", obs_space, act_space, layout=wrong)


def test_actions_map_onto_the_action_space_bounds():
    obs, act = spaces.Box(-1, 1, (3,)), spaces.Box(-2.0, 2.0, (2,))
    agent = agents.make("ddpg", obs, act, seed=0, hidden_sizes=(8,), learning_starts=100)
    agent.begin_episode()
    x = np.array([0.3, -0.8, 0.5], np.float32)
    greedy = agent.act(x)
    with torch.no_grad():
        history = torch.from_numpy(agent._history[None])  # [0, 0, 0, x]: zero-padded day start
        unit = agent.actor.head(agent.critic.encode(history))[0].numpy()
    np.testing.assert_allclose(greedy, -2.0 + 4.0 * unit, rtol=1e-6)
    agent.observe(x, np.array([2.0, -2.0], np.float32), 0.0, x, terminated=True, truncated=False)
    np.testing.assert_array_equal(agent.replay.state_dict()["data"]["action"][0], [1.0, 0.0])


# --- memory: histories rebuilt from the frame ring ----------------------------------------


def test_stored_histories_are_the_ones_act_saw():
    """For every stored transition, the L-frame histories of s_t and s_{t+1} gathered from the
    frame ring equal the history ``act`` used (zero-padded at the start of each day)."""
    L = 3
    obs_space = spaces.Box(-np.inf, np.inf, (2,))
    agent = agents.make(
        "ddpg", obs_space, spaces.Box(0, 1, (1,)), history_length=L, learning_starts=10**6
    )
    seen, slots = [], []
    serial = 0
    for day, length in enumerate([5, 2, 4]):
        agent.begin_episode()
        obs = np.array([day, 0], np.float32)
        for t in range(length):
            agent.act(obs)
            seen.append(agent._history.copy())
            nxt = np.array([day, t + 1], np.float32)
            agent.observe(obs, np.zeros(1, np.float32), 0.0, nxt, t == length - 1, False)
            slots.append(serial)
            serial += 1
            obs = nxt
        # the history act would see for the day's final next observation
        final = np.concatenate([seen[-1][1:], agent.scaler(obs)[None]])
        seen.append(final)
    fields = agent.replay.state_dict()["data"]
    window = agent.frames.windows(fields["frame"], fields["depth"], L)
    expected_now = [h for d, h in enumerate(seen) if d not in (5, 8, 13)]
    expected_next = [h for d, h in enumerate(seen) if d not in (0, 6, 9)]
    np.testing.assert_array_equal(window[:, :L], np.array(expected_now))
    np.testing.assert_array_equal(window[:, 1:], np.array(expected_next))
    assert not np.any(window[0, :2])  # zero padding before the first interval of a day


def test_frame_ring_grows_instead_of_overwriting_live_frames():
    """One-step episodes need two frames per transition; the ring (sized for long days)
    grows, and the newest transitions still find their frames after many wraps."""
    agent = agents.make(
        "ddpg",
        spaces.Box(-np.inf, np.inf, (1,)),
        spaces.Box(0, 1, (1,)),
        history_length=2,
        buffer_size=16,
        learning_starts=10**6,
    )
    initial = len(agent.frames.frames)
    for k in range(100):
        agent.begin_episode()
        obs, nxt = np.array([2 * k], np.float32), np.array([2 * k + 1], np.float32)
        agent.act(obs)
        agent.observe(obs, np.zeros(1, np.float32), 0.0, nxt, terminated=True, truncated=False)
    assert len(agent.frames.frames) > initial
    fields = agent.replay.state_dict()["data"]
    window = agent.frames.windows(fields["frame"], fields["depth"], 2)[..., 0]
    raw = np.sign(window) * np.expm1(np.abs(window))  # undo the symlog scaling (no bounds)
    first = np.round(raw[:, 1])  # s_t of each stored transition, zero padding before it
    np.testing.assert_array_equal(np.round(raw[:, 2]), first + 1)
    np.testing.assert_array_equal(window[:, 0], 0.0)
    assert sorted(first.astype(int)) == [2 * k for k in range(84, 100)]


# --- exploration noise --------------------------------------------------------------------


def test_noise_sigma_declines_linearly_to_zero_and_actions_stay_in_bounds():
    noise = DecayingGaussianNoise(0.1, 4, np.random.default_rng(0))
    sigmas = []
    for _ in range(6):
        sigmas.append(noise.sigma)
        noisy = noise(np.array([0.0, 0.5, 1.0] * 100, np.float32))
        assert noisy.min() >= 0.0 and noisy.max() <= 1.0
        noise.end_episode()
    np.testing.assert_allclose(sigmas, [0.1, 0.075, 0.05, 0.025, 0.0, 0.0])
    same = DecayingGaussianNoise(0.1, 4, np.random.default_rng(0))
    other = DecayingGaussianNoise(0.1, 4, np.random.default_rng(0))
    np.testing.assert_array_equal(same(np.full(5, 0.5)), other(np.full(5, 0.5)))
    np.testing.assert_array_equal(noise(np.full(5, 0.5)), np.full(5, 0.5))  # sigma 0: no noise


def test_agent_reports_the_sigma_each_episode_used():
    agent = agents.make(
        "ddpg", spaces.Box(-1, 1, (1,)), spaces.Box(0, 1, (1,)), noise_decay_episodes=2
    )
    assert [agent.end_episode()["noise_sigma"] for _ in range(3)] == [0.1, 0.05, 0.0]


def test_pi_ddpg_refines_with_k_equal_min_of_episode_and_k_max():
    agent = agents.make(
        "pi_ddpg", spaces.Box(-1, 1, (1,)), spaces.Box(0, 1, (1,)), refine_steps_max=3
    )
    steps = []
    for _ in range(5):
        steps.append(agent.refine_steps)
        agent.end_episode()
    assert steps == [1, 2, 3, 3, 3]


# --- learning a known optimum -------------------------------------------------------------

OPTIMUM = np.array([0.7, 0.3, 0.55], np.float32)


def train_bandit(
    kind: str, episodes: int, seed: int, optimum: np.ndarray = OPTIMUM, **params
) -> tuple[agents.Agent, dict[str, float]]:
    agent = agents.make(
        kind,
        spaces.Box(-1.0, 1.0, (2,)),
        spaces.Box(0.0, 1.0, (3,)),
        seed=seed,
        hidden_sizes=(32, 32),
        batch_size=64,
        learning_starts=64,
        critic_lr=1e-3,
        noise_sigma=0.2,
        noise_decay_episodes=episodes,
        history_length=1,
        buffer_size=2_000,
        reward_scale=0.1,  # dQ/da ~ 0.1: the refiner's eta = 0.1 moves by ~0.015 a step
        **params,
    )
    obs = np.array([0.5, -0.5], np.float32)
    stats: dict[str, float] = {}
    for _ in range(episodes):
        agent.begin_episode()
        action = agent.act(obs, explore=True)
        reward = 1.0 - float(np.abs(action - optimum).sum())
        agent.observe(obs, action, reward, obs, terminated=True, truncated=False)
        stats = agent.end_episode()
    agent.begin_episode()
    return agent, stats


# pi-DDPG's case in the slow lane (CI's `make test-slow`, 15 s): DDPG's stays in the fast one.
@pytest.mark.parametrize("kind", ["ddpg", pytest.param("pi_ddpg", marks=pytest.mark.slow)])
def test_learns_the_optimum_of_a_one_step_problem(kind: str):
    agent, last = train_bandit(kind, episodes=1_500, seed=2)
    greedy = agent.act(np.array([0.5, -0.5], np.float32))
    assert np.abs(greedy - OPTIMUM).max() < 0.05, greedy
    # terminated transitions are not bootstrapped: Q of the optimum is its reward, 1
    assert last["q_actor"] == pytest.approx(1.0, abs=0.1)


def test_a_linear_actor_reaches_optima_on_and_inside_the_bounds():
    # Inverted gradients: the unclipped action approaches a bound without passing it, so
    # optima at 0 and 1 are reached as well as one inside.
    optimum = np.array([1.0, 0.0, 0.4], np.float32)
    agent, _ = train_bandit("ddpg", 1_500, seed=2, optimum=optimum, actor_output="linear")
    greedy = agent.act(np.array([0.5, -0.5], np.float32))
    assert np.abs(greedy - optimum).max() < 0.05, greedy
    with torch.no_grad():
        encoding = agent.critic.encode(torch.from_numpy(agent._history[None]))
        unclipped = agent.actor.unclipped(encoding)[0].numpy()
    assert np.all((unclipped > -0.05) & (unclipped < 1.05)), unclipped


def test_inverted_gradients_scale_the_critics_slope_by_the_room_to_the_bound():
    agent = agents.make(
        "ddpg",
        spaces.Box(-1.0, 1.0, (2,)),
        spaces.Box(0.0, 1.0, (3,)),
        seed=0,
        actor_output="linear",
        history_length=1,
        hidden_sizes=(8, 8),
    )
    history = torch.tensor([[[0.5, -0.5]], [[0.1, 0.2]]])
    encoding = agent.critic.encode(history)
    response = agent.critic.encoding_response(encoding).detach()
    actor_encoding = agent._actor_encoding(history, encoding.detach())
    loss = agent._inverted_gradient_loss(actor_encoding, response)
    (bias_grad,) = torch.autograd.grad(loss, agent.actor.output.bias)
    with torch.no_grad():
        unclipped = agent.actor.unclipped(actor_encoding)
    action = unclipped.clamp(0, 1).requires_grad_(True)
    q = agent.critic.head_at(response, action)
    (dq,) = torch.autograd.grad(q.sum(), action)
    room = torch.where(dq > 0, 1 - unclipped, unclipped)
    # unclipped = 0.5 pre + 0.5 and the output bias adds to pre: d loss / d bias_j is
    # -0.5 sum_b dq room / B
    torch.testing.assert_close(bias_grad, -0.5 * (dq * room).sum(dim=0) / 2)
    assert float(loss.detach()) == pytest.approx(-float(q.detach().mean()))
    with pytest.raises(ValueError, match="actor_output: must be one of tanh, linear"):
        agents.make("ddpg", spaces.Box(-1, 1, (2,)), spaces.Box(0, 1, (3,)), actor_output="relu")


# --- determinism and checkpoints ----------------------------------------------------------


@pytest.mark.parametrize("kind", LEARNERS)
def test_same_seed_gives_identical_actions_and_parameters(kind: str, market):
    obs_space, act_space, layout, pool = market

    def trained(seed: int):
        agent = agents.make(kind, obs_space, act_space, seed=seed, layout=layout, **SMALL_GRID)
        return agent, run_grid(agent, pool, 14)

    (a1, acts1), (a2, acts2), (_, acts3) = trained(5), trained(5), trained(6)
    np.testing.assert_array_equal(acts1, acts2)
    assert all(torch.equal(p, q) for p, q in zip(parameters(a1), parameters(a2), strict=True))
    assert not np.array_equal(acts1, acts3)


@pytest.mark.parametrize("kind, shared", [("ddpg", True), ("pi_ddpg", False)])
def test_save_then_load_continues_bit_for_bit(kind: str, shared: bool, market, tmp_path):
    obs_space, act_space, layout, pool = market
    params = dict(SMALL_GRID, shared_encoder=shared)
    agent = agents.make(kind, obs_space, act_space, seed=3, layout=layout, **params)
    run_grid(agent, pool, 9)  # stops in the middle of a day: the running history matters
    path = tmp_path / "ckpt"
    agent.save(path)
    agent.save(path)  # overwriting an existing checkpoint works
    assert kind_of(path) == kind
    restored = agents.load(path)
    assert type(restored) is type(agent) and restored.params == agent.params
    assert all(
        torch.equal(p, q) for p, q in zip(parameters(agent), parameters(restored), strict=True)
    )
    np.testing.assert_array_equal(run_grid(agent, pool, 9, 9), run_grid(restored, pool, 9, 9))
    assert all(
        torch.equal(p, q) for p, q in zip(parameters(agent), parameters(restored), strict=True)
    )
    s1, s2 = agent.replay.state_dict(), restored.replay.state_dict()
    np.testing.assert_array_equal(s1["priority"], s2["priority"])
    assert agent.episode == restored.episode and agent.noise.sigma == restored.noise.sigma
    assert list(tmp_path.iterdir()) == [path]  # no temporary directories left behind


def test_a_version_1_checkpoint_loads(market):
    # Version 1 also saved tables that the grid networks now rebuild from the layout.
    obs_space, act_space, layout, pool = market
    agent = agents.make("pi_ddpg", obs_space, act_space, seed=3, layout=layout, **SMALL_GRID)
    run_grid(agent, pool, 5)
    state = copy.deepcopy(agent.state_dict())  # as a file would hold it: no shared arrays
    state["version"] = 1
    n = len(layout.cell_ij)
    for name in ("actor", "critic", "actor_target", "critic_target"):
        legacy = state["networks"][name]
        legacy["cells.flat_index"] = torch.zeros(n, dtype=torch.int64)
        legacy["cells.onehot"] = torch.zeros(n, 49)
        if name.startswith("critic"):
            legacy["encoder.cell_mask"] = torch.ones(7, 7)
    restored = agents.make("pi_ddpg", obs_space, act_space, seed=4, layout=layout, **SMALL_GRID)
    restored.load_state_dict(state)
    np.testing.assert_array_equal(run_grid(agent, pool, 4, 5), run_grid(restored, pool, 4, 5))
    state["version"] = 7
    with pytest.raises(ValueError, match="version 7"):
        restored.load_state_dict(state)


# --- a standard continuous-control task ---------------------------------------------------


@pytest.mark.slow
def test_ddpg_learns_pendulum():
    """Pendulum-v1 with the MLP encoder: a random policy scores about -1,200 per episode,
    a good one about -150; after 60 episodes (12,000 updates) the greedy policy must average
    better than -400 over 5 evaluation episodes."""
    gym = pytest.importorskip("gymnasium")
    env = gym.make("Pendulum-v1")
    agent = agents.make(
        "ddpg",
        env.observation_space,
        env.action_space,
        seed=0,
        actor_lr=1e-3,
        critic_lr=1e-3,
        history_length=1,
        learning_starts=1_000,
        noise_decay_episodes=200,
        buffer_size=100_000,
        reward_scale=0.1,
        shared_encoder=False,
    )
    for episode in range(60):
        obs, _ = env.reset(seed=episode)
        agent.begin_episode()
        done = False
        while not done:
            action = agent.act(obs, explore=True)
            nxt, reward, terminated, truncated, _ = env.step(action)
            agent.observe(obs, action, reward, nxt, terminated, truncated)
            obs, done = nxt, terminated or truncated
        agent.end_episode()
    returns = []
    for k in range(5):
        obs, _ = env.reset(seed=10_000 + k)
        agent.begin_episode()
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(agent.act(obs))
            total += reward
            done = terminated or truncated
        returns.append(total)
    assert np.mean(returns) > -400, returns


# --- per-cell credit ----------------------------------------------------------------------


def test_the_grid_critics_cells_sum_to_its_q(market):
    obs_space, act_space, layout, pool = market
    agent = agents.make("ddpg", obs_space, act_space, seed=1, layout=layout, **SMALL_GRID)
    history = torch.from_numpy(np.stack([agent.scaler(pool[k : k + 4]) for k in range(3)]))
    action = torch.rand(3, 37, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        encoding = agent.critic.encode(history)
        cells = agent.critic.head_cells(encoding, action)
        q = agent.critic.head(encoding, action)
    assert cells.shape == (37, 3)
    torch.testing.assert_close(cells.sum(dim=0), q)


def test_per_cell_credit_needs_a_grid_and_the_rewards_per_cell(market):
    obs_space, act_space, layout, pool = market
    with pytest.raises(ValueError, match="per_cell_credit needs a grid"):
        agents.make("ddpg", spaces.Box(-1, 1, (3,)), spaces.Box(0, 1, (2,)), per_cell_credit=True)
    with pytest.raises(ValueError, match="per_cell_credit: must be true or false"):
        agents.make("ddpg", obs_space, act_space, layout=layout, per_cell_credit=1)
    agent = agents.make(
        "pi_ddpg", obs_space, act_space, seed=0, layout=layout, per_cell_credit=True, **SMALL_GRID
    )
    agent.begin_episode()
    a = agent.act(pool[0], explore=True)
    with pytest.raises(ValueError, match="reward_by_cell"):
        agent.observe(pool[0], a, 1.0, pool[1], False, False)
    with pytest.raises(ValueError, match="37 finite numbers"):
        agent.observe(pool[0], a, 1.0, pool[1], False, False, reward_by_cell=np.ones(5))


def test_per_cell_credit_trains_each_cells_value_on_its_own_reward(market):
    """One-step days with a fixed reward pattern over the cells: trained per cell, each cell's
    value learns its own reward; trained on the total, only their sum is pinned down."""
    obs_space, act_space, layout, pool = market
    pattern = np.linspace(0.0, 2.0, 37).astype(np.float32)  # cell i always earns pattern[i]
    errors = {}
    for per_cell in (True, False):
        agent = agents.make(
            "ddpg",
            obs_space,
            act_space,
            seed=2,
            layout=layout,
            per_cell_credit=per_cell,
            reward_scale=1.0,
            critic_lr=3e-3,
            history_length=2,
            **SMALL_GRID,
        )
        for k in range(300):
            agent.begin_episode()
            a = agent.act(pool[k % 16], explore=True)
            agent.observe(
                pool[k % 16], a, float(pattern.sum()), pool[0], True, False, reward_by_cell=pattern
            )
            agent.end_episode()
        agent.begin_episode()
        a = agent.act(pool[3])
        with torch.no_grad():
            history = torch.from_numpy(agent._history[None])
            cells = agent.critic.head_cells(agent.critic.encode(history), torch.from_numpy(a)[None])
        errors[per_cell] = float(np.abs(cells[:, 0].numpy() - pattern).mean())
        total = float(cells.sum())
        assert total == pytest.approx(float(pattern.sum()), rel=0.15), (per_cell, total)
    assert errors[True] < 0.15, errors
    assert errors[True] < 0.5 * errors[False], errors


def test_per_cell_credit_finds_each_cells_best_ratio_from_its_own_fares():
    """Credit for actions: on a 7-cell grid, cell i pays 1 - 2 |a_i - r_i| per one-step day,
    r_i = 0.7 in the cells whose observation shows orders and 0.3 in the others. A per-cell
    critic must learn each cell's value as a function of the cell's action (not of another
    cell's, not the day's total) and its actor must find every cell's own best ratio."""
    grid = HexGrid.disk(radius=1)
    ij = np.asarray(grid.ij)
    layout = ObservationLayout(CHANNELS, ij, grid.shape)
    obs_space = spaces.Box(0.0, np.inf, shape=(len(CHANNELS), *grid.shape), dtype=np.float32)
    busy = np.arange(grid.n_cells) % 2 == 0
    best = np.where(busy, 0.7, 0.3).astype(np.float32)
    obs = np.zeros(obs_space.shape, np.float32)
    obs[CHANNELS.index("mask"), ij[:, 0], ij[:, 1]] = 1.0
    obs[CHANNELS.index("orders_2"), ij[:, 0], ij[:, 1]] = np.where(busy, 4.0, 0.0)
    agent = agents.make(
        "ddpg",
        obs_space,
        spaces.Box(0.0, 1.0, (grid.n_cells,), np.float32),
        seed=1,
        layout=layout,
        per_cell_credit=True,
        hidden_channels=8,
        history_length=1,
        batch_size=64,
        learning_starts=64,
        buffer_size=2_000,
        actor_lr=1e-3,
        critic_lr=3e-3,
        noise_sigma=0.3,
        noise_decay_episodes=400,
        reward_scale=1.0,
    )

    def fares(action: np.ndarray) -> np.ndarray:
        return (1.0 - 2.0 * np.abs(action - best)).astype(np.float32)

    for _ in range(400):
        agent.begin_episode()
        a = agent.act(obs, explore=True)
        cells = fares(a)
        agent.observe(obs, a, float(cells.sum()), obs, True, False, reward_by_cell=cells)
        agent.end_episode()
    agent.begin_episode()
    greedy = agent.act(obs)
    assert np.abs(greedy - best).max() < 0.1, greedy
    # Each cell's value is that cell's fares, also away from the optimum, cell by cell.
    probe = np.clip(best + np.array([0.0, 0.1, -0.1, 0.2, -0.2, 0.05, -0.15]), 0, 1)
    with torch.no_grad():
        encoding = agent.critic.encode(torch.from_numpy(agent._history[None]))
        values = agent.critic.head_cells(encoding, torch.from_numpy(probe[None].astype(np.float32)))
    np.testing.assert_allclose(values[:, 0].numpy(), fares(probe), atol=0.15)


def test_per_cell_credit_saves_and_loads_its_per_cell_rewards(market, tmp_path):
    obs_space, act_space, layout, pool = market
    agent = agents.make(
        "ddpg", obs_space, act_space, seed=4, layout=layout, per_cell_credit=True, **SMALL_GRID
    )

    def run(agent, start):
        actions = []
        for k in range(start, start + 8):
            t = k % 6
            if t == 0:
                agent.begin_episode()
            a = agent.act(pool[k % 16], explore=True)
            cells = np.full(37, 0.1, dtype=np.float32) * (1 + k % 3)
            agent.observe(
                pool[k % 16],
                a,
                float(cells.sum()),
                pool[(k + 1) % 16],
                t == 5,
                False,
                reward_by_cell=cells,
            )
            if t == 5:
                agent.end_episode()
            actions.append(a)
        return np.array(actions)

    run(agent, 0)
    agent.save(tmp_path / "ckpt")
    restored = agents.load(tmp_path / "ckpt")
    assert restored.params["per_cell_credit"] is True
    np.testing.assert_array_equal(run(agent, 8), run(restored, 8))


def test_only_per_cell_learners_ask_for_the_rewards_per_cell(market):
    obs_space, act_space, layout, _ = market
    plain = agents.make("ddpg", obs_space, act_space, layout=layout, **SMALL_GRID)
    per_cell = agents.make(
        "pi_ddpg", obs_space, act_space, layout=layout, per_cell_credit=True, **SMALL_GRID
    )
    rule = agents.make("fixed_ratio", obs_space, act_space)
    assert (plain.uses_reward_by_cell, per_cell.uses_reward_by_cell) == (False, True)
    assert rule.uses_reward_by_cell is False


@pytest.mark.parametrize("kind", LEARNERS)
def test_a_grid_learner_with_a_history_of_one_observation_updates(kind: str, market):
    """With L = 1 the ConvLSTM's state convolution never runs; the update still works and
    leaves that weight as it was."""
    obs_space, act_space, layout, pool = market
    params = dict(SMALL_GRID, history_length=1)
    agent = agents.make(kind, obs_space, act_space, seed=0, layout=layout, **params)
    state_conv = agent.critic.encoder.lstm.cell.state_conv.weight.detach().clone()
    run_grid(agent, pool, 12)
    assert agent.updates > 0
    torch.testing.assert_close(agent.critic.encoder.lstm.cell.state_conv.weight, state_conv)


# --- the mechanisms of issue 12: per-cell biases, the action echo, presets ---------------


def test_cell_biases_are_parameters_that_move_each_cell_on_its_own(market):
    obs_space, act_space, layout, pool = market
    # (DDPG: pi-DDPG's refiner would pass one cell's change on to its neighbours.)
    plain = agents.make("ddpg", obs_space, act_space, seed=0, layout=layout, **SMALL_GRID)
    biased = agents.make(
        "ddpg", obs_space, act_space, seed=0, layout=layout, cell_bias=True, **SMALL_GRID
    )
    names = {n for n, _ in biased.actor.named_parameters()}
    assert "cell_bias" in names and "cell_bias" in dict(biased.critic.named_parameters())
    assert "cell_bias" not in {n for n, _ in plain.actor.named_parameters()}
    # Zero at the start: the same seed gives the same first action with or without them.
    plain.begin_episode()
    biased.begin_episode()
    np.testing.assert_array_equal(plain.act(pool[0]), biased.act(pool[0]))
    # A bias on one cell moves that cell's action only.
    with torch.no_grad():
        biased.actor.cell_bias[3] = 2.0
    biased.begin_episode()
    plain.begin_episode()
    moved = biased.act(pool[0]) != plain.act(pool[0])
    assert moved[3] and moved.sum() == 1
    with pytest.raises(ValueError, match="cell_bias needs a grid"):
        agents.make("ddpg", spaces.Box(-1, 1, (3,)), spaces.Box(0, 1, (2,)), cell_bias=True)


def test_cell_biases_train_and_survive_save_and_load(market, tmp_path):
    obs_space, act_space, layout, pool = market
    agent = agents.make(
        "ddpg", obs_space, act_space, seed=2, layout=layout, cell_bias=True, **SMALL_GRID
    )
    run_grid(agent, pool, 30)
    assert torch.any(agent.actor.cell_bias != 0) and torch.any(agent.critic.cell_bias != 0)
    agent.save(tmp_path / "a")
    back = agents.load(tmp_path / "a")
    torch.testing.assert_close(back.actor.cell_bias, agent.actor.cell_bias)
    np.testing.assert_array_equal(run_grid(back, pool, 6, 30), run_grid(agent, pool, 6, 30))


def test_without_the_action_echo_the_previous_action_cannot_be_read(market):
    obs_space, act_space, layout, pool = market
    agent = agents.make(
        "ddpg", obs_space, act_space, seed=0, layout=layout, action_echo=False, **SMALL_GRID
    )
    on, off, last = (CHANNELS.index(c) for c in ("idle_on", "idle_off", "last_action"))
    obs = pool[0].copy()
    echo = obs.copy()
    echo[last] = 0.9 * layout_mask(layout)  # another previous action...
    echo[on], echo[off] = obs[on] + obs[off], 0.0  # ...and the same drivers, split otherwise
    agent.begin_episode()
    first = agent.act(obs)
    agent.begin_episode()
    np.testing.assert_array_equal(agent.act(echo), first)
    seen = agent._scaled_obs(obs)
    assert np.all(seen[last] == 0) and np.all(seen[off] == 0)
    np.testing.assert_allclose(seen[on], np.log1p(obs[on] + obs[off]), rtol=1e-6)
    with pytest.raises(ValueError, match="action_echo false needs a grid"):
        agents.make("ddpg", spaces.Box(-1, 1, (3,)), spaces.Box(0, 1, (2,)), action_echo=False)


def layout_mask(layout: ObservationLayout) -> np.ndarray:
    mask = np.zeros(layout.shape, dtype=np.float32)
    mask[layout.cell_ij[:, 0], layout.cell_ij[:, 1]] = 1.0
    return mask


def test_the_paper_preset_sets_the_papers_choices_and_given_values_win(market):
    obs_space, act_space, layout, _ = market
    assert set(agents.presets("pi_ddpg")) == {"paper"}
    paper = agents.make(
        "pi_ddpg", obs_space, act_space, layout=layout, preset="paper", **SMALL_GRID
    )
    expected = {**agents.presets("ddpg")["paper"], "refine_bound": "freeze"}
    assert {k: paper.params[k] for k in expected} == expected
    assert not paper.params["per_cell_credit"] and paper.params["action_echo"]
    mixed = agents.make(
        "ddpg", obs_space, act_space, layout=layout, preset="paper", noise_sigma=0.3, **SMALL_GRID
    )
    assert mixed.params["noise_sigma"] == 0.3 and mixed.params["per_alpha"] == 0.7
    assert agents.param_defaults("ddpg", "paper")["noise_sigma"] == 0.1
    with pytest.raises(ValueError, match="preset: unknown preset"):
        agents.make("ddpg", obs_space, act_space, layout=layout, preset="papr")
    with pytest.raises(ValueError, match="unknown preset 'papr'"):
        agents.param_defaults("ddpg", "papr")


def test_the_obvious_call_builds_the_grid_learner_and_a_grid_without_layout_is_refused():
    from marketsim.env import MarketEnv

    env = MarketEnv()
    agent = agents.make("pi_ddpg", env=env, platform="platform_2", seed=0, **SMALL_GRID)
    assert agent.grid and agent.critic.cells is not None  # the hex ConvLSTM, not an MLP
    obs, act = env.observation_space("platform_2"), env.action_space("platform_2")
    with pytest.raises(ValueError, match="needs its layout: agents.make"):
        agents.make("ddpg", obs, act)
    with pytest.raises(ValueError, match="give platform= and no spaces"):
        agents.make("ddpg", obs, act, env=env, platform="platform_1")
    rule = agents.make("threshold", env=env, platform="platform_1")
    assert rule.act(env.reset(seed=0)[0]["platform_1"]).shape == act.shape
