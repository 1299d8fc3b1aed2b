"""DDPG with spatio-temporal memory and prioritised replay (paper section 4, Algorithm 1).

Per interval (``act`` then ``observe``): the actor's action for the last L observations of the
day, plus Gaussian noise whose sigma declines linearly over episodes; the transition goes into a
rank-based prioritised replay buffer; then ONE update: a minibatch of N = min(|R|, batch_size)
transitions, TD targets y = r + gamma (1 - terminated) Q'(s', mu'(s')) from the target networks
(no bootstrap past the day's last interval), the critic minimises mean(w_j delta_j^2) with the
importance weights w_j, the sampled transitions get |delta_j| as their new priority, the actor
follows the deterministic policy gradient, and the target networks move by tau.

Design choices beyond the paper, each for the training budget (96,000 intervals in an hour
needs ~35 ms per interval on two cores; ``benchmarks/bench_train.py`` measures it):

* ``shared_encoder=True`` (default): the actor reads the critic's ConvLSTM encoding, detached,
  instead of running a ConvLSTM of its own (as DrQ and SAC-AE do for image observations). The
  encoder then learns from the critic's TD loss only, and an update runs two ConvLSTM passes
  over the batch (the target's over s', the critic's over s with its backward pass) instead of
  four. ``shared_encoder=False`` gives the actor its own encoder, as the paper draws it. The
  price: the actor's input moves as the critic learns. On the one-step test problem
  (``tests/test_learners.py``, critic_lr 1e-3) one run in nine saturated the actor's tanh at a
  bound early with the shared encoder, none in nine without; prefer ``False`` when time allows.
* The actor's and the critic's gradients are both taken at the critic's parameters as they are
  at the start of the update, then both optimisers step (as OpenAI Baselines' DDPG does).
  Algorithm 1 lists the critic step first; taking the actor's gradient after it would cost one
  more pass of the ConvLSTM over the batch for a critic that has moved by one Adam step.
* Rewards are multiplied by ``reward_scale`` (default 0.01) before learning: the default
  market pays platform 1 about 20-170 per interval (8,000 a day), so Q would otherwise reach
  hundreds (gamma 0.5) to thousands (0.99) and the refiner's step eta = 0.1 on dQ/da would
  throw actions straight to a bound. Reported Q values (``q_actor``,
  ``q_refined``) are divided back, in reward units.
* Actions are learned and stored normalised to [0, 1] (the paper's proportions); ``act``
  maps them affinely onto the action space's bounds, ``observe`` maps them back.
* ``per_cell_credit=True`` (grid only; off by default, the paper's configuration): the grid
  critic's Q is already a sum of per-cell values, each seeing its hex neighbourhood's encoding
  and actions; with per-cell credit each cell's value is trained on that cell's own reward
  (``observe(..., reward_by_cell=infos[p]["revenue_by_cell"])``): per cell, the TD target
  r_i + gamma Q'_i(s', mu'(s')), and the loss the importance-weighted sum over cells of the
  squared per-cell errors. The cells' errors sum to the total TD error, which stays the
  transition's priority. The actor and the refiner follow the summed Q as before; the
  gradient for a cell's ratio then comes from the values of that cell and its neighbours,
  trained on their own fares, instead of one scalar shared by all cells.
* Confounding (``action_echo=False``; on by default, as in the paper): the market's observation
  carries the platform's previous action twice, as the ``last_action`` channel and as the
  split of its idle drivers between ``idle_on`` and ``idle_off``. A policy's actions change
  slowly, so the critic can explain the revenue from that echo instead of from the action it
  is asked about, and its dQ/da then says little. Without the echo the learner reads the
  total of idle drivers (in ``idle_on``; ``idle_off`` and ``last_action`` are zero).
* Tanh at the bound (``actor_output="linear"``; tanh by default, section 6.3): where the best
  ratio is 1, as it is in most of this market, the actor's tanh saturates (pre-activations of
  3 to 10 after 100 days), its derivative vanishes, and no later gradient of the critic can
  move the action down. The linear output is a = clip(0.5 pre + 0.5, 0, 1), trained with
  inverted gradients (Hausknecht and Stone 2016, "Deep reinforcement learning in
  parameterized action space"): the critic's dQ/da per dimension is scaled by the room left
  towards the bound it points at, (1 - u) upwards and u downwards for the unclipped u, so u
  approaches a bound without passing it and leaves it at full speed when the slope turns.

Observations are checked and scaled (``agents.networks.ObservationScaler``) once, as they enter
``act`` or ``observe``; histories and stored frames hold scaled observations.

Memory. The replay buffer holds no histories: each transition stores the serial number of its
observation s_t in a ring of frames (one float32 observation per interval, plus each day's final
next observation) and how many earlier frames of the same day precede it; the L-frame histories
of s_t and s_{t+1} are gathered from the ring at sampling time. Per transition: a frame (4 * C *
H * W bytes; 2,352 B for the 12 x 7 x 7 market observation, times 97/96 for the day's last
frame), and in the replay 8 (frame) + 1 (depth) + 4 * n_actions (action; 148 B for 37 cells)
+ 4 (reward) + 1 (terminated) bytes, plus 16 B of priority and rank and 8 B here: ~2.56 kB.
The default ``buffer_size`` of 50,000 transitions (520 days) thus takes ~131 MB (the frame ring
has 3% spare frames: 121 MB; the replay's fields and ranks: 9 MB). Storing both histories per
transition would take 2 L = 8 frames, 19 kB, ~0.95 GB.

Randomness: one ``numpy.random.SeedSequence(seed)`` spawns the network initialisation's
``torch.Generator``, the exploration noise's and the replay buffer's numpy generators. Nothing
else draws random numbers (no dropout), so the same seed gives the same actions and weights bit
for bit, given the same torch build and number of threads (which the runner fixes).

Length (about 800 lines, a hundred of them this docstring): one algorithm in one file, its
parameter model, acting, learning, statistics and state, because pi-DDPG and the population
override its parts (``_decision``, ``_losses``) and read best beside them.
"""

