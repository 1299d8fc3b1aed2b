"""Tests of marketsim.core.grid against h3 itself (SPEC section 2).

Every geometric fact the package relies on (the six neighbour offsets in H3 local IJ, the
non-adjacent corners of a 3x3 window, grid distances, rings) is checked against h3's own
``grid_disk``, ``grid_distance`` and ``local_ij_to_cell``, never against textbook axial
coordinates.
"""

from __future__ import annotations

import h3
import numpy as np
import pytest

from marketsim.core.grid import (
    DEFAULT_CENTER,
    DEFAULT_RESOLUTION,
    HEX_KERNEL_MASK,
    NEIGHBOR_OFFSETS,
    HexGrid,
    hex_distance,
)

DEFAULT = HexGrid.disk()
RADIUS6 = HexGrid.disk(radius=6)
GRIDS = {"default": DEFAULT, "radius6": RADIUS6}


def cell_at(grid: HexGrid, local: tuple[int, int]) -> str:
    """The H3 cell at centre-relative local IJ ``local`` (h3's local IJ has its own anchor)."""
    anchor = h3.cell_to_local_ij(grid.center, grid.center)
    return h3.local_ij_to_cell(grid.center, anchor[0] + local[0], anchor[1] + local[1])


def test_default_grid_is_the_spec_area() -> None:
    center = h3.latlng_to_cell(*DEFAULT_CENTER, DEFAULT_RESOLUTION)
    assert set(DEFAULT.cells) == set(h3.grid_disk(center, 3))
    assert DEFAULT.n_cells == 37 and DEFAULT.center == center and DEFAULT.resolution == 6
    assert DEFAULT.shape == (7, 7)
    assert RADIUS6.n_cells == 127 and RADIUS6.shape == (13, 13)


@pytest.mark.parametrize("name", GRIDS)
def test_local_ij_is_h3_local_ij(name: str) -> None:
    grid = GRIDS[name]
    for k, c in enumerate(grid.cells):
        assert cell_at(grid, tuple(grid.local_ij[k])) == c
    assert grid.cells[0] == grid.center and tuple(grid.local_ij[0]) == (0, 0)


@pytest.mark.parametrize("name", GRIDS)
def test_neighbour_offsets_match_h3_grid_disk(name: str) -> None:
    """For every cell, the six offsets give exactly h3's ring of distance 1, and the
    (+1, -1) / (-1, +1) corners are at distance 2 (not neighbours)."""
    grid = GRIDS[name]
    assert len(NEIGHBOR_OFFSETS) == 6
    for k, c in enumerate(grid.cells):
        i, j = (int(x) for x in grid.local_ij[k])
        by_offset = [cell_at(grid, (i + di, j + dj)) for di, dj in NEIGHBOR_OFFSETS]
        assert set(by_offset) == set(h3.grid_disk(c, 1)) - {c}, f"cell {k} ({c})"
        assert len(set(by_offset)) == 6
        for di, dj in ((1, -1), (-1, 1)):
            corner = cell_at(grid, (i + di, j + dj))
            assert h3.grid_distance(c, corner) == 2, f"cell {k}: corner {(di, dj)}"


@pytest.mark.parametrize("name", GRIDS)
def test_neighbors_array(name: str) -> None:
    grid = GRIDS[name]
    index = {c: k for k, c in enumerate(grid.cells)}
    assert grid.neighbors.shape == (grid.n_cells, 6)
    for k, c in enumerate(grid.cells):
        i, j = (int(x) for x in grid.local_ij[k])
        for d, (di, dj) in enumerate(NEIGHBOR_OFFSETS):
            expected = index.get(cell_at(grid, (i + di, j + dj)), -1)
            assert grid.neighbors[k, d] == expected, f"cell {k}, direction {d}"
        inside = {index[x] for x in h3.grid_disk(c, 1) if x in index} - {k}
        assert set(grid.neighbors[k][grid.neighbors[k] >= 0].tolist()) == inside
    # Opposite directions (0/1, 2/3, 4/5) lead back.
    for d in range(6):
        opposite = d ^ 1
        assert NEIGHBOR_OFFSETS[opposite] == tuple(-x for x in NEIGHBOR_OFFSETS[d])
        has = grid.neighbors[:, d] >= 0
        back = grid.neighbors[grid.neighbors[has, d], opposite]
        np.testing.assert_array_equal(back, np.flatnonzero(has))
    # A disk of radius >= 1: interior cells have all six neighbours, ring-r boundary cells not.
    radius = int(grid.ring.max())
    full = (grid.neighbors >= 0).all(axis=1)
    np.testing.assert_array_equal(full, grid.ring < radius)


