"""Actor and critic networks of DDPG and pi-DDPG (paper sections 4.3 and 6.3).

Two encoders turn an agent's recent observations into features:

* ``GridEncoder`` for grid observations (C, H, W): a ConvLSTM (Shi et al. 2015) whose 3x3
  kernels are restricted to the taps of ``HEX_KERNEL_MASK``, so one step moves information only
  between a cell and its six H3 neighbours. It reads the last L observations of the day
  (B, L, C, H, W) and returns the last hidden state per cell, (hidden, n_cells, B), in the
  layout's cell order (the action order).
* ``MLPEncoder`` for flat observations (anything that is not a grid with a layout): one ReLU
  layer on the flattened (B, L, D) history.

The actor maps features to one value per action dimension in [0, 1] (the paper's tanh output,
as (tanh + 1) / 2); the caller maps [0, 1] onto the action space's bounds. The critic joins the
action AFTER its encoder, as an extra channel per cell (or an extra input of the MLP's second
layer, as in Lillicrap et al. 2015), so ``critic.encode(history)`` runs once per decision and
``critic.head(encoding, action)`` is the cheap part; ``critic.action_head(encoding)`` is the
same as a function of the action alone, cheaper still, which the refiner calls K times.

Grid networks work on the grid's cells, not on the (H, W) matrix that holds them. Per-cell
tensors are (channels, n_cells, B), batch last; a history's are (channels, n_cells, L, B).
A hex layer gathers, for every cell, the inputs of its 7 live taps (the cell and its six
neighbours, zero where a neighbour is missing), copying contiguous runs of B values, into a
(channels * 7, n_cells * B) matrix, and multiplies it by the kernel's live taps: one matrix
product for the whole batch (``_GridCells.conv``), whose output rows hold the LSTM's gates
as contiguous slices. That is the same function as a masked 3x3 convolution with padding 1
on planes that are zero off the grid (``HexConv2d.forward``, the reference the tests compare
with), at 37 of 49 positions and 7 of 9 taps on the default grid: 0.59 of the arithmetic, in
large matrix products instead of small-plane convolution kernels.

Observation scaling (``ObservationScaler``: fixed and deterministic, rebuilt from the layout or
the observation space that the checkpoint stores; the agent applies it once per observation):

* grid: channels holding counts (every channel except ``last_action``, ``time_sin``,
  ``time_cos`` and ``mask``) become log1p(x), which maps the default market's 0-140 orders
  or 0-30 drivers per cell onto 0-5 and keeps one driver distinguishable from none (computed as
  sign(x) log1p(|x|), so a stray negative value gives no NaN); the other channels are already
  in [-1, 1] and pass unchanged.
* flat: each dimension with finite Box bounds is mapped affinely onto [-1, 1]; a dimension with
  an infinite bound gets sign(x) * log1p(|x|).

Initialisation (paper section 6.3): He normal for the ReLU layers, Glorot normal for the actor's
tanh output layer, U(-0.03, 0.03) for the critic's output layer, zero biases. The ConvLSTM gates
are sigmoid/tanh, not ReLU, so their kernels get Glorot normal too. For hex kernels the fan-in
counts the 7 live taps, not 9, so the variance is the one the rule intends. All draws come from
the ``torch.Generator`` passed to ``init_parameters``.

The ConvLSTM omits the peephole terms of Shi et al. (W_c o C in the gates): Greff et al. (2017,
"LSTM: a search space odyssey") found they make no measurable difference, and they cost three
element-wise products per step in the training hot path.

Length (about 700 lines): the one family of networks the learners build, encoders, heads, the
scaler and the per-cell critic, kept together because the actor, the critic and the refiner
must agree on shapes and on the order of the cells.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from marketsim.core.grid import HEX_KERNEL_MASK

# Channels of the market observation that are not counts (already in [-1, 1] or {0, 1}).
UNSCALED_CHANNELS = frozenset({"last_action", "time_sin", "time_cos", "mask"})

_HEX_TAPS = int(HEX_KERNEL_MASK.sum())
# The live taps of a 3x3 kernel in row-major order (flat index 0-8): the cell and its six
# neighbours. The set is symmetric (tap t's offset is minus tap 8 - t's), as adjacency is.
LIVE_TAPS = np.flatnonzero(HEX_KERNEL_MASK.ravel())


class HexConv2d(nn.Conv2d):
    """A 3x3 convolution over the hex matrix whose kernel is masked by ``HEX_KERNEL_MASK``.

    The mask is applied on every forward pass (not only at initialisation), so no optimiser
    step can open a path between the non-adjacent (+1, -1) and (-1, +1) corners. Padding 1
    keeps the (H, W) shape.
    """

    def __init__(self, in_channels: int, out_channels: int, bias: bool = True) -> None:
        super().__init__(in_channels, out_channels, kernel_size=3, padding=1, bias=bias)
        mask = torch.tensor(HEX_KERNEL_MASK.tolist(), dtype=torch.float32)
        self.register_buffer("hex_mask", mask.view(1, 1, 3, 3), persistent=False)
        self.register_buffer("live_taps", torch.as_tensor(LIVE_TAPS), persistent=False)

    @property
    def fan_in(self) -> int:
        """Inputs that reach one output: live taps times input channels."""
        return self.in_channels * _HEX_TAPS

    def masked_weight(self) -> torch.Tensor:
        """The kernel with the two non-adjacent corners zeroed, as every pass uses it."""
        return self.weight * self.hex_mask

    def cell_weight(self, channels: slice = slice(None)) -> torch.Tensor:
        """The live taps of the kernel as an (out, in * 7) matrix, columns ordered (input
        channel, tap), for ``_GridCells.conv``; ``channels`` selects input channels."""
        live = self.weight[:, channels].flatten(2).index_select(2, self.live_taps)
        return live.flatten(1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """On (B, in, H, W) planes: the reference definition (the networks use the cells)."""
        return F.conv2d(x, self.masked_weight(), self.bias, padding=1)


class HexConvLSTMCell(nn.Module):
    """One ConvLSTM step (Shi et al. 2015, eq. 3 without peepholes) with hex kernels, on cells.

    The input-to-state and state-to-state convolutions are separate modules: the first runs
    once over all L inputs of a sequence (``HexConvLSTM``), and the first step, whose hidden
    state is zero, skips the second.

    Args:
        in_channels: channels of the input x_t.
        hidden_channels: channels of the hidden and cell states.
    """

    def __init__(self, in_channels: int, hidden_channels: int) -> None:
        super().__init__()
        self.hidden_channels = hidden_channels
        self.input_conv = HexConv2d(in_channels, 4 * hidden_channels, bias=True)
        self.state_conv = HexConv2d(hidden_channels, 4 * hidden_channels, bias=False)

    def forward(
        self,
        input_gates: torch.Tensor,
        state: tuple[torch.Tensor, torch.Tensor] | None,
        cells: _GridCells,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Advance one step.

        Args:
            input_gates: (4 hidden, n_cells, B), ``input_conv`` applied to x_t.
            state: (h, c), each (hidden, n_cells, B), or None for a zero state.
            cells: the grid's cells.

        Returns:
            The new (h, c).
        """
        n = self.hidden_channels
        gates = input_gates
        if state is not None:
            gates = gates + cells.conv(state[0], self.state_conv)
        # One sigmoid call for the input, forget and output gates: fewer kernels per step.
        # (split, not slicing: the backward of a slice allocates and zero-fills the whole
        # gates tensor once per slice, that of a split concatenates once.)
        ifo, candidate = gates.split([3 * n, n])
        i, f, o = torch.sigmoid(ifo).split(n)
        candidate = torch.tanh(candidate)
        c = i * candidate if state is None else f * state[1] + i * candidate
        return o * torch.tanh(c), c