from __future__ import annotations

import copy
import pickle
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from gymnasium import spaces
from pydantic import Field

from agents import checkpoint
from agents.base import Agent, AgentParams, ObservationLayout, register
from agents.frames import FrameStore
from agents.networks import (
    Actor,
    Critic,
    GridEncoder,
    MLPEncoder,
    ObservationScaler,
    init_parameters,
)
from agents.noise import DecayingGaussianNoise
from agents.replay import RankPrioritizedReplay
from marketsim.schema import Choice, Flag, Integer, Integers, Number

_CHECKPOINT_VERSION = 2
ACTOR_OUTPUTS = ("tanh", "linear")
# Version 1 also saved tables that the grid networks rebuild from the layout (the cell mask,
# the cells' flat positions and a scatter matrix); loading one drops them.
_LEGACY_KEYS = ("encoder.cell_mask", "cells.flat_index", "cells.onehot")


class DDPGParams(AgentParams):
    """``ddpg``'s parameters (and, with the refiner's, ``pi_ddpg``'s). Section 6.3 of the paper
    gives actor_lr, critic_lr, tau, batch_size and noise_sigma; the rest are choices of this
    implementation, explained in the module docstring."""

    # ``preset: paper``: the paper's learner in every choice made beyond it here: one critic
    # on the total reward, the market's observation as it is, no per-cell biases, rank-based
    # replay, sigma 0.1. The hyperparameters the scenario sets (gamma, schedules) still apply.
    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {
        "paper": {
            "per_cell_credit": False,
            "cell_bias": False,
            "action_echo": True,
            "actor_output": "tanh",
            "noise_sigma": 0.1,
            "per_alpha": 0.7,
        },
    }

    preset: Choice(("paper",), optional=True) = Field(
        None,
        description="`paper`: the paper's choices of `per_cell_credit`, `cell_bias`, "
        "`action_echo`, `actor_output` (and `refine_bound` for `pi_ddpg`) plus `noise_sigma: "
        "0.1` and `per_alpha: 0.7`, whatever the defaults become; parameters given beside it "
        "win. `config.yaml` shows the values it resolved to",
    )
    actor_lr: Number(0, low_open=True) = Field(1e-4, description="Adam step of the actor (6.3)")
    critic_lr: Number(0, low_open=True) = Field(3e-4, description="Adam step of the critic (6.3)")
    gamma: Number(0, 1) = Field(0.99, description="discount factor")
    tau: Number(0, 1, low_open=True) = Field(0.005, description="soft target update rate (6.3)")
    batch_size: Integer(1) = Field(
        128, description="minibatch size N; batches hold min(N, |R|) transitions (6.3)"
    )
    buffer_size: Integer(1) = Field(
        50_000, description="replay capacity in transitions (~2.6 kB each on the market)"
    )
    learning_starts: Integer(1) = Field(
        128, description="updates begin once the buffer holds this many transitions"
    )
    noise_sigma: Number(0) = Field(
        0.1, description="initial exploration sigma on the [0, 1] action (6.3)"
    )
    noise_decay_episodes: Integer(1) = Field(
        1000, description="episodes over which sigma declines linearly to zero"
    )
    per_alpha: Number(0) = Field(0.7, description="priority exponent of rank-based replay")
    per_beta0: Number(0, 1) = Field(
        0.5, description="initial importance-sampling exponent, annealed to 1"
    )
    per_beta_steps: Integer(0) = Field(
        96_000, description="updates over which beta reaches 1 (1,000 days of 96)"
    )
    history_length: Integer(1, 255) = Field(
        4, description="L, observations of the day the encoder reads (current included)"
    )
    hidden_channels: Integer(1) = Field(
        12, description="ConvLSTM and head channels of the grid networks"
    )
    hidden_sizes: Integers(1) = Field(
        [256, 256], description="MLP widths for flat observations; the first is the encoder's"
    )
    reward_scale: Number(0, low_open=True) = Field(
        0.01, description="rewards are multiplied by this before learning"
    )
    shared_encoder: Flag() = Field(
        True, description="the actor reads the critic's encoding instead of its own"
    )
    per_cell_credit: Flag() = Field(
        False,
        description="train each cell's value of the grid critic on that cell's own fares "
        '(`infos[p]["revenue_by_cell"]`)',
    )
    cell_bias: Flag() = Field(
        False,
        description="a bias per cell in the actor's output and the critic's first layer, so a "
        "cell's place in the city can shape its policy",
    )
    action_echo: Flag() = Field(
        True,
        description="`false`: the learner does not read its own previous action (the "
        "`last_action` channel zeroed; `idle_on` holds all idle drivers, `idle_off` none)",
    )
    actor_output: Choice(ACTOR_OUTPUTS) = Field(
        "tanh",
        description="`tanh`: the paper's output onto [0, 1], which saturates where the best "
        "ratio is 1; `linear`: 0.5 pre + 0.5 clipped to [0, 1], trained with inverted "
        "gradients (Hausknecht and Stone 2016), so a ratio near a bound can still move",
    )


