"""The integrator: who serves which order (SPEC section 4).

A matching rule is a class with ``match(origin, otype, driver_cell, driver_on, rng)`` that
returns pairs (order index, driver index). ``PriorityMatcher`` is the paper's rule:

1. type 1 orders (Discount only) go only to drivers with the discount option on;
2. type 2 orders (Standard only) go to option-off drivers first, then to option-on drivers;
3. type 3 orders (either) go to the drivers still free, option-off first.

Drivers of different platforms with the same setting are equally likely to be picked. Every
cell first matches its own orders with its own drivers, for each type in the order above; then
orders still unmatched look for eligible drivers in adjacent cells. The neighbour phase runs in
six rounds, one per H3 direction, in an order shuffled every interval: in one round each cell
draws only from its neighbour in that direction, and no two cells share that neighbour, so a
round treats all cells at once with no conflict. Within a round the type order above holds.

The rule works on counts: per cell, type and driver class it computes how many orders are
matched in each round, and pairs concrete orders and drivers as it goes. Orders of a (cell,
type) group are taken first-come first-served (the market keeps them in arrival order, and
same-interval arrivals are exchangeable); drivers of a (cell, class) group in a random order.
The rounds and the pairing are one compiled loop (``_priority_rounds``, numba): on the default
market a numpy version cost about 60 small array operations per interval, a third of a step,
most of it call overhead. ``tests/reference_matcher.py`` is a slow per-order version with the
same semantics.
"""

from __future__ import annotations

from typing import Protocol

import numba
import numpy as np

from marketsim.core.grid import NEIGHBOR_OFFSETS, HexGrid

OFF, ON = 0, 1
N_TYPES = 3
# The paper's priority sequence within one round: (type index 0..2, driver class).
SUBSTEPS: tuple[tuple[int, int], ...] = ((0, ON), (1, OFF), (1, ON), (2, OFF), (2, ON))
_SUB_TYPE = np.array([j for j, _ in SUBSTEPS], dtype=np.int64)
_SUB_CLASS = np.array([k for _, k in SUBSTEPS], dtype=np.int64)


