"""The base of the learners: what to save and load, declared, and one update in pieces.

A learner says WHAT its state is (``Learner.STATE``, a ``StateDeclaration``, after
Stable-Baselines3's ``_get_torch_save_params``); this class does the saving and loading:

* ``torch``: networks and optimisers (saved by ``state_dict``) and ``torch.Generator``s (by
  ``get_state``), written to ``networks.pt`` under the names declared;
* ``parts``: objects with their own ``state_dict`` / ``load_state_dict`` of numpy arrays and
  plain values (the replay buffer, the frame ring, the exploration noise with their
  generators), each under its name in ``agent.json`` and ``arrays.npz``;
* ``plain``: attributes saved as values (copies) under ``progress``: counters, the running
  day's history (an array, restored in place) and the episode's statistics.

The checkpoint format is ``agents.checkpoint``'s (format 3); the state keeps the declared order,
so the files' bytes follow from the declaration. Older pickle checkpoints are read by
``agents.legacy``.

One learner step in pieces (the public protocol ``agents.population`` drives for P learners at
once, and that ``act`` and ``observe`` compose for one):

* acting: ``push_history(obs)`` -> the history; ``decision(history)`` -> the normalised
  action and its Q values (tensor arithmetic only, so it runs under ``torch.func.vmap``);
  ``record_decision(q_values)`` for a training decision's statistics; ``executed(action,
  explore)`` -> the action as played (noise added if exploring, in the space's units);
* learning: ``store(transition...)`` -> whether an update is due; ``sample_batch()`` ->
  (replay slots, minibatch tensors); ``losses(batch)`` -> (critic loss, actor loss, TD errors)
  (tensor arithmetic only, as ``decision``); then gradients and optimiser steps on the
  ``TRAINED`` networks, ``soft_update()`` of the ``TARGETS``, and ``after_update(slots,
  critic_loss, actor_loss, td)`` for priorities, counters and statistics.

The order of those calls, and so of every random draw, is the one ``act`` and ``update``
follow; a batched driver must keep it to compute what the learners would alone.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from agents import checkpoint
from agents.base import Agent


@dataclass(frozen=True)
class StateDeclaration:
    """What a learner's state is, as checkpoint names mapped to attribute names, in order.

    Attributes:
        version: the state's version, saved as ``version``.
        reads: the versions ``load_state_dict`` accepts (``Learner.upgrade_state`` turns an
            older one into the current).
        torch: networks, optimisers and ``torch.Generator``s: ``networks.pt``.
        parts: objects with ``state_dict`` / ``load_state_dict`` (numpy side), each saved
            under its own name.
        plain: attributes saved as values under ``progress``.
    """

    version: int
    reads: tuple[int, ...]
    torch: dict[str, str] = field(default_factory=dict)
    parts: dict[str, str] = field(default_factory=dict)
    plain: dict[str, str] = field(default_factory=dict)


class Learner(Agent):
    """An actor-critic learner with target networks (DDPG and its kin): its state saved and
    loaded as ``STATE`` declares, its step in the pieces the module docstring lists (``act``,
    ``observe`` and ``update`` here compose them; a subclass implements the pieces)."""

    learns = True
    STATE: ClassVar[StateDeclaration]
    # The networks the update trains, each with its optimiser: the critic (trained on the
    # first loss of ``losses``), then the actor (the second); the optimisers step in this order.
    TRAINED: ClassVar[tuple[tuple[str, str], ...]] = ()
    # (online, target) network pairs that ``soft_update`` moves by ``params["tau"]``.
    TARGETS: ClassVar[tuple[tuple[str, str], ...]] = ()

    # --- acting and learning, composed of the pieces ---------------------------------------

    def act(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        history = self.push_history(obs)
        with torch.no_grad():
            decision = self.decision(torch.from_numpy(history[None]))
        # Training statistics come from training decisions only (explore=True), so a greedy
        # evaluation between episodes does not mix into them.
        if explore:
            self.record_decision(
                {name: float(q[0]) for name, q in decision.items() if name != "action"}
            )
        return self.executed(decision["action"][0].numpy(), explore)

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
        """Store the transition and, once the replay holds enough, run one update."""
        if self.store(obs, action, reward, next_obs, terminated, truncated, reward_by_cell):
            return self.update()
        return {}

    def update(self) -> dict[str, float]:
        """One update on a sampled minibatch: each ``TRAINED`` network's gradient of its loss
        is taken at the parameters as they are before any optimiser steps (as OpenAI
        Baselines' DDPG does), then the optimisers step in order, the targets follow
        (``soft_update``) and ``after_update`` books the result."""
        indices, batch = self.sample_batch()
        critic_loss, actor_loss, td = self.losses(batch)
        for (net, _), loss in zip(self.TRAINED, (critic_loss, actor_loss), strict=True):
            params = list(getattr(self, net).parameters())
            # allow_unused: with history_length 1 the ConvLSTM's state-to-state convolution
            # never runs (the first step's state is zero), so its weight gets no gradient
            # (None: Adam leaves it alone).
            grads = torch.autograd.grad(loss, params, allow_unused=True)
            for param, grad in zip(params, grads, strict=True):
                param.grad = grad
        for _, optimizer in self.TRAINED:
            getattr(self, optimizer).step()
        self.soft_update()
        return self.after_update(indices, critic_loss.item(), actor_loss.item(), td.numpy())

    @torch.no_grad()
    def soft_update(self) -> None:
        """theta' <- tau theta + (1 - tau) theta' for every ``TARGETS`` pair."""
        tau = self.params["tau"]
        for online, target in self.TARGETS:
            pairs = zip(
                getattr(self, target).parameters(), getattr(self, online).parameters(), strict=True
            )
            for p_target, p_online in pairs:
                p_target.lerp_(p_online, tau)

    # The pieces, implemented by each learner (documented there and in the module docstring).

    def push_history(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def decision(self, history: torch.Tensor) -> dict[str, torch.Tensor]:
        raise NotImplementedError

    def record_decision(self, q_values: dict[str, float]) -> None:
        raise NotImplementedError

    def executed(self, action: np.ndarray, explore: bool) -> np.ndarray:
        raise NotImplementedError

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
        raise NotImplementedError

    def sample_batch(self) -> tuple[np.ndarray, dict[str, torch.Tensor]]:
        raise NotImplementedError

    def losses(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        raise NotImplementedError

    def after_update(
        self, indices: np.ndarray, critic_loss: float, actor_loss: float, td: np.ndarray
    ) -> dict[str, float]:
        raise NotImplementedError

    # --- save and restore -----------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything that changes while the agent acts and learns (not its configuration),
        as ``STATE`` declares it: ``version``, ``networks`` (the torch state), each part,
        ``progress`` (the plain attributes, copied)."""
        spec = self.STATE
        state: dict[str, Any] = {"version": spec.version, "networks": self._torch_state()}
        for name, attr in spec.parts.items():
            state[name] = getattr(self, attr).state_dict()
        state["progress"] = {
            name: _copied(getattr(self, attr)) for name, attr in spec.plain.items()
        }
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Take a ``state_dict`` (of any version in ``STATE.reads``)."""
        spec = self.STATE
        version = state.get("version")
        if version not in spec.reads:
            raise ValueError(f"{self.kind}: unsupported checkpoint version {version}")
        state = self.upgrade_state(state, version)
        nets = state["networks"]
        for name, attr in spec.torch.items():
            target = getattr(self, attr)
            if isinstance(target, torch.Generator):
                target.set_state(nets[name])
            else:
                target.load_state_dict(nets[name])
        for name, attr in spec.parts.items():
            getattr(self, attr).load_state_dict(state[name])
        progress = state["progress"]
        for name, attr in spec.plain.items():
            current = getattr(self, attr)
            if isinstance(current, np.ndarray):
                current[...] = progress[name]  # in place: keeps the dtype, checks the shape
            else:
                setattr(self, attr, copy.deepcopy(progress[name]))

    def upgrade_state(self, state: dict[str, Any], version: int) -> dict[str, Any]:
        """A state of an older ``version`` (in ``STATE.reads``) as the current one reads it."""
        return state

    def save(self, path: str | Path) -> None:
        """Write a checkpoint folder for ``agents.load`` (``agents.checkpoint``, format 3):
        ``networks.pt`` holds the ``torch`` state; ``agent.json`` and ``arrays.npz`` the parts
        and the plain state; ``manifest.json`` their sizes and SHA-256. Written beside
        ``path`` and moved into place; an existing checkpoint at ``path`` is replaced."""
        state = self.state_dict()
        networks = state.pop("networks")
        checkpoint.write(path, self.kind, self.checkpoint_config(), state, tensors=networks)

    def checkpoint_state(self) -> dict[str, Any]:
        state = self.state_dict()
        del state["networks"]
        return state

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

    def _torch_state(self) -> dict[str, Any]:
        out = {}
        for name, attr in self.STATE.torch.items():
            value = getattr(self, attr)
            out[name] = (
                value.get_state() if isinstance(value, torch.Generator) else value.state_dict()
            )
        return out


def _copied(value: Any) -> Any:
    return value.copy() if isinstance(value, np.ndarray) else copy.deepcopy(value)
