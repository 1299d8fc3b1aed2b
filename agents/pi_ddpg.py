"""pi-DDPG: DDPG whose actions are refined against the critic before execution (Algorithm 3).

Per decision: the actor's action a_t, then K_refine = min(episode, K_max) steps of the refiner
(``agents.refiner``, Algorithm 2) on the frozen critic, reusing the critic's encoding of the
history (computed once), then exploration noise on the refined action. The noisy refined action
is what is executed and stored. Learning is DDPG's, unchanged.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
from gymnasium import spaces

from agents.base import ObservationLayout, register
from agents.ddpg import DDPG
from agents.refiner import BOUNDS, refine, refine_steps


@register("pi_ddpg")
class PiDDPG(DDPG):
    """DDPG plus the refiner (paper section 5). Parameters as ``DDPG``, and:

    Args:
        refine_steps_max: K_max, the most refinement steps per decision (section 6.3: 10).
        refine_lr: eta, the refiner's gradient step (section 6.3: 0.1).
        refine_bound: "freeze" (the paper's update: a ratio that reaches 0 or 1 stops
            moving) or "project" (projected steps, unbiased at the bounds;
            ``agents.refiner``).
    """

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {
        "paper": {**DDPG.PRESETS["paper"], "refine_bound": "freeze"},
    }

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        seed: int | None = None,
        layout: ObservationLayout | None = None,
        refine_steps_max: int = 10,
        refine_lr: float = 0.1,
        refine_bound: str = "freeze",
        **ddpg_params: Any,
    ) -> None:
        # Every DDPG parameter passes through unchanged (agents.param_defaults follows **).
        super().__init__(observation_space, action_space, seed, layout, **ddpg_params)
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
        if refine_bound not in BOUNDS:
            raise ValueError(
                f"{self.kind}: refine_bound must be one of {', '.join(BOUNDS)}, "
                f"got {refine_bound!r}"
            )
        self.params["refine_steps_max"] = int(refine_steps_max)
        self.params["refine_bound"] = str(refine_bound)
        self.params["refine_lr"] = float(refine_lr)

    @property
    def refine_steps(self) -> int:
        """K_refine for the running episode: min(i, K_max), i counted from 1 (Algorithm 3)."""
        return refine_steps(self.episode + 1, self.params["refine_steps_max"])

    def _decision(self, history: torch.Tensor) -> dict[str, torch.Tensor]:
        """The refined actions (B, n), with Q of the actor's (``q_actor``) and of the refined
        ones (``q_refined``), (B,)."""
        encoding = self.critic.encode(history)  # once per decision, reused by every step
        action = self._actor_action(history, encoding)
        result = refine(
            self.critic.action_head(encoding),
            action,
            steps=self.refine_steps,
            lr=self.params["refine_lr"],
            bound=self.params["refine_bound"],
        )
        return {"action": result.action, "q_actor": result.q_before, "q_refined": result.q_after}

    def end_episode(self) -> dict[str, float]:
        """DDPG's statistics plus ``q_refined``, the mean Q of the refined actions at the same
        decisions: ``q_refined - q_actor`` is the refiner's gain in the critic's eyes."""
        return super().end_episode()

    def _reset_stats(self) -> None:
        super()._reset_stats()
        self._stats["q_refined"] = []
