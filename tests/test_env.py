"""Tests of marketsim.env.MarketEnv (SPEC sections 5 and 7).

PettingZoo conformance (parallel, AEC, seed), our own full-day two-env determinism rollout with
step-indexed messages (Gymnasium's style), action validation, the end of the episode, every
observation channel against the market's own state, the info keys of the env docstring,
rendering and SuperSuit's vector-env wrappers.
"""

from __future__ import annotations

import importlib
import math
import warnings
from typing import Any

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test
from pettingzoo.utils import parallel_to_aec

from marketsim import OBSERVATION_CHANNELS, MarketEnv, synthetic_profile

CH = {name: k for k, name in enumerate(OBSERVATION_CHANNELS)}
AGENTS = [f"platform_{k}" for k in range(1, 6)]
STEP_FIELDS = ("observations", "rewards", "terminations", "truncations", "infos")


def small_env(**kwargs) -> MarketEnv:
    return MarketEnv(synthetic_profile(radius=2), **kwargs)


def random_actions(env: MarketEnv, rng: np.random.Generator, low=0.0, high=1.0) -> dict:
    n = env.grid.n_cells
    return {a: rng.uniform(low, high, n).astype(np.float32) for a in env.agents}


def assert_same(a: Any, b: Any, where: str) -> None:
    """Exact equality of nested dicts / arrays / numbers, NaN equal to NaN."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), f"{where}: keys {set(a) ^ set(b)}"
        for k in a:
            assert_same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype, f"{where}: array types"
        np.testing.assert_array_equal(a, b, err_msg=where)
    elif isinstance(a, float) and math.isnan(a):
        assert isinstance(b, float) and math.isnan(b), f"{where}: {a} != {b}"
    else:
        assert type(a) is type(b) and a == b, f"{where}: {a!r} != {b!r}"


# --- PettingZoo conformance -------------------------------------------------------------------


@pytest.mark.parametrize("make", [MarketEnv, small_env], ids=["beijing", "synthetic_r2"])
def test_parallel_api(make) -> None:
    # A full day and beyond: the test must see the termination, and PettingZoo's checks
    # (which only warn, e.g. "Live agent was not given observation") must not complain.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(make(), num_cycles=100)
    complaints = [str(w.message) for w in caught if "pettingzoo" in w.filename]
    assert complaints == []


@pytest.mark.parametrize("make", [MarketEnv, small_env], ids=["beijing", "synthetic_r2"])
def test_aec_api(make) -> None:
    api_test(parallel_to_aec(make()), num_cycles=100)


def test_pettingzoo_seed_test() -> None:
    parallel_seed_test(MarketEnv)


def test_spaces() -> None:
    env = MarketEnv()
    assert env.possible_agents == AGENTS
    for a in AGENTS:
        obs_space, act_space = env.observation_space(a), env.action_space(a)
        assert obs_space is env.observation_space(a) and act_space is env.action_space(a)
        assert obs_space.shape == (len(OBSERVATION_CHANNELS), 7, 7)
        assert obs_space.dtype == np.float32 and act_space.dtype == np.float32
        assert act_space.shape == (37,)
        assert np.all(act_space.low == 0) and np.all(act_space.high == 1)
    assert env.observation_channels == OBSERVATION_CHANNELS
    assert env.grid.cells[0] == env.grid.center and env.grid.ij.shape == (37, 2)
    assert env.grid.ring.shape == (37,) and env.grid.neighbors.shape == (37, 6)
    required = {"idle_on", "idle_off", "orders_1", "orders_2", "orders_3", "last_action"}
    required |= {"matched_1", "matched_2", "matched_3", "time_sin", "time_cos", "mask"}
    assert required <= set(OBSERVATION_CHANNELS)


# --- determinism ------------------------------------------------------------------------------


def rollout_pair(make, seed: int, action_seed: int) -> int:
    """Two envs, one seed, one action sequence: equal at every step. Returns the steps run."""
    env_a, env_b = make(), make()
    obs_a, info_a = env_a.reset(seed=seed)
    obs_b, info_b = env_b.reset(seed=seed)
    assert_same(obs_a, obs_b, "reset observations")
    assert_same(info_a, info_b, "reset infos")
    rng = np.random.default_rng(action_seed)
    step = 0
    while env_a.agents:
        assert env_a.agents == env_b.agents, f"step {step}: agents"
        actions = random_actions(env_a, rng)
        out_a = env_a.step({k: v.copy() for k, v in actions.items()})
        out_b = env_b.step({k: v.copy() for k, v in actions.items()})
        for name, x, y in zip(STEP_FIELDS, out_a, out_b, strict=True):
            assert_same(x, y, f"step {step}: {name}")
        for a, o in out_a[0].items():
            assert env_a.observation_space(a).contains(o), f"step {step}: {a} obs out of space"
        step += 1
    assert env_b.agents == []
    return step


@pytest.mark.parametrize("make", [MarketEnv, small_env], ids=["beijing", "synthetic_r2"])
def test_full_day_determinism(make) -> None:
    assert rollout_pair(make, seed=42, action_seed=0) == 96


def day_rewards(env: MarketEnv, seed: int | None, action_seed: int = 0) -> np.ndarray:
    env.reset(seed=seed)
    rng = np.random.default_rng(action_seed)
    rewards = []
    while env.agents:
        _, r, _, _, _ = env.step(random_actions(env, rng))
        rewards.append([r[a] for a in AGENTS])
    return np.array(rewards)


def test_different_seed_different_day() -> None:
    env = MarketEnv()
    a = day_rewards(env, 1)
    b = day_rewards(env, 2)
    c = day_rewards(env, 1)  # the same env, reset with the first seed again
    assert a.shape == b.shape == (96, 5)
    assert not np.array_equal(a, b)
    np.testing.assert_array_equal(a, c)
    env.reset(seed=1)
    orders_1 = env.market.day.counts.copy()
    env.reset(seed=2)
    assert not np.array_equal(orders_1, env.market.day.counts)


def test_unseeded_resets_follow_the_last_seed() -> None:
    env_a, env_b = MarketEnv(horizon=12), MarketEnv(horizon=12)
    days_a = [day_rewards(env_a, 5)] + [day_rewards(env_a, None) for _ in range(2)]
    days_b = [day_rewards(env_b, 5)] + [day_rewards(env_b, None) for _ in range(2)]
    for k in range(3):
        np.testing.assert_array_equal(days_a[k], days_b[k], err_msg=f"day {k}")
    assert not np.array_equal(days_a[0], days_a[1])
    assert not np.array_equal(days_a[1], days_a[2])


def test_same_seed_same_orders_whatever_the_actions() -> None:
    # Common random numbers through the env: the waiting orders at each decision time do not
    # depend on the actions (patience 1), while the rewards do.
    obs_by, rewards_by = {}, {}
    for low, high in ((0.0, 0.0), (1.0, 1.0)):
        env = MarketEnv(horizon=30)
        obs, _ = env.reset(seed=8)
        seen, total = [], 0.0
        while env.agents:
            seen.append(obs["platform_1"][CH["orders_1"] : CH["orders_3"] + 1].copy())
            obs, r, *_ = env.step(random_actions(env, np.random.default_rng(0), low, high))
            total += sum(r.values())
        obs_by[low], rewards_by[low] = np.array(seen), total
    np.testing.assert_array_equal(obs_by[0.0], obs_by[1.0])
    assert rewards_by[0.0] != rewards_by[1.0]


# --- actions ----------------------------------------------------------------------------------


def valid(env: MarketEnv) -> dict:
    return {a: np.full(env.grid.n_cells, 0.5, dtype=np.float32) for a in env.agents}


@pytest.mark.parametrize(
    "agent, bad, message",
    [
        ("platform_3", np.full(37, np.nan), "NaN or inf"),
        ("platform_2", np.r_[np.zeros(36), np.inf], "NaN or inf"),
        ("platform_5", np.r_[np.zeros(36), -np.inf], "NaN or inf"),
        ("platform_4", np.zeros(36), "shape"),
        ("platform_1", np.zeros(38), "shape"),
        ("platform_2", np.float32(0.5), "shape"),
        ("platform_3", np.zeros((2, 37)), "shape"),
    ],
)
def test_invalid_actions_raise_naming_the_platform(agent, bad, message) -> None:
    env = MarketEnv()
    env.reset(seed=0)
    actions = valid(env)
    actions[agent] = bad
    with pytest.raises(ValueError, match=f"{agent}.*{message}"):
        env.step(actions)
    # Nothing happened: the interval can still be run.
    assert env.t == 0 and env.agents == AGENTS
    env.step(valid(env))
    assert env.t == 1


@pytest.mark.parametrize("shape", [(1, 37), (37, 1)])
def test_wrong_shape_with_right_size_raises(shape) -> None:
    env = MarketEnv()
    env.reset(seed=0)
    actions = valid(env)
    actions["platform_2"] = np.zeros(shape, dtype=np.float32)
    with pytest.raises(ValueError, match="platform_2"):
        env.step(actions)


def test_missing_and_unknown_agents_raise() -> None:
    env = MarketEnv()
    env.reset(seed=0)
    actions = valid(env)
    del actions["platform_4"]
    with pytest.raises(ValueError, match="platform_4"):
        env.step(actions)
    actions = valid(env)
    actions["platform_9"] = np.zeros(37)
    with pytest.raises(ValueError, match="platform_9"):
        env.step(actions)
    assert env.t == 0


def test_out_of_range_actions_are_clipped() -> None:
    env_raw, env_clip = MarketEnv(horizon=20), MarketEnv(horizon=20)
    obs_raw, _ = env_raw.reset(seed=3)
    env_clip.reset(seed=3)
    rng = np.random.default_rng(0)
    step = 0
    while env_raw.agents:
        raw = random_actions(env_raw, rng, -1.0, 2.0)  # about a third below 0, a third above 1
        clipped = {a: np.clip(v, 0.0, 1.0) for a, v in raw.items()}
        out_raw, out_clip = env_raw.step(raw), env_clip.step(clipped)
        for name, x, y in zip(STEP_FIELDS, out_raw, out_clip, strict=True):
            assert_same(x, y, f"step {step}: {name}")
        if env_raw.agents:
            last = env_raw.grid.from_matrix(out_raw[0]["platform_1"][CH["last_action"]])
            np.testing.assert_allclose(last, clipped["platform_1"], rtol=1e-6)
        step += 1


# --- the end of the day -----------------------------------------------------------------------


@pytest.mark.parametrize("horizon", [1, 5, 96])
def test_termination_at_last_interval(horizon: int) -> None:
    env = MarketEnv(horizon=horizon)
    env.reset(seed=0)
    for t in range(horizon):
        obs, rewards, terms, truncs, infos = env.step(valid(env))
        last = t == horizon - 1
        assert set(terms) == set(truncs) == set(rewards) == set(obs) == set(infos) == set(AGENTS)
        assert all(v is last for v in terms.values()), f"step {t}: terminations {terms}"
        assert not any(truncs.values()), f"step {t}"
        assert env.agents == ([] if last else AGENTS), f"step {t}"
        assert all(infos[a]["interval"] == t for a in AGENTS)
    with pytest.raises(RuntimeError):
        env.step(valid(env))
    env.reset(seed=0)
    assert env.agents == AGENTS and env.t == 0


# --- observations and infos -------------------------------------------------------------------


def own_idle(env: MarketEnv, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Idle drivers of platform k per cell with the option on / off, from the fleet."""
    f, t, n = env.market.fleet, env.market.t, env.grid.n_cells
    idle = (f.busy_until <= t) & (f.platform == k)
    on = np.bincount(f.cell[idle & f.option_on], minlength=n)
    off = np.bincount(f.cell[idle & ~f.option_on], minlength=n)
    return on, off