class HexConvLSTM(nn.Module):
    """A single-layer hex ConvLSTM run over a sequence, returning the last hidden state.

    Args:
        in_channels: channels of each input frame.
        hidden_channels: channels of the hidden state.
    """

    def __init__(self, in_channels: int, hidden_channels: int) -> None:
        super().__init__()
        self.cell = HexConvLSTMCell(in_channels, hidden_channels)

    def forward(self, frames: torch.Tensor, cells: _GridCells) -> torch.Tensor:
        """(C, n_cells, L, B) -> (hidden, n_cells, B), starting from a zero state."""
        if frames.shape[2] == 0:
            raise ValueError("empty history")
        # The input-to-state convolution of all L steps in one product.
        input_gates = cells.conv(frames, self.cell.input_conv)
        state = None
        for gates in input_gates.unbind(2):  # L steps (4 by default), not a per-element loop
            state = self.cell(gates, state, cells)
        assert state is not None
        return state[0]


class ObservationScaler:
    """The fixed observation scaling of the module docstring, applied once to each observation
    as it enters the agent (so stored frames are scaled once, not once per replay sample).

    Per element: ``(x - centre) / half_range`` where ``symlog`` is False, else
    sign(x) * log1p(|x|) (= log1p(x) for the non-negative counts). Build it with ``for_grid``
    or ``for_box``.
    """

    def __init__(self, symlog: np.ndarray, centre: np.ndarray, half_range: np.ndarray) -> None:
        self.symlog = np.asarray(symlog, dtype=bool)
        self.centre = np.asarray(centre, dtype=np.float32)
        self.half_range = np.asarray(half_range, dtype=np.float32)

    @classmethod
    def for_grid(cls, channels: Sequence[str], shape: tuple[int, int]) -> ObservationScaler:
        """log1p on the count channels; the others (already in [-1, 1]) unchanged."""
        counts = np.array([name not in UNSCALED_CHANNELS for name in channels])
        symlog = np.broadcast_to(counts[:, None, None], (len(channels), *shape))
        return cls(symlog, np.zeros(symlog.shape), np.ones(symlog.shape))

    @classmethod
    def for_box(cls, low: np.ndarray, high: np.ndarray) -> ObservationScaler:
        """Finite bounds mapped onto [-1, 1]; sign(x) log1p(|x|) where a bound is infinite."""
        low = np.asarray(low, dtype=np.float64)
        high = np.asarray(high, dtype=np.float64)
        finite = np.isfinite(low) & np.isfinite(high) & (high > low)
        lo, hi = np.where(finite, low, -1.0), np.where(finite, high, 1.0)  # no inf arithmetic
        return cls(~finite, (lo + hi) / 2, (hi - lo) / 2)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        affine = (obs - self.centre) / self.half_range
        return np.where(self.symlog, np.sign(obs) * np.log1p(np.abs(obs)), affine).astype(
            np.float32
        )


