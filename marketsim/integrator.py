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
matched in each round, then pairs concrete orders and drivers in one vectorised pass. Orders of
a (cell, type) group are taken first-come first-served (the market keeps them in arrival order,
and same-interval arrivals are exchangeable); drivers of a (cell, class) group in a random order.
``tests/reference_matcher.py`` is a slow per-order version with the same semantics.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from marketsim.grid import NEIGHBOR_OFFSETS, HexGrid

OFF, ON = 0, 1
N_TYPES = 3
# The paper's priority sequence within one round: (type index 0..2, driver class).
SUBSTEPS: tuple[tuple[int, int], ...] = ((0, ON), (1, OFF), (1, ON), (2, OFF), (2, ON))
_SUB_TYPE = np.array([j for j, _ in SUBSTEPS])
_SUB_CLASS = np.array([k for _, k in SUBSTEPS])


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
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pair orders with idle drivers.

        Args:
            origin: (n_orders,) origin cell of each waiting order; orders are sorted by
                (origin, type), earliest first within a group.
            otype: (n_orders,) order type 1, 2 or 3.
            driver_cell: (n_drivers,) cell of each idle driver.
            driver_on: (n_drivers,) bool, the driver's discount option.
            rng: the matching generator.

        Returns:
            (order_index, driver_index): matched pairs, each order and driver at most once.
        """
        ...


class PriorityMatcher:
    """The paper's priority rule, same cell first, then the six neighbour directions.

    Counts live on the grid's matrix padded by one empty cell on every side and flattened, so
    the cells' neighbours in one direction are a shifted slice of the same array: a round is
    fifteen array operations on contiguous views, with no gathering. The arrays are scratch
    buffers of the matcher, with their views made once, because at the default market's size
    creating a view costs about as much as the arithmetic on it.
    """

    name = "priority"

    def __init__(self, grid: HexGrid) -> None:
        self.grid = grid
        n = grid.n_cells
        self.n = n
        h, w = grid.shape
        width = w + 2
        self._size = (h + 2) * width
        # Flat positions of the cells in the padded matrix.
        self._flat = (grid.ij[:, 0] + 1) * width + grid.ij[:, 1] + 1
        # Every cell lies in [lo, hi); shifting that range by a direction's offset gives the
        # neighbours, and a padded border means no row ever wraps into the next.
        self._lo, self._hi = width + 1, (h + 1) * width - 1
        self._width = width
        self.n_directions = len(NEIGHBOR_OFFSETS)
        self._make_buffers()
        self._dst = np.vstack([np.arange(n)[None, :], grid.neighbors.T])  # (7, n)
        # Group keys fit int16 on grids of up to 10,922 cells, and numpy sorts int16 stably by
        # radix sort, in linear time.
        self._key_dtype = np.int16 if N_TYPES * n < np.iinfo(np.int16).max else np.int64

    def _make_buffers(self) -> None:
        """Scratch arrays and their views: orders (type, position), drivers (class, position)
        and flows (round, substep, position). Positions outside the cells stay zero, since
        only cells ever hold counts."""
        inner = slice(self._lo, self._hi)
        shifted = [
            slice(self._lo + di * self._width + dj, self._hi + di * self._width + dj)
            for di, dj in NEIGHBOR_OFFSETS
        ]
        n_rounds = 1 + self.n_directions
        self._o = np.zeros((N_TYPES, self._size), dtype=np.int64)
        self._d = np.zeros((2, self._size), dtype=np.int64)
        self._flow = np.zeros((n_rounds, len(SUBSTEPS), self._size), dtype=np.int64)
        self._orders_in = tuple(self._o[:, inner])
        # Drivers as seen from every cell: 0 its own, 1 + k its neighbour in direction k.
        self._drivers_at = [tuple(self._d[:, sl]) for sl in [inner, *shifted]]
        self._flows_of = [tuple(self._flow[r][:, inner]) for r in range(n_rounds)]

    _BUFFERS = ("_o", "_d", "_flow", "_orders_in", "_drivers_at", "_flows_of")

    def __getstate__(self) -> dict:
        # Views do not survive pickling or deep copies (SuperSuit, Ray): rebuild them instead.
        return {k: v for k, v in self.__dict__.items() if k not in self._BUFFERS}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._make_buffers()

    def round_order(self, rng: np.random.Generator) -> np.ndarray:
        """The shuffled direction order of one interval (drawn first from ``rng``)."""
        return rng.permutation(self.n_directions)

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
        o, d, flow = self._o, self._d, self._flow
        o[:, self._flat] = orders.T
        d[:, self._flat] = drivers.T
        self._round(self._orders_in, self._drivers_at[0], self._flows_of[0])
        if o.any() and d.any():
            for r, direction in enumerate(directions, start=1):
                self._round(self._orders_in, self._drivers_at[1 + direction], self._flows_of[r])
        else:  # no neighbour round can match anything
            flow[1:] = 0
        cells = flow[:, :, self._flat]
        dst = self._dst[np.concatenate(([0], np.asarray(directions) + 1))]
        return cells, dst

    @staticmethod
    def _round(orders: tuple, drivers: tuple, out: tuple) -> None:
        """One round of the priority sequence, in place on views of the scratch buffers.

        Args:
            orders: views (type 1, type 2, type 3) of the orders left in the round's cells.
            drivers: views (OFF, ON) of the drivers left where those cells look this round.
            out: views, one per substep of ``SUBSTEPS``, that receive the matched counts.
        """
        o1, o2, o3 = orders
        off, on = drivers
        f1, f2off, f2on, f3off, f3on = out
        np.minimum(o1, on, out=f1)  # type 1: option-on drivers only
        on -= f1
        o1 -= f1
        np.minimum(o2, off, out=f2off)  # type 2: option-off first ...
        off -= f2off
        o2 -= f2off
        np.minimum(o2, on, out=f2on)  # ... then option-on
        on -= f2on
        o2 -= f2on
        np.minimum(o3, off, out=f3off)  # type 3: whoever is left, option-off first
        off -= f3off
        o3 -= f3off
        np.minimum(o3, on, out=f3on)
        on -= f3on
        o3 -= f3on

    def match(
        self,
        origin: np.ndarray,
        otype: np.ndarray,
        driver_cell: np.ndarray,
        driver_on: np.ndarray,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray]:
        n = self.n
        directions = self.round_order(rng)
        ogroup = origin * N_TYPES + (otype.astype(np.int64) - 1)
        ocount = np.bincount(ogroup, minlength=n * N_TYPES)
        dgroup = driver_cell * 2 + driver_on.astype(np.int64)
        dcount = np.bincount(dgroup, minlength=n * 2)

        # Drivers in random order within their (cell, class) group: shuffle, then a stable
        # sort by group keeps the shuffled order inside each group (a radix sort on int16 keys).
        perm = rng.permutation(len(dgroup))
        dsorted = perm[np.argsort(dgroup[perm].astype(self._key_dtype), kind="stable")]

        flow, dst = self.flows(ocount.reshape(n, N_TYPES), dcount.reshape(n, 2), directions)
        rs_idx, c_idx = np.nonzero(flow.reshape(-1, n))
        if rs_idx.size == 0:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty
        n_sub = len(SUBSTEPS)
        m = flow.reshape(-1, n)[rs_idx, c_idx]
        s_idx = rs_idx % n_sub
        dcell = dst[rs_idx // n_sub, c_idx]
        o_key = c_idx * N_TYPES + _SUB_TYPE[s_idx]
        d_key = dcell * 2 + _SUB_CLASS[s_idx]

        # Where each segment starts inside its order group and its driver group: earlier
        # segments (round, then substep order, as np.nonzero lists them) took the first ranks.
        o_first = (np.cumsum(ocount) - ocount)[o_key] + self._running_sum(o_key, m)
        d_first = (np.cumsum(dcount) - dcount)[d_key] + self._running_sum(d_key, m)

        # Pair the k-th order of each segment with its k-th driver.
        seg = np.repeat(np.arange(m.size), m)
        within = np.arange(seg.size) - np.repeat(np.cumsum(m) - m, m)
        order_index = o_first[seg] + within
        driver_index = dsorted[d_first[seg] + within]
        return order_index, driver_index

    def _running_sum(self, keys: np.ndarray, values: np.ndarray) -> np.ndarray:
        """For each position i, the sum of values[j] over j < i with keys[j] == keys[i]."""
        order = np.argsort(keys.astype(self._key_dtype), kind="stable")
        k_sorted = keys[order]
        v_sorted = values[order]
        csum = np.cumsum(v_sorted) - v_sorted
        first = np.searchsorted(k_sorted, k_sorted, side="left")
        out = np.empty_like(values)
        out[order] = csum - csum[first]
        return out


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
