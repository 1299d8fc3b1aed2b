"""A population: P independent learners of one kind and shape, run as one batched computation.

Each member is an ordinary ``DDPG`` or ``PiDDPG`` with its own seed, networks, optimiser
state, replay buffer, frame ring, exploration noise and refiner steps. The population stacks
the members' network parameters along a leading axis and runs each member's own code
(``decision`` when it acts, ``losses`` when it learns) under ``torch.func.vmap`` with
``torch.func.functional_call``, so one call does the arithmetic of all P members. What is not
arithmetic on the networks stays with the members, through the rest of the public pieces of
one learner step (``agents.learner``): ``push_history``, ``record_decision`` and ``executed``
around a decision; ``store``, ``sample_batch`` and ``after_update`` around an update.

One Adam over the stacked parameters is P independent Adams: it is element-wise, and the loss
it follows is the sum of the members' losses, whose gradient with respect to member k's
slice is member k's own gradient (no clipping or normalisation across members). So member k
computes what a solo learner with seed k computes, up to float rounding (batched matrix
products sum in another order); ``tests/test_population.py`` checks it over the first updates.

The members' own networks and optimisers are not updated as the population learns:
``sync_members`` copies the stacked parameters and optimiser state back into them, which the
runner does before it saves a checkpoint (each member saves itself, as a solo learner would).
A population built from members loaded from checkpoints continues them exactly.

Usage::

    members = [agents.make("pi_ddpg", obs_space, act_space, seed=k, layout=layout) for k in ...]
    population = Population(members)
    actions = population.act([obs_0, obs_1, ...], explore=True)
    stats = population.observe([transition_0, transition_1, ...])  # dicts of observe's kwargs
    population.sync_members()
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.func import functional_call, vmap

from agents.ddpg import DDPG


class _Networks(nn.Module):
    """The four networks of a template member, as one module whose parameters the
    population swaps for a member's slice (``functional_call``); ``forward`` runs one of the
    member's methods on them."""

    NAMES = ("actor", "critic", "actor_target", "critic_target")

    def __init__(self, template: DDPG) -> None:
        super().__init__()
        for name in self.NAMES:
            self.add_module(name, getattr(template, name))
        self._template = [template]  # a list: not a submodule, not a parameter

    def forward(self, method: str, *args: Any) -> Any:
        return getattr(self._template[0], method)(*args)


