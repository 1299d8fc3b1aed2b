"""Gaussian exploration noise with a linearly declining sigma (Algorithm 1, "decline sigma").

Section 6.3: sigma starts at 0.1 and decays linearly to zero as training episodes accumulate.
The noise acts on the normalised action in [0, 1] (a proportion of drivers per cell), and the
noisy action is clipped back into [0, 1].
"""

from __future__ import annotations

from typing import Any

import numpy as np


class DecayingGaussianNoise:
    """N(0, sigma^2) per action dimension, sigma = sigma0 * max(0, 1 - episode / decay_episodes).

    Args:
        sigma0: sigma in the first episode, >= 0.
        decay_episodes: episodes over which sigma falls to zero, >= 1.
        rng: the generator every draw comes from.
        low: lower bound of the (normalised) action.
        high: upper bound.
    """

    def __init__(
        self,
        sigma0: float,
        decay_episodes: int,
        rng: np.random.Generator,
        low: float = 0.0,
        high: float = 1.0,
    ) -> None:
        if sigma0 < 0:
            raise ValueError(f"noise sigma must be >= 0, got {sigma0}")
        if decay_episodes < 1:
            raise ValueError(f"noise decay episodes must be >= 1, got {decay_episodes}")
        self.sigma0 = float(sigma0)
        self.decay_episodes = int(decay_episodes)
        self.rng = rng
        self.low = float(low)
        self.high = float(high)
        self.episode = 0

    @property
    def sigma(self) -> float:
        """The current standard deviation."""
        return self.sigma0 * max(0.0, 1.0 - self.episode / self.decay_episodes)

    def __call__(self, action: np.ndarray) -> np.ndarray:
        """``action`` plus noise, clipped to [low, high]; no draw once sigma is zero."""
        sigma = self.sigma
        action = np.asarray(action, dtype=np.float32)
        if sigma > 0:
            action = action + self.rng.normal(0.0, sigma, size=action.shape).astype(np.float32)
        return np.clip(action, self.low, self.high)

    def end_episode(self) -> None:
        """Decline sigma: one episode more on the linear schedule."""
        self.episode += 1

    def state_dict(self) -> dict[str, Any]:
        return {
            "sigma0": self.sigma0,
            "decay_episodes": self.decay_episodes,
            "episode": self.episode,
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.sigma0 = float(state["sigma0"])
        self.decay_episodes = int(state["decay_episodes"])
        self.episode = int(state["episode"])
        self.rng.bit_generator.state = state["rng"]
