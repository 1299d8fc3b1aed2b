"""Tests of agents.refiner (Algorithm 2) on critics whose maximiser is known."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.networks import Critic, MLPEncoder, init_parameters
from agents.refiner import refine, refine_steps


def concave(target: torch.Tensor):
    """Q(a) = -sum_i (a_i - a*_i)^2 over the last axis: maximiser a*, per row."""
    return lambda a: -(a - target).square().sum(dim=-1)


def test_reaches_the_maximiser_inside_the_box():
    target = torch.tensor([0.2, 0.5, 0.8, 0.35])
    start = torch.tensor([0.9, 0.1, 0.5, 0.35])
    result = refine(concave(target), start, steps=60, lr=0.1)
    torch.testing.assert_close(result.action, target, atol=1e-4, rtol=0)
    assert result.q_after > result.q_before
    assert result.q_before == pytest.approx(float(concave(target)(start)))
    assert result.q_after == pytest.approx(0.0, abs=1e-7)


def test_one_step_matches_the_papers_update_equations():
    # a = 0.5, a* = 0.8: dQ/da' = -2 (0.5 - 0.8) = 0.6; w = 1 + 0.1 * 0.6 * 0.5, b = 0.1 * 0.6
    result = refine(concave(torch.tensor([0.8])), torch.tensor([0.5]), steps=1, lr=0.1)
    assert float(result.w[0]) == pytest.approx(1.03)
    assert float(result.b[0]) == pytest.approx(0.06)
    assert float(result.action[0]) == pytest.approx(1.03 * 0.5 + 0.06)


@pytest.mark.parametrize("outside, bound", [(1.4, 1.0), (-0.3, 0.0)])
def test_stays_clipped_at_the_bound_when_the_maximiser_is_outside(outside: float, bound: float):
    target = torch.tensor([outside, 0.5])
    result = refine(concave(target), torch.tensor([0.6, 0.4]), steps=40, lr=0.1)
    assert float(result.action[0]) == bound
    assert float(result.action[1]) == pytest.approx(0.5, abs=1e-4)
    # once w a + b leaves (0, 1) the gradient is zero, so (w, b) stop moving for that dimension
    more = refine(concave(target), torch.tensor([0.6, 0.4]), steps=80, lr=0.1)
    assert float(more.w[0]) == float(result.w[0]) and float(more.b[0]) == float(result.b[0])


def test_gradient_is_zero_at_a_bound_even_if_the_maximiser_is_inside():
    # The paper's da'/dw is zero unless 0 < w a + b < 1 strictly: an action at 1 stays there.
    result = refine(concave(torch.tensor([0.5, 0.5])), torch.tensor([1.0, 0.0]), steps=5, lr=0.1)
    torch.testing.assert_close(result.action, torch.tensor([1.0, 0.0]))
    torch.testing.assert_close(result.w, torch.ones(2))


def test_zero_steps_is_the_identity():
    start = torch.tensor([0.3, 0.7])
    result = refine(concave(torch.tensor([0.5, 0.5])), start, steps=0, lr=0.1)
    torch.testing.assert_close(result.action, start)
    assert float(result.q_before) == float(result.q_after)
    with pytest.raises(ValueError):
        refine(concave(start), start, steps=-1, lr=0.1)


def test_a_batch_refines_each_row_on_its_own_q():
    targets = torch.tensor([[0.2, 0.9], [0.6, 0.1], [0.4, 0.4]])
    starts = torch.tensor([[0.5, 0.5], [0.9, 0.8], [0.1, 0.3]])
    batched = refine(concave(targets), starts, steps=7, lr=0.1)
    for k in range(3):
        single = refine(concave(targets[k]), starts[k], steps=7, lr=0.1)
        torch.testing.assert_close(batched.action[k], single.action)
        torch.testing.assert_close(batched.q_after[k], single.q_after)


def test_k_refine_schedule_is_min_of_episode_and_k_max():
    assert [refine_steps(ep, 10) for ep in (1, 2, 9, 10, 11, 500)] == [1, 2, 9, 10, 10, 10]
    assert refine_steps(3, 0) == 0
    with pytest.raises(ValueError):
        refine_steps(-1, 10)


def test_critic_stays_frozen_and_untouched():
    critic = Critic.for_flat(MLPEncoder(3, 1, 16), [16, 16], n_actions=2)
    init_parameters(critic, torch.Generator().manual_seed(0))
    before = [p.detach().clone() for p in critic.parameters()]
    history = torch.zeros(1, 1, 3)
    with torch.no_grad():
        encoding = critic.encode(history)
    result = refine(lambda a: critic.head(encoding, a), torch.tensor([[0.4, 0.6]]), 10, 0.1)
    assert all(p.grad is None for p in critic.parameters())
    assert all(torch.equal(p, q) for p, q in zip(before, critic.parameters(), strict=True))
    assert not result.action.requires_grad
    assert float(result.q_after[0]) >= float(result.q_before[0]) - 1e-6


def test_hand_written_gradient_refines_as_autograd_does():
    # pi-DDPG refines on critic.action_head(...), whose value_and_grad replaces autograd: the
    # same steps must give the same refined action and Q (the grid head: tests/test_networks.py).
    critic = Critic.for_flat(MLPEncoder(3, 1, 16), [16, 16, 8], n_actions=4)
    init_parameters(critic, torch.Generator().manual_seed(3))
    with torch.no_grad():
        encoding = critic.encode(torch.rand(2, 1, 3, generator=torch.Generator().manual_seed(4)))
    start = torch.tensor([[0.05, 0.5, 0.9, 0.99], [0.3, 0.7, 0.01, 0.5]])
    by_hand = refine(critic.action_head(encoding), start, steps=10, lr=2.0)
    by_autograd = refine(lambda a: critic.head(encoding, a), start, steps=10, lr=2.0)
    assert not torch.equal(by_hand.action, start)  # the steps moved something
    for fast, slow in zip(by_hand, by_autograd, strict=True):
        torch.testing.assert_close(fast, slow)


def test_projected_steps_leave_a_bound_when_the_slope_turns_inward():
    # Q peaks at 0.5; the action starts at the bound 1.0. Frozen (the paper's update) it stays
    # at 1; projected, it comes back to the peak.
    q = concave(torch.tensor([0.5]))
    frozen = refine(q, torch.tensor([1.0]), steps=60, lr=0.1)
    projected = refine(q, torch.tensor([1.0]), steps=60, lr=0.1, bound="project")
    assert float(frozen.action[0]) == 1.0
    assert float(projected.action[0]) == pytest.approx(0.5, abs=1e-4)
    assert projected.q_after > projected.q_before


def test_projected_steps_stay_at_a_bound_the_slope_points_past():
    # Maximiser outside the box: the projected action sits on the bound and w a + b never
    # leaves [0, 1], so it answers the moment the slope turns.
    q = concave(torch.tensor([1.4, -0.3, 0.6]))
    result = refine(q, torch.tensor([0.9, 0.2, 0.1]), steps=50, lr=0.1, bound="project")
    torch.testing.assert_close(result.action, torch.tensor([1.0, 0.0, 0.6]), atol=1e-4, rtol=0)
    pre = result.w * torch.tensor([0.9, 0.2, 0.1]) + result.b
    assert torch.all((pre >= -1e-6) & (pre <= 1 + 1e-6))  # up to float rounding
    with pytest.raises(ValueError, match="refine bound"):
        refine(q, torch.tensor([0.5, 0.5, 0.5]), steps=1, lr=0.1, bound="clip")


def test_inside_the_box_both_bounds_rules_take_the_same_steps():
    q = concave(torch.tensor([0.2, 0.5, 0.8]))
    start = torch.tensor([0.4, 0.45, 0.6])
    frozen = refine(q, start, steps=5, lr=0.1)
    projected = refine(q, start, steps=5, lr=0.1, bound="project")
    torch.testing.assert_close(frozen.action, projected.action)


def test_the_grid_search_finds_a_separable_maximum_on_the_grid_and_never_loses_q():
    from agents.refiner import grid_search

    target = torch.tensor([[0.0, 0.5, 1.0, 0.25], [1.0, 1.0, 0.0, 0.75]])
    grid = torch.linspace(0.0, 1.0, 5)

    def q_many(actions: torch.Tensor) -> torch.Tensor:  # (B, M, n) -> (B, M)
        return -((actions - target[:, None, :]) ** 2).sum(dim=2)

    start = torch.full((2, 4), 0.6)
    result = grid_search(q_many, start, grid, sweeps=1)
    torch.testing.assert_close(result.action, target)
    assert torch.all(result.q_after >= result.q_before)
    torch.testing.assert_close(result.q_after, torch.zeros(2))
    unchanged = grid_search(q_many, target, grid, sweeps=3)  # already at the maximum
    torch.testing.assert_close(unchanged.action, target)
    assert grid_search(q_many, start, grid, sweeps=0).action.equal(start)


def test_pi_ddpg_with_the_grid_refiner_acts_with_the_searched_action():
    import agents
    from marketsim.env import MarketEnv

    env = MarketEnv("beijing", horizon=4)
    learner = agents.make(
        "pi_ddpg", env=env, platform="platform_1", seed=1, hidden_channels=4,
        refiner="grid", refine_grid=5, refine_sweeps=2, actor_output="linear",
    )  # fmt: skip
    obs, _ = env.reset(seed=0)
    learner.begin_episode()
    action = learner.act(obs["platform_1"])
    history = torch.from_numpy(learner._history[None])
    with torch.no_grad():
        decision = learner.decision(history)
    assert float(decision["q_refined"][0]) >= float(decision["q_actor"][0])
    np.testing.assert_allclose(action, decision["action"][0].numpy(), atol=1e-6)
    with pytest.raises(ValueError, match="refiner"):
        agents.make("pi_ddpg", env=env, platform="platform_1", refiner="newton")