def waiting(env: MarketEnv) -> np.ndarray:
    m = env.market
    out = np.zeros((env.grid.n_cells, 3))
    np.add.at(out, (m.w_origin, m.w_type.astype(np.int64) - 1), 1)
    return out


def check_observation(env: MarketEnv, obs: dict, last_actions: dict | None, where: str) -> None:
    grid = env.grid
    mask = grid.mask
    t = env.t
    for k, a in enumerate(AGENTS):
        o = obs[a]
        assert o.dtype == np.float32 and o.shape == (len(OBSERVATION_CHANNELS), *grid.shape)
        cells = grid.from_matrix(o)  # (C, n)
        on, off = own_idle(env, k)
        np.testing.assert_array_equal(cells[CH["idle_on"]], on, err_msg=f"{where}: {a} idle_on")
        np.testing.assert_array_equal(cells[CH["idle_off"]], off, err_msg=f"{where}: {a} off")
        for j in range(3):
            np.testing.assert_array_equal(
                cells[CH[f"orders_{j + 1}"]], waiting(env)[:, j], err_msg=f"{where}: orders"
            )
        expected_last = np.zeros(grid.n_cells) if last_actions is None else last_actions[a]
        np.testing.assert_allclose(cells[CH["last_action"]], expected_last, rtol=1e-6)
        phase = 2 * np.pi * t / 96
        np.testing.assert_allclose(cells[CH["time_sin"]], np.sin(phase), atol=1e-6)
        np.testing.assert_allclose(cells[CH["time_cos"]], np.cos(phase), atol=1e-6)
        np.testing.assert_array_equal(o[CH["mask"]], mask.astype(np.float32))
        assert np.all(o[:, ~mask] == 0), f"{where}: {a} values outside the grid"
        assert env.observation_space(a).contains(o)