class Population:
    """P learners of the same kind, parameters and spaces, acting and learning in one batch.

    Args:
        members: the learners (fresh or loaded), all of one class with equal parameters,
            spaces and layout, and at the same point of training (episode and update counts).

    Raises:
        ValueError: no members, or members that differ in kind, shape or progress.
    """

    def __init__(self, members: Sequence[DDPG]) -> None:
        members = list(members)
        if not members:
            raise ValueError("a population needs at least one member")
        first = members[0]
        if not isinstance(first, DDPG):
            raise ValueError(f"a population holds learners, got a {type(first).__name__}")
        for k, member in enumerate(members[1:], start=1):
            why = _difference(first, member)
            if why:
                raise ValueError(f"population member {k} differs from member 0: {why}")
        self.members = members
        self.kind = first.kind
        self._template = first
        self._nets = _Networks(first)
        self._stack()

    def __len__(self) -> int:
        return len(self.members)

    # --- stacking -------------------------------------------------------------------------

    def _stack(self) -> None:
        """Stack the members' parameters and optimiser states (as they are now)."""
        names = [name for name, _ in self._nets.named_parameters()]
        nets = [_Networks(m) for m in self.members]
        per_member = [dict(n.named_parameters()) for n in nets]
        self.params: dict[str, torch.Tensor] = {}
        for name in names:
            stacked = torch.stack([p[name].detach() for p in per_member]).contiguous()
            online = name.split(".")[0] in ("actor", "critic")
            self.params[name] = stacked.requires_grad_(online)
        p = self._template.params
        self._groups: dict[str, list[str]] = {
            net: [n for n in names if n.startswith(f"{net}.")] for net in ("actor", "critic")
        }
        self.optimizers = {
            net: torch.optim.Adam(
                [self.params[n] for n in self._groups[net]], lr=p[f"{net}_lr"], fused=True
            )
            for net in ("actor", "critic")
        }
        for net, optimizer in self.optimizers.items():
            own = [getattr(m, f"{net}_optimizer") for m in self.members]
            for name in self._groups[net]:
                states = [o.state.get(pm[name]) for o, pm in zip(own, per_member, strict=True)]
                if all(s is None or not s for s in states):
                    continue  # never stepped (no gradient yet): Adam creates it on first use
                if any(not s for s in states) or len({float(s["step"]) for s in states}) > 1:
                    raise ValueError(f"population members' optimiser steps differ at {name}")
                optimizer.state[self.params[name]] = {
                    "step": states[0]["step"].clone(),
                    "exp_avg": torch.stack([s["exp_avg"] for s in states]).contiguous(),
                    "exp_avg_sq": torch.stack([s["exp_avg_sq"] for s in states]).contiguous(),
                }

    @torch.no_grad()
    def sync_members(self) -> None:
        """Copy the stacked parameters and optimiser states into the members' own networks and
        optimisers, so each member acts, saves and evaluates as the population trained it."""
        for k, member in enumerate(self.members):
            own = dict(_Networks(member).named_parameters())
            for name, stacked in self.params.items():
                own[name].copy_(stacked[k])
            for net, optimizer in self.optimizers.items():
                target = getattr(member, f"{net}_optimizer")
                for name in self._groups[net]:
                    state = optimizer.state.get(self.params[name])
                    if not state:
                        continue
                    target.state[own[name]] = {
                        "step": state["step"].clone(),
                        "exp_avg": state["exp_avg"][k].clone(),
                        "exp_avg_sq": state["exp_avg_sq"][k].clone(),
                    }

    def _call(self, method: str, *args: Any) -> Any:
        """``member.<method>(*args)`` for every member at once: ``args`` carry a leading
        member axis, and so does the result."""

        def one(params: dict[str, torch.Tensor], *member_args: Any) -> Any:
            return functional_call(self._nets, params, (method, *member_args))

        return vmap(one, randomness="error")(self.params, *args)

    # --- acting ---------------------------------------------------------------------------

    def begin_episode(self) -> None:
        for member in self.members:
            member.begin_episode()

    def end_episode(self) -> list[dict[str, float]]:
        return [member.end_episode() for member in self.members]

    def act(self, observations: Sequence[np.ndarray], explore: bool = False) -> list[np.ndarray]:
        """Every member's ``act`` on its own observation, in one batched decision."""
        self._check_count(observations, "observations")
        histories = [m.push_history(o) for m, o in zip(self.members, observations, strict=True)]
        history = torch.from_numpy(np.stack(histories))[:, None]  # (P, 1, L, ...)
        with torch.no_grad():
            decision = self._call("decision", history)
        actions = decision.pop("action")[:, 0].numpy()
        q_values = {name: q[:, 0].tolist() for name, q in decision.items()}
        out = []
        for k, member in enumerate(self.members):
            if explore:
                member.record_decision({name: q[k] for name, q in q_values.items()})
            out.append(member.executed(actions[k], explore))
        return out

    # --- learning -------------------------------------------------------------------------

    def observe(self, transitions: Sequence[dict[str, Any]]) -> list[dict[str, float]]:
        """Every member's ``observe`` (keyword arguments per member), with one batched update.

        Members store their transitions in lockstep, so they are ready to update together."""
        self._check_count(transitions, "transitions")
        ready = []
        for member, t in zip(self.members, transitions, strict=True):
            ready.append(
                member.store(
                    t["obs"],
                    t["action"],
                    t["reward"],
                    t["next_obs"],
                    t["terminated"],
                    t["truncated"],
                    t.get("reward_by_cell"),
                )
            )
        if not any(ready):
            return [{} for _ in self.members]
        if not all(ready):
            raise RuntimeError("population members' replay buffers fell out of step")
        return self._update()

    def _update(self) -> list[dict[str, float]]:
        """One update of every member (``Learner.update``), batched."""
        sampled = [member.sample_batch() for member in self.members]
        batch = {key: torch.stack([b[key] for _, b in sampled]) for key in sampled[0][1]}
        critic_loss, actor_loss, td = self._call("losses", batch)
        for net, loss in (("critic", critic_loss), ("actor", actor_loss)):
            leaves = [self.params[n] for n in self._groups[net]]
            # Summed over members: each member's slice gets its own loss's gradient. (As in
            # Learner.update: both gradients at the parameters as they are before either step;
            # allow_unused for a history of one frame.)
            grads = torch.autograd.grad(loss.sum(), leaves, allow_unused=True, retain_graph=True)
            for leaf, grad in zip(leaves, grads, strict=True):
                leaf.grad = grad
        self.optimizers["critic"].step()
        self.optimizers["actor"].step()
        self._soft_update()
        critic_loss, actor_loss, td = critic_loss.tolist(), actor_loss.tolist(), td.numpy()
        return [
            member.after_update(indices, critic_loss[k], actor_loss[k], td[k])
            for k, (member, (indices, _)) in enumerate(zip(self.members, sampled, strict=True))
        ]

    @torch.no_grad()
    def _soft_update(self) -> None:
        tau = self._template.params["tau"]
        for name, target in self.params.items():
            net, _, rest = name.partition(".")
            if net.endswith("_target"):
                target.lerp_(self.params[f"{net.removesuffix('_target')}.{rest}"], tau)

    def _check_count(self, items: Sequence[Any], what: str) -> None:
        if len(items) != len(self.members):
            raise ValueError(f"{len(items)} {what} for a population of {len(self.members)}")


def _difference(a: DDPG, b: DDPG) -> str | None:
    """Why learners ``a`` and ``b`` cannot share a population, or None."""
    if type(a) is not type(b):
        return f"kind {b.kind!r}, not {a.kind!r}"
    if a.params != b.params:
        keys = [k for k in a.params if a.params[k] != b.params.get(k)]
        return f"parameters differ at {', '.join(keys)}"
    if a.observation_space != b.observation_space or a.action_space != b.action_space:
        return "observation or action spaces differ"
    if (a.layout is None) != (b.layout is None) or (
        a.layout is not None
        and (
            list(a.layout.channels) != list(b.layout.channels)
            or not np.array_equal(a.layout.cell_ij, b.layout.cell_ij)
        )
    ):
        return "grid layouts differ"
    if (a.episode, a.updates) != (b.episode, b.updates):
        return f"at episode {b.episode}, update {b.updates}, not {a.episode}, {a.updates}"
    return None
