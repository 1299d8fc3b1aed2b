"""Actor and critic networks of DDPG and pi-DDPG (paper sections 4.3 and 6.3).

Both read an encoding of the last L observations (``agents.encoders``: the hex ConvLSTM for the
grid, an MLP for flat observations). The actor maps features to one value per action
dimension in [0, 1] (the paper's tanh output, as (tanh + 1) / 2); the caller maps [0, 1] onto
the action space's bounds. The critic joins the action AFTER its encoder, as an extra channel
per cell (or an extra input of the MLP's second layer, as in Lillicrap et al. 2015), so
``critic.encode(history)`` runs once per decision and ``critic.head(encoding, action)`` is the
cheap part; ``critic.action_head(encoding)`` is the same as a function of the action alone,
cheaper still, which the refiner calls K times. The grid heads run on the grid's cells
(``agents.encoders.GridCells``), as the encoder does.

Initialisation (paper section 6.3): He normal for the ReLU layers, Glorot normal for the actor's
tanh output layer, U(-0.03, 0.03) for the critic's output layer, zero biases. The ConvLSTM gates
are sigmoid/tanh, not ReLU, so their kernels get Glorot normal too. For hex kernels the fan-in
counts the 7 live taps, not 9, so the variance is the one the rule intends. All draws come from
the ``torch.Generator`` passed to ``init_parameters``.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces
from torch import nn

from agents.encoders import (
    HEX_TAPS,
    CellFeatureEncoder,
    GridCells,
    GridEncoder,
    HexConv2d,
    HexConvLSTMCell,
    MLPEncoder,
    linear,
)


def _mlp(sizes: Sequence[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for n_in, n_out in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [nn.Linear(n_in, n_out), nn.ReLU()]
    return nn.Sequential(*layers)


def _on_cells(layers: Sequence[nn.Module], x: torch.Tensor, cells: GridCells) -> torch.Tensor:
    """Run a grid head's layers (hex convolutions, 1x1 convolutions, ReLUs) on (C, n, B)."""
    for layer in layers:
        if isinstance(layer, HexConv2d):
            x = cells.conv(x, layer)
        elif isinstance(layer, nn.Conv2d):
            if not _per_position(layer):
                raise TypeError(f"a grid head takes hex and 1x1 convolutions, got {layer}")
            x = linear(layer.weight.flatten(1), x, layer.bias)
        else:
            x = layer(x)  # element-wise
    return x


class Actor(nn.Module):
    """mu(s, h^L): the deterministic policy, one output in [0, 1] per action dimension.

    Build it with ``Actor.for_grid`` or ``Actor.for_flat``. With ``encoder=None`` the actor
    has no encoder of its own and ``head`` takes the critic's encoding (shared encoder).
    """

    def __init__(self, encoder: nn.Module | None, body: nn.Module, output: nn.Module) -> None:
        super().__init__()
        self.encoder = encoder
        self.body = body
        self.output = output
        self.cells: GridCells | None = None
        self.cell_bias: nn.Parameter | None = None
        # False: tanh onto [0, 1] (the paper's); True: 0.5 pre + 0.5 clipped to [0, 1].
        self.linear_output = False

    @classmethod
    def for_grid(
        cls,
        encoder: GridEncoder | None,
        hidden_channels: int,
        cell_ij: np.ndarray,
        shape: tuple[int, int],
        cell_bias: bool = False,
    ) -> Actor:
        """Hex conv + ReLU on the encoding, then a 1x1 conv with tanh, read at each cell.

        ``cell_bias``: each cell's output gets a bias of its own (zero at the start) besides
        the 1x1 layer's, which all cells share: the hex layers are the same at every cell, so
        without it a cell's place in the city reaches the actor only through what the
        encoder makes of the grid's edge."""
        body = nn.Sequential(HexConv2d(hidden_channels, hidden_channels), nn.ReLU())
        actor = cls(encoder, body, nn.Conv2d(hidden_channels, 1, kernel_size=1))
        actor.cells = GridCells(cell_ij, shape)
        if cell_bias:
            actor.cell_bias = nn.Parameter(torch.zeros(len(cell_ij)))
        return actor

    @classmethod
    def for_flat(
        cls, encoder: MLPEncoder | None, hidden_sizes: Sequence[int], n_actions: int
    ) -> Actor:
        """The MLP layers after the encoder's first, then a linear layer with tanh."""
        sizes = list(hidden_sizes)
        return cls(encoder, _mlp(sizes), nn.Linear(sizes[-1], n_actions))

    def head(self, encoding: torch.Tensor) -> torch.Tensor:
        """Encoding -> (B, n_actions) in [0, 1]."""
        pre = self.pre_activation(encoding)
        if self.linear_output:
            return (0.5 * pre + 0.5).clamp(0.0, 1.0)
        # Section 6.3: tanh output layer, mapped from [-1, 1] onto the [0, 1] ratio.
        return 0.5 * (torch.tanh(pre) + 1.0)

    def unclipped(self, encoding: torch.Tensor) -> torch.Tensor:
        """A linear output's action before the clip to [0, 1]: 0.5 pre + 0.5, (B, n_actions),
        what inverted gradients train (``DDPG(actor_output="linear")``)."""
        return 0.5 * self.pre_activation(encoding) + 0.5

    def pre_activation(self, encoding: torch.Tensor) -> torch.Tensor:
        """The output layer's value (B, n_actions) before tanh, or before the clip."""
        if self.cells is None:
            return self.output(self.body(encoding))
        pre = _on_cells([*self.body, self.output], encoding, self.cells)[0].T
        return pre if self.cell_bias is None else pre + self.cell_bias

    def forward(self, history: torch.Tensor) -> torch.Tensor:
        return self.head(self.encode(history))

    def encode(self, history: torch.Tensor) -> torch.Tensor:
        """The actor's own encoding of a history."""
        if self.encoder is None:
            raise RuntimeError("this actor shares the critic's encoder: call head(encoding)")
        return self.encoder(history)

    def output_layers(self) -> Iterator[nn.Module]:
        yield self.output


