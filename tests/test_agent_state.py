"""The learners' declared state (``agents.learner``) and their step in public pieces.

The checkpoint format did not change when the hand-listed state dicts of ``agents/ddpg.py``
became a declaration (``DDPG.STATE``): the state as it was listed then is frozen here, and a
checkpoint written from it must be byte for byte the one ``save`` writes now, so checkpoints
written before the change load to the same state. The public pieces of one step, driven from
outside as ``agents.population`` drives them, must compute what ``act`` and ``observe`` do.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

import agents
from agents import checkpoint
from agents.learner import Learner
from marketsim import MarketEnv

SMALL = {"hidden_channels": 4, "buffer_size": 200, "batch_size": 4, "learning_starts": 4}
ROOT = Path(__file__).resolve().parents[1]


def _play(agent: Learner, env: MarketEnv, obs: np.ndarray, steps: int) -> np.ndarray:
    """``steps`` training intervals of platform_1 (the others at ratio 0.3); the last obs."""
    p = "platform_1"
    for _ in range(steps):
        actions = {q: np.full(37, 0.3, np.float32) for q in env.possible_agents}
        actions[p] = agent.act(obs, explore=True)
        nxt, rew, term, trunc, info = env.step(actions)
        agent.observe(
            obs, actions[p], rew[p], nxt[p], term[p], trunc[p], info[p]["revenue_by_cell"]
        )
        obs = nxt[p]
    return obs


def _trained(kind: str, **extra: Any) -> tuple[Learner, np.ndarray]:
    """A learner after one 6-interval day and 3 intervals into the next (a running history)."""
    env = MarketEnv(horizon=6)
    obs, _ = env.reset(seed=1)
    agent = agents.make(kind, env=env, platform="platform_1", seed=2, **SMALL, **extra)
    agent.begin_episode()
    _play(agent, env, obs["platform_1"], 6)
    agent.end_episode()
    obs, _ = env.reset(seed=3)
    agent.begin_episode()
    return agent, _play(agent, env, obs["platform_1"], 3)


def _state_as_listed_before(agent: Any) -> dict[str, Any]:
    """``DDPG.state_dict`` as agents/ddpg.py listed it by hand until 2026-12-18 (format 3,
    state version 2), frozen: what every checkpoint written before the declaration holds."""
    return {
        "version": 2,
        "networks": {
            "actor": agent.actor.state_dict(),
            "critic": agent.critic.state_dict(),
            "actor_target": agent.actor_target.state_dict(),
            "critic_target": agent.critic_target.state_dict(),
            "actor_optimizer": agent.actor_optimizer.state_dict(),
            "critic_optimizer": agent.critic_optimizer.state_dict(),
            "init_generator": agent._init_generator.get_state(),
        },
        "replay": agent.replay.state_dict(),
        "frames": agent.frames.state_dict(),
        "noise": agent.noise.state_dict(),
        "progress": {
            "episode": agent.episode,
            "updates": agent.updates,
            "history": agent._history.copy(),
            "last_frame": agent._last_frame,
            "last_depth": agent._last_depth,
            "stats": {name: list(values) for name, values in agent._stats.items()},
        },
    }


def _assert_same_tree(a: Any, b: Any, where: str = "state") -> None:
    """Equal values with keys in the same order (the order decides the files' bytes)."""
    assert type(a) is type(b), f"{where}: {type(a).__name__} against {type(b).__name__}"
    if isinstance(a, dict):
        assert list(a) == list(b), f"{where}: keys {list(a)} against {list(b)}"
        for key in a:
            _assert_same_tree(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), f"{where}: {len(a)} items against {len(b)}"
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same_tree(x, y, f"{where}.{k}")
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and np.array_equal(a, b), where
    else:
        assert a == b, f"{where}: {a!r} against {b!r}"


CASES = [
    ("ddpg", {}),
    ("pi_ddpg", {}),
    ("ddpg", {"shared_encoder": False, "per_cell_credit": True, "actor_output": "linear"}),
    ("pi_ddpg", {"action_echo": False, "cell_bias": True, "refine_bound": "project"}),
]


@pytest.mark.parametrize("kind, extra", CASES)
def test_the_declared_state_is_the_state_listed_before(kind: str, extra: dict) -> None:
    agent, _ = _trained(kind, **extra)
    _assert_same_tree(agent.state_dict(), _state_as_listed_before(agent))


@pytest.mark.parametrize("kind, extra", CASES[:2])
def test_a_checkpoint_written_as_before_is_the_same_bytes_and_loads(
    kind: str, extra: dict, tmp_path: Path
) -> None:
    agent, obs = _trained(kind, **extra)
    state = _state_as_listed_before(agent)
    networks = state.pop("networks")
    before = tmp_path / "before"
    checkpoint.write(before, agent.kind, agent.checkpoint_config(), state, tensors=networks)
    agent.save(tmp_path / "now")
    files = sorted(p.name for p in before.iterdir())
    assert files == sorted(p.name for p in (tmp_path / "now").iterdir())
    for name in files:
        assert (before / name).read_bytes() == (tmp_path / "now" / name).read_bytes(), name
    back = agents.load(before)
    _assert_same_tree(back.state_dict(), agent.state_dict())
    assert np.array_equal(back.act(obs, explore=True), agent.act(obs, explore=True))


def test_a_state_of_an_unknown_version_or_shape_is_refused() -> None:
    agent, _ = _trained("ddpg")
    state = agent.state_dict()
    with pytest.raises(ValueError, match="unsupported checkpoint version 3"):
        agent.load_state_dict({**state, "version": 3})
    progress = {**state["progress"], "history": np.zeros((2, 1), np.float32)}
    with pytest.raises(ValueError):
        agent.load_state_dict({**state, "progress": progress})


@pytest.mark.parametrize("kind", ["ddpg", "pi_ddpg"])
def test_the_public_pieces_driven_from_outside_are_act_and_observe(kind: str) -> None:
    """One learner driven through the pieces as a batched population drives them (its own
    gradient code) takes the same actions and reaches the same weights as its twin running
    ``act`` and ``observe``."""
    env = MarketEnv(horizon=6)
    obs, _ = env.reset(seed=4)
    solo = agents.make(kind, env=env, platform="platform_1", seed=5, **SMALL)
    driven = agents.make(kind, env=env, platform="platform_1", seed=5, **SMALL)
    p = "platform_1"
    o = obs[p]
    for member in (solo, driven):
        member.begin_episode()
    updates = 0
    for _ in range(6):
        action = solo.act(o, explore=True)
        history = driven.push_history(o)
        with torch.no_grad():
            decision = driven.decision(torch.from_numpy(history[None]))
        driven.record_decision({n: float(q[0]) for n, q in decision.items() if n != "action"})
        assert np.array_equal(driven.executed(decision["action"][0].numpy(), True), action)
        actions = {q: np.full(37, 0.3, np.float32) for q in env.possible_agents}
        actions[p] = action
        nxt, rew, term, trunc, _ = env.step(actions)
        transition = (o, action, rew[p], nxt[p], term[p], trunc[p])
        stats = solo.observe(*transition)
        if driven.store(*transition, None):
            indices, batch = driven.sample_batch()
            critic_loss, actor_loss, td = driven.losses(batch)
            for (net, _), loss in zip(driven.TRAINED, (critic_loss, actor_loss), strict=True):
                params = list(getattr(driven, net).parameters())
                grads = torch.autograd.grad(loss, params, allow_unused=True)
                for param, grad in zip(params, grads, strict=True):
                    param.grad = grad
            driven.critic_optimizer.step()
            driven.actor_optimizer.step()
            driven.soft_update()
            mine = driven.after_update(indices, critic_loss.item(), actor_loss.item(), td.numpy())
            assert mine == stats
            updates += 1
        else:
            assert stats == {}
        o = nxt[p]
    assert updates == 3 and driven.updates == solo.updates == 3
    for net in ("actor", "critic", "actor_target", "critic_target"):
        for a, b in zip(
            getattr(solo, net).parameters(), getattr(driven, net).parameters(), strict=True
        ):
            assert torch.equal(a, b), net
    assert solo.end_episode() == driven.end_episode()


def test_the_population_uses_only_the_learners_public_pieces() -> None:
    """``agents/population.py`` reaches into no learner's private attributes."""
    tree = ast.parse((ROOT / "agents" / "population.py").read_text(encoding="utf-8"))
    private = [
        f"line {node.lineno}: {ast.unparse(node)}"
        for node in ast.walk(tree)
        if isinstance(node, ast.Attribute)
        and node.attr.startswith("_")
        and not node.attr.startswith("__")
        and not (isinstance(node.value, ast.Name) and node.value.id == "self")
    ]
    assert private == []
