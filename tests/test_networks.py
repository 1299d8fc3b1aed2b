"""Tests of agents.encoders and agents.networks: hex-masked convolutions, the ConvLSTM encoder,
actor and critic."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from agents.encoders import GridCells, HexConvLSTM
from agents.networks import (
    Actor,
    Critic,
    GridEncoder,
    HexConv2d,
    MLPEncoder,
    init_parameters,
)
from agents.observations import ObservationScaler
from marketsim.core.grid import HEX_KERNEL_MASK, NEIGHBOR_OFFSETS, HexGrid
from marketsim.env import OBSERVATION_CHANNELS

CHANNELS = OBSERVATION_CHANNELS  # the market's grid observation


def rand(*shape: int, seed: int = 0) -> torch.Tensor:
    """Uniform [0, 1) from a seeded generator (no global torch state in tests either)."""
    return torch.rand(*shape, generator=torch.Generator().manual_seed(seed))


@pytest.fixture(scope="module")
def grid() -> HexGrid:
    return HexGrid.disk()


def dense_hex_conv(channels_in: int = 3, channels_out: int = 4, seed: int = 0) -> HexConv2d:
    """A HexConv2d whose weights are non-zero at ALL nine taps, masked ones included."""
    conv = HexConv2d(channels_in, channels_out)
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        conv.weight.copy_(torch.rand(conv.weight.shape, generator=g) + 0.5)
    return conv


def changed_positions(before: torch.Tensor, after: torch.Tensor) -> set[tuple[int, int]]:
    diff = (after - before).abs().sum(dim=(0, 1))
    return {(int(i), int(j)) for i, j in torch.nonzero(diff > 1e-7)}


def test_hex_conv_perturbation_reaches_only_the_cell_and_its_six_neighbours():
    conv = dense_hex_conv()
    x = rand(1, 3, 7, 7, seed=1)
    base = conv(x)
    for ci, cj in [(3, 3), (2, 4), (4, 2), (1, 5)]:
        bumped = x.clone()
        bumped[0, :, ci, cj] += 1.0
        reached = changed_positions(base, conv(bumped))
        expected = {(ci, cj)} | {(ci + di, cj + dj) for di, dj in NEIGHBOR_OFFSETS}
        assert reached == expected, (ci, cj)
        # the two corners of the 3x3 window that are not H3 neighbours
        assert (ci + 1, cj - 1) not in reached and (ci - 1, cj + 1) not in reached


def test_hex_conv_gradient_matches_the_kernel_mask():
    conv = dense_hex_conv()
    x = rand(1, 3, 7, 7).requires_grad_(True)
    conv(x)[0, :, 3, 3].sum().backward()
    touched = (x.grad.abs().sum(dim=(0, 1)) > 0)[2:5, 2:5].numpy()
    np.testing.assert_array_equal(touched, HEX_KERNEL_MASK)
    assert x.grad.abs().sum(dim=(0, 1))[[0, 1, 5, 6]].sum() == 0  # nothing further away


def test_hex_conv_masks_on_every_forward_even_after_an_optimiser_step():
    conv = dense_hex_conv()
    opt = torch.optim.SGD(conv.parameters(), lr=1.0)
    x = rand(2, 3, 7, 7)
    conv(x).square().sum().backward()
    opt.step()
    with torch.no_grad():
        conv.weight[:, :, 0, 2] = 1e6  # a corner tap set to something enormous
    y = conv(x)
    bumped = x.clone()
    bumped[:, :, 3, 3] += 1.0
    assert (4, 2) not in changed_positions(y, conv(bumped))
    assert y.abs().max() < 1e5


def on_grid(x: torch.Tensor, grid: HexGrid) -> torch.Tensor:
    """x with every position off the grid set to zero (as the market's observations are)."""
    return x * torch.tensor(grid.mask.copy(), dtype=x.dtype)


def test_cell_conv_equals_the_masked_plane_convolution_with_gradients(grid: HexGrid):
    # The networks' hex layer on per-cell values is the reference 3x3 convolution on planes
    # that are zero off the grid, read at the cells: in value, and in the gradients of the
    # input and of the weights (masked taps included: they get none).
    cells = GridCells(grid.ij, grid.shape)
    conv = dense_hex_conv(3, 4)
    planes = on_grid(rand(5, 3, 7, 7, seed=1), grid).requires_grad_(True)
    reference = cells.from_planes(conv(planes))  # (4, n, 5)
    values = cells.from_planes(planes.detach()).requires_grad_(True)
    out = cells.conv(values, conv)
    assert out.shape == (4, grid.n_cells, 5)
    torch.testing.assert_close(out, reference)
    upstream = rand(*out.shape, seed=2)
    ref_grads = torch.autograd.grad(reference, (planes, conv.weight), upstream)
    grads = torch.autograd.grad(out, (values, conv.weight), upstream)
    torch.testing.assert_close(grads[0], cells.from_planes(ref_grads[0]))
    torch.testing.assert_close(grads[1], ref_grads[1])
    assert torch.all(grads[1][:, :, ~torch.tensor(HEX_KERNEL_MASK.copy())] == 0)


def plane_conv_lstm(lstm: HexConvLSTM, frames: torch.Tensor, mask: np.ndarray) -> torch.Tensor:
    """The ConvLSTM on (B, L, C, H, W) planes with the plane convolutions, as a reference."""
    cell, n = lstm.cell, lstm.cell.hidden_channels
    on = torch.tensor(mask.copy(), dtype=torch.float32)
    h = c = None
    for t in range(frames.shape[1]):
        gates = cell.input_conv(frames[:, t])
        if h is not None:
            gates = gates + cell.state_conv(h)
        i, f, o = torch.sigmoid(gates[:, : 3 * n]).split(n, dim=1)
        g = torch.tanh(gates[:, 3 * n :])
        c = i * g if c is None else f * c + i * g
        h = o * torch.tanh(c) * on  # no state off the grid
    return h


def test_grid_encoder_equals_the_plane_conv_lstm(grid: HexGrid):
    enc = GridEncoder(len(CHANNELS), grid.ij, grid.shape, hidden_channels=5)
    init_parameters_for_test(enc)
    history = on_grid(rand(2, 4, len(CHANNELS), 7, 7) * 3, grid)
    out = enc(history)
    assert out.shape == (5, grid.n_cells, 2)  # (hidden, cells, batch)
    reference = enc.cells.from_planes(plane_conv_lstm(enc.lstm, history, grid.mask))
    torch.testing.assert_close(out, reference)
    assert torch.all(out != 0)


def test_conv_lstm_information_travels_one_hex_ring_per_step(grid: HexGrid):
    """After L steps a change in the first frame reaches hex distance <= L, the last frame 1."""
    cells = GridCells(grid.ij, grid.shape)
    lstm = HexConvLSTM(2, 3)
    init_parameters_for_test(lstm)
    frames = cells.from_planes(rand(1, 3, 2, 7, 7, seed=2))  # (C, n, L, B)
    base = lstm(frames, cells)
    centre = int(np.argwhere(grid.ring == 0)[0, 0])
    for step, radius in [(0, 3), (2, 1)]:
        bumped = frames.clone()
        bumped[:, centre, step] += 1.0
        changed = (lstm(bumped, cells) - base).abs().sum(dim=(0, 2)) > 1e-7
        reached = np.flatnonzero(changed.numpy())
        assert len(reached), step
        assert grid.distance[centre, reached].max() == radius


def init_parameters_for_test(module: torch.nn.Module) -> None:
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for p in module.parameters():
            p.uniform_(-0.5, 0.5, generator=g)


def test_grid_scaling_takes_log1p_of_counts_only():
    scaler = ObservationScaler.for_grid(CHANNELS, (7, 7))
    obs = np.random.default_rng(0).poisson(9.0, (len(CHANNELS), 7, 7)).astype(np.float32)
    same = [CHANNELS.index(n) for n in ("last_action", "time_sin", "time_cos", "mask")]
    obs[same] = np.random.default_rng(1).uniform(-1, 1, (4, 7, 7))
    scaled = scaler(obs)
    assert scaled.dtype == np.float32 and scaled.shape == obs.shape
    counts = [CHANNELS.index(n) for n in ("idle_on", "orders_1", "matched_3")]
    np.testing.assert_allclose(scaled[counts], np.log1p(obs[counts]), rtol=1e-6)
    np.testing.assert_array_equal(scaled[same], obs[same])


def test_box_scaling_maps_finite_bounds_onto_unit_interval():
    scaler = ObservationScaler.for_box(np.array([-1.0, 0.0, -np.inf]), np.array([1.0, 8.0, np.inf]))
    scaled = scaler(np.array([[1.0, 8.0, 3.0], [-1.0, 0.0, -3.0]]))
    expected = [[1.0, 1.0, math.log1p(3.0)], [-1.0, -1.0, -math.log1p(3.0)]]
    np.testing.assert_allclose(scaled, expected, rtol=1e-6)
    assert MLPEncoder(3, 2, 4)(torch.as_tensor(scaled)[None]).shape == (1, 4)


def grid_networks(
    grid: HexGrid, hidden: int = 6, shared: bool = False, cell_bias: bool = False
) -> tuple[Actor, Critic]:
    def encoder() -> GridEncoder:
        return GridEncoder(12, grid.ij, grid.shape, hidden)

    critic = Critic.for_grid(encoder(), hidden, grid.ij, grid.shape, cell_bias=cell_bias)
    own = None if shared else encoder()
    actor = Actor.for_grid(own, hidden, grid.ij, grid.shape, cell_bias=cell_bias)
    g = torch.Generator().manual_seed(3)
    init_parameters(critic, g)
    init_parameters(actor, g)
    if cell_bias:  # not zero, so that the tests see them
        with torch.no_grad():
            critic.cell_bias.normal_(0.0, 0.5, generator=g)
            actor.cell_bias.normal_(0.0, 0.5, generator=g)
    return actor, critic


def test_actor_outputs_one_value_per_cell_in_unit_interval(grid: HexGrid):
    actor, critic = grid_networks(grid)
    history = rand(5, 4, len(CHANNELS), 7, 7) * 20
    action = actor(history)
    assert action.shape == (5, grid.n_cells)
    assert torch.all((action >= 0) & (action <= 1))
    shared, critic = grid_networks(grid, shared=True)
    assert shared.head(critic.encode(history)).shape == (5, grid.n_cells)
    with pytest.raises(RuntimeError, match="shares"):
        shared(history)


def test_critic_head_reuses_the_encoding_and_reads_the_action_per_cell(grid: HexGrid):
    _, critic = grid_networks(grid)
    history = rand(3, 4, len(CHANNELS), 7, 7) * 20
    action = rand(3, grid.n_cells, seed=1)
    encoding = critic.encode(history)
    torch.testing.assert_close(critic.head(encoding, action), critic(history, action))
    # dQ/da at a cell is non-zero: the action channel reaches the output at every cell
    action.requires_grad_(True)
    (grad,) = torch.autograd.grad(critic.head(encoding.detach(), action).sum(), action)
    assert torch.all(grad != 0)


def test_heads_equal_their_plane_computation(grid: HexGrid):
    # The heads on per-cell values equal the same layers on planes: the action k scattered
    # to cell_ij[k], the hex and 1x1 convolutions, Q summed over the grid's cells.
    actor, critic = grid_networks(grid, shared=True)
    history = on_grid(rand(3, 4, len(CHANNELS), 7, 7) * 20, grid)
    action = rand(3, grid.n_cells, seed=1)
    encoding = critic.encode(history)  # (hidden, n, B)
    planes = torch.zeros(3, len(encoding) + 1, *grid.shape)
    rows, cols = torch.tensor(grid.ij[:, 0].tolist()), torch.tensor(grid.ij[:, 1].tolist())
    planes[:, :-1, rows, cols] = encoding.permute(2, 0, 1)
    planes[:, -1, rows, cols] = 2 * action - 1
    per_cell = critic.output(critic.body(planes))[:, 0, rows, cols]
    torch.testing.assert_close(critic.head(encoding, action), per_cell.sum(dim=1))
    pre = actor.output(actor.body(planes[:, :-1]))[:, 0, rows, cols]
    torch.testing.assert_close(actor.head(encoding), 0.5 * (torch.tanh(pre) + 1))


def test_cell_biases_add_to_each_cells_first_layer_and_output(grid: HexGrid):
    # With per-cell biases the heads are the plain heads plus the bias of each cell: the
    # actor's before the tanh, the critic's after its first layer.
    actor, critic = grid_networks(grid, shared=True, cell_bias=True)
    plain_actor, plain_critic = grid_networks(grid, shared=True)
    plain_critic.load_state_dict(critic.state_dict(), strict=False)
    plain_actor.load_state_dict(actor.state_dict(), strict=False)
    history = on_grid(rand(3, 4, len(CHANNELS), 7, 7) * 20, grid)
    action = rand(3, grid.n_cells, seed=1)
    with torch.no_grad():
        encoding = critic.encode(history)
        pre = torch.atanh(2 * plain_actor.head(encoding) - 1) + actor.cell_bias
        torch.testing.assert_close(actor.head(encoding), 0.5 * (torch.tanh(pre) + 1))
        first = plain_critic.encoding_response(encoding) + critic.cell_bias
        torch.testing.assert_close(critic.head_at(first, action), critic.head(encoding, action))
        torch.testing.assert_close(
            plain_critic.head_at(first, action), critic.head(encoding, action)
        )


@pytest.mark.parametrize("cell_bias", [False, True])
def test_action_head_equals_the_head_and_its_gradient(grid: HexGrid, cell_bias: bool):
    # The refiner's function of the action alone: same values and same dQ/da (by hand, no
    # autograd) as head(), for the grid critic and the MLP critic, on a batch of encodings.
    _, grid_critic = grid_networks(grid, cell_bias=cell_bias)
    flat_critic = Critic.for_flat(MLPEncoder(5, 2, 16), [16, 8], n_actions=3)
    init_parameters(flat_critic, torch.Generator().manual_seed(2))
    cases = (
        (grid_critic, rand(3, 4, len(CHANNELS), 7, 7) * 20, grid.n_cells),
        (flat_critic, rand(3, 2, 5), 3),
    )
    for critic, history, n_actions in cases:
        with torch.no_grad():
            encoding = critic.encode(history)
        q = critic.action_head(encoding)
        action = rand(3, n_actions, seed=4).requires_grad_(True)
        torch.testing.assert_close(q(action), critic.head(encoding, action))
        (slow,) = torch.autograd.grad(critic.head(encoding, action).sum(), action)
        value, fast = q.value_and_grad(action)
        torch.testing.assert_close(value, critic.head(encoding, action))
        torch.testing.assert_close(fast, slow)
        assert torch.all(fast != 0)


def test_initialisation_follows_section_6_3():
    g = torch.Generator().manual_seed(0)
    enc = MLPEncoder(400, 1, 300)
    critic = Critic.for_flat(enc, [300, 200], n_actions=3)
    actor = Actor.for_flat(MLPEncoder(400, 1, 300), [300, 200], n_actions=50)
    init_parameters(critic, g)
    init_parameters(actor, g)
    # He normal on a ReLU layer: std sqrt(2 / n_in)
    w = enc.layer.weight
    assert w.std().item() == pytest.approx(math.sqrt(2 / 400), rel=0.03)
    # critic output: U(-0.03, 0.03)
    out = critic.output.weight
    assert out.abs().max() <= 0.03 and out.abs().max() > 0.02
    # actor tanh output: Glorot normal, std sqrt(2 / (n_in + n_out))
    assert actor.output.weight.std().item() == pytest.approx(math.sqrt(2 / 250), rel=0.05)
    for net in (critic, actor):
        for name, p in net.named_parameters():
            if name.endswith("bias"):
                assert torch.all(p == 0), name


def test_hex_initialisation_zeroes_masked_taps_and_uses_live_fan_in(grid: HexGrid):
    _, critic = grid_networks(grid, hidden=64)
    conv = critic.body[0]
    assert isinstance(conv, HexConv2d)
    assert torch.all(conv.weight[:, :, ~torch.tensor(HEX_KERNEL_MASK.copy())] == 0)
    live = conv.weight[:, :, torch.tensor(HEX_KERNEL_MASK.copy())]
    assert live.std().item() == pytest.approx(math.sqrt(2 / (65 * 7)), rel=0.05)


def test_same_generator_state_gives_identical_weights(grid: HexGrid):
    a1, c1 = grid_networks(grid)
    a2, c2 = grid_networks(grid)
    for p, q in zip(
        list(a1.parameters()) + list(c1.parameters()),
        list(a2.parameters()) + list(c2.parameters()),
        strict=True,
    ):
        assert torch.equal(p, q)