def test_hex_kernel_mask() -> None:
    """3x3 window in (row = di, column = dj) layout: True exactly at the cell and its six
    neighbours; the (+1, -1) and (-1, +1) corners are never neighbours, checked with h3."""
    assert HEX_KERNEL_MASK.shape == (3, 3) and HEX_KERNEL_MASK.dtype == bool
    expected = np.zeros((3, 3), dtype=bool)
    expected[1, 1] = True
    for di, dj in NEIGHBOR_OFFSETS:
        expected[1 + di, 1 + dj] = True
    np.testing.assert_array_equal(HEX_KERNEL_MASK, expected)
    assert not HEX_KERNEL_MASK[2, 0] and not HEX_KERNEL_MASK[0, 2]
    assert HEX_KERNEL_MASK.sum() == 7
    # And against h3, on the default grid: the window position is adjacent iff the mask says so.
    for k, c in enumerate(DEFAULT.cells):
        i, j = (int(x) for x in DEFAULT.local_ij[k])
        for a in range(3):
            for b in range(3):
                other = cell_at(DEFAULT, (i + a - 1, j + b - 1))
                assert (h3.grid_distance(c, other) <= 1) == HEX_KERNEL_MASK[a, b], (k, a, b)
    with pytest.raises(ValueError):
        HEX_KERNEL_MASK[0, 0] = False  # read-only


@pytest.mark.parametrize("name", GRIDS)
def test_distance_is_h3_grid_distance(name: str) -> None:
    grid = GRIDS[name]
    expected = np.array([[h3.grid_distance(a, b) for b in grid.cells] for a in grid.cells])
    np.testing.assert_array_equal(grid.distance, expected)
    assert grid.distance.dtype.kind == "i"


def test_hex_distance_formula() -> None:
    assert hex_distance(np.array(0), np.array(0)) == 0
    for di, dj in NEIGHBOR_OFFSETS:
        assert hex_distance(np.array(di), np.array(dj)) == 1
    assert hex_distance(np.array(1), np.array(-1)) == 2
    assert hex_distance(np.array(3), np.array(3)) == 3
    assert hex_distance(np.array(2), np.array(-3)) == 5


@pytest.mark.parametrize("name", GRIDS)
def test_ring_is_distance_to_centre(name: str) -> None:
    grid = GRIDS[name]
    expected = [h3.grid_distance(grid.center, c) for c in grid.cells]
    np.testing.assert_array_equal(grid.ring, expected)
    assert grid.ring.dtype == np.int64
    # Disk: ring r holds 6 r cells.
    counts = np.bincount(grid.ring)
    assert counts[0] == 1 and all(counts[r] == 6 * r for r in range(1, len(counts)))


@pytest.mark.parametrize("name", GRIDS)
def test_cell_order_is_ring_then_local_ij(name: str) -> None:
    grid = GRIDS[name]
    keys = [(int(r), int(i), int(j)) for r, (i, j) in zip(grid.ring, grid.local_ij, strict=True)]
    assert keys == sorted(keys)
    assert len(set(keys)) == len(keys)


def test_cell_order_does_not_depend_on_input_order() -> None:
    cells = list(DEFAULT.cells)
    shuffled = [cells[k] for k in np.random.default_rng(0).permutation(len(cells))]
    other = HexGrid.from_cells(shuffled)
    assert other.cells == DEFAULT.cells and other.center == DEFAULT.center
    np.testing.assert_array_equal(other.ij, DEFAULT.ij)


