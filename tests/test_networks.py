"""Tests of agents.networks: hex-masked convolutions, the ConvLSTM encoder, actor and critic."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from agents.networks import (
    Actor,
    Critic,
    GridEncoder,
    HexConv2d,
    HexConvLSTM,
    MLPEncoder,
    ObservationScaler,
    init_parameters,
)
from marketsim.env import OBSERVATION_CHANNELS
from marketsim.grid import HEX_KERNEL_MASK, NEIGHBOR_OFFSETS, HexGrid, hex_distance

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


def test_conv_lstm_information_travels_one_hex_ring_per_step(grid: HexGrid):
    """After L steps a change in the first frame reaches hex distance <= L, the last frame 1."""
    lstm = HexConvLSTM(2, 3)
    init_parameters_for_test(lstm)
    frames = rand(1, 3, 2, 7, 7, seed=2)
    base = lstm(frames)
    centre = np.argwhere(grid.ring == 0)[0, 0]
    ci, cj = (int(v) for v in grid.ij[centre])
    rows, cols = np.meshgrid(np.arange(7), np.arange(7), indexing="ij")
    dist = hex_distance(rows - ci, cols - cj)
    for frame, radius in [(0, 3), (2, 1)]:
        bumped = frames.clone()
        bumped[0, frame, :, ci, cj] += 1.0
        reached = changed_positions(base, lstm(bumped))
        assert reached, frame
        assert max(int(dist[i, j]) for i, j in reached) == radius


def init_parameters_for_test(module: torch.nn.Module) -> None:
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for p in module.parameters():
            p.uniform_(-0.5, 0.5, generator=g)


def test_grid_encoder_zeroes_cells_off_the_grid(grid: HexGrid):
    enc = GridEncoder(len(CHANNELS), grid.mask, hidden_channels=5)
    init_parameters_for_test(enc)
    out = enc(rand(2, 4, len(CHANNELS), 7, 7) * 3)
    assert out.shape == (2, 5, 7, 7)
    assert torch.all(out[:, :, ~torch.tensor(grid.mask.copy())] == 0)
    assert torch.all(out[:, :, torch.tensor(grid.mask.copy())] != 0)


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


def grid_networks(grid: HexGrid, hidden: int = 6, shared: bool = False) -> tuple[Actor, Critic]:
    critic = Critic.for_grid(GridEncoder(12, grid.mask, hidden), hidden, grid.ij, grid.shape)
    own = None if shared else GridEncoder(12, grid.mask, hidden)
    actor = Actor.for_grid(own, hidden, grid.ij, grid.shape)
    g = torch.Generator().manual_seed(3)
    init_parameters(critic, g)
    init_parameters(actor, g)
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
    # scattering puts action k at cell_ij[k]
    plane = critic.cells.scatter(torch.arange(grid.n_cells, dtype=torch.float32)[None])
    assert plane[0, 0, grid.ij[5, 0], grid.ij[5, 1]] == 5
    assert plane[0, 0][~torch.tensor(grid.mask.copy())].abs().sum() == 0


def test_action_head_equals_the_head_and_its_gradient(grid: HexGrid):
    # The refiner's function of the action alone: same values and same dQ/da (by hand, no
    # autograd) as head(), for the grid critic and the MLP critic, on a batch of encodings.
    _, grid_critic = grid_networks(grid)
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