def test_observation_channels_and_infos() -> None:
    env = MarketEnv()
    obs, infos = env.reset(seed=7)
    assert infos == {a: {} for a in AGENTS}
    check_observation(env, obs, None, "reset")
    for a in AGENTS:
        assert np.all(obs[a][CH["matched_1"] : CH["matched_3"] + 1] == 0)
    rng = np.random.default_rng(0)
    step = 0
    busy_matched = 0
    while env.agents:
        where = f"step {step}"
        t = env.t
        before = {a: env.grid.from_matrix(obs[a]) for a in AGENTS}
        online = np.bincount(env.market.fleet.platform, minlength=5)
        # Platform 1 always accepts, platform 2 never, the others at random.
        actions = random_actions(env, rng)
        actions["platform_1"] = np.ones(37, np.float32)
        actions["platform_2"] = np.zeros(37, np.float32)
        obs, rewards, _, _, infos = env.step(actions)
        market = infos["platform_1"]["market"]
        matched_total = sum(infos[a][f"matched_{j}"] for a in AGENTS for j in (1, 2, 3))
        for k, a in enumerate(AGENTS):
            info = infos[a]
            assert info["market"] is market, f"{where}: market dict not shared"
            idle = int(before[a][CH["idle_on"]].sum() + before[a][CH["idle_off"]].sum())
            assert info["idle_drivers"] == idle, where
            assert info["online_drivers"] == online[k], where
            assert info["interval"] == t
            assert info["revenue"] == rewards[a]
            assert info["revenue_standard"] + info["revenue_discount"] == pytest.approx(
                info["revenue"]
            )
            matched = sum(info[f"matched_{j}"] for j in (1, 2, 3))
            assert info["match_rate"] == pytest.approx(matched / idle if idle else 0.0), where
            assert matched <= idle and info["option_on"] <= idle
            after = env.grid.from_matrix(obs[a])
            for j in (1, 2, 3):
                assert after[CH[f"matched_{j}"]].sum() == info[f"matched_{j}"], where
            if env.agents:
                np.testing.assert_allclose(after[CH["last_action"]], actions[a], rtol=1e-6)
            assert market["share"][a] == pytest.approx(
                matched / matched_total if matched_total else 0.0
            )
        assert infos["platform_1"]["option_on"] == infos["platform_1"]["idle_drivers"], where
        assert infos["platform_2"]["option_on"] == 0, where
        assert infos["platform_2"]["revenue_discount"] == 0.0  # no option-on driver
        for j in (1, 2, 3):
            assert market[f"orders_{j}"] == before["platform_1"][CH[f"orders_{j}"]].sum(), where
            served = sum(infos[a][f"matched_{j}"] for a in AGENTS)
            assert market[f"served_{j}"] == served, where
            rate = served / market[f"orders_{j}"] if market[f"orders_{j}"] else 0.0
            assert market[f"service_rate_{j}"] == pytest.approx(rate)
        if matched_total:
            assert sum(market["share"].values()) == pytest.approx(1.0)
        busy_matched += matched_total
        if env.agents:
            check_observation(env, obs, {a: np.clip(v, 0, 1) for a, v in actions.items()}, where)
        step += 1
    assert busy_matched > 500