@pytest.mark.parametrize("name", GRIDS)
def test_matrix_positions(name: str) -> None:
    grid = GRIDS[name]
    h, w = grid.shape
    assert grid.ij.shape == (grid.n_cells, 2)
    assert len({(int(a), int(b)) for a, b in grid.ij}) == grid.n_cells
    assert np.all((grid.ij >= 0) & (grid.ij < np.array([h, w])))
    assert grid.ij[:, 0].min() == 0 and grid.ij[:, 1].min() == 0  # a tight bounding box
    assert grid.ij[:, 0].max() == h - 1 and grid.ij[:, 1].max() == w - 1
    assert grid.mask.shape == (h, w) and grid.mask.dtype == bool
    assert grid.mask.sum() == grid.n_cells
    assert grid.mask[grid.ij[:, 0], grid.ij[:, 1]].all()
    # The matrix is local IJ shifted: matrix neighbours are hex neighbours.
    np.testing.assert_array_equal(grid.ij - grid.ij[0], grid.local_ij)


def test_irregular_cell_set_bounding_box() -> None:
    # An L of cells: the matrix is their bounding box, with holes masked out.
    disk = HexGrid.disk(radius=2)
    keep = [c for k, c in enumerate(disk.cells) if disk.local_ij[k][0] <= 0 or k == 0]
    grid = HexGrid.from_cells(keep, center=disk.center)
    assert grid.n_cells == len(keep) and grid.mask.sum() == len(keep)
    span = grid.local_ij.max(axis=0) - grid.local_ij.min(axis=0) + 1
    assert grid.shape == tuple(int(x) for x in span)
    assert grid.mask.size > grid.n_cells  # there are holes


@pytest.mark.parametrize("name", GRIDS)
def test_matrix_round_trip(name: str) -> None:
    grid = GRIDS[name]
    rng = np.random.default_rng(1)
    values = rng.random((4, 3, grid.n_cells))
    matrix = grid.to_matrix(values, fill=-7.0)
    assert matrix.shape == (4, 3, *grid.shape)
    np.testing.assert_array_equal(grid.from_matrix(matrix), values)
    assert np.all(matrix[..., ~grid.mask] == -7.0)
    # Value k of the vector lands at ij[k].
    single = grid.to_matrix(np.arange(grid.n_cells))
    for k, (a, b) in enumerate(grid.ij):
        assert single[a, b] == k
    assert grid.to_matrix(np.arange(grid.n_cells)).dtype == np.arange(1).dtype


def test_arrays_are_read_only() -> None:
    for arr in (DEFAULT.ij, DEFAULT.neighbors, DEFAULT.distance, DEFAULT.ring, DEFAULT.mask):
        with pytest.raises(ValueError):
            arr.flat[0] = 0


def test_from_cells_errors() -> None:
    cells = list(DEFAULT.cells)
    with pytest.raises(ValueError, match="several resolutions"):
        HexGrid.from_cells(cells[:5] + [h3.cell_to_parent(cells[6], 5)])
    with pytest.raises(ValueError, match="duplicate"):
        HexGrid.from_cells(cells + [cells[3]])
    with pytest.raises(ValueError, match="not a valid H3 cell"):
        HexGrid.from_cells(cells[:3] + ["8631aa42ffffff0"])
    with pytest.raises(ValueError, match="not a valid H3 cell"):
        HexGrid.from_cells(cells[:3] + ["beijing"])
    with pytest.raises(ValueError, match="at least one cell"):
        HexGrid.from_cells([])
    with pytest.raises(ValueError, match="not one of the cells"):
        HexGrid.from_cells(cells[:7], center=cells[20])


def test_single_cell_grid() -> None:
    grid = HexGrid.disk(radius=0)
    assert grid.n_cells == 1 and grid.shape == (1, 1)
    assert (grid.neighbors == -1).all() and grid.distance.tolist() == [[0]]


def test_latlng_is_cell_centres() -> None:
    np.testing.assert_allclose(DEFAULT.latlng(), [h3.cell_to_latlng(c) for c in DEFAULT.cells])
    assert np.allclose(DEFAULT.latlng()[0], DEFAULT_CENTER, atol=0.05)
