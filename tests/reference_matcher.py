"""A slow, obviously-correct version of ``PriorityMatcher``, one order at a time.

Same semantics as ``marketsim.core.integrator.PriorityMatcher`` (SPEC section 4):

- the direction order of the six neighbour rounds is the first draw from ``rng``
  (``rng.permutation(6)``, as ``PriorityMatcher.round_order`` draws it);
- round 0 pairs every cell with itself; the round of direction ``d`` pairs cell ``c`` with its
  neighbour ``grid.neighbors[c, d]`` (cells without a neighbour there sit the round out);
- inside a round, for each cell, the substeps run in the paper's priority order: type 1 takes
  option-on drivers; type 2 takes option-off, then option-on drivers; type 3 takes option-off,
  then option-on drivers;
- the orders of a (cell, type) group are served first come, first served (lowest index first);
  each order takes a uniformly random free driver of the round's driver cell and class.

Within one round no two cells share a driver cell (the own cell in round 0, a distinct
neighbour in a direction round), so looping cell by cell here and substep by substep over all
cells at once in ``PriorityMatcher`` give the same counts.

Only the direction order is drawn the same way as in ``PriorityMatcher``; the driver picks use
the generator differently, so the two agree on counts per (order cell, type, driver cell,
driver class), not on the identities of the drivers.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from marketsim.core.grid import HexGrid

OFF, ON = 0, 1
# (order type, driver class) in the paper's priority order within one round.
SUBSTEPS = ((1, ON), (2, OFF), (2, ON), (3, OFF), (3, ON))
N_DIRECTIONS = 6


class ReferenceMatcher:
    """Per-order matching in plain Python; see the module docstring."""

    name = "reference"

    def __init__(self, grid: HexGrid) -> None:
        self.grid = grid

    def match(
        self,
        origin: np.ndarray,
        otype: np.ndarray,
        driver_cell: np.ndarray,
        driver_on: np.ndarray,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pairs (order index, driver index); arguments as ``PriorityMatcher.match``."""
        directions = rng.permutation(N_DIRECTIONS)
        n = self.grid.n_cells

        # Waiting orders of each (cell, type), lowest index first.
        waiting: dict[tuple[int, int], list[int]] = defaultdict(list)
        for k in range(len(origin)):
            waiting[int(origin[k]), int(otype[k])].append(k)
        # Free drivers of each (cell, class).
        free: dict[tuple[int, int], list[int]] = defaultdict(list)
        for k in range(len(driver_cell)):
            free[int(driver_cell[k]), int(bool(driver_on[k]))].append(k)
        # Only cells with orders can match anything (this keeps large grids fast).
        order_cells = sorted({int(c) for c in origin})
        assert all(0 <= c < n for c in order_cells)

        pairs: list[tuple[int, int]] = []
        rounds: list[int | None] = [None] + [int(d) for d in directions]
        for direction in rounds:
            for c in order_cells:
                dcell = c if direction is None else int(self.grid.neighbors[c, direction])
                if dcell < 0:
                    continue
                for j, klass in SUBSTEPS:
                    orders = waiting[c, j]
                    drivers = free[dcell, klass]
                    while orders and drivers:
                        order = orders.pop(0)
                        driver = drivers.pop(int(rng.integers(len(drivers))))
                        pairs.append((order, driver))

        if not pairs:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty
        order_index, driver_index = (np.array(x, dtype=np.int64) for x in zip(*pairs, strict=True))
        return order_index, driver_index


def count_table(
    order_index: np.ndarray,
    driver_index: np.ndarray,
    origin: np.ndarray,
    otype: np.ndarray,
    driver_cell: np.ndarray,
    driver_on: np.ndarray,
    n_cells: int,
) -> np.ndarray:
    """Matched orders per (origin cell, type 1..3 as 0..2, driver cell, driver class)."""
    table = np.zeros((n_cells, 3, n_cells, 2), dtype=np.int64)
    np.add.at(
        table,
        (
            origin[order_index],
            otype[order_index].astype(np.int64) - 1,
            driver_cell[driver_index],
            driver_on[driver_index].astype(np.int64),
        ),
        1,
    )
    return table
