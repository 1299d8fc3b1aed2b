"""The Gymnasium single-platform view: env checker, background policies, SB3."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from marketsim import SingleAgentMarketEnv

SCENARIOS = sorted((Path(__file__).resolve().parents[1] / "scenarios").glob("*.yaml"))


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_check_env_on_every_scenario(path: Path) -> None:
    env = SingleAgentMarketEnv(path, platform="platform_1", horizon=6)
    check_env(env, skip_render_check=True)


def test_background_follows_scenario_policies() -> None:
    """With the background at 0.3, the market env sees 0.3 in every rival's last action."""
    path = Path(__file__).resolve().parents[1] / "scenarios" / "baseline.yaml"
    env = SingleAgentMarketEnv(path, platform="platform_2", horizon=4)
    obs, _ = env.reset(seed=3)
    env.step(np.ones(env.action_space.shape, dtype=np.float32))
    last = env.market_env._last_action
    assert np.allclose(last[1], 1.0)
    for k in (0, 2, 3, 4):
        assert np.allclose(last[k], 0.3)


def test_episode_ends_with_termination_and_same_seed_same_day() -> None:
    path = Path(__file__).resolve().parents[1] / "scenarios" / "threshold.yaml"
    rewards = []
    for _ in range(2):
        env = SingleAgentMarketEnv(path, horizon=10)
        env.reset(seed=11)
        total, terminated, steps = 0.0, False, 0
        while not terminated:
            _, r, terminated, truncated, info = env.step(np.full(37, 0.5, dtype=np.float32))
            assert not truncated
            total += r
            steps += 1
        assert steps == 10
        assert info["revenue"] == pytest.approx(r)
        rewards.append(total)
    assert rewards[0] == rewards[1]
    with pytest.raises(RuntimeError):
        env.step(np.zeros(37, dtype=np.float32))


def test_unknown_platform_is_an_error() -> None:
    path = Path(__file__).resolve().parents[1] / "scenarios" / "baseline.yaml"
    with pytest.raises(ValueError, match="platform_9"):
        SingleAgentMarketEnv(path, platform="platform_9")


def test_trains_with_stable_baselines3(tmp_path: Path) -> None:
    """SB3's PPO runs on the view, and the policy it saves acts in the action space."""
    sb3 = pytest.importorskip("stable_baselines3")
    path = Path(__file__).resolve().parents[1] / "scenarios" / "baseline.yaml"
    env = SingleAgentMarketEnv(path, horizon=16)
    model = sb3.PPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=128)
    model.save(tmp_path / "ppo")
    loaded = sb3.PPO.load(tmp_path / "ppo", device="cpu")
    obs, _ = env.reset(seed=0)
    action, _ = loaded.predict(obs, deterministic=True)
    assert action.shape == (37,)
    assert env.action_space.contains(np.clip(action, 0, 1).astype(np.float32))