class Matcher(Protocol):
    """A matching rule of the integrator."""

    name: str

    def match(
        self,
        origin: np.ndarray,
        otype: np.ndarray,
        driver_cell: np.ndarray,
        driver_on: np.ndarray,
        rng: np.random.Generator,
        order_counts: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pair orders with idle drivers.

        Args:
            origin: (n_orders,) origin cell of each waiting order; orders are sorted by
                (origin, type), earliest first within a group.
            otype: (n_orders,) order type 1, 2 or 3.
            driver_cell: (n_drivers,) cell of each idle driver.
            driver_on: (n_drivers,) bool, the driver's discount option.
            rng: the matching generator.
            order_counts: (n_cells, 3) the orders per origin cell and type, if the caller has
                counted them already (the market has, for the observation); else counted here.

        Returns:
            (order_index, driver_index): matched pairs, each order and driver at most once.
        """
        ...


class PriorityMatcher:
    """The paper's priority rule, same cell first, then the six neighbour directions."""

    name = "priority"

    def __init__(self, grid: HexGrid) -> None:
        self.grid = grid
        self.n = grid.n_cells
        self.n_directions = len(NEIGHBOR_OFFSETS)
        # Row 0: every cell's own cell; row 1 + k: its neighbour in direction k (-1: none).
        self._dst = np.ascontiguousarray(
            np.vstack([np.arange(self.n)[None, :], grid.neighbors.T]), dtype=np.int64
        )

    def round_order(self, rng: np.random.Generator) -> np.ndarray:
        """The shuffled direction order of one interval (drawn first from ``rng``)."""
        return rng.permutation(self.n_directions)

    def match(
        self,
        origin: np.ndarray,
        otype: np.ndarray,
        driver_cell: np.ndarray,
        driver_on: np.ndarray,
        rng: np.random.Generator,
        order_counts: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        n = self.n
        directions = self.round_order(rng)
        if order_counts is None:
            ogroup = origin * N_TYPES + (otype.astype(np.int64) - 1)
            order_counts = np.bincount(ogroup, minlength=n * N_TYPES).reshape(n, N_TYPES)
        dgroup = driver_cell * 2 + driver_on
        driver_counts = np.bincount(dgroup, minlength=n * 2).reshape(n, 2)
        # Drivers are taken in a random order within their (cell, class) group.
        perm = rng.permutation(len(dgroup))
        order_index, driver_index, _ = _priority_rounds(
            order_counts.astype(np.int64, copy=False),
            driver_counts,
            perm,
            dgroup.astype(np.int64, copy=False),
            self._dst,
            directions,
        )
        return order_index, driver_index

    def flows(
        self, orders: np.ndarray, drivers: np.ndarray, directions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Matched counts per round, substep and cell.

        Args:
            orders: (n, 3) waiting orders per cell and type.
            drivers: (n, 2) idle drivers per cell and class (OFF, ON).
            directions: the neighbour directions in round order.

        Returns:
            (flow, dst): flow[r, s, c] orders of cell c matched in round r (0: own cell) and
            substep s (``SUBSTEPS``) with drivers of cell dst[r, c] (-1 where no neighbour).
        """
        drivers = np.asarray(drivers, dtype=np.int64)
        dgroup = np.repeat(np.arange(drivers.size), drivers.reshape(-1))
        directions = np.asarray(directions, dtype=np.int64)
        *_, flow = _priority_rounds(
            np.asarray(orders, dtype=np.int64),
            drivers,
            np.arange(dgroup.size),
            dgroup,
            self._dst,
            directions,
        )
        return flow, self._dst[np.concatenate(([0], directions + 1))]


@numba.njit(cache=True, nogil=True)
def _priority_rounds(
    order_counts: np.ndarray,
    driver_counts: np.ndarray,
    perm: np.ndarray,
    dgroup: np.ndarray,
    dst: np.ndarray,
    directions: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rounds of ``PriorityMatcher``: the pairs they make and the counts.

    Args:
        order_counts: (n, 3) waiting orders per cell and type; the orders themselves are
            sorted by (cell, type), so group (c, j) holds consecutive indices.
        driver_counts: (n, 2) idle drivers per cell and class (OFF, ON).
        perm: a random permutation of the drivers: the order in which a group's drivers are
            taken.
        dgroup: cell * 2 + class of each driver.
        dst: (7, n) the driver cell of each cell in the own-cell round (row 0) and in
            direction k's round (row 1 + k), -1 where there is none.
        directions: the six directions in round order.

    Returns:
        (order_index, driver_index, flow): the pairs, ordered by round, substep and order
        cell, where inside one (round, substep, cell) the k-th next order of its group takes
        the k-th next driver; and flow[r, s, c], the orders of cell c matched in round r and
        substep s.
    """
    n = order_counts.shape[0]
    # Drivers by group, each group in the order of ``perm`` (a counting sort, stable).
    d_next = np.empty(2 * n, dtype=np.int64)
    total = 0
    for g in range(2 * n):
        d_next[g] = total
        total += driver_counts[g // 2, g % 2]
    by_group = np.empty(perm.size, dtype=np.int64)
    fill = d_next.copy()
    for i in range(perm.size):
        d = perm[i]
        by_group[fill[dgroup[d]]] = d
        fill[dgroup[d]] += 1
    # The next unmatched order of each (cell, type) group.
    o_next = np.empty(N_TYPES * n, dtype=np.int64)
    n_orders = 0
    for g in range(N_TYPES * n):
        o_next[g] = n_orders
        n_orders += order_counts[g // N_TYPES, g % N_TYPES]

    o_left = order_counts.copy()
    d_left = driver_counts.copy()
    size = min(n_orders, perm.size)
    order_index = np.empty(size, dtype=np.int64)
    driver_index = np.empty(size, dtype=np.int64)
    flows = np.zeros((1 + directions.size, len(SUBSTEPS), n), dtype=np.int64)
    m = 0
    for r in range(1 + directions.size):
        row = 0 if r == 0 else directions[r - 1] + 1
        flow = flows[r]
        # Counts first: within a round no two cells draw on the same driver cell.
        for c in range(n):
            src = dst[row, c]
            if src < 0:
                continue
            for s in range(len(SUBSTEPS)):
                j, k = _SUB_TYPE[s], _SUB_CLASS[s]
                f = min(o_left[c, j], d_left[src, k])
                flow[s, c] = f
                o_left[c, j] -= f
                d_left[src, k] -= f
        # Then the pairs, substep by substep over the cells.
        for s in range(len(SUBSTEPS)):
            j, k = _SUB_TYPE[s], _SUB_CLASS[s]
            for c in range(n):
                f = flow[s, c]
                if f == 0:
                    continue
                og, dg = c * N_TYPES + j, dst[row, c] * 2 + k
                for q in range(f):
                    order_index[m] = o_next[og] + q
                    driver_index[m] = by_group[d_next[dg] + q]
                    m += 1
                o_next[og] += f
                d_next[dg] += f
    return order_index[:m], driver_index[:m], flows


MATCHERS: dict[str, type] = {"priority": PriorityMatcher}


def make_matcher(name: str, grid: HexGrid) -> Matcher:
    """The matching rule called ``name`` for ``grid``."""
    try:
        cls = MATCHERS[name]
    except KeyError:
        raise ValueError(
            f"unknown matching rule {name!r}; known: {', '.join(sorted(MATCHERS))}"
        ) from None
    return cls(grid)
