"""The hexagonal grid: H3 cells in a stable order, laid out on a 2-D matrix.

Cells are H3 (v4) cells. The *action order* of cells, used by every per-cell array in the
package, is: by ring level (grid distance to the centre cell), then by H3 local IJ coordinates
relative to the centre. Each cell also has a (row, column) position in a matrix built from its
local IJ coordinates (the bounding box of the cell set), and ``mask`` marks the valid positions.

In H3 local IJ the six neighbours of a cell sit at the offsets in ``NEIGHBOR_OFFSETS``; the other
two corners of a 3x3 window, (+1, -1) and (-1, +1), are not adjacent (see ``HEX_KERNEL_MASK``).
``tests/test_grid.py`` checks this against h3 itself.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import h3
import numpy as np

# (di, dj) of the six neighbours in H3 local IJ coordinates; the order defines the directions.
NEIGHBOR_OFFSETS: tuple[tuple[int, int], ...] = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, -1))

# A 3x3 window centred on a cell, in matrix (row = i, column = j) layout: True where the
# position is the cell itself or one of its six neighbours.
HEX_KERNEL_MASK: np.ndarray = np.array(
    [[True, True, False], [True, True, True], [False, True, True]], dtype=bool
)
HEX_KERNEL_MASK.setflags(write=False)

DEFAULT_CENTER = (39.9087, 116.3975)  # central Beijing (lat, lng)
DEFAULT_RESOLUTION = 6
DEFAULT_RADIUS = 3


def hex_distance(di: np.ndarray, dj: np.ndarray) -> np.ndarray:
    """Grid distance between cells whose local IJ coordinates differ by (di, dj).

    With neighbours at (+-1, 0), (0, +-1) and +-(1, 1), the distance is
    (|di| + |dj| + |di - dj|) / 2.
    """
    di = np.asarray(di)
    dj = np.asarray(dj)
    return (np.abs(di) + np.abs(dj) + np.abs(di - dj)) // 2


@dataclass(frozen=True, eq=False)
class HexGrid:
    """A set of H3 cells with their order, matrix layout, rings, neighbours and distances.

    Attributes:
        cells: H3 cell ids in action order.
        center: the centre cell (ring 0).
        resolution: H3 resolution of the cells.
        local_ij: (n, 2) H3 local IJ coordinates, shifted so that ``center`` is (0, 0).
        ij: (n, 2) (row, column) of each cell in the observation matrix.
        shape: (height, width) of the observation matrix.
        mask: (height, width) bool, True where a cell sits.
        ring: (n,) grid distance of each cell to ``center``.
        neighbors: (n, 6) index of the neighbour in each direction of ``NEIGHBOR_OFFSETS``,
            -1 where that neighbour is outside the cell set.
        distance: (n, n) grid distance between cells (trip distance).
    """

    cells: tuple[str, ...]
    center: str
    resolution: int
    local_ij: np.ndarray
    ij: np.ndarray
    shape: tuple[int, int]
    mask: np.ndarray
    ring: np.ndarray
    neighbors: np.ndarray
    distance: np.ndarray

    @property
    def n_cells(self) -> int:
        return len(self.cells)

    @classmethod
    def disk(
        cls,
        lat: float = DEFAULT_CENTER[0],
        lng: float = DEFAULT_CENTER[1],
        resolution: int = DEFAULT_RESOLUTION,
        radius: int = DEFAULT_RADIUS,
    ) -> HexGrid:
        """All cells within ``radius`` of the cell holding (lat, lng)."""
        center = h3.latlng_to_cell(lat, lng, resolution)
        return cls.from_cells(h3.grid_disk(center, radius), center=center)

    @classmethod
    def from_cells(cls, cells: Sequence[str], center: str | None = None) -> HexGrid:
        """Build the grid of an arbitrary set of cells of one resolution.

        Args:
            cells: H3 cell ids, in any order; duplicates are an error.
            center: the cell of ring 0. Default: the cell whose farthest cell is nearest
                (ties broken by the cell id), which is the centre of a disk.
        """
        cells = [str(c) for c in cells]
        if not cells:
            raise ValueError("a grid needs at least one cell")
        if len(set(cells)) != len(cells):
            raise ValueError("duplicate cells in grid")
        for c in cells:
            if not h3.is_valid_cell(c):
                raise ValueError(f"not a valid H3 cell: {c!r}")
        resolutions = {h3.get_resolution(c) for c in cells}
        if len(resolutions) != 1:
            raise ValueError(f"cells of several resolutions: {sorted(resolutions)}")
        if center is None:
            center = _central_cell(cells)
        elif center not in cells:
            raise ValueError(f"centre {center!r} is not one of the cells")

        local = np.array([h3.cell_to_local_ij(center, c) for c in cells], dtype=np.int64)
        # Local IJ has an arbitrary anchor: make the centre (0, 0).
        local = local.reshape(-1, 2) - np.array(h3.cell_to_local_ij(center, center))
        ring = hex_distance(local[:, 0], local[:, 1])
        order = np.lexsort((local[:, 1], local[:, 0], ring))
        cells = [cells[k] for k in order]
        local = local[order]
        ring = ring[order]

        lo = local.min(axis=0)
        ij = local - lo
        shape = (int(ij[:, 0].max()) + 1, int(ij[:, 1].max()) + 1)
        mask = np.zeros(shape, dtype=bool)
        mask[ij[:, 0], ij[:, 1]] = True

        index = {(int(a), int(b)): k for k, (a, b) in enumerate(local)}
        neighbors = np.full((len(cells), len(NEIGHBOR_OFFSETS)), -1, dtype=np.int64)
        for k, (a, b) in enumerate(local):
            for d, (di, dj) in enumerate(NEIGHBOR_OFFSETS):
                neighbors[k, d] = index.get((int(a) + di, int(b) + dj), -1)

        distance = hex_distance(
            local[:, None, 0] - local[None, :, 0], local[:, None, 1] - local[None, :, 1]
        ).astype(np.int64)

        for arr in (local, ij, mask, ring, neighbors, distance):
            arr.setflags(write=False)
        return cls(
            cells=tuple(cells),
            center=center,
            resolution=resolutions.pop(),
            local_ij=local,
            ij=ij,
            shape=shape,
            mask=mask,
            ring=ring,  # int64 already (from local); astype would copy and drop read-only
            neighbors=neighbors,
            distance=distance,
        )

    def to_matrix(self, values: np.ndarray, fill: float = 0.0) -> np.ndarray:
        """Scatter per-cell values (..., n) onto the matrix (..., H, W)."""
        values = np.asarray(values)
        out = np.full(values.shape[:-1] + self.shape, fill, dtype=values.dtype)
        out[..., self.ij[:, 0], self.ij[:, 1]] = values
        return out

    def from_matrix(self, matrix: np.ndarray) -> np.ndarray:
        """Gather per-cell values (..., n) from a matrix (..., H, W)."""
        return np.asarray(matrix)[..., self.ij[:, 0], self.ij[:, 1]]

    def latlng(self) -> np.ndarray:
        """(n, 2) latitude and longitude of the cell centres."""
        return np.array([h3.cell_to_latlng(c) for c in self.cells])


def _central_cell(cells: list[str]) -> str:
    def eccentricity(c: str) -> tuple[int, str]:
        return (max(h3.grid_distance(c, o) for o in cells), c)

    if len(cells) > 400:  # exact search is quadratic; the centroid's nearest cell is central
        lat, lng = np.mean([h3.cell_to_latlng(c) for c in cells], axis=0)
        res = h3.get_resolution(cells[0])
        guess = h3.latlng_to_cell(float(lat), float(lng), res)
        if guess in set(cells):
            return guess
    return min(cells, key=eccentricity)