def test_per_cell_matched_channels() -> None:
    # matched_j per cell: the platform's matches of type j by the cell the driver was in.
    env = small_env()
    obs, _ = env.reset(seed=1)
    rng = np.random.default_rng(1)
    for step in range(30):
        obs, *_ = env.step(random_actions(env, rng))
        last = env._last  # the market's Interval of the step just run
        for k, a in enumerate(AGENTS):
            cells = env.grid.from_matrix(obs[a])
            for j in range(3):
                np.testing.assert_array_equal(
                    cells[CH[f"matched_{j + 1}"]], last.matched[k, :, j], err_msg=f"step {step}"
                )
        assert last.matched.sum() == last.served.sum()


INFO_KEYS = {
    "revenue",
    "revenue_standard",
    "revenue_discount",
    "matched_1",
    "matched_2",
    "matched_3",
    "idle_drivers",
    "match_rate",
    "option_on",
    "online_drivers",
    "interval",
    "revenue_by_cell",
    "market",
}
MARKET_KEYS = {
    "orders_1",
    "orders_2",
    "orders_3",
    "served_1",
    "served_2",
    "served_3",
    "service_rate_1",
    "service_rate_2",
    "service_rate_3",
    "service_rate",
    "share",
    "gini",
    "earnings_on",
    "earnings_off",
}


