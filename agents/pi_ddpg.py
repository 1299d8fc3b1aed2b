"""pi-DDPG: DDPG whose actions are refined against the critic before execution (Algorithm 3).

Per decision: the actor's action a_t, then K_refine = min(episode, K_max) steps of the refiner
(``agents.refiner``, Algorithm 2) on the frozen critic, reusing the critic's encoding of the
history (computed once), then exploration noise on the refined action. The noisy refined action
is what is executed and stored. Learning is DDPG's, unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import torch
from pydantic import Field

from agents.base import register
from agents.ddpg import DDPG
from agents.ddpg_params import DDPGParams
from agents.refiner import BOUNDS, critic_argmax, refine, refine_steps
from marketsim.schema import Choice, Integer, Number

REFINERS = ("gradient", "grid")


class PiDDPGParams(DDPGParams):
    """``pi_ddpg``'s parameters: DDPG's and the refiner's (section 5)."""

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {
        "paper": {**DDPGParams.PRESETS["paper"], "refine_bound": "freeze"},
    }

    refine_steps_max: Integer(0) = Field(
        10, description="K_max, the most refinement steps per decision (6.3)"
    )
    refine_lr: Number(0) = Field(0.1, description="eta, the refiner's gradient step (6.3)")
    refiner: Choice(REFINERS) = Field(
        "gradient",
        description="`gradient`: the paper's refiner, K gradient steps on the critic; `grid`: "
        "the critic's own argmax, searched cell by cell over `refine_grid` ratios for "
        '`refine_sweeps` rounds (`agents.refiner.grid_search`; docs/training.md, "The '
        'yardstick")',
    )
    refine_grid: Integer(2) = Field(11, description="`refiner: grid`: ratios 0..1 tried per cell")
    refine_sweeps: Integer(0) = Field(3, description="`refiner: grid`: rounds of the search")
    refine_bound: Choice(BOUNDS) = Field(
        "freeze",
        description="`freeze`: the paper's refiner, a ratio that reaches 0 or 1 stops moving; "
        "`project`: projected steps, which leave a bound when the slope turns inward",
    )


@register("pi_ddpg")
class PiDDPG(DDPG):
    """DDPG plus the refiner (paper section 5). Parameters: ``PiDDPGParams``, DDPG's and:

    Args:
        refine_steps_max: K_max, the most refinement steps per decision (section 6.3: 10).
        refine_lr: eta, the refiner's gradient step (section 6.3: 0.1).
        refine_bound: "freeze" (the paper's update: a ratio that reaches 0 or 1 stops
            moving) or "project" (projected steps, unbiased at the bounds;
            ``agents.refiner``).
    """

    Params = PiDDPGParams

    @property
    def refine_steps(self) -> int:
        """K_refine for the running episode: min(i, K_max), i counted from 1 (Algorithm 3)."""
        return refine_steps(self.episode + 1, self.params["refine_steps_max"])

    def decision(self, history: torch.Tensor) -> dict[str, torch.Tensor]:
        """The refined actions (B, n), with Q of the actor's (``q_actor``) and of the refined
        ones (``q_refined``), (B,)."""
        encoding = self.critic.encode(history)  # once per decision, reused by every step
        action = self._actor_action(history, encoding)
        if self.params["refiner"] == "grid":
            result = self._grid_search(encoding, action, self.params["refine_sweeps"])
            return {
                "action": result.action,
                "q_actor": result.q_before,
                "q_refined": result.q_after,
            }
        result = refine(
            self.critic.action_head(encoding),
            action,
            steps=self.refine_steps,
            lr=self.params["refine_lr"],
            bound=self.params["refine_bound"],
        )
        return {"action": result.action, "q_actor": result.q_before, "q_refined": result.q_after}

    def _grid_search(self, encoding: torch.Tensor, action: torch.Tensor, sweeps: int) -> Any:
        return critic_argmax(self.critic, encoding, action, self.params["refine_grid"], sweeps)

    def refinement_at(self, steps: Sequence[int]) -> list[tuple[float, float]]:
        """At the current history (that of the last ``act``), Q of the actor's action and of
        the action refined with K steps, for each K of ``steps``: the same critic, state and
        actor's action for every K, in reward units. ``marketsim.lab.refiner_gains`` records
        these per decision at kept checkpoints (the paper's Q-gain boxplots, section 6.3)."""
        history = torch.from_numpy(self._history[None])
        scale = self.params["reward_scale"]
        out = []
        with torch.no_grad():
            encoding = self.critic.encode(history)
            action = self._actor_action(history, encoding)
            head = self.critic.action_head(encoding)
            for k in steps:
                if self.params["refiner"] == "grid":  # K sweeps of the search
                    result = self._grid_search(encoding, action, k)
                    out.append(
                        (float(result.q_before[0]) / scale, float(result.q_after[0]) / scale)
                    )
                    continue
                result = refine(
                    head,
                    action,
                    steps=k,
                    lr=self.params["refine_lr"],
                    bound=self.params["refine_bound"],
                )
                out.append((float(result.q_before[0]) / scale, float(result.q_after[0]) / scale))
        return out

    def end_episode(self) -> dict[str, float]:
        """DDPG's statistics plus ``q_refined``, the mean Q of the refined actions at the same
        decisions: ``q_refined - q_actor`` is the refiner's gain in the critic's eyes."""
        return super().end_episode()

    def _reset_stats(self) -> None:
        super()._reset_stats()
        self._stats["q_refined"] = []
