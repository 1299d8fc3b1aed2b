"""The learners' diagnostics: the per-cell reference (tools/percell_reference.py) and the critic
probe (tools/probe_critic.py), on small markets."""

from __future__ import annotations

import copy
import importlib.util
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import agents
from marketsim import MarketEnv, synthetic_profile
from marketsim.core.market import Market

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def _tool(name: str):
    sys.path.insert(0, str(TOOLS))
    spec = importlib.util.spec_from_file_location(name, TOOLS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


reference = _tool("percell_reference")
probe = _tool("probe_critic")


def _ddpg(env: MarketEnv, seed: int = 0):
    name = env.possible_agents[0]
    layout = agents.ObservationLayout(
        channels=tuple(env.observation_channels), cell_ij=env.grid.ij, shape=env.grid.shape
    )
    return agents.make(
        "ddpg", env.observation_space(name), env.action_space(name), seed=seed, layout=layout
    )


def test_true_effects_use_copies_and_vanish_where_the_platform_has_no_idle_driver() -> None:
    market = Market(synthetic_profile(radius=2, seed=1))
    market.reset(3)
    ratios = np.full((market.n_platforms, market.n_cells), 0.3)
    for _ in range(30):  # into the morning, when cells hold drivers
        market.step(ratios)
    before = copy.deepcopy(market)
    idle = market.idle_counts()[0].sum(axis=1)
    cells = np.arange(market.n_cells)
    effects = probe.true_effects(market, ratios, 0, cells, 0.3)
    assert market.t == before.t and np.array_equal(market.fleet.cell, before.fleet.cell)
    assert np.all(effects[idle == 0] == 0.0)  # no driver of the platform: nothing to move
    # Same draws: the effect of one cell is what two copies stepped by hand give.
    k = int(np.flatnonzero(idle > 0)[0])
    moved = ratios.copy()
    moved[0, k] += 0.3
    with_move = copy.deepcopy(market).step(moved).revenue[0]
    without = copy.deepcopy(market).step(ratios).revenue[0]
    assert effects[k] == pytest.approx((with_move - without) / 0.3)


def test_critic_gradient_is_the_derivative_of_the_critics_q() -> None:
    env = MarketEnv(synthetic_profile(radius=1, seed=0))
    obs, _ = env.reset(seed=0)
    learner = _ddpg(env)
    learner.begin_episode()
    action = learner.act(obs["platform_1"])
    q, grad = learner.critic_gradient(action)
    assert grad.shape == action.shape
    # Central differences of the critic's Q in each dimension, from the same history.
    eps = 1e-3
    for k in range(action.size):
        up, down = action.copy(), action.copy()
        up[k] += eps
        down[k] -= eps
        numeric = (learner.critic_gradient(up)[0] - learner.critic_gradient(down)[0]) / (2 * eps)
        assert grad[k] == pytest.approx(numeric, rel=2e-2, abs=1e-3)
    assert np.isfinite(q)


class OracleCritic:
    """A learner at ratio 0.3 whose dQ/da is the market's true one-interval effect of each
    cell at the state it is asked at (``sign`` -1: the reversed oracle)."""

    def __init__(self, env: MarketEnv, delta: float, sign: float = 1.0) -> None:
        self.env, self.delta, self.sign = env, delta, sign

    def begin_episode(self) -> None: ...

    def end_episode(self) -> None: ...

    def act(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        return np.full(self.env.grid.n_cells, 0.3, dtype=np.float32)

    def critic_gradient(self, action: np.ndarray) -> tuple[float, np.ndarray]:
        market = self.env.market
        ratios = np.full((market.n_platforms, market.n_cells), 0.3)
        cells = np.arange(market.n_cells)
        return 0.0, self.sign * probe.true_effects(market, ratios, 0, cells, self.delta)


def test_probe_pairs_the_critic_with_the_market_on_cells_holding_drivers() -> None:
    env = MarketEnv(synthetic_profile(radius=1, seed=0), horizon=40)
    rules = {a: agents.make("fixed_ratio", env=env, platform=a) for a in env.possible_agents[1:]}
    # A critic that knows the market agrees with it on every pair; the reversed one on none.
    exact = probe.probe(
        env, {"platform_1": OracleCritic(env, 0.3), **rules}, "platform_1", [0], 4, 0.3
    )
    assert exact.states == 4 and exact.moved.sum() >= 4  # cells whose ratio changed the fares
    np.testing.assert_array_equal(exact.critic, exact.effect)
    assert exact.sign_agreement == 1.0 and exact.correlation == pytest.approx(1.0)
    oracle = OracleCritic(env, 0.3, sign=-1.0)
    reversed_ = probe.probe(env, {"platform_1": oracle, **rules}, "platform_1", [0], 4, 0.3)
    assert reversed_.sign_agreement == 0.0 and reversed_.correlation == pytest.approx(-1.0)
    # Only cells holding the platform's idle drivers are probed: fewer pairs than cells.
    assert exact.critic.size < exact.states * env.grid.n_cells
    # The statistics on a hand-made case: of the three moved pairs one agrees in sign.
    hand = probe.Probe(np.array([1.0, -1.0, 2.0, 5.0]), np.array([3.0, 2.0, -1.0, 0.0]), 1)
    assert hand.sign_agreement == pytest.approx(1 / 3)
    # Deviations (-0.75, -2.75, 0.25, 3.25) and (2, 1, -2, -1): r = -8 / sqrt(18.75 * 10).
    assert hand.correlation == pytest.approx(-8 / math.sqrt(187.5), abs=1e-12)
    # A real learner's critic runs through it too.
    torch.manual_seed(0)
    lineup = {a: _ddpg(env, seed=k) for k, a in enumerate(env.possible_agents)}
    result = probe.probe(env, lineup, "platform_1", days=[0], states=4, delta=0.3)
    assert result.states == 4 and result.critic.shape == result.effect.shape


def test_the_reference_is_a_cell_bandit_fitted_on_random_days_only() -> None:
    profile = synthetic_profile(radius=1, seed=0)
    ref = reference.fit(profile, days=2)
    assert ref.kind == "cell_bandit" and ref.fitted and ref.days == 2
    assert ref.rows == 2 * 96 * 7  # every cell-interval of both days
    env = MarketEnv(profile)
    obs, _ = env.reset(seed=11)
    action = ref.act(obs["platform_1"])
    assert set(action.tolist()) <= set(ref.arms.tolist())
    # Greedy: the arm with the highest predicted fares, cell by cell.
    values = ref.arm_values(obs["platform_1"])
    np.testing.assert_array_equal(action, ref.arms[np.argmax(values, axis=1)].astype(np.float32))


def test_reference_finds_a_gain_over_always_accept_on_the_default_market() -> None:
    """Fitted on 10 random days, the greedy reference beats always-accept on 4 other days by
    well over the threshold rule's 4% (it gains about 6.6% when fitted on 20)."""
    ref = reference.fit("beijing", days=10)
    result = reference.evaluate(ref, "beijing", seeds=range(4))
    assert result["paired"].relative > 0.045, result["paired"]


seed_table = _tool("seed_table")


def _seed_row(seed: int, pct: float) -> dict:
    stats = {"gain": 80 * pct, "pct": pct, "low_pct": pct - 1, "high_pct": pct + 1, "wins": 6}
    return {
        "seed": seed,
        "days": 10,
        "trained": {**stats, "match_rate": 0.8},
        "threshold": {**stats, "pct": 4.0, "gain": 320.0},
        "reference": {**stats, "pct": 3.0, "gain": 240.0},
        "refiner_positive": 0.95,
    }


def test_the_seed_table_counts_seeds_above_always_accept_with_a_t_interval():
    rows = [_seed_row(s, pct) for s, pct in enumerate([1.0, 2.0, -0.5, 1.5, 3.0])]
    text, summary = seed_table.table(rows, "t")
    assert summary["trained"]["seeds_above"] == 4
    assert summary["trained"]["mean_pct"] == pytest.approx(1.4)
    # t(0.975, 4) = 2.776; sd of the five gains 1.294
    half = 2.7764 * np.std([1.0, 2.0, -0.5, 1.5, 3.0], ddof=1) / np.sqrt(5)
    assert summary["trained"]["low_pct"] == pytest.approx(1.4 - half, abs=1e-3)
    assert "above always-accept on **4 of 5** seeds" in text
    assert "trained - reference: -1.60 points" in text
    assert text.count("\n| ") == 6  # the header and one line per seed


@pytest.mark.slow
def test_the_seed_table_runs_seeds_resumes_and_tabulates(tmp_path):
    import yaml

    root = Path(__file__).resolve().parents[1]
    data = yaml.safe_load((root / "scenarios" / "ddpg.yaml").read_text())
    data["market"]["horizon"] = 6
    data["training"]["episodes"] = 2
    data["platforms"]["platform_1"]["params"].update(
        hidden_channels=4, batch_size=8, learning_starts=8, buffer_size=64
    )
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    out = tmp_path / "seeds"
    args = [str(path), "--seeds", "0,3", "--out", str(out), "--eval-days", "2"]
    assert seed_table.main(args) == 0
    data = __import__("json").loads((out / "table.json").read_text())
    assert [r["seed"] for r in data["rows"]] == [0, 3]
    assert all(r["days"] == 2 and r["refiner_positive"] is None for r in data["rows"])
    # Finished seeds are not run again: the table is rebuilt from the folders alone.
    stamp = (out / "seed-0" / "evaluation.csv").stat().st_mtime_ns
    assert seed_table.main(args) == 0
    assert (out / "seed-0" / "evaluation.csv").stat().st_mtime_ns == stamp
    # The policy's structure, read from the same run: a (T, n) mean of ratios in [0, 1].
    structure = _tool("policy_structure")
    ratio, env = structure.greedy_ratios(out / "seed-0", None, days=1)
    assert ratio.shape == (6, env.grid.n_cells) and np.all((ratio >= 0) & (ratio <= 1))
    assert structure.main([str(out / "seed-0"), "--days", "1"]) == 0


def test_compare_runs_moving_average_and_curves_figure(tmp_path):
    compare = _tool("compare_runs")
    # Trailing means over up to 3 values: shorter windows at the start.
    np.testing.assert_allclose(
        compare.moving_average([3.0, 1.0, 2.0, 6.0, 0.0], 3), [3.0, 2.0, 2.0, 3.0, 8 / 3]
    )
    gains = {"a": [[1.0, 2.0, 3.0], [3.0, 2.0, 1.0, 9.0]], "b": [[0.0, 0.0, 0.0]] * 2}
    path = compare.curves_figure(gains, ("a", "b"), 2, tmp_path / "curves.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert compare.summary([0.5]) == "+0.50 (one seed: no interval)"
    assert compare.summary([1.0, 2.0, 3.0]) == "+2.00 (95% CI -0.48 to +4.48)"


critic_argmax = _tool("critic_argmax")


def test_the_critics_argmax_never_has_a_lower_q_than_the_actor() -> None:
    """The search's action is the actor's or one whose whole Q the critic rates higher, with
    every moved cell on the grid."""
    env = MarketEnv(synthetic_profile(radius=1, seed=0))
    obs, _ = env.reset(seed=0)
    learner = _ddpg(env, seed=3)
    learner.begin_episode()
    learner.act(obs["platform_1"])
    history = torch.from_numpy(learner._history[None])
    grid = np.linspace(0.0, 1.0, 5)
    with torch.no_grad():
        actor = learner.decision(history)
        searched = critic_argmax.argmax_decision(5, sweeps=3)(learner, history)
    assert float(searched["q_actor"][0]) >= float(actor["q_actor"][0])
    moved = ~torch.isclose(searched["action"][0], actor["action"][0])
    assert moved.any()  # this untrained critic prefers other ratios
    assert all(np.isclose(grid, float(a)).any() for a in searched["action"][0][moved])


yardstick = _tool("yardstick")


def _budget_table(folder, budget: int, pcts: list[float], days: list[float]) -> None:
    rows = [
        {
            "seed": seed,
            "always_accept_days": days,
            "trained": {"pct": p, "low_pct": p - 0.5, "high_pct": p + 0.5},
            "threshold": {"pct": 4.0},
        }
        for seed, p in enumerate(pcts)
    ]
    folder.mkdir(exist_ok=True)
    (folder / f"table-ep-{budget:06d}.json").write_text(json.dumps({"rows": rows}))


def test_the_yardstick_pairs_learners_by_seed_and_refuses_other_days(tmp_path, capsys):
    _budget_table(tmp_path / "a", 20, [6.0, 6.5, 7.0], [100.0, 101.0])
    _budget_table(tmp_path / "b", 20, [4.0, 5.5, 5.0], [100.0, 101.0])
    assert yardstick.main(["--budgets", "20", f"a={tmp_path / 'a'}", f"b={tmp_path / 'b'}"]) == 0
    out = capsys.readouterr().out
    assert "| **mean of 3** | **+6.50%" in out
    assert "| above always-accept / threshold | 3 / 3 | 3 / 2 |" in out
    assert "| points vs `a` | - | -1.67 [" in out  # the mean of -2, -1, -2
    _budget_table(tmp_path / "c", 20, [4.0, 5.5, 5.0], [100.0, 99.0])
    with pytest.raises(SystemExit, match="evaluation days"):
        yardstick.main(["--budgets", "20", f"a={tmp_path / 'a'}", f"c={tmp_path / 'c'}"])