class GridEncoder(nn.Module):
    """Encode a (B, L, C, H, W) history of scaled grid observations with a hex ConvLSTM.

    Args:
        in_channels: C.
        cell_ij: (n_cells, 2) matrix position of each cell, in action order.
        shape: (H, W).
        hidden_channels: channels of the ConvLSTM state and of the output.
    """

    def __init__(
        self,
        in_channels: int,
        cell_ij: np.ndarray,
        shape: tuple[int, int],
        hidden_channels: int,
    ) -> None:
        super().__init__()
        self.cells = _GridCells(cell_ij, shape)
        self.out_channels = hidden_channels
        self.lstm = HexConvLSTM(in_channels, hidden_channels)

    def forward(self, history: torch.Tensor) -> torch.Tensor:
        """(B, L, C, H, W) -> (hidden, n_cells, B)."""
        frames = self.cells.from_planes(history)  # (C, n_cells, L, B)
        return self.lstm(frames, self.cells)


class MLPEncoder(nn.Module):
    """One ReLU layer on a flattened (B, L, *obs_shape) history of scaled flat observations.

    Args:
        n_inputs: number of elements of one observation.
        history_length: L.
        hidden_size: width of the output.
    """

    def __init__(self, n_inputs: int, history_length: int, hidden_size: int):
        super().__init__()
        self.out_features = hidden_size
        self.layer = nn.Linear(n_inputs * history_length, hidden_size)

    def forward(self, history: torch.Tensor) -> torch.Tensor:
        return F.relu(self.layer(history.flatten(1)))


