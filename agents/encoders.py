"""The encoders of the learners' networks, and the hex layers on the grid's cells they run on.

Two encoders turn an agent's recent observations into features:

* ``GridEncoder`` for grid observations (C, H, W): a ConvLSTM (Shi et al. 2015) whose 3x3
  kernels are restricted to the taps of ``HEX_KERNEL_MASK``, so one step moves information only
  between a cell and its six H3 neighbours. It reads the last L observations of the day
  (B, L, C, H, W) and returns the last hidden state per cell, (hidden, n_cells, B), in the
  layout's cell order (the action order).
* ``MLPEncoder`` for flat observations (anything that is not a grid with a layout): one ReLU
  layer on the flattened (B, L, D) history.

Grid networks work on the grid's cells, not on the (H, W) matrix that holds them. Per-cell
tensors are (channels, n_cells, B), batch last; a history's are (channels, n_cells, L, B).
A hex layer gathers, for every cell, the inputs of its 7 live taps (the cell and its six
neighbours, zero where a neighbour is missing), copying contiguous runs of B values, into a
(channels * 7, n_cells * B) matrix, and multiplies it by the kernel's live taps: one matrix
product for the whole batch (``GridCells.conv``), whose output rows hold the LSTM's gates
as contiguous slices. That is the same function as a masked 3x3 convolution with padding 1
on planes that are zero off the grid (``HexConv2d.forward``, the reference the tests compare
with), at 37 of 49 positions and 7 of 9 taps on the default grid: 0.59 of the arithmetic, in
large matrix products instead of small-plane convolution kernels. The heads of
``agents.networks`` run on the same cells.

The ConvLSTM omits the peephole terms of Shi et al. (W_c o C in the gates): Greff et al. (2017,
"LSTM: a search space odyssey") found they make no measurable difference, and they cost three
element-wise products per step in the training hot path.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from agents.bandit import CHANNELS as FEATURE_CHANNELS
from agents.bandit import ring_columns
from marketsim.core.grid import HEX_KERNEL_MASK

# Live taps of a hex kernel: the cell and its six neighbours.
HEX_TAPS = int(HEX_KERNEL_MASK.sum())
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
        return self.in_channels * HEX_TAPS

    def masked_weight(self) -> torch.Tensor:
        """The kernel with the two non-adjacent corners zeroed, as every pass uses it."""
        return self.weight * self.hex_mask

    def cell_weight(self, channels: slice = slice(None)) -> torch.Tensor:
        """The live taps of the kernel as an (out, in * 7) matrix, columns ordered (input
        channel, tap), for ``GridCells.conv``; ``channels`` selects input channels."""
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
        cells: GridCells,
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

    def forward(self, frames: torch.Tensor, cells: GridCells) -> torch.Tensor:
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
        self.cells = GridCells(cell_ij, shape)
        self.out_channels = hidden_channels
        self.lstm = HexConvLSTM(in_channels, hidden_channels)

    def forward(self, history: torch.Tensor) -> torch.Tensor:
        """(B, L, C, H, W) -> (hidden, n_cells, B)."""
        frames = self.cells.from_planes(history)  # (C, n_cells, L, B)
        return self.lstm(frames, self.cells)


class CellFeatureEncoder(nn.Module):
    """The bandit's view of each cell as an encoding: ``cell_bandit``'s features
    (``agents.bandit.CellFeatures``) of the newest observation, then one learned 1x1 layer
    with ReLU to ``out_channels``. No memory and no spatial layers: what a cell's neighbours
    hold enters as the features' sums over them. For the study of where the deep learners
    lose to the bandit (``encoder: cell_features``, docs/training.md "The yardstick").

    It reads the scaled observation (``agents.observations``: counts as log1p), so the counts
    are recovered with expm1; the columns holding raw counts are divided by 10, and the two
    orders-per-driver columns taken as log1p, so no input is much above 5.

    Args:
        channels: the layout's channel names (needs idle, orders, matches and time).
        cell_ij: (n_cells, 2) matrix position of each cell, in action order.
        shape: (H, W).
        out_channels: channels of the encoding.
    """

    def __init__(
        self,
        channels: tuple[str, ...],
        cell_ij: np.ndarray,
        shape: tuple[int, int],
        out_channels: int,
    ) -> None:
        super().__init__()
        self.cells = GridCells(cell_ij, shape)
        self.out_channels = out_channels
        self.index = [list(channels).index(name) for name in FEATURE_CHANNELS]
        rings = torch.as_tensor(ring_columns(cell_ij).T[:, :, None], dtype=torch.float32)
        self.register_buffer("rings", rings, persistent=False)  # (R, n_cells, 1)
        centre = int(np.flatnonzero(LIVE_TAPS == 4)[0])
        self.taps = [t for t in range(HEX_TAPS) if t != centre]
        n_features = 20 + rings.shape[0]
        self.layer = nn.Conv2d(n_features, out_channels, kernel_size=1)

    def features(self, history: torch.Tensor) -> torch.Tensor:
        """(B, L, C, H, W) -> (F, n_cells, B): the newest observation's features."""
        frame = self.cells.from_planes(history[:, -1])[self.index]  # (10, n_cells, B)
        counts = torch.expm1(frame[:8].clamp(min=0.0))
        idle = counts[0] + counts[1]
        orders, matched = counts[2:5], frame[5:8]
        sin, cos = frame[8], frame[9]
        zero = torch.zeros_like(orders[:, :1])
        neighbours = self.cells.neighbours[self.taps]  # (6, n_cells), n_cells: no cell
        around = torch.cat([orders, zero], dim=1)[:, neighbours].sum(dim=1)
        around_idle = torch.cat([idle[None], zero[:1]], dim=1)[0][neighbours].sum(dim=0)
        per_driver = idle.clamp(min=1.0)
        standard = orders[1] + orders[2]
        B = history.shape[0]
        columns = [
            torch.log1p(idle)[None],
            (idle / 10.0)[None],
            torch.log1p(orders),
            torch.log1p(around),
            matched,
            torch.log1p(around_idle)[None],
            torch.log1p(orders[0] / per_driver)[None],
            torch.log1p(standard / per_driver)[None],
            (torch.minimum(idle, standard) / 10.0)[None],
            (torch.minimum(idle, orders[0]) / 10.0)[None],
            torch.stack([sin, cos, 2.0 * sin * cos, cos * cos - sin * sin]),
            self.rings.expand(-1, -1, B),
        ]
        return torch.cat(columns, dim=0)

    def forward(self, history: torch.Tensor) -> torch.Tensor:
        """(B, L, C, H, W) -> (out_channels, n_cells, B)."""
        x = self.features(history)
        return F.relu(linear(self.layer.weight.flatten(1), x, self.layer.bias))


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


class GridCells(nn.Module):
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
        taps = taps.reshape(width * HEX_TAPS, -1)  # a view, unless under vmap
        out = linear(layer.cell_weight(channels), taps, layer.bias if bias else None)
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


def linear(weight: torch.Tensor, x: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """weight (out, k) applied to x (k, ...): (out, ...), one matrix product."""
    columns = x.reshape(len(x), -1)
    if bias is None:
        out = weight @ columns
    else:
        out = torch.addmm(bias[:, None], weight, columns)
    return out.view(-1, *x.shape[1:])
