"""Tests of ``agents.population``: P learners in one batch are P solo learners."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_learners import SMALL_GRID as SMALL

import agents
from agents.population import Population

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/conftest.py

# The shipped scenario's learner choices (scenarios/five_platforms.yaml).
SHIPPED = dict(
    actor_output="linear",
    per_cell_credit=True,
    noise_sigma=0.3,
    cell_bias=True,
    action_echo=False,
    per_alpha=0.0,
)


def transition(k: int, member: int, t: int, day: int, pool: np.ndarray, action: np.ndarray):
    """Member ``member``'s interval ``k``: its own observations and rewards."""
    obs = pool[(k + 5 * member) % len(pool)]
    nxt = pool[(k + 1 + 5 * member) % len(pool)]
    cells = action * (1.0 + member) + 0.01 * obs[0][obs[-1] > 0][: len(action)]
    return dict(
        obs=obs,
        action=action,
        reward=float(cells.sum()),
        next_obs=nxt,
        terminated=t == day - 1,
        truncated=False,
        reward_by_cell=cells,
    )


def play(learners, steps: int, pool: np.ndarray, population: Population | None, day: int = 6):
    """``steps`` intervals for every learner; the actions executed, (steps, P, n)."""
    played = []
    for k in range(steps):
        t = k % day
        if t == 0:
            for m in learners:
                m.begin_episode()
        obs = [pool[(k + 5 * i) % len(pool)] for i in range(len(learners))]
        if population is None:
            actions = [m.act(o, explore=True) for m, o in zip(learners, obs, strict=True)]
        else:
            actions = population.act(obs, explore=True)
        moves = [transition(k, i, t, day, pool, a) for i, a in enumerate(actions)]
        if population is None:
            for m, move in zip(learners, moves, strict=True):
                m.observe(**move)
        else:
            population.observe(moves)
        if t == day - 1:
            for m in learners:
                m.end_episode()
        played.append(np.stack(actions))
    return np.array(played)


def parameters(agent) -> list[torch.Tensor]:
    nets = (agent.actor, agent.critic, agent.actor_target, agent.critic_target)
    return [p.detach().clone() for net in nets for p in net.parameters()]


@pytest.mark.parametrize("kind", ["ddpg", "pi_ddpg"])
@pytest.mark.parametrize("choices", [{}, SHIPPED], ids=["paper", "shipped"])
def test_member_k_equals_the_solo_learner_with_seed_k(kind: str, choices: dict, market):
    obs_space, act_space, layout, pool = market
    params = {**SMALL, **choices}
    if kind == "pi_ddpg":
        params["refine_bound"] = "project" if choices else "freeze"

    def learners():
        return [
            agents.make(kind, obs_space, act_space, seed=s, layout=layout, **params)
            for s in (3, 7, 11)
        ]

    solo = learners()
    members = learners()
    population = Population(members)
    # 30 intervals: 5 days (pi-DDPG refines with K = 1..5), 26 updates.
    steps = 30
    expected = play(solo, steps, pool, None)
    got = play(members, steps, pool, population)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-4)
    population.sync_members()
    for mine, theirs in zip(members, solo, strict=True):
        assert mine.updates == theirs.updates == steps - params["learning_starts"] + 1
        for a, b in zip(parameters(mine), parameters(theirs), strict=True):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
        assert mine.end_episode().keys() == theirs.end_episode().keys()


def test_a_population_of_loaded_members_continues_exactly(market, tmp_path):
    """Save every member mid-run, load them into a new population: the continuation equals
    the uninterrupted population's bit for bit (what a resumed multi-seed run relies on)."""
    obs_space, act_space, layout, pool = market
    params = {**SMALL, **SHIPPED, "refine_bound": "project"}

    def learners():
        return [
            agents.make("pi_ddpg", obs_space, act_space, seed=s, layout=layout, **params)
            for s in (0, 1)
        ]

    whole = learners()
    whole_population = Population(whole)
    expected = play(whole, 24, pool, whole_population)

    first = learners()
    population = Population(first)
    head = play(first, 12, pool, population)
    population.sync_members()
    for i, member in enumerate(first):
        member.save(tmp_path / f"m{i}")
    loaded = [agents.load(tmp_path / f"m{i}") for i in range(2)]
    resumed = Population(loaded)
    # play() counts intervals from 0: continue at interval 12 of the same sequence.
    tail = []
    for k in range(12, 24):
        t = k % 6
        if t == 0:
            resumed.begin_episode()
        obs = [pool[(k + 5 * i) % len(pool)] for i in range(2)]
        actions = resumed.act(obs, explore=True)
        resumed.observe([transition(k, i, t, 6, pool, a) for i, a in enumerate(actions)])
        if t == 5:
            resumed.end_episode()
        tail.append(np.stack(actions))
    np.testing.assert_array_equal(np.concatenate([head, np.array(tail)]), expected)


def test_members_that_cannot_share_a_population_are_refused(market):
    obs_space, act_space, layout, _ = market

    def make(kind="ddpg", **extra):
        return agents.make(kind, obs_space, act_space, seed=0, layout=layout, **SMALL, **extra)

    with pytest.raises(ValueError, match="at least one member"):
        Population([])
    with pytest.raises(ValueError, match="kind 'pi_ddpg'"):
        Population([make(), make("pi_ddpg")])
    with pytest.raises(ValueError, match="parameters differ at gamma"):
        Population([make(), make(gamma=0.5)])
    later = make()
    later.end_episode()
    with pytest.raises(ValueError, match="at episode 1"):
        Population([make(), later])
    with pytest.raises(ValueError, match="3 observations for a population of 2"):
        Population([make(), make()]).act([None] * 3)


def test_a_population_with_the_grid_refiner_equals_its_solo_members(market):
    """``refiner: grid`` (the critic's argmax cell by cell) runs under the population's vmap
    and gives each member the solo learner's actions."""
    obs_space, act_space, layout, pool = market
    params = {**SMALL, **SHIPPED, "refiner": "grid", "refine_grid": 5, "refine_sweeps": 2}

    def learners():
        return [
            agents.make("pi_ddpg", obs_space, act_space, seed=s, layout=layout, **params)
            for s in (3, 7)
        ]

    solo, members = learners(), learners()
    expected = play(solo, 12, pool, None)
    got = play(members, 12, pool, Population(members))
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-4)