@register("ddpg")
class DDPG(Agent):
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
            ``actor_output`` (the module docstring).
    """

    learns = True
    Params = DDPGParams

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        seed: int | None = None,
        layout: ObservationLayout | None = None,
        **params: Any,
    ) -> None:
        super().__init__(observation_space, action_space, seed, layout, **params)
        if not isinstance(observation_space, spaces.Box):
            raise TypeError(
                f"{self.kind}: observation space must be a Box, got {observation_space}"
            )
        low = np.asarray(action_space.low, dtype=np.float32)
        high = np.asarray(action_space.high, dtype=np.float32)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high > low)):
            raise ValueError(f"{self.kind}: action space needs finite bounds with high > low")
        self._low = low.ravel()
        self._span = (high - low).ravel()
        self.obs_shape = tuple(int(d) for d in observation_space.shape)
        self.n_actions = int(np.prod(action_space.shape))
        if layout is None and len(self.obs_shape) == 3:
            raise ValueError(
                f"{self.kind}: a grid observation {self.obs_shape} needs its layout: "
                "agents.make(kind, env=env, platform=p), or layout=ObservationLayout.of_env(env) "
                "(flatten the observation for an MLP learner)"
            )
        self.grid = layout is not None and len(self.obs_shape) == 3
        if self.grid:
            _check_layout(self.kind, layout, self.obs_shape, self.n_actions)
            self.scaler = ObservationScaler.for_grid(layout.channels, layout.shape)
        else:
            self.scaler = ObservationScaler.for_box(observation_space.low, observation_space.high)
        for name in ("per_cell_credit", "cell_bias"):
            if self.params[name] and not self.grid:
                raise ValueError(f"{self.kind}: {name} needs a grid observation (a layout)")
        self._echo_channels: tuple[int, int, int] | None = None
        if not self.params["action_echo"]:
            needed = ("idle_on", "idle_off", "last_action")
            channels = list(layout.channels) if self.grid and layout is not None else []
            if not all(c in channels for c in needed):
                raise ValueError(
                    f"{self.kind}: action_echo false needs a grid observation with the channels "
                    f"{', '.join(needed)}"
                )
            on, off, last = (channels.index(c) for c in needed)
            self._echo_channels = (on, off, last)

        seeds = np.random.SeedSequence(seed).spawn(3)
        self._init_generator = torch.Generator().manual_seed(
            int(seeds[0].generate_state(1, np.uint64)[0])
        )
        self.actor, self.critic = self._build_networks()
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

    def _build_networks(self) -> tuple[Actor, Critic]:
        p = self.params
        if self.grid:
            lay = self.layout
            assert lay is not None
            hidden = p["hidden_channels"]

            def encoder() -> GridEncoder:
                return GridEncoder(len(lay.channels), lay.cell_ij, lay.shape, hidden)

            bias = p["cell_bias"]
            critic = Critic.for_grid(encoder(), hidden, lay.cell_ij, lay.shape, cell_bias=bias)
            own = None if p["shared_encoder"] else encoder()
            actor = Actor.for_grid(own, hidden, lay.cell_ij, lay.shape, cell_bias=bias)
        else:
            space = self.observation_space
            sizes = p["hidden_sizes"]

            def encoder() -> MLPEncoder:
                return MLPEncoder(int(np.prod(space.shape)), p["history_length"], sizes[0])

            critic = Critic.for_flat(encoder(), sizes, self.n_actions)
            own = None if p["shared_encoder"] else encoder()
            actor = Actor.for_flat(own, sizes, self.n_actions)
        actor.linear_output = p["actor_output"] == "linear"
        return actor, critic

    def _actor_action(self, history: torch.Tensor, encoding: torch.Tensor) -> torch.Tensor:
        """mu(s, h^L) in [0, 1]; ``encoding`` is the critic's (used if the encoder is shared)."""
        return self.actor.head(self._actor_encoding(history, encoding))

    def _actor_encoding(self, history: torch.Tensor, encoding: torch.Tensor) -> torch.Tensor:
        return encoding if self.actor.encoder is None else self.actor.encode(history)

    # --- acting ---------------------------------------------------------------------------

    def begin_episode(self) -> None:
        self._history[:] = 0.0  # section 4.3: zero padding before the day's first interval
        self._last_frame = None

    def act(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        history = self._push_history(obs)
        # Training statistics come from training decisions only (explore=True), so a greedy
        # evaluation between episodes does not mix into them.
        action = self._decide(torch.from_numpy(history[None]), record=explore)
        return self._executed(action, explore)

    def _push_history(self, obs: np.ndarray) -> np.ndarray:
        """Append the checked, scaled ``obs``: the last L observations of the day, oldest
        first, (L, *obs_shape)."""
        self._history[:-1] = self._history[1:]
        self._history[-1] = self._scaled_obs(obs)
        return self._history

    def _executed(self, action: np.ndarray, explore: bool) -> np.ndarray:
        """The normalised decision as played: plus noise if ``explore``, in the space's units."""
        if explore:
            action = self.noise(action)  # Algorithm 1: a_t + N(0, sigma^2), clipped
        return (
            (self._low + self._span * action)
            .reshape(self.action_space.shape)
            .astype(self.action_space.dtype)
        )

    def _decide(self, history: torch.Tensor, record: bool) -> np.ndarray:
        """The normalised action for a (1, L, ...) history; if ``record``, notes its Q values
        in the episode's statistics (``_record``)."""
        with torch.no_grad():
            decision = self._decision(history)
        if record:
            self._record({name: float(q[0]) for name, q in decision.items() if name != "action"})
        return decision["action"][0].numpy()

    def _decision(self, history: torch.Tensor) -> dict[str, torch.Tensor]:
        """The actor's actions (B, n) for histories (B, L, ...) and their Q values (B,), as
        ``{"action", "q_actor"}``: tensor arithmetic only, so ``agents.population`` runs it
        under ``torch.func.vmap`` for many learners at once."""
        encoding = self.critic.encode(history)
        action = self._actor_action(history, encoding)
        return {"action": action, "q_actor": self.critic.head(encoding, action)}

    def _record(self, q_values: dict[str, float]) -> None:
        """Note one training decision's Q values (learning units) in reward units."""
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

    def observe(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
        reward_by_cell: np.ndarray | None = None,
    ) -> dict[str, float]:
        """Store the transition and run one update (Algorithm 1).

        ``reward_by_cell``: the reward per action dimension (the env's
        ``infos[p]["revenue_by_cell"]``), needed with ``per_cell_credit`` and ignored without.
        """
        if self._store(obs, action, reward, next_obs, terminated, truncated, reward_by_cell):
            return self._update()
        return {}

    def _store(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
        reward_by_cell: np.ndarray | None,
    ) -> bool:
        """``observe`` up to the update: store the transition; whether an update is due."""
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

    def _update(self) -> dict[str, float]:
        """One update of Algorithm 1 on a prioritised minibatch."""
        indices, batch = self._sample_batch()
        critic_loss, actor_loss, td = self._losses(batch)
        critic_params = list(self.critic.parameters())
        actor_params = list(self.actor.parameters())
        # allow_unused: with history_length 1 the ConvLSTM's state-to-state convolution never
        # runs (the first step's state is zero), so its weight gets no gradient (None: Adam
        # leaves it alone).
        critic_grads = torch.autograd.grad(critic_loss, critic_params, allow_unused=True)
        actor_grads = torch.autograd.grad(actor_loss, actor_params, allow_unused=True)
        for param, grad in zip(critic_params, critic_grads, strict=True):
            param.grad = grad
        for param, grad in zip(actor_params, actor_grads, strict=True):
            param.grad = grad
        self.critic_optimizer.step()
        self.actor_optimizer.step()
        self._soft_update()
        return self._after_update(indices, critic_loss.item(), actor_loss.item(), td.numpy())

    def _sample_batch(self) -> tuple[np.ndarray, dict[str, torch.Tensor]]:
        """A prioritised minibatch: its replay slots and its tensors (``_losses``' input)."""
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

    def _losses(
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

    def _after_update(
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

    @torch.no_grad()
    def _soft_update(self) -> None:
        """eq. (soft update): theta' <- tau theta + (1 - tau) theta'."""
        tau = self.params["tau"]
        for online, target in ((self.actor, self.actor_target), (self.critic, self.critic_target)):
            for p_target, p_online in zip(target.parameters(), online.parameters(), strict=True):
                p_target.lerp_(p_online, tau)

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
        """The observation checked and scaled (``ObservationScaler``); frames are kept scaled."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape != self.obs_shape:
            raise ValueError(
                f"{self.kind}: observation of shape {obs.shape}, expected {self.obs_shape}"
            )
        if self._echo_channels is not None:
            on, off, last = self._echo_channels
            obs = obs.copy()
            obs[on] += obs[off]
            obs[off] = 0.0
            obs[last] = 0.0
        return self.scaler(obs)

    # --- save and restore -----------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything that changes while the agent acts and learns (not its configuration)."""
        return {
            "version": _CHECKPOINT_VERSION,
            "networks": {
                "actor": self.actor.state_dict(),
                "critic": self.critic.state_dict(),
                "actor_target": self.actor_target.state_dict(),
                "critic_target": self.critic_target.state_dict(),
                "actor_optimizer": self.actor_optimizer.state_dict(),
                "critic_optimizer": self.critic_optimizer.state_dict(),
                "init_generator": self._init_generator.get_state(),
            },
            "replay": self.replay.state_dict(),
            "frames": self.frames.state_dict(),
            "noise": self.noise.state_dict(),
            "progress": {
                "episode": self.episode,
                "updates": self.updates,
                "history": self._history.copy(),
                "last_frame": self._last_frame,
                "last_depth": self._last_depth,
                "stats": copy.deepcopy(self._stats),
            },
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        version = state.get("version")
        if version not in (1, _CHECKPOINT_VERSION):
            raise ValueError(f"{self.kind}: unsupported checkpoint version {version}")
        nets = state["networks"]
        if version == 1:
            nets = {name: _without_legacy_keys(value) for name, value in nets.items()}
        self.actor.load_state_dict(nets["actor"])
        self.critic.load_state_dict(nets["critic"])
        self.actor_target.load_state_dict(nets["actor_target"])
        self.critic_target.load_state_dict(nets["critic_target"])
        self.actor_optimizer.load_state_dict(nets["actor_optimizer"])
        self.critic_optimizer.load_state_dict(nets["critic_optimizer"])
        self._init_generator.set_state(nets["init_generator"])
        self.replay.load_state_dict(state["replay"])
        self.frames.load_state_dict(state["frames"])
        self.noise.load_state_dict(state["noise"])
        prog = state["progress"]
        self.episode = int(prog["episode"])
        self.updates = int(prog["updates"])
        self._history[:] = prog["history"]
        self._last_frame = prog["last_frame"]
        self._last_depth = int(prog["last_depth"])
        self._stats = copy.deepcopy(prog["stats"])

    def save(self, path: str | Path) -> None:
        """Write a checkpoint folder for ``agents.load`` (``agents.checkpoint``, format 3):
        ``networks.pt`` holds the actor, the critic, their targets, both optimisers and the
        initialisation generator as tensors; ``agent.json`` and ``arrays.npz`` hold the
        replay buffer with its priorities and generator, the frame ring, the noise schedule
        and its generator, the episode and update counters and the running day's history;
        ``manifest.json`` their sizes and SHA-256. Written beside ``path`` and moved into
        place; an existing checkpoint at ``path`` is replaced."""
        state = self.state_dict()
        networks = state.pop("networks")
        checkpoint.write(path, self.kind, self.checkpoint_config(), state, tensors=networks)

    def restore_state(self, saved: checkpoint.Saved) -> None:
        state = dict(saved.state)
        state["networks"] = saved.tensors()
        try:
            self.load_state_dict(state)
        except (KeyError, RuntimeError, TypeError, ValueError) as err:
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise checkpoint.CheckpointError(
                f"{saved.path}: inconsistent state ({first})"
            ) from None

    @classmethod
    def load_legacy_dir(cls, path: str | Path) -> DDPG:
        """Restore an agent saved in format 2 or before (pickles: only for trusted files,
        ``agents.load(path, trusted=True)``)."""
        path = Path(path)
        with open(path / "config.pkl", "rb") as fh:
            config = pickle.load(fh)  # noqa: S301 (trusted by the caller)
        agent = cls(
            config["observation_space"],
            config["action_space"],
            seed=config["seed"],
            layout=config["layout"],
            **config["params"],
        )
        with open(path / "state.pkl", "rb") as fh:
            state = pickle.load(fh)  # noqa: S301 (trusted by the caller)
        state["networks"] = torch.load(path / "networks.pt", weights_only=True)
        agent.load_state_dict(state)
        return agent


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


def _check_layout(kind: str, layout: ObservationLayout, obs_shape: tuple[int, ...], n: int) -> None:
    c, h, w = obs_shape
    if len(layout.channels) != c or tuple(layout.shape) != (h, w):
        raise ValueError(
            f"{kind}: layout has {len(layout.channels)} channels on {tuple(layout.shape)}, "
            f"observation is {obs_shape}"
        )
    ij = np.asarray(layout.cell_ij)
    if ij.shape != (n, 2):
        raise ValueError(f"{kind}: layout.cell_ij has shape {ij.shape}, expected ({n}, 2)")
    if ij.min() < 0 or np.any(ij.max(axis=0) >= (h, w)):
        raise ValueError(f"{kind}: layout.cell_ij lies outside the {h} x {w} matrix")
    if len({(int(a), int(b)) for a, b in ij}) != n:
        raise ValueError(f"{kind}: layout.cell_ij repeats a cell")
