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

from marketsim.core.grid import NEIGHBOR_OFFSETS, HexGrid

OFF, ON = 0, 1
N_TYPES = 3
# The paper's priority sequence within one round: (type index 0..2, driver class).
SUBSTEPS: tuple[tuple[int, int], ...] = ((0, ON), (1, OFF), (1, ON), (2, OFF), (2, ON))
_SUB_TYPE = np.array([j for j, _ in SUBSTEPS])
_SUB_CLASS = np.array([k for _, k in SUBSTEPS])
# Rows of the matcher's scratch buffer: orders left per type (0..2), drivers left per class
# (option-on first), then the flows per (round, substep).
_DRIVER_ROW = {ON: N_TYPES, OFF: N_TYPES + 1}
_FLOW_ROW = N_TYPES + 2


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
    """The paper's priority rule, same cell first, then the six neighbour directions.

    Counts live on the grid's matrix padded by one empty cell on every side and flattened, so
    the cells' neighbours in one direction are a shifted slice of the same array: a round is
    nine array operations on contiguous views, with no gathering. The arrays are scratch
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
        self._dst = np.vstack([np.arange(n)[None, :], grid.neighbors.T])  # (7, n)
        self._make_buffers()
        self._make_rank_tables()
        # Group keys fit int16 on grids of up to 10,922 cells, and numpy sorts int16 stably by
        # radix sort, in linear time.
        self._key_dtype = np.int16 if N_TYPES * n < np.iinfo(np.int16).max else np.int64

    def _make_buffers(self) -> None:
        """The scratch buffer and its views. Its rows, each over the padded positions: orders
        left (3 types), drivers left (ON, OFF), flows (round, substep). Positions outside the
        cells stay zero, since only cells ever hold counts.

        A round's views (see ``_round``) span two consecutive rows at once where two substeps
        can run together: from the cells' range [lo, hi) of the first row to that of the
        second. That is one contiguous 1-D view, so one cheap array operation (a 2-D view of
        the two rows costs more). In between, the orders' views cover only padding, which
        holds no orders, so nothing there is ever matched or changed."""
        size, lo, hi = self._size, self._lo, self._hi
        n_rounds = 1 + self.n_directions
        self._buf = np.zeros((_FLOW_ROW + n_rounds * len(SUBSTEPS), size), dtype=np.int64)
        self._o = self._buf[:N_TYPES]
        self._d = self._buf[N_TYPES:_FLOW_ROW]
        self._flow = self._buf[_FLOW_ROW:].reshape(n_rounds, len(SUBSTEPS), size)
        flat = self._buf.reshape(-1)

        def rows(first: int, last: int, shift: int = 0) -> np.ndarray:
            """Rows first..last over the cells' range, shifted by ``shift`` positions."""
            return flat[first * size + lo + shift : last * size + hi + shift]

        on_row = _DRIVER_ROW[ON]
        self._orders_in = (rows(0, 1), rows(1, 2), rows(2, 2))
        # Drivers as seen from every cell: 0 its own, 1 + k its neighbour in direction k.
        shifts = [0] + [di * self._width + dj for di, dj in NEIGHBOR_OFFSETS]
        self._drivers_at = [
            (rows(on_row, on_row + 1, sh), rows(on_row, on_row, sh)) for sh in shifts
        ]
        first = [_FLOW_ROW + r * len(SUBSTEPS) for r in range(n_rounds)]
        self._flows_of = [(rows(f, f + 1), rows(f + 2, f + 3), rows(f + 4, f + 4)) for f in first]

    _BUFFERS = ("_buf", "_o", "_d", "_flow", "_orders_in", "_drivers_at", "_flows_of")

    def _make_rank_tables(self) -> None:
        """Index tables of the pairing pass in ``match``.

        The market sorts orders by (cell, type) and ``match`` sorts drivers by (cell, class).
        Inside a group, the segments (round, then substep order) take the first ranks and the
        ones left unmatched come last. So gathering the buffer per cell in that order, rows
        (flows of the group's segments..., left over) per group, and taking an exclusive
        cumulative sum gives the index of every segment's first order, or driver.
        """
        n, size = self.n, self._size
        n_rounds, n_sub = 1 + self.n_directions, len(SUBSTEPS)
        o_rows, o_rank_row = [], np.zeros((n_rounds, n_sub), dtype=np.int64)
        for j in range(N_TYPES):
            for r in range(n_rounds):
                for s in np.flatnonzero(_SUB_TYPE == j):
                    o_rank_row[r, s] = len(o_rows)
                    o_rows.append(_FLOW_ROW + r * n_sub + s)
            o_rows.append(j)  # orders left over
        d_rows, d_rounds, d_rank_row = [], [], np.zeros((n_rounds, n_sub), dtype=np.int64)
        for k in (OFF, ON):
            for r in range(n_rounds):
                for s in np.flatnonzero(_SUB_CLASS == k):
                    d_rank_row[r, s] = len(d_rows)
                    d_rows.append(_FLOW_ROW + r * n_sub + s)
                    d_rounds.append(r)
            d_rows.append(_DRIVER_ROW[k])  # drivers left over
            d_rounds.append(0)  # read in place, like round 0's flows
        self._o_width, self._d_width = len(o_rows), len(d_rows)
        # Flat buffer indices of the gathers, (cell, rank row).
        self._o_gather = (np.array(o_rows) * size + self._flat[:, None]).reshape(-1)
        self._d_gather = np.array(d_rows) * size + self._flat[:, None]
        self._d_gather_round = np.array(d_rounds)
        # A round's flows sit at the order cell; the driver cell it drew from is that position
        # plus the direction's offset, so the driver gather reads them at minus the offset.
        # Indexed like ``_dst`` and ``_drivers_at``: 0 the own cell (no offset), 1 + k direction k.
        self._offset = np.array([0] + [di * self._width + dj for di, dj in NEIGHBOR_OFFSETS])
        self._source = np.zeros(n_rounds, dtype=np.int64)  # per round, that index (round 0: 0)
        # Rank start of segment (r, s, c) in the exclusive sums: orders at (c, o_rank_row[r, s]);
        # drivers at (_dst[_source[r], c], d_rank_row[r, s]).
        self._o_seg = (np.arange(n) * self._o_width + o_rank_row[:, :, None]).reshape(-1)
        self._d_rank_row = d_rank_row[:, :, None]
        self._dst_rank = self._dst * self._d_width  # first rank position of each driver cell
        # Exclusive sums: cum[p] = sum of the gathered counts before position p.
        self._o_cum = np.zeros(n * self._o_width + 1, dtype=np.int64)
        self._d_cum = np.zeros(n * self._d_width + 1, dtype=np.int64)
        cells = self._flat + size * np.arange(_FLOW_ROW, _FLOW_ROW + n_rounds * n_sub)[:, None]
        self._flow_gather = cells.reshape(-1)  # (round, substep, cell) order

    _RANK_TABLES = (
        "_o_width",
        "_d_width",
        "_o_gather",
        "_d_gather",
        "_d_gather_round",
        "_offset",
        "_source",
        "_o_seg",
        "_d_rank_row",
        "_dst_rank",
        "_o_cum",
        "_d_cum",
        "_flow_gather",
    )

    def __getstate__(self) -> dict:
        # Views do not survive pickling or deep copies (SuperSuit, Ray): rebuild them instead,
        # and the rank tables too, which would make a pickle several times larger.
        skip = self._BUFFERS + self._RANK_TABLES
        return {k: v for k, v in self.__dict__.items() if k not in skip}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._make_buffers()
        self._make_rank_tables()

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
        self._run_rounds(orders, drivers, directions)
        cells = self._flow[:, :, self._flat]
        dst = self._dst[np.concatenate(([0], np.asarray(directions) + 1))]
        return cells, dst

    def _run_rounds(self, orders: np.ndarray, drivers: np.ndarray, directions) -> None:
        """Fill the scratch buffer: flows, and the orders and drivers left after matching."""
        o, d = self._o, self._d
        o[:, self._flat] = orders.T
        d[:, self._flat] = drivers[:, ::-1].T  # rows ON, OFF
        self._round(self._orders_in, self._drivers_at[0], self._flows_of[0])
        # No test for an early end: on the default market the own-cell round leaves both
        # orders and drivers in over 99% of intervals, so the test would cost more than it saves.
        for r, direction in enumerate(directions, start=1):
            self._round(self._orders_in, self._drivers_at[1 + direction], self._flows_of[r])

    @staticmethod
    def _round(orders: tuple, drivers: tuple, out: tuple) -> None:
        """One round of the priority sequence, in place on views of the scratch buffer.

        The sequence is type 1 <- ON; type 2 <- OFF, then ON; type 3 <- OFF, then ON. Type 1
        <- ON and type 2 <- OFF draw on different orders and different drivers, so they run
        as one operation on two rows (orders of types 1-2 against drivers ON-OFF); so do the
        next two, type 2 <- ON and type 3 <- OFF (orders 2-3 against drivers ON-OFF).

        Args:
            orders: views of the orders left in the round's cells: types (1, 2), (2, 3), 3.
            drivers: views of the drivers left where those cells look this round: (ON, OFF),
                ON.
            out: views of the flows of substeps (0, 1), (2, 3) and 4 of ``SUBSTEPS``.
        """
        o12, o23, o3 = orders
        on_off, on = drivers
        f12, f34, f5 = out
        np.minimum(o12, on_off, out=f12)  # type 1 <- ON, type 2 <- OFF
        on_off -= f12
        o12 -= f12
        np.minimum(o23, on_off, out=f34)  # type 2 <- ON, type 3 <- OFF
        on_off -= f34
        o23 -= f34
        np.minimum(o3, on, out=f5)  # type 3 <- ON
        on -= f5
        o3 -= f5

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

        # Drivers in random order within their (cell, class) group: shuffle, then a stable
        # sort by group keeps the shuffled order inside each group (a radix sort on int16 keys).
        perm = rng.permutation(len(dgroup))
        dsorted = perm[np.argsort(dgroup[perm].astype(self._key_dtype), kind="stable")]

        self._run_rounds(order_counts, driver_counts, directions)
        buf = self._buf.reshape(-1)
        flow = buf[self._flow_gather]  # (round, substep, order cell), flat
        seg = flow.nonzero()[0]  # the segments, in that order
        count = flow[seg]

        # Rank starts of the segments in their order group and driver group, from the
        # exclusive sums of ``_make_rank_tables``.
        source = self._source
        np.add(directions, 1, out=source[1:])
        np.add.accumulate(buf[self._o_gather], out=self._o_cum[1:])
        o_first = self._o_cum[self._o_seg[seg]]
        d_gather = self._d_gather - self._offset[source[self._d_gather_round]]
        np.add.accumulate(buf[d_gather].reshape(-1), out=self._d_cum[1:])
        # (round, order cell): the driver cell's first position in the driver sums.
        dst_rank = self._dst_rank[source]
        d_seg = dst_rank[:, None, :] + self._d_rank_row
        d_first = self._d_cum[d_seg.reshape(-1)[seg]]

        # Pair the k-th order of each segment with its k-th driver.
        upto = np.add.accumulate(count)
        before = upto - count
        within = np.arange(upto[-1] if seg.size else 0)
        order_index = np.repeat(o_first - before, count) + within
        driver_index = dsorted[np.repeat(d_first - before, count) + within]
        return order_index, driver_index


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
