"""pi-DDPG: DDPG whose actions are refined against the critic before execution (Algorithm 3).

Per decision: the actor's action a_t, then K_refine = min(episode, K_max) steps of the refiner
(``agents.refiner``, Algorithm 2) on the frozen critic, reusing the critic's encoding of the
history (computed once), then exploration noise on the refined action. The noisy refined action
is what is executed and stored. Learning is DDPG's, unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from gymnasium import spaces

from agents.base import ObservationLayout, register
from agents.ddpg import DDPG
from agents.refiner import refine, refine_steps


@register("pi_ddpg")
class PiDDPG(DDPG):
    """DDPG plus the refiner (paper section 5). Parameters as ``DDPG``, and:

    Args:
        refine_steps_max: K_max, the most refinement steps per decision (section 6.3: 10).
        refine_lr: eta, the refiner's gradient step (section 6.3: 0.1).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        seed: int | None = None,
        layout: ObservationLayout | None = None,
        actor_lr: float = 1e-4,
        critic_lr: float = 3e-4,
        gamma: float = 0.99,
        tau: float = 0.005,
        batch_size: int = 128,
        buffer_size: int = 50_000,
        learning_starts: int = 128,
        noise_sigma: float = 0.1,
        noise_decay_episodes: int = 1000,
        per_alpha: float = 0.7,
        per_beta0: float = 0.5,
        per_beta_steps: int = 96_000,
        history_length: int = 4,
        hidden_channels: int = 16,
        hidden_sizes: Sequence[int] = (256, 256),
        reward_scale: float = 0.01,
        shared_encoder: bool = True,
        refine_steps_max: int = 10,
        refine_lr: float = 0.1,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            seed,
            layout,
            actor_lr=actor_lr,
            critic_lr=critic_lr,
            gamma=gamma,
            tau=tau,
            batch_size=batch_size,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            noise_sigma=noise_sigma,
            noise_decay_episodes=noise_decay_episodes,
            per_alpha=per_alpha,
            per_beta0=per_beta0,
            per_beta_steps=per_beta_steps,
            history_length=history_length,
            hidden_channels=hidden_channels,
            hidden_sizes=hidden_sizes,
            reward_scale=reward_scale,
            shared_encoder=shared_encoder,
        )
        if isinstance(refine_steps_max, bool) or not isinstance(refine_steps_max, int | np.integer):
            raise ValueError(
                f"{self.kind}: refine_steps_max must be an integer, got {refine_steps_max!r}"
            )
        if refine_steps_max < 0:
            raise ValueError(f"{self.kind}: refine_steps_max must be >= 0, got {refine_steps_max}")
        if isinstance(refine_lr, bool) or not isinstance(refine_lr, int | float | np.number):
            raise ValueError(f"{self.kind}: refine_lr must be a number, got {refine_lr!r}")
        if not (np.isfinite(refine_lr) and refine_lr >= 0):
            raise ValueError(f"{self.kind}: refine_lr must be finite and >= 0, got {refine_lr}")
        self.params["refine_steps_max"] = int(refine_steps_max)
        self.params["refine_lr"] = float(refine_lr)

    @property
    def refine_steps(self) -> int:
        """K_refine for the running episode: min(i, K_max), i counted from 1 (Algorithm 3)."""
        return refine_steps(self.episode + 1, self.params["refine_steps_max"])

    def _decide(self, history: torch.Tensor, record: bool) -> np.ndarray:
        with torch.no_grad():
            encoding = self.critic.encode(history)  # once per decision, reused by every step
            action = self._actor_action(history, encoding)
        result = refine(
            lambda a: self.critic.head(encoding, a),
            action,
            steps=self.refine_steps,
            lr=self.params["refine_lr"],
        )
        if record:
            scale = self.params["reward_scale"]
            self._stats["q_actor"].append(float(result.q_before[0]) / scale)
            self._stats["q_refined"].append(float(result.q_after[0]) / scale)
        return result.action[0].numpy()

    def end_episode(self) -> dict[str, float]:
        """DDPG's statistics plus ``q_refined``, the mean Q of the refined actions at the same
        decisions: ``q_refined - q_actor`` is the refiner's gain in the critic's eyes."""
        return super().end_episode()

    def _reset_stats(self) -> None:
        super()._reset_stats()
        self._stats["q_refined"] = []
