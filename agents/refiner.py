"""The refiner of pi-DDPG (paper section 5, Algorithm 2): critic-guided action refinement.

Per decision an affine layer a' = clip(w * a + b, 0, 1) is put between the actor's action a and
a frozen critic, starting from the identity (w = 1, b = 0), and K plain gradient-descent steps
of size eta are taken on L = -Q(s, h, a'). Following the paper's update equations, the gradient
with respect to w_i and b_i is zero wherever the pre-clip value w_i a_i + b_i is not strictly
inside (0, 1), so a dimension that reaches a bound stops moving (``bound="freeze"``).

That freeze is biased near a bound: with the best constant ratio at 1, an upward step is
capped at 1 - a while a downward one runs all K steps, so a critic's noisy slopes move actions
near 1 down on average. ``bound="project"`` is projected gradient ascent instead: every
dimension takes its step and the pre-clip value is put back into [0, 1] (by moving b), so a
dimension at a bound stays there while its slope points outward and moves back as soon as it
points inward.

``refine`` only needs a callable ``q(action) -> Q``, differentiated by autograd. pi-DDPG passes
``critic.action_head(encoding)``, the critic's head for an encoding computed once (and the
head's first layer's response to it too), whose ``value_and_grad`` gives Q and dQ/da in one
hand-written pass: a step then costs a few small matrix products, and no gradient reaches the
critic's parameters.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

import torch


class Refinement(NamedTuple):
    """What one call of ``refine`` returns.

    Attributes:
        action: the refined action a' (same shape as the input), detached.
        q_before: Q of the actor's action (w = 1, b = 0).
        q_after: Q of the refined action.
        w: the final scale of the optimisation layer.
        b: the final shift.
    """

    action: torch.Tensor
    q_before: torch.Tensor
    q_after: torch.Tensor
    w: torch.Tensor
    b: torch.Tensor


class ValueAndGrad(Protocol):
    """A Q function of the action that also gives its gradient in one pass."""

    def __call__(self, action: torch.Tensor) -> torch.Tensor: ...

    def value_and_grad(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...


def _autograd_value_and_grad(
    q: Callable[[torch.Tensor], torch.Tensor],
) -> Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]:
    def value_and_grad(action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        action = action.detach().requires_grad_(True)
        value = q(action)
        (grad,) = torch.autograd.grad(value.sum(), action)
        return value.detach(), grad

    return value_and_grad


BOUNDS = ("freeze", "project")


def refine_steps(episode: int, max_steps: int) -> int:
    """K_refine = min(ep, K_max) for the 1-based training episode ``episode`` (section 5.2)."""
    if episode < 0 or max_steps < 0:
        raise ValueError(f"episode and max_steps must be >= 0, got {episode}, {max_steps}")
    return min(episode, max_steps)


def refine(
    q: Callable[[torch.Tensor], torch.Tensor] | ValueAndGrad,
    action: torch.Tensor,
    steps: int,
    lr: float,
    bound: str = "freeze",
) -> Refinement:
    """Algorithm 2: K gradient steps on the optimisation layer (w, b) against a frozen critic.

    Args:
        q: maps an action (shape of ``action``) to Q values; summed if not a scalar, so a
            batch of independent decisions refines each one on its own Q. If it has a
            ``value_and_grad`` method (``ValueAndGrad``), that gives dQ/da; else autograd does.
        action: the actor's action a in [0, 1], e.g. (n_cells,) or (B, n_cells).
        steps: K, the number of gradient steps (>= 0).
        lr: eta, the step size.
        bound: "freeze" (the paper's: a dimension outside (0, 1) stops) or "project"
            (module docstring).

    Returns:
        The refined action and Q before and after (``Refinement``).
    """
    if steps < 0:
        raise ValueError(f"refine steps must be >= 0, got {steps}")
    if bound not in BOUNDS:
        raise ValueError(f"refine bound must be one of {', '.join(BOUNDS)}, got {bound!r}")
    project = bound == "project"
    value_and_grad = getattr(q, "value_and_grad", None) or _autograd_value_and_grad(q)
    base = action.detach()
    # Algorithm 2, line 1: the layer starts as the identity.
    w = torch.ones_like(base)
    b = torch.zeros_like(base)
    q_before = None
    for _ in range(steps):
        pre = torch.addcmul(b, w, base)  # w * a + b
        value, dq = value_and_grad(pre.clamp(0.0, 1.0))  # at the refined action
        if q_before is None:
            q_before = value
        # Paper: da'/dw = a, da'/db = 1 only strictly inside (0, 1); zero where clipped.
        # Gradient descent on L = -Q: w <- w + eta dQ/da' da'/dw, b <- b + eta dQ/da' da'/db.
        step = lr * dq
        if not project:
            step.mul_((pre > 0.0) & (pre < 1.0))
        w = torch.addcmul(w, step, base)  # (not addcmul_: vmap has no batching rule for it)
        b.add_(step)
        if project:  # back into [0, 1]: b absorbs the overshoot
            pre = torch.addcmul(b, w, base)
            b.sub_(pre - pre.clamp(0.0, 1.0))
    final = torch.addcmul(b, w, base).clamp(0.0, 1.0)
    with torch.no_grad():
        q_after = q(final).detach()
    if q_before is None:
        q_before = q_after
    return Refinement(final, q_before, q_after, w, b)


def grid_search(
    q_many: Callable[[torch.Tensor], torch.Tensor],
    action: torch.Tensor,
    grid: torch.Tensor,
    sweeps: int,
) -> Refinement:
    """The critic's own argmax, searched cell by cell over ``grid`` (``refiner: grid``).

    Each sweep tries, for every cell c and every ratio g of ``grid``, the current action with
    cell c set to g (the other cells held), moves every cell to its best ratio at once, and
    keeps the move only if Q of the whole new action is higher than the current one's. The
    result's Q is therefore never below the actor's. Fixed sweeps and no branching on values,
    so ``agents.population`` can run it under ``torch.func.vmap``.

    Args:
        q_many: actions (B, M, n) -> Q (B, M), M candidate actions per decision.
        action: the actor's actions (B, n) in [0, 1].
        grid: (G,) ratios in [0, 1].
        sweeps: rounds of the search (>= 0).

    Returns:
        A ``Refinement`` whose ``w`` and ``b`` are the identity layer (no affine layer here).
    """
    if sweeps < 0:
        raise ValueError(f"grid search sweeps must be >= 0, got {sweeps}")
    base = action.detach()
    B, n = base.shape
    G = grid.numel()
    own = torch.eye(n, dtype=torch.bool)[:, None, :]  # (n, 1, n): candidate (c, g) moves c
    q_before = q_many(base[:, None, :])[:, 0]
    current, q_now = base, q_before
    for _ in range(sweeps):
        tries = torch.where(own, grid[None, :, None], current[:, None, None, :])  # (B, n, G, n)
        q = q_many(tries.reshape(B, n * G, n)).reshape(B, n, G)
        moved = grid[q.argmax(dim=2)]  # (B, n)
        q_moved = q_many(moved[:, None, :])[:, 0]
        better = q_moved > q_now
        current = torch.where(better[:, None], moved, current)
        q_now = torch.where(better, q_moved, q_now)
    return Refinement(current, q_before, q_now, torch.ones_like(base), torch.zeros_like(base))


def critic_argmax(
    critic: Any, encoding: torch.Tensor, action: torch.Tensor, points: int, sweeps: int
) -> Refinement:
    """``grid_search`` on a critic (``agents.networks.Critic``) for the decisions of
    ``encoding``, from ``action`` (B, n), over ``points`` ratios from 0 to 1: the head's
    response to the encoding is computed once and repeated for every candidate action."""
    response = critic.encoding_response(encoding)
    grid = torch.linspace(0.0, 1.0, points, dtype=action.dtype)
    batch_last = critic.cells is not None  # grid responses are (channels, cells, B)

    def q_many(actions: torch.Tensor) -> torch.Tensor:
        B, M, n = actions.shape
        many = response.repeat_interleave(M, dim=-1 if batch_last else 0)
        return critic.head_at(many, actions.reshape(B * M, n)).reshape(B, M)

    return grid_search(q_many, action, grid, sweeps)
