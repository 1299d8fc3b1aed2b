"""DDPG with spatio-temporal memory and prioritised replay (paper section 4, Algorithm 1).

Per interval (``act`` then ``observe``): the actor's action for the last L observations of the
day plus decaying Gaussian noise; the transition goes into a rank-based prioritised replay
buffer; then ONE update (``agents.learner.Learner.update``): TD targets from the target
networks, the critic's importance-weighted loss, new priorities |delta_j|, the deterministic
policy gradient, and the target networks moved by tau.

``docs/training.md`` ("How the learner is built") explains the choices beyond the paper
(the shared encoder, the order of the two gradients, ``reward_scale``, normalised actions,
per-cell credit, the action echo, the linear output), the memory and its cost, and where every
random draw comes from. Saving and loading follow ``DDPG.STATE`` (``agents.learner``).
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from agents.base import ObservationLayout, register
from agents.ddpg_params import DDPGParams
from agents.frames import FrameStore
from agents.learner import Learner, StateDeclaration
from agents.networks import build_actor_critic, init_parameters
from agents.noise import DecayingGaussianNoise
from agents.observations import ObservationReader
from agents.replay import RankPrioritizedReplay

# Version 1 also saved tables that the grid networks rebuild from the layout (the cell mask,
# the cells' flat positions and a scatter matrix); loading one drops them.
_LEGACY_KEYS = ("encoder.cell_mask", "cells.flat_index", "cells.onehot")


@register("ddpg")
class DDPG(Learner):
    """DDPG (Algorithm 1) with a hex ConvLSTM encoder (grid) or an MLP (flat observations).

    Args:
        observation_space: a Box; (C, H, W) with ``layout`` for the grid encoder, else flat.
        action_space: a Box with finite bounds.
        seed: seed of the agent's generators (None: fresh entropy).
        layout: the grid layout of a (C, H, W) observation, or None.
        **params: ``DDPGParams``, each with its rule and default. Those beyond the paper:
            ``hidden_channels`` 12 (on the market it learned no worse than 16 and costs less
            per update; docs/training.md), ``learning_starts`` one full batch (avoids fitting
            the first few transitions hundreds of times), ``reward_scale``,
            ``shared_encoder``, ``per_cell_credit``, ``cell_bias``, ``action_echo`` and
            ``actor_output`` (docs/training.md, "How the learner is built").
    """

    Params = DDPGParams
    # What a checkpoint holds (``agents.learner``), in the order it is written. Version 1 also
    # saved tables the grid networks now rebuild from the layout (``upgrade_state``).
    STATE = StateDeclaration(
        version=2,
        reads=(1, 2),
        torch={
            "actor": "actor",
            "critic": "critic",
            "actor_target": "actor_target",
            "critic_target": "critic_target",
            "actor_optimizer": "actor_optimizer",
            "critic_optimizer": "critic_optimizer",
            "init_generator": "_init_generator",
        },
        parts={"replay": "replay", "frames": "frames", "noise": "noise"},
        plain={
            "episode": "episode",
            "updates": "updates",
            "history": "_history",
            "last_frame": "_last_frame",
            "last_depth": "_last_depth",
            "stats": "_stats",
        },
    )
    TRAINED = (("critic", "critic_optimizer"), ("actor", "actor_optimizer"))
    TARGETS = (("actor", "actor_target"), ("critic", "critic_target"))

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        seed: int | None = None,
        layout: ObservationLayout | None = None,
        **params: Any,
    ) -> None:
        super().__init__(observation_space, action_space, seed, layout, **params)
        low = np.asarray(action_space.low, dtype=np.float32)
        high = np.asarray(action_space.high, dtype=np.float32)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high > low)):
            raise ValueError(f"{self.kind}: action space needs finite bounds with high > low")
        self._low = low.ravel()
        self._span = (high - low).ravel()
        self.n_actions = int(np.prod(action_space.shape))
        # Checks the observation space and the layout; checks and scales each observation.
        self.reader = ObservationReader(
            self.kind, observation_space, layout, self.n_actions, self.params["action_echo"]
        )
        self.obs_shape, self.grid, self.scaler = (
            self.reader.obs_shape,
            self.reader.grid,
            self.reader.scaler,
        )
        for name in ("per_cell_credit", "cell_bias"):
            if self.params[name] and not self.grid:
                raise ValueError(f"{self.kind}: {name} needs a grid observation (a layout)")

        seeds = np.random.SeedSequence(seed).spawn(3)
        self._init_generator = torch.Generator().manual_seed(
            int(seeds[0].generate_state(1, np.uint64)[0])
        )
        self.actor, self.critic = build_actor_critic(
            self.params, observation_space, layout if self.grid else None, self.n_actions
        )
        init_parameters(self.critic, self._init_generator)
        init_parameters(self.actor, self._init_generator)
        self.actor_target = _frozen_copy(self.actor)
        self.critic_target = _frozen_copy(self.critic)
        p = self.params
        # Each optimiser owns exactly its network's parameters (a shared encoder is the critic's);
        # fused: one CPU kernel updates all of them, instead of a dozen small ops per tensor.
        self.actor_optimizer = torch.optim.Adam(
            self.actor.parameters(), lr=p["actor_lr"], fused=True
        )
        self.critic_optimizer = torch.optim.Adam(
            self.critic.parameters(), lr=p["critic_lr"], fused=True
        )

        self.noise = DecayingGaussianNoise(
            p["noise_sigma"], p["noise_decay_episodes"], np.random.default_rng(seeds[1])
        )
        fields = {
            "frame": ((), np.int64),
            "depth": ((), np.uint8),
            "action": ((self.n_actions,), np.float32),
            "reward": ((), np.float32),
            "terminated": ((), np.bool_),
        }
        if p["per_cell_credit"]:
            fields["reward_cells"] = ((self.n_actions,), np.float32)
        self.replay = RankPrioritizedReplay(
            p["buffer_size"],
            fields,
            np.random.default_rng(seeds[2]),
            alpha=p["per_alpha"],
            beta0=p["per_beta0"],
            beta_steps=p["per_beta_steps"],
        )
        # 3% spare frames: one extra frame per episode fits without growing for episodes of
        # 32 or more intervals (the market's have 96).
        length = p["history_length"]
        frames = p["buffer_size"] + p["buffer_size"] // 32 + 2 * length + 2
        self.frames = FrameStore(self.obs_shape, frames, p["buffer_size"])

        self.episode = 0  # episodes completed
        self.updates = 0
        self._history = np.zeros((length, *self.obs_shape), dtype=np.float32)
        self._last_frame: int | None = None  # serial of the last next_obs of the running day
        self._last_depth = 0  # earlier frames of the day before that one
        self._stats: dict[str, list[float]] = {}
        self._reset_stats()

    # --- networks -------------------------------------------------------------------------

    def _actor_action(self, history: torch.Tensor, encoding: torch.Tensor) -> torch.Tensor:
        """mu(s, h^L) in [0, 1]; ``encoding`` is the critic's (used if the encoder is shared)."""
        return self.actor.head(self._actor_encoding(history, encoding))

    def _actor_encoding(self, history: torch.Tensor, encoding: torch.Tensor) -> torch.Tensor:
        return encoding if self.actor.encoder is None else self.actor.encode(history)

    # --- acting ---------------------------------------------------------------------------

    def begin_episode(self) -> None:
        self._history[:] = 0.0  # section 4.3: zero padding before the day's first interval
        self._last_frame = None

    def push_history(self, obs: np.ndarray) -> np.ndarray:
        """Append the checked, scaled ``obs``; return the last L observations of the day,
        oldest first, (L, *obs_shape) (the agent's own array: copy it to keep it)."""
        self._history[:-1] = self._history[1:]
        self._history[-1] = self._scaled_obs(obs)
        return self._history

    def executed(self, action: np.ndarray, explore: bool) -> np.ndarray:
        """The normalised decision as played: plus noise if ``explore``, in the space's units."""
        if explore:
            action = self.noise(action)  # Algorithm 1: a_t + N(0, sigma^2), clipped
        return (
            (self._low + self._span * action)
            .reshape(self.action_space.shape)
            .astype(self.action_space.dtype)
        )

    def decision(self, history: torch.Tensor) -> dict[str, torch.Tensor]:
        """The actor's actions (B, n) for histories (B, L, ...) and their Q values (B,), as
        ``{"action", "q_actor"}``: tensor arithmetic only, so ``agents.population`` runs it
        under ``torch.func.vmap`` for many learners at once."""
        encoding = self.critic.encode(history)
        action = self._actor_action(history, encoding)
        return {"action": action, "q_actor": self.critic.head(encoding, action)}

    def record_decision(self, q_values: dict[str, float]) -> None:
        """Note one training decision's Q values (``decision``'s, in learning units) in the
        episode's statistics, in reward units."""
        scale = self.params["reward_scale"]
        for name, q in q_values.items():
            self._stats[name].append(q / scale)

    @property
    def uses_reward_by_cell(self) -> bool:
        return self.params["per_cell_credit"]

    def critic_gradient(self, action: np.ndarray) -> tuple[float, np.ndarray]:
        """The critic's Q and dQ/da at the current history (that of the last ``act``) and
        ``action`` (in the action space's units), in reward units: what the actor's gradient
        and the refiner follow. ``tools/probe_critic.py`` compares dQ/da with the market's
        true effect of each dimension.

        Returns:
            (Q, dQ/da): a float and an array of the action's shape.
        """
        norm = (np.asarray(action, dtype=np.float32).ravel() - self._low) / self._span
        a = torch.from_numpy(np.clip(norm, 0.0, 1.0)[None]).requires_grad_(True)
        with torch.no_grad():
            encoding = self.critic.encode(torch.from_numpy(self._history[None]))
        q = self.critic.head(encoding, a)
        (grad,) = torch.autograd.grad(q.sum(), a)
        scale = self.params["reward_scale"]
        per_unit = grad[0].numpy() / self._span / scale  # d(normalised)/d(action) = 1 / span
        return float(q[0].detach()) / scale, per_unit.reshape(self.action_space.shape)

    # --- learning -------------------------------------------------------------------------

    def store(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
        reward_by_cell: np.ndarray | None,
    ) -> bool:
        """``observe`` up to the update: store the transition (scaled, the action normalised);
        return whether an update is due. ``reward_by_cell``: the reward per action dimension
        (the env's ``infos[p]["revenue_by_cell"]``), needed with ``per_cell_credit``."""
        obs = self._scaled_obs(obs)
        next_obs = self._scaled_obs(next_obs)
        extra = {}
        if self.params["per_cell_credit"]:
            if reward_by_cell is None:
                raise ValueError(
                    f"{self.kind}: per_cell_credit needs reward_by_cell "
                    "(infos[platform]['revenue_by_cell'])"
                )
            cells = np.asarray(reward_by_cell, dtype=np.float32).ravel()
            if cells.shape != (self.n_actions,) or not np.all(np.isfinite(cells)):
                raise ValueError(
                    f"{self.kind}: reward_by_cell must be {self.n_actions} finite numbers"
                )
            extra["reward_cells"] = cells
        norm = (np.asarray(action, dtype=np.float32).ravel() - self._low) / self._span
        norm = np.clip(norm, 0.0, 1.0)
        length = self.params["history_length"]
        last = self._last_frame
        if last is not None and np.array_equal(obs, self.frames.get(last)):
            frame, depth = last, self._last_depth
        else:
            # A new day (or a break in the trajectory): the history starts here.
            frame, depth = self.frames.append(obs), 0
        self.frames.append(next_obs)
        slot = self.replay.add(
            frame=np.int64(frame),
            depth=np.uint8(min(depth, length - 1)),
            action=norm,
            reward=np.float32(reward),
            terminated=bool(terminated),
            **extra,
        )
        self.frames.reference(slot, frame - min(depth, length - 1))
        if terminated or truncated:
            # The day is over: the next act starts a new history even without begin_episode,
            # as the next stored transition will.
            self._last_frame = None
            self._history[:] = 0.0
        else:
            self._last_frame, self._last_depth = frame + 1, depth + 1
        return len(self.replay) >= self.params["learning_starts"]

    def sample_batch(self) -> tuple[np.ndarray, dict[str, torch.Tensor]]:
        """A prioritised minibatch: its replay slots and its tensors (``losses``' input)."""
        p = self.params
        length = p["history_length"]
        batch = self.replay.sample(p["batch_size"])
        f = batch.fields
        window = torch.from_numpy(self.frames.windows(f["frame"], f["depth"], length))
        tensors = {
            "history": window[:, :length],
            "next_history": window[:, 1:],
            "action": torch.from_numpy(f["action"]),
            "reward": torch.from_numpy(f["reward"]) * p["reward_scale"],
            "not_done": torch.from_numpy(~f["terminated"]).to(torch.float32),
            "weights": torch.from_numpy(batch.weights),
        }
        if p["per_cell_credit"]:  # (n, B), the cells first like the critic's per-cell values
            tensors["reward_cells"] = torch.from_numpy(f["reward_cells"]).T * p["reward_scale"]
        return batch.indices, tensors

    def losses(
        self, batch: dict[str, torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The critic's and the actor's losses on a minibatch, and its TD errors (detached).

        Plain tensor arithmetic on the networks' parameters, so ``agents.population`` runs it
        under ``torch.func.vmap`` for many learners at once."""
        p = self.params
        history, action, weights = batch["history"], batch["action"], batch["weights"]
        per_cell = p["per_cell_credit"]
        with torch.no_grad():
            # eq. (target Q value with memory): no bootstrap past the day's last interval.
            next_history = batch["next_history"]
            next_encoding = self.critic_target.encode(next_history)
            if self.actor_target.encoder is None:
                next_action = self.actor_target.head(next_encoding)
            else:
                next_action = self.actor_target(next_history)
            bootstrap = p["gamma"] * batch["not_done"]
            if per_cell:  # per cell: r_i + gamma Q'_i, as (n, B)
                target = batch["reward_cells"] + bootstrap * self.critic_target.head_cells(
                    next_encoding, next_action
                )
            else:
                target = batch["reward"] + bootstrap * self.critic_target.head(
                    next_encoding, next_action
                )

        encoding = self.critic.encode(history)
        response = self.critic.encoding_response(encoding)  # shared by both heads below
        if per_cell:
            td_cells = target - self.critic.cells_at(response, action)
            critic_loss = (weights * td_cells.square().sum(dim=0)).mean()
            td = td_cells.sum(dim=0)  # the total TD error: the transition's priority
        else:
            td = target - self.critic.head_at(response, action)
            critic_loss = (weights * td.square()).mean()  # eq. (weighted loss)
        # eq. (policy gradient with memory), through the critic's head only (detached encoding).
        actor_encoding = self._actor_encoding(history, encoding.detach())
        if p["actor_output"] == "linear":
            actor_loss = self._inverted_gradient_loss(actor_encoding, response.detach())
        else:
            mu = self.actor.head(actor_encoding)
            actor_loss = -self.critic.head_at(response.detach(), mu).mean()
        return critic_loss, actor_loss, td.detach()

    def after_update(
        self, indices: np.ndarray, critic_loss: float, actor_loss: float, td: np.ndarray
    ) -> dict[str, float]:
        """The replay's new priorities, the counters and statistics of one update."""
        self.replay.update_priorities(indices, td)
        self.updates += 1
        self._stats["critic_loss"].append(critic_loss)
        return {"critic_loss": critic_loss, "actor_loss": actor_loss}

    def _inverted_gradient_loss(
        self, actor_encoding: torch.Tensor, response: torch.Tensor
    ) -> torch.Tensor:
        """A surrogate loss whose gradient is the actor's, with inverted gradients.

        The critic's dQ/da at the clipped action, per action dimension, scaled by the room
        left towards the bound it points at ((1 - u) upwards, u downwards, u the unclipped
        action), and pushed back through u. Its value is -Q of the clipped action.
        (``torch.func.grad`` for dQ/da, not ``torch.autograd.grad``: it also runs under
        ``vmap``.)"""
        unclipped = self.actor.unclipped(actor_encoding)
        action = unclipped.detach().clamp(0.0, 1.0)

        def total_q(a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            q = self.critic.head_at(response, a)
            return q.sum(), q

        dq, q = torch.func.grad(total_q, has_aux=True)(action)
        room = torch.where(dq > 0, 1.0 - unclipped, unclipped).detach()
        # d(loss)/du = -dq * room / B, and the value is -mean Q.
        step = (dq * room).detach()
        return -q.detach().mean() - ((step * (unclipped - unclipped.detach())).sum() / len(q))

    def end_episode(self) -> dict[str, float]:
        """Decline sigma, count the episode; return its statistics.

        Returns:
            ``critic_loss``: mean critic loss of the episode's updates (NaN if none);
            ``q_actor``: mean Q (reward units) of the actor's action at the episode's training
            decisions (``act`` with explore=True); ``noise_sigma``: the sigma they used.
        """
        stats = {name: _mean(values) for name, values in self._stats.items()}
        stats["noise_sigma"] = self.noise.sigma
        self.noise.end_episode()
        self.episode += 1
        self._last_frame = None
        self._reset_stats()
        return stats

    def _reset_stats(self) -> None:
        self._stats = {"critic_loss": [], "q_actor": []}

    # --- checks ---------------------------------------------------------------------------

    def _scaled_obs(self, obs: np.ndarray) -> np.ndarray:
        """The observation checked and scaled (``ObservationReader``); frames are kept scaled."""
        return self.reader(obs)

    def upgrade_state(self, state: dict[str, Any], version: int) -> dict[str, Any]:
        """Version 1 also held the cell mask, the cells' flat positions and a scatter matrix,
        which the grid networks rebuild from the layout: dropped."""
        if version == 1:
            nets = {name: _without_legacy_keys(value) for name, value in state["networks"].items()}
            state = {**state, "networks": nets}
        return state


# --- helpers ------------------------------------------------------------------------------


def _frozen_copy(network: torch.nn.Module) -> Any:
    target = copy.deepcopy(network)
    target.requires_grad_(False)
    return target


def _without_legacy_keys(value: Any) -> Any:
    """A version-1 network state dict without ``_LEGACY_KEYS``; anything else unchanged."""
    if not isinstance(value, dict) or not any(isinstance(k, str) for k in value):
        return value
    return {k: v for k, v in value.items() if not k.endswith(_LEGACY_KEYS)}


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else float("nan")