def test_info_keys_exactly_as_documented() -> None:
    env = MarketEnv()
    env.reset(seed=0)
    _, _, _, _, infos = env.step(valid(env))
    assert set(infos) == set(AGENTS)
    for a in AGENTS:
        assert set(infos[a]) == INFO_KEYS
        assert set(infos[a]["market"]) == MARKET_KEYS
        assert set(infos[a]["market"]["share"]) == set(AGENTS)
        for key in INFO_KEYS - {"market", "revenue_by_cell"}:
            assert isinstance(infos[a][key], int | float), key
        assert infos[a]["revenue_by_cell"].shape == (env.grid.n_cells,)
    # The docstring lists them all.
    doc = MarketEnv.__module__ and importlib.import_module(MarketEnv.__module__).__doc__
    for key in INFO_KEYS | MARKET_KEYS:
        stem = key.rstrip("123").rstrip("_")
        assert stem in doc, key
    m = infos["platform_1"]["market"]
    assert 0.0 <= m["gini"] <= 1.0 and 0.0 <= m["service_rate"] <= 1.0


# --- rendering --------------------------------------------------------------------------------


def test_render_ansi() -> None:
    env = MarketEnv(render_mode="ansi")
    env.reset(seed=0)
    text = env.render()
    assert isinstance(text, str) and "no interval run yet" in text
    env.step(valid(env))
    text = env.render()
    assert isinstance(text, str) and "interval 1/96" in text
    for a in AGENTS:
        assert a in text
    assert MarketEnv().render() is None  # no render mode
    with pytest.raises(ValueError, match="render_mode"):
        MarketEnv(render_mode="human")


def test_render_rgb_array() -> None:
    plots = pytest.importorskip("marketsim.plots")
    if not hasattr(plots, "render_rgb"):
        pytest.skip("marketsim.plots.render_rgb not provided yet")
    env = MarketEnv(render_mode="rgb_array")
    env.reset(seed=0)
    env.step(valid(env))
    image = env.render()
    assert isinstance(image, np.ndarray) and image.ndim == 3 and image.shape[2] == 3
    assert image.dtype == np.uint8 and image.std() > 0  # not a blank image