def _mlp(sizes: Sequence[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for n_in, n_out in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [nn.Linear(n_in, n_out), nn.ReLU()]
    return nn.Sequential(*layers)


class _GridCells(nn.Module):
    """The grid's cells (``layout.cell_ij``, in action order) as a sequence, and hex layers on it.

    Per-cell tensors are (channels, n_cells, ..., B) (module docstring). The tables are rebuilt
    from the layout, so none of them is saved with the networks (non-persistent buffers).
    """

    def __init__(self, cell_ij: np.ndarray, shape: tuple[int, int]) -> None:
        super().__init__()
        ij = np.asarray(cell_ij, dtype=np.int64)
        self.shape = (int(shape[0]), int(shape[1]))
        self.n_cells = len(ij)
        flat = ij[:, 0] * self.shape[1] + ij[:, 1]
        # Which cell tap t of a 3x3 kernel centred on cell c reads (padding 1): reads[c, t],
        # -1 where that position holds no cell.
        cell_at = np.full((self.shape[0] + 2, self.shape[1] + 2), -1)
        cell_at[ij[:, 0] + 1, ij[:, 1] + 1] = np.arange(len(ij))
        di, dj = np.divmod(np.arange(9), 3)  # tap t at row offset di - 1, column offset dj - 1
        reads = cell_at[ij[:, 0, None] + di, ij[:, 1, None] + dj]  # (n_cells, 9)
        # The live taps' reads into the cells padded with one zero cell (index n_cells), tap
        # by tap: neighbours[t, c] is the cell that tap t of cell c reads.
        live = reads[:, LIVE_TAPS].T
        neighbours = np.where(live >= 0, live, len(ij))
        c, t = np.nonzero(reads >= 0)  # tap t of cell c reads cell reads[c, t]
        # The tap through which cell k reaches cell c, at [k * n_cells + c]; 9 (a zero
        # column, ``response``) where it does not reach it.
        pair_tap = np.full(len(ij) * len(ij), 9)
        pair_tap[reads[c, t] * len(ij) + c] = t
        tables = {
            "flat_index": flat,
            "neighbours": neighbours,
            "pair_tap": pair_tap,
        }
        for name, index in tables.items():
            self.register_buffer(name, torch.as_tensor(index), persistent=False)

    def from_planes(self, planes: torch.Tensor) -> torch.Tensor:
        """(B, ..., C, H, W) -> (C, n_cells, ..., B): the values at the cells."""
        flat = planes.flatten(-2)
        d = flat.dim()
        # Batch last first (one copy), so that picking the cells copies contiguous runs.
        flat = flat.permute(d - 2, d - 1, *range(1, d - 2), 0).contiguous()
        return _select(flat, 1, self.flat_index)

    def conv(
        self,
        x: torch.Tensor,
        layer: HexConv2d,
        channels: slice = slice(None),
        bias: bool = True,
    ) -> torch.Tensor:
        """``layer`` (its input ``channels``; its bias if ``bias``) on per-cell inputs:
        (in, n_cells, ...) -> (out, n_cells, ...), equal to ``layer`` on planes (zero off the
        grid) read at the cells; the dimensions after the cells (a batch, or a history's
        steps and batch) are the batch."""
        width, n_cells, *batch = x.shape
        padded = F.pad(x.reshape(width, n_cells, -1), (0, 0, 0, 1))  # one more, zero, cell
        # Rows (channel, cell) of the padded input picked for rows (channel, tap, cell): whole
        # rows of a matrix, twice as fast as picking along the cells' dimension of (in, n, B).
        channel = torch.arange(width, device=self.neighbours.device)[:, None]
        rows = self.neighbours.flatten() + (n_cells + 1) * channel
        taps = _select(padded.view(width * (n_cells + 1), -1), 0, rows.flatten())
        # As a matrix, (in, 7, n_cells, batch) is rows (in, tap), columns (cell, batch).
        taps = taps.reshape(width * _HEX_TAPS, -1)  # a view, unless under vmap
        out = _linear(layer.cell_weight(channels), taps, layer.bias if bias else None)
        return out.view(-1, n_cells, *batch)

    def response(self, kernel: torch.Tensor) -> torch.Tensor:
        """(n_cells, n_cells, out) the output at cell c of a 3x3 layer with ``kernel``
        (out, 3, 3) (one input channel, no bias), for a unit input at cell k, at [k, c]."""
        n = self.n_cells
        taps = F.pad(kernel.reshape(len(kernel), 9), (0, 1))  # tap 9: zero, for no tap
        return taps[:, self.pair_tap].T.reshape(n, n, len(kernel))


def _select(x: torch.Tensor, dim: int, index: torch.Tensor) -> torch.Tensor:
    """``x.index_select(dim, index)``; under ``torch.func.vmap`` (``agents.population``),
    where index_select becomes a gather element by element (10x slower), an indexing that
    copies whole rows."""
    if torch._C._functorch.is_batchedtensor(x):
        return x[(slice(None),) * dim + (index,)]
    return x.index_select(dim, index)


def _linear(weight: torch.Tensor, x: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """weight (out, k) applied to x (k, ...): (out, ...), one matrix product."""
    columns = x.reshape(len(x), -1)
    if bias is None:
        out = weight @ columns
    else:
        out = torch.addmm(bias[:, None], weight, columns)
    return out.view(-1, *x.shape[1:])


def _on_cells(layers: Sequence[nn.Module], x: torch.Tensor, cells: _GridCells) -> torch.Tensor:
    """Run a grid head's layers (hex convolutions, 1x1 convolutions, ReLUs) on (C, n, B)."""
    for layer in layers:
        if isinstance(layer, HexConv2d):
            x = cells.conv(x, layer)
        elif isinstance(layer, nn.Conv2d):
            if not _per_position(layer):
                raise TypeError(f"a grid head takes hex and 1x1 convolutions, got {layer}")
            x = _linear(layer.weight.flatten(1), x, layer.bias)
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
        self.cells: _GridCells | None = None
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
        actor.cells = _GridCells(cell_ij, shape)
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
        self.cells: _GridCells | None = None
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
        critic.cells = _GridCells(cell_ij, shape)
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
        return module.out_channels * _HEX_TAPS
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