class Critic(nn.Module):
    """Q(s, h^L, a): the action joins after the spatio-temporal encoder.

    Grid: the action (mapped to [-1, 1]) is one more channel of the encoding at each cell; a
    hex conv lets each cell's value see its neighbours' actions (matching spills over into
    adjacent cells); Q is the sum over the grid's cells of a per-cell value, since the reward
    is a sum of fares collected cell by cell. Flat: the action is concatenated to the
    encoder's output.
    """

    def __init__(self, encoder: nn.Module, body: nn.Module, output: nn.Module) -> None:
        super().__init__()
        self.encoder = encoder
        self.body = body
        self.output = output
        self.cells: GridCells | None = None
        self.cell_bias: nn.Parameter | None = None

    @classmethod
    def for_grid(
        cls,
        encoder: GridEncoder,
        hidden_channels: int,
        cell_ij: np.ndarray,
        shape: tuple[int, int],
        cell_bias: bool = False,
    ) -> Critic:
        """Hex conv on (encoding, action plane), a 1x1 ReLU layer, a 1x1 output per cell.

        ``cell_bias``: the first layer gets a bias per cell and channel (zero at the start),
        so each cell's value, and how it bends with the action through the ReLUs, can depend
        on where the cell lies (as ``Actor.for_grid``'s)."""
        body = nn.Sequential(
            HexConv2d(hidden_channels + 1, hidden_channels),
            nn.ReLU(),
            nn.Conv2d(hidden_channels, hidden_channels, kernel_size=1),
            nn.ReLU(),
        )
        critic = cls(encoder, body, nn.Conv2d(hidden_channels, 1, kernel_size=1))
        critic.cells = GridCells(cell_ij, shape)
        if cell_bias:
            critic.cell_bias = nn.Parameter(torch.zeros(hidden_channels, len(cell_ij), 1))
        return critic

    @classmethod
    def for_flat(cls, encoder: MLPEncoder, hidden_sizes: Sequence[int], n_actions: int) -> Critic:
        """The action enters at the second layer, as in Lillicrap et al. (2015)."""
        rest = list(hidden_sizes[1:]) or [hidden_sizes[0]]
        body = _mlp([hidden_sizes[0] + n_actions, *rest])
        return cls(encoder, body, nn.Linear(rest[-1], 1))

    def encode(self, history: torch.Tensor) -> torch.Tensor:
        """The action-independent part, computed once per decision."""
        return self.encoder(history)

    def head(self, encoding: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """(encoding, action (B, n_actions) in [0, 1]) -> Q (B,)."""
        return self.head_at(self.encoding_response(encoding), action)

    def encoding_response(self, encoding: torch.Tensor) -> torch.Tensor:
        """The head's first layer applied to the encoding alone, bias included.

        The first layer is linear in (encoding, action), so this part of ``head`` can be
        reused for several actions (``head_at``): the update evaluates the stored action and
        the actor's on the same encoding.
        """
        first = self.body[0]
        if self.cells is None:
            n_enc = encoding.shape[1]
            return F.linear(encoding, first.weight[:, :n_enc], first.bias)
        out = self.cells.conv(encoding, first, slice(0, len(encoding)))
        return out if self.cell_bias is None else out + self.cell_bias

    def head_at(self, response: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Q (B,) from ``encoding_response(encoding)`` and an action (B, n_actions) in [0, 1]."""
        if self.cells is None:
            first = self.body[0]
            centred = 2.0 * action - 1.0
            n_enc = first.in_features - centred.shape[1]
            joint = response + F.linear(centred, first.weight[:, n_enc:])
            return self.output(self.body[1:](joint))[:, 0]
        return self.cells_at(response, action).sum(dim=0)

    def cells_at(self, response: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The grid critic's per-cell values (n, B), whose sum over the cells is Q: what a
        per-cell critic trains on each cell's own reward (``DDPG(per_cell_credit=True)``)."""
        if self.cells is None:
            raise TypeError("per-cell values need a grid critic")
        first = self.body[0]
        centred = 2.0 * action - 1.0
        n_enc = first.in_channels - 1
        joint = response + self.cells.conv(centred.T[None], first, slice(n_enc, None), bias=False)
        return _on_cells([*self.body[1:], self.output], joint, self.cells)[0]

    def head_cells(self, encoding: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Per-cell values (n, B) of (encoding, action); ``head`` is their sum."""
        return self.cells_at(self.encoding_response(encoding), action)

    def forward(self, history: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.head(self.encode(history), action)

    def action_head(self, encoding: torch.Tensor) -> ActionHead:
        """``a -> head(encoding, a)`` for one fixed encoding, for the refiner's K calls.

        The weights are read now: do not update the critic while the result is in use.
        """
        return ActionHead(self, encoding)

    def output_layers(self) -> Iterator[nn.Module]:
        yield self.output


class ActionHead:
    """Q(s, h^L, a) of a critic as a function of the action alone, for one fixed encoding.

    ``q(action)`` gives Q (B,) for actions (B, n_actions) in [0, 1]; ``q.value_and_grad(action)``
    gives Q and dQ/da together, without autograd, which is what the refiner needs K times per
    decision and where autograd's bookkeeping cost more than the arithmetic.

    The head's first layer is linear in its input, so its response to the encoding is computed
    once, here, and its response to the action is one matrix product: for the grid, the layer
    applied to each cell's unit action plane; for the MLP, the action's columns of the weight.
    The rest of the head acts on each position alone (1x1 convolutions, or the MLP's layers),
    and Q sums the per-cell outputs, so only the cells' positions are kept, one position for the
    MLP: hidden values are (B * positions, width). Equal to ``Critic.head`` in value and gradient
    up to float rounding (``tests/test_networks.py``).
    """

    def __init__(self, critic: Critic, encoding: torch.Tensor) -> None:
        first = critic.body[0]
        with torch.no_grad():
            fixed = critic.encoding_response(encoding)
            if critic.cells is None:
                n_enc = encoding.shape[1]
                fixed = fixed[:, None, :]
                basis = first.weight[:, n_enc:].T[:, None, :]  # (n_actions, 1, width)
            else:
                fixed = fixed.permute(2, 1, 0)  # (B, n, width)
                kernel = first.masked_weight()[:, len(encoding)]
                basis = critic.cells.response(kernel)  # (n_actions, n, width)
            self.positions, self.width = fixed.shape[1], fixed.shape[2]
            # The action enters centred, as 2a - 1: fold the 2 and the -1 in once.
            basis = basis.reshape(len(basis), -1)
            self._fixed = fixed.reshape(len(fixed), -1) - basis.sum(dim=0)  # (B, pos * width)
            self._basis = 2.0 * basis  # (n_actions, pos * width)
        # The rest of the head: ReLU, then (per-position linear layer, ReLU) pairs, then the
        # output layer; each layer as (weight (out, in), bias).
        rest = list(critic.body[1:])
        linear = rest[1::2]
        if not (
            len(rest) % 2 == 1
            and all(isinstance(m, nn.ReLU) for m in rest[0::2])
            and all(_per_position(m) for m in [*linear, critic.output])
        ):
            raise TypeError("ActionHead expects a head of per-position linear layers and ReLUs")
        self._layers = [_as_matrix(m) for m in linear]
        out_weight, out_bias = _as_matrix(critic.output)
        # Q = sum over positions of (w . h + b): one product with w repeated per position.
        self._out_weight = out_weight[0]
        self._out_tiled = out_weight[0].repeat(self.positions)
        self._out_bias = out_bias[0] * self.positions

    def _forward(self, action: torch.Tensor, masks: list[torch.Tensor] | None) -> torch.Tensor:
        """Q (B,); the ReLUs' on/off masks are appended to ``masks`` if given."""
        h = torch.addmm(self._fixed, action, self._basis).view(-1, self.width).relu_()
        for weight, bias in self._layers:
            if masks is not None:
                masks.append(h > 0)
            h = torch.addmm(bias, h, weight.T).relu_()
        if masks is not None:
            masks.append(h > 0)
        return torch.addmv(self._out_bias, h.view(len(action), -1), self._out_tiled)

    def __call__(self, action: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self._forward(action, None)

    def value_and_grad(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(Q (B,), dQ/da (B, n_actions)), backpropagated by hand through the ReLUs."""
        with torch.no_grad():
            masks: list[torch.Tensor] = []
            value = self._forward(action, masks)
            grad = masks.pop() * self._out_weight  # dQ/dz of the last hidden layer
            for weight, _ in reversed(self._layers):
                grad = (grad @ weight).mul_(masks.pop())
            return value, grad.view(len(action), -1) @ self._basis.T


def build_actor_critic(
    params: dict[str, Any],
    observation_space: spaces.Box,
    layout: Any | None,
    n_actions: int,
) -> tuple[Actor, Critic]:
    """A learner's actor and critic, uninitialised (``init_parameters``).

    Args:
        params: the learner's parameters (``agents.ddpg.DDPGParams``, as a dict).
        observation_space: the flat observation's space (for the MLP encoders).
        layout: the grid layout (an ``agents.base.ObservationLayout``) for the hex ConvLSTM
            networks, or None for the MLP ones.
        n_actions: the action's size.
    """
    p = params
    if layout is not None:
        hidden = p["hidden_channels"]

        def encoder() -> nn.Module:
            if p.get("encoder", "convlstm") == "cell_features":
                return CellFeatureEncoder(layout.channels, layout.cell_ij, layout.shape, hidden)
            return GridEncoder(len(layout.channels), layout.cell_ij, layout.shape, hidden)

        bias = p["cell_bias"]
        critic = Critic.for_grid(encoder(), hidden, layout.cell_ij, layout.shape, cell_bias=bias)
        own = None if p["shared_encoder"] else encoder()
        actor = Actor.for_grid(own, hidden, layout.cell_ij, layout.shape, cell_bias=bias)
    else:
        sizes = p["hidden_sizes"]

        def encoder() -> nn.Module:
            return MLPEncoder(int(np.prod(observation_space.shape)), p["history_length"], sizes[0])

        critic = Critic.for_flat(encoder(), sizes, n_actions)
        own = None if p["shared_encoder"] else encoder()
        actor = Actor.for_flat(own, sizes, n_actions)
    actor.linear_output = p["actor_output"] == "linear"
    return actor, critic


def _per_position(module: nn.Module) -> bool:
    """A layer that maps each position's features on their own: Linear or a 1x1 convolution."""
    if isinstance(module, nn.Linear):
        return True
    return isinstance(module, nn.Conv2d) and module.kernel_size == (1, 1) and module.groups == 1


def _as_matrix(module: nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
    """(weight (out, in), bias (out,)) of a per-position layer, detached."""
    weight = module.weight.detach().reshape(module.weight.shape[0], -1)
    bias = module.bias.detach() if module.bias is not None else weight.new_zeros(len(weight))
    return weight, bias


def _fan_in(module: nn.Module) -> int:
    if isinstance(module, HexConv2d):
        return module.fan_in
    if isinstance(module, nn.Conv2d):
        return module.in_channels * module.kernel_size[0] * module.kernel_size[1]
    assert isinstance(module, nn.Linear)
    return module.in_features


def _fan_out(module: nn.Module) -> int:
    if isinstance(module, HexConv2d):
        return module.out_channels * HEX_TAPS
    if isinstance(module, nn.Conv2d):
        return module.out_channels * module.kernel_size[0] * module.kernel_size[1]
    assert isinstance(module, nn.Linear)
    return module.out_features


@torch.no_grad()
def init_parameters(network: Actor | Critic, generator: torch.Generator) -> None:
    """Section 6.3 initialisation of every layer of ``network`` (see the module docstring).

    Layers are visited in ``named_modules`` order, so the draws, and hence the weights, depend
    only on the generator's state.
    """
    outputs = {id(m) for m in network.output_layers()}
    gate_convs = {
        id(m)
        for cell in network.modules()
        if isinstance(cell, HexConvLSTMCell)
        for m in (cell.input_conv, cell.state_conv)
    }
    for _, module in network.named_modules():
        if not isinstance(module, nn.Linear | nn.Conv2d):
            continue
        if id(module) in outputs and isinstance(network, Critic):
            module.weight.uniform_(-0.03, 0.03, generator=generator)
        elif id(module) in outputs or id(module) in gate_convs:
            std = math.sqrt(2.0 / (_fan_in(module) + _fan_out(module)))  # Glorot normal
            module.weight.normal_(0.0, std, generator=generator)
        else:
            std = math.sqrt(2.0 / _fan_in(module))  # He normal (ReLU)
            module.weight.normal_(0.0, std, generator=generator)
        if isinstance(module, HexConv2d):
            module.weight.mul_(module.hex_mask)  # masked taps never matter; keep them zero
        if module.bias is not None:
            module.bias.zero_()