# --- SuperSuit --------------------------------------------------------------------------------


def test_supersuit_vector_env() -> None:
    supersuit = pytest.importorskip("supersuit")
    vec = supersuit.pettingzoo_env_to_vec_env_v1(MarketEnv(horizon=6))
    vec = supersuit.concat_vec_envs_v1(vec, 1, num_cpus=0, base_class="gymnasium")
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (5, len(OBSERVATION_CHANNELS), 7, 7)
    rng = np.random.default_rng(0)
    total = 0.0
    for step in range(6):
        actions = rng.random((5, 37)).astype(np.float32)
        obs, rewards, terms, truncs, infos = vec.step(actions)
        assert obs.shape == (5, len(OBSERVATION_CHANNELS), 7, 7) and rewards.shape == (5,)
        assert bool(terms.all()) == (step == 5), f"step {step}"
        assert not truncs.any()
        total += float(rewards.sum())
    assert total > 0
    vec.close()


class RecordingMatcher:
    """Wraps the market's matcher and keeps, per interval, each match's platform, the cell
    its driver was matched in, the order's type, origin and destination and the driver's
    option: what the fare rule needs, read before the market computes any fare."""

    def __init__(self, market: Any) -> None:
        self.market, self.inner, self.matches = market, market.matcher, []
        self.name = self.inner.name

    def match(self, origin, otype, driver_cell, driver_on, rng, order_counts=None):
        o_idx, d_idx = self.inner.match(origin, otype, driver_cell, driver_on, rng, order_counts)
        idle = self.market.idle_drivers()
        self.matches.append(
            {
                "platform": self.market.fleet.platform[idle[d_idx]].copy(),
                "cell": driver_cell[d_idx].copy(),
                "type": otype[o_idx].astype(np.int64),
                "origin": origin[o_idx].copy(),
                "dest": self.market.w_dest[o_idx].copy(),
                "on": driver_on[d_idx].copy(),
            }
        )
        return o_idx, d_idx


def fares_by_cell(m: dict, env: MarketEnv) -> np.ndarray:
    """The interval's fares per (platform, driver's cell) by the fare rule of the env's
    docstring: Standard f(d) = base + per_distance d; Discount (type 1, and type 3 taken with
    the option on when type 3 bills as Discount) discount_factor f(d)."""
    fares = env.market.fares
    standard = fares.standard(env.grid.distance[m["origin"], m["dest"]])
    discounted = (m["type"] == 1) | (
        (m["type"] == 3) & m["on"] & (fares.type3_on_billing == "discount")
    )
    fare = np.where(discounted, fares.discount_factor * standard, standard)
    out = np.zeros((len(AGENTS), env.grid.n_cells))
    np.add.at(out, (m["platform"], m["cell"]), fare)
    return out


def test_revenue_by_cell_sums_to_the_reward_and_follows_the_matched_drivers() -> None:
    """Per-cell fares: each platform's sum is its reward, and each cell holds the fares of the
    platform's drivers matched in that cell, recomputed from the matched orders by the fare
    rule (not from the arrays the env's matched counts come from)."""
    env = MarketEnv()
    env.reset(seed=4)
    recorder = RecordingMatcher(env.market)
    env.market.matcher = recorder
    rng = np.random.default_rng(4)
    cells_with_fares = set()
    for step in range(40):
        _, rewards, _, _, infos = env.step(random_actions(env, rng))
        assert len(recorder.matches) == step + 1, step
        expected = fares_by_cell(recorder.matches[-1], env)
        for k, a in enumerate(AGENTS):
            by_cell = infos[a]["revenue_by_cell"]
            assert by_cell.sum() == pytest.approx(rewards[a], rel=1e-12, abs=1e-9), step
            np.testing.assert_allclose(by_cell, expected[k], atol=1e-9, err_msg=f"step {step} {a}")
            cells_with_fares |= {(k, int(c)) for c in np.flatnonzero(by_cell)}
    assert len(cells_with_fares) > 50  # many platforms' cells earned: not a vacuous check
