"""Tests of marketsim.core.integrator: the paper's priority matching rule (SPEC section 4).

Three layers:

1. hand-computed cases on a single cell (``HexGrid.disk(radius=0)``) and on the 7-cell disk
   (``HexGrid.disk(radius=1)``), whose layout (from h3, checked in test_grid.py) is::

       cell  local IJ   ring-1 neighbours (the ring-1 cells form the cycle 1-2-4-6-5-3-1)
       0     ( 0,  0)   all of 1..6
       1     (-1, -1)   2, 3          opposite: 6
       2     (-1,  0)   1, 4          opposite: 5
       3     ( 0, -1)   1, 5          opposite: 4
       4     ( 0,  1)   2, 6
       5     ( 1,  0)   3, 6
       6     ( 1,  1)   4, 5

2. the vectorised ``PriorityMatcher`` against the per-order ``tests/reference_matcher.py`` on
   many random small markets: identical count tables and identical sets of matched orders;
   plus the law of which driver (so which platform) is picked;
3. hypothesis property tests of the invariants that the round semantics guarantee.

What the round semantics guarantee (derived from the rule, and checked below):

- a round pairs each order cell c with one driver cell D (c itself in round 0, one neighbour
  per direction round), and no driver cell serves two order cells in one round;
- drivers never come back, so if an order of c is still unmatched after the round (c, D), D
  has no free driver that this order could take at the end of matching either. Hence the
  matching is *maximal*: no unmatched order has an eligible free driver in its own cell or in
  any adjacent cell at the end. It is not *maximum* (see
  ``test_maximal_but_not_maximum_matching``);
- option-off first holds per driver cell: if a type 2 or 3 order got an option-on driver of
  cell D, no option-off driver of D is free at the end;
- type priority holds per (order cell, driver cell) round, not across cells: a type 3 order of
  a neighbour may take a driver that a type 1 order of another cell would have wanted in a
  later round (``test_type_priority_is_per_round_not_across_cells``).
"""

from __future__ import annotations

import copy
import pickle
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference_matcher import ReferenceMatcher, count_table

from marketsim.core.grid import NEIGHBOR_OFFSETS, HexGrid
from marketsim.core.integrator import PriorityMatcher, make_matcher

GRID0 = HexGrid.disk(radius=0)
GRID1 = HexGrid.disk(radius=1)
GRID2 = HexGrid.disk(radius=2)


def direction(grid: HexGrid, src: int, dst: int) -> int:
    """The direction d with grid.neighbors[src, d] == dst."""
    (d,) = np.flatnonzero(grid.neighbors[src] == dst)
    return int(d)


_MATCHERS: dict = {}


def run(
    grid: HexGrid,
    orders: list[tuple[int, int]],
    drivers: list[tuple[int, bool]],
    seed: int = 0,
    matcher_cls: type = PriorityMatcher,
) -> dict[int, int]:
    """Match (cell, type) orders with (cell, option_on) drivers; returns {order: driver}."""
    assert orders == sorted(orders), "orders must be sorted by (origin, type)"
    origin = np.array([c for c, _ in orders], dtype=np.int64)
    otype = np.array([j for _, j in orders], dtype=np.int8)
    dcell = np.array([c for c, _ in drivers], dtype=np.int64)
    don = np.array([on for _, on in drivers], dtype=bool)
    matcher = _MATCHERS.setdefault((matcher_cls, id(grid)), matcher_cls(grid))
    o_idx, d_idx = matcher.match(origin, otype, dcell, don, np.random.default_rng(seed))
    pairs = dict(zip(o_idx.tolist(), d_idx.tolist(), strict=True))
    assert len(pairs) == len(o_idx) == len(set(d_idx.tolist())), "order or driver used twice"
    return pairs


BOTH = pytest.mark.parametrize("matcher_cls", [PriorityMatcher, ReferenceMatcher])
SEEDS = range(20)


# --- 1. hand-computed cases -----------------------------------------------------------------


@BOTH
def test_type1_only_to_option_on(matcher_cls) -> None:
    # One cell: three type 1 orders, drivers off, on, off. Only driver 1 may serve a type 1
    # order, and the earliest order (index 0) gets it; the off drivers stay free.
    for seed in SEEDS:
        pairs = run(GRID0, [(0, 1)] * 3, [(0, False), (0, True), (0, False)], seed, matcher_cls)
        assert pairs == {0: 1}, f"seed {seed}"


@BOTH
def test_type1_has_priority_over_type2_for_option_on(matcher_cls) -> None:
    # Orders: type 1 (index 0), type 2 (index 1); one option-on driver. Substep 1 (type 1 <- on)
    # runs before type 2 may use option-on drivers: the type 1 order wins.
    for seed in SEEDS:
        assert run(GRID0, [(0, 1), (0, 2)], [(0, True)], seed, matcher_cls) == {0: 0}


@BOTH
def test_type2_prefers_option_off_then_uses_option_on(matcher_cls) -> None:
    for seed in SEEDS:
        # One type 2 order, drivers on, on, off: it takes the off driver (index 2).
        pairs = run(GRID0, [(0, 2)], [(0, True), (0, True), (0, False)], seed, matcher_cls)
        assert pairs == {0: 2}, f"seed {seed}"
        # Two type 2 orders, drivers on, off, on: order 0 takes the only off driver (1);
        # order 1 then takes one of the on drivers (0 or 2).
        pairs = run(GRID0, [(0, 2), (0, 2)], [(0, True), (0, False), (0, True)], seed, matcher_cls)
        assert pairs[0] == 1 and pairs[1] in (0, 2) and len(pairs) == 2, f"seed {seed}"
    # Over the seeds both on drivers get picked: the pick is random, not by index.
    second = {
        run(GRID0, [(0, 2), (0, 2)], [(0, True), (0, False), (0, True)], s, matcher_cls)[1]
        for s in range(40)
    }
    assert second == {0, 2}


@BOTH
def test_type3_gets_leftovers_off_first(matcher_cls) -> None:
    for seed in SEEDS:
        # Orders t1, t2, t3, t3; drivers on, on, off, off.
        # t1 <- an on driver (0|1); t2 <- an off driver (2|3); the first t3 (index 2) <- the
        # remaining off driver; the second t3 (index 3) <- the remaining on driver.
        drivers = [(0, True), (0, True), (0, False), (0, False)]
        pairs = run(GRID0, [(0, 1), (0, 2), (0, 3), (0, 3)], drivers, seed, matcher_cls)
        assert pairs[0] in (0, 1) and pairs[1] in (2, 3), f"seed {seed}"
        assert pairs[2] in (2, 3) and pairs[3] in (0, 1), f"seed {seed}"
        assert set(pairs.values()) == {0, 1, 2, 3}
        # Orders t2, t2, t3; drivers off, on: both t2 orders are served (off, then on) before
        # type 3 is considered, so the t3 order (index 2) is left out.
        pairs = run(GRID0, [(0, 2), (0, 2), (0, 3)], [(0, False), (0, True)], seed, matcher_cls)
        assert pairs == {0: 0, 1: 1}, f"seed {seed}"
        # Orders t2, t3; drivers on, off: t2 takes the off driver, t3 the on driver.
        pairs = run(GRID0, [(0, 2), (0, 3)], [(0, True), (0, False)], seed, matcher_cls)
        assert pairs == {0: 1, 1: 0}, f"seed {seed}"


@BOTH
def test_fcfs_within_order_group(matcher_cls) -> None:
    # Five type 2 orders, two drivers: the two earliest orders (0 and 1) are served.
    for seed in SEEDS:
        pairs = run(GRID0, [(0, 2)] * 5, [(0, False), (0, True)], seed, matcher_cls)
        assert sorted(pairs) == [0, 1] and pairs[0] == 0, f"seed {seed}"


@BOTH
def test_same_cell_before_neighbours(matcher_cls) -> None:
    # Cell 0 (centre) and cell 2 both hold a type 2 order; the only driver (off) is in cell 0.
    # Round 0 (own cell) runs before any direction round, so the centre's order (index 0)
    # takes it whatever the direction order; the order of cell 2 (index 1) stays unmatched.
    for seed in SEEDS:
        assert run(GRID1, [(0, 2), (2, 2)], [(0, False)], seed, matcher_cls) == {0: 0}
    # Same with a type 3 order in the centre against a type 1 order in the neighbour: the
    # own-cell round beats the neighbour's higher type priority.
    for seed in SEEDS:
        assert run(GRID1, [(0, 3), (2, 1)], [(0, True)], seed, matcher_cls) == {0: 0}
    # A centre order with drivers in the centre (index 1) and in cell 2 (index 0): the centre
    # driver serves it.
    for seed in SEEDS:
        assert run(GRID1, [(0, 2)], [(2, False), (0, False)], seed, matcher_cls) == {0: 1}


@BOTH
def test_neighbour_matching_when_own_cell_empty(matcher_cls) -> None:
    for seed in SEEDS:
        # A type 2 order in cell 1, one off driver in the centre (adjacent): matched.
        assert run(GRID1, [(1, 2)], [(0, False)], seed, matcher_cls) == {0: 0}
        # A type 1 order in cell 1: the centre's off driver is not eligible, its on driver is.
        assert run(GRID1, [(1, 1)], [(0, False)], seed, matcher_cls) == {}
        assert run(GRID1, [(1, 1)], [(0, False), (0, True)], seed, matcher_cls) == {0: 1}
        # Cell 4's order with drivers in cells 2 and 6 (both adjacent) only: one serves it.
        pairs = run(GRID1, [(4, 3)], [(2, True), (6, False)], seed, matcher_cls)
        assert len(pairs) == 1 and pairs[0] in (0, 1), f"seed {seed}"
        # The neighbour's own orders come first: cell 0 has a type 2 order and one driver,
        # cell 1 a type 2 order: cell 0 keeps its driver (round 0), cell 1 gets nothing.
        assert run(GRID1, [(0, 2), (1, 2)], [(0, False)], seed, matcher_cls) == {0: 0}


@BOTH
def test_no_match_across_non_adjacent_cells(matcher_cls) -> None:
    for seed in SEEDS:
        # Cells 1 and 6 are opposite on ring 1 (grid distance 2): no match.
        assert GRID1.distance[1, 6] == 2
        assert (
            run(GRID1, [(1, 1), (1, 2), (1, 3)], [(6, True), (6, False)], seed, matcher_cls) == {}
        )
        # On the radius-2 disk, a centre order and drivers on ring 2 only: no match.
        ring2 = np.flatnonzero(GRID2.ring == 2)
        drivers = [(int(c), bool(k % 2)) for k, c in enumerate(ring2)]
        assert run(GRID2, [(0, 2), (0, 3)], drivers, seed, matcher_cls) == {}


@BOTH
def test_direction_order_decides_between_two_neighbours(matcher_cls) -> None:
    # Cells 1 and 2 (both adjacent to the centre) each hold a type 2 order; the only driver is
    # in the centre. Cell 1 reaches the centre in direction +(1, 1) (index 4), cell 2 in
    # direction (+1, 0) (index 0): the one whose direction comes first in the interval's
    # shuffled order, rng.permutation(6) (the first draw), gets the driver.
    assert direction(GRID1, 1, 0) == 4 and direction(GRID1, 2, 0) == 0
    winners = []
    for seed in range(60):
        perm = list(np.random.default_rng(seed).permutation(6))
        expected = 0 if perm.index(4) < perm.index(0) else 1  # order index of the winner
        pairs = run(GRID1, [(1, 2), (2, 2)], [(0, False)], seed, matcher_cls)
        assert pairs == {expected: 0}, f"seed {seed}, directions {perm}"
        winners.append(expected)
    assert 0 < sum(winners) < 60  # both outcomes happen


@BOTH
def test_type_priority_is_per_round_not_across_cells(matcher_cls) -> None:
    # The centre's only driver (on) is wanted by a type 3 order of cell 1 and a type 1 order of
    # cell 2. Type priority only orders substeps within one round: whichever cell's direction
    # comes first takes it, even the type 3 order.
    outcomes = set()
    for seed in range(60):
        perm = list(np.random.default_rng(seed).permutation(6))
        expected = 0 if perm.index(4) < perm.index(0) else 1
        pairs = run(GRID1, [(1, 3), (2, 1)], [(0, True)], seed, matcher_cls)
        assert pairs == {expected: 0}, f"seed {seed}, directions {perm}"
        outcomes.add(expected)
    assert outcomes == {0, 1}


@BOTH
def test_maximal_but_not_maximum_matching(matcher_cls) -> None:
    # Orders: one in cell 1, one in cell 2 (adjacent to each other and to the centre).
    # Drivers: one in the centre (index 0), one in cell 3 (index 1; adjacent to 1, not to 2).
    # Directions: 1 -> 0 is +(1,1) (4); 1 -> 3 is (+1,0) (0); 2 -> 0 is (+1,0) (0) too.
    # If direction 4 comes before direction 0, cell 1 takes the centre driver, cell 2 has no
    # other neighbour with a driver, and the driver of cell 3 stays free: one match, although
    # two were possible (1 <- 3, 2 <- 0). Otherwise round "0" serves both orders at once.
    assert direction(GRID1, 1, 0) == 4 and direction(GRID1, 1, 3) == 0
    assert direction(GRID1, 2, 0) == 0 and GRID1.distance[2, 3] == 2
    sizes = set()
    for seed in range(40):
        perm = list(np.random.default_rng(seed).permutation(6))
        pairs = run(GRID1, [(1, 2), (2, 2)], [(0, False), (3, False)], seed, matcher_cls)
        if perm.index(4) < perm.index(0):
            assert pairs == {0: 0}, f"seed {seed}, directions {perm}"
        else:
            assert pairs == {0: 1, 1: 0}, f"seed {seed}, directions {perm}"
        sizes.add(len(pairs))
    assert sizes == {1, 2}


def test_empty_inputs() -> None:
    m = PriorityMatcher(GRID1)
    rng = np.random.default_rng(0)
    empty_i, empty_b = np.zeros(0, np.int64), np.zeros(0, bool)
    for origin, otype, dcell, don in [
        (empty_i, empty_i.astype(np.int8), empty_i, empty_b),
        (np.array([0, 3]), np.array([1, 2], np.int8), empty_i, empty_b),
        (empty_i, empty_i.astype(np.int8), np.array([0, 5]), np.array([True, False])),
    ]:
        o, d = m.match(origin, otype, dcell, don, rng)
        assert o.size == 0 and d.size == 0


def test_make_matcher() -> None:
    assert isinstance(make_matcher("priority", GRID1), PriorityMatcher)
    with pytest.raises(ValueError, match="unknown matching rule 'fifo'"):
        make_matcher("fifo", GRID1)


def test_flows_counts_by_hand() -> None:
    # flows() on counts: the centre holds 2 type 1, 1 type 2 and 3 type 3 orders and drivers
    # (off 1, on 2); cell 5 holds 1 type 1 order and no drivers; cell 6 holds 2 off drivers.
    # Round 0, centre: t1 <- on: 2 (on left 0); t2 <- off: 1 (off left 0); t3: nothing left.
    # Direction rounds: the centre's 3 type 3 orders take cell 6's two off drivers in the
    # round of direction 0 -> 6 = +(1,1) (index 4); cell 5's type 1 order finds no on driver.
    orders = np.zeros((7, 3), dtype=np.int64)
    drivers = np.zeros((7, 2), dtype=np.int64)
    orders[0] = (2, 1, 3)
    orders[5] = (1, 0, 0)
    drivers[0] = (1, 2)
    drivers[6] = (2, 0)
    directions = np.array([5, 4, 3, 2, 1, 0])
    flow, dst = PriorityMatcher(GRID1).flows(orders, drivers, directions)
    assert flow.shape == (7, 5, 7) and dst.shape == (7, 7)
    assert flow[0, :, 0].tolist() == [2, 1, 0, 0, 0]  # substeps t1on, t2off, t2on, t3off, t3on
    r = 1 + list(directions).index(4)
    assert dst[r, 0] == 6
    assert flow[r, :, 0].tolist() == [0, 0, 0, 2, 0]
    assert flow.sum() == 5
    np.testing.assert_array_equal(dst[0], np.arange(7))
    for k, d in enumerate(directions, start=1):
        np.testing.assert_array_equal(dst[k], GRID1.neighbors[:, d])


def test_flows_same_after_earlier_calls_and_copies() -> None:
    # Later calls, a call after one that matched nothing, and copies made by pickling
    # (SuperSuit, Ray) give a fresh matcher's answer: no state leaks from call to call.
    rng = np.random.default_rng(3)
    matcher = PriorityMatcher(GRID1)
    for _ in range(5):
        orders, drivers = rng.integers(0, 4, (7, 3)), rng.integers(0, 4, (7, 2))
        directions = rng.permutation(6)
        expected, expected_dst = PriorityMatcher(GRID1).flows(orders, drivers, directions)
        clones = (copy.deepcopy(matcher), pickle.loads(pickle.dumps(matcher)))
        for m in (matcher, *clones):
            flow, dst = m.flows(orders, drivers, directions)
            np.testing.assert_array_equal(flow, expected)
            np.testing.assert_array_equal(dst, expected_dst)
        matcher.flows(orders, np.zeros_like(drivers), directions)  # matches nothing


# --- 2. against the reference matcher -------------------------------------------------------

SUBSET_GRIDS = [
    # Irregular cell sets: the matrix has holes, and neighbours are missing inside it.
    HexGrid.from_cells([c for k, c in enumerate(GRID2.cells) if k % 3 != 1]),
    HexGrid.from_cells([c for k, c in enumerate(GRID2.cells) if k not in (0, 4, 11)]),
]
GRIDS = [GRID0, GRID1, GRID2, *SUBSET_GRIDS]


def random_market(grid: HexGrid, rng: np.random.Generator, max_orders: int, max_drivers: int):
    n = grid.n_cells
    n_orders = int(rng.integers(0, max_orders + 1))
    n_drivers = int(rng.integers(0, max_drivers + 1))
    origin = rng.integers(0, n, n_orders)
    otype = rng.integers(1, 4, n_orders).astype(np.int8)
    order = np.lexsort((otype, origin))
    driver_cell = rng.integers(0, n, n_drivers)
    driver_on = rng.random(n_drivers) < rng.random()
    return origin[order], otype[order], driver_cell, driver_on


@pytest.mark.parametrize("grid_index", range(len(GRIDS)))
def test_count_tables_equal_reference(grid_index: int) -> None:
    """Counts per (origin, type, driver cell, class) and the matched orders are identical.

    Both matchers draw the direction order first from identically seeded generators; after
    that only the identities of the drivers within a (cell, class) group are random.
    """
    grid = GRIDS[grid_index]
    fast, slow = PriorityMatcher(grid), ReferenceMatcher(grid)
    market_rng = np.random.default_rng(1000 + grid_index)
    n = grid.n_cells
    n_matched = 0
    for k in range(150):
        # Sparse to crowded markets, so that every round and substep gets exercised.
        scale = int(market_rng.choice([2, 3, 6]))
        origin, otype, dcell, don = random_market(grid, market_rng, scale * n, scale * n)
        o1, d1 = fast.match(origin, otype, dcell, don, np.random.default_rng(k))
        o2, d2 = slow.match(origin, otype, dcell, don, np.random.default_rng(k))
        t1 = count_table(o1, d1, origin, otype, dcell, don, n)
        t2 = count_table(o2, d2, origin, otype, dcell, don, n)
        np.testing.assert_array_equal(t1, t2, err_msg=f"market {k} on grid {grid_index}")
        np.testing.assert_array_equal(np.sort(o1), np.sort(o2), err_msg=f"market {k}")
        n_matched += len(o1)
    assert n_matched > 80 * n, n_matched  # the comparison is not vacuous


def test_count_tables_equal_reference_default_grid() -> None:
    grid = HexGrid.disk()
    fast, slow = PriorityMatcher(grid), ReferenceMatcher(grid)
    market_rng = np.random.default_rng(7)
    for k in range(30):
        origin, otype, dcell, don = random_market(grid, market_rng, 150, 120)
        o1, d1 = fast.match(origin, otype, dcell, don, np.random.default_rng(k))
        o2, d2 = slow.match(origin, otype, dcell, don, np.random.default_rng(k))
        np.testing.assert_array_equal(
            count_table(o1, d1, origin, otype, dcell, don, grid.n_cells),
            count_table(o2, d2, origin, otype, dcell, don, grid.n_cells),
            err_msg=f"market {k}",
        )


def parallelogram_grid(h: int, w: int) -> SimpleNamespace:
    """The cells (i, j), 0 <= i < h, 0 <= j < w, in local IJ, with just what the matchers use
    (``n_cells``, ``shape``, ``ij``, ``neighbors``): a stand-in for a large ``HexGrid``, whose
    (n, n) distance matrix would not fit in memory."""
    i, j = np.divmod(np.arange(h * w), w)
    neighbors = np.full((h * w, 6), -1, dtype=np.int64)
    for d, (di, dj) in enumerate(NEIGHBOR_OFFSETS):
        ok = (0 <= i + di) & (i + di < h) & (0 <= j + dj) & (j + dj < w)
        neighbors[ok, d] = (i[ok] + di) * w + j[ok] + dj
    return SimpleNamespace(
        n_cells=h * w, shape=(h, w), ij=np.stack([i, j], axis=1), neighbors=neighbors
    )


@pytest.mark.parametrize("h, w", [(2, 5461), (3, 3641), (4, 4000)])
def test_large_grids_group_keys(h: int, w: int) -> None:
    """Grids of 10,922, 10,923 and 16,000 cells: around the size where the group keys
    (3 n order groups, 2 n driver groups) stop fitting a 16-bit sort key. Orders and drivers
    sit in the last cells, whose keys are the largest."""
    grid = parallelogram_grid(h, w)
    n = grid.n_cells
    rng = np.random.default_rng(n)
    # The last 30 cells of the last two rows (adjacent to each other).
    last = np.r_[np.arange(n - w - 30, n - w), np.arange(n - 30, n)]
    for k in range(3):
        origin = np.sort(rng.choice(last, 300))
        otype = rng.integers(1, 4, 300).astype(np.int8)
        order = np.lexsort((otype, origin))
        origin, otype = origin[order], otype[order]
        dcell = rng.choice(last, 250)
        don = rng.random(250) < 0.5
        o1, d1 = PriorityMatcher(grid).match(origin, otype, dcell, don, np.random.default_rng(k))
        o2, d2 = ReferenceMatcher(grid).match(origin, otype, dcell, don, np.random.default_rng(k))
        assert len(set(d1.tolist())) == len(d1) and len(set(o1.tolist())) == len(o1)
        np.testing.assert_array_equal(np.sort(o1), np.sort(o2), err_msg=f"n={n}, market {k}")
        assert np.all(don[d1][otype[o1] == 1])
        rows, cols = np.divmod(origin[o1], w)
        drow, dcol = np.divmod(dcell[d1], w)
        di, dj = drow - rows, dcol - cols
        assert np.all((np.abs(di) + np.abs(dj) + np.abs(di - dj)) // 2 <= 1)
        # Pair-level tables, without an (n, 3, n, 2) array.
        key1 = sorted(zip(origin[o1], otype[o1], dcell[d1], don[d1], strict=True))
        key2 = sorted(zip(origin[o2], otype[o2], dcell[d2], don[d2], strict=True))
        assert key1 == key2, f"n={n}, market {k}"
        assert len(o1) > 50


@BOTH
def test_drivers_picked_uniformly_within_cell_and_class(matcher_cls) -> None:
    """Drivers of different platforms with the same setting are equally likely to be picked.

    Cell 0 of the 7-cell disk holds 8 off drivers (platform A: indices 0-5, platform B: 6-7)
    and 4 on drivers (A: 8-10, B: 11). Orders: 3 type 2 in cell 0 (take 3 of the 8 off
    drivers), 2 type 1 in cell 1 (take 2 of the 4 on drivers in the neighbour round).
    Exact law: each off driver is matched with probability 3/8, each on driver with 2/4; the
    number of platform B off drivers matched is hypergeometric(8, 2, 3):
    P(0) = C(6,3)/C(8,3) = 20/56, P(1) = 2*C(6,2)/56 = 30/56, P(2) = C(6,1)/56 = 6/56.
    Platform A is listed first: a matcher that picked by index would never match B.
    """
    draws = 3000
    drivers = [(0, False)] * 8 + [(0, True)] * 4
    platform_b = np.array([6, 7, 11])
    hits = np.zeros(12)
    b_off = np.zeros(3)
    for seed in range(draws):
        pairs = run(GRID1, [(0, 2)] * 3 + [(1, 1)] * 2, drivers, seed, matcher_cls)
        assert len(pairs) == 5
        matched = np.array(list(pairs.values()))
        hits[matched] += 1
        b_off[np.isin(matched, platform_b[:2]).sum()] += 1
    p = np.array([3 / 8] * 8 + [2 / 4] * 4)
    z = (hits / draws - p) / np.sqrt(p * (1 - p) / draws)
    assert np.abs(z).max() < 4.5, z.round(2)
    expected = np.array([20, 30, 6]) / 56 * draws
    chi2 = ((b_off - expected) ** 2 / expected).sum()
    assert chi2 < 20.0, (b_off, expected)  # chi2(2): P(> 20) ~ 5e-5


def test_platform_share_agrees_with_reference_statistically() -> None:
    """Over many draws of one market, the fast and the reference matcher give each platform
    the same mean number of matches (per class), within sampling error."""
    grid = GRID1
    rng = np.random.default_rng(3)
    n_drivers = 30
    dcell = rng.integers(0, 7, n_drivers)
    don = rng.random(n_drivers) < 0.5
    platform = rng.integers(0, 3, n_drivers)
    origin = np.sort(rng.integers(0, 7, 25))
    otype = rng.integers(1, 4, 25).astype(np.int8)
    order = np.lexsort((otype, origin))
    origin, otype = origin[order], otype[order]
    draws = 1500
    result = {}
    for cls in (PriorityMatcher, ReferenceMatcher):
        m = cls(grid)
        per_platform = np.zeros((draws, 3, 2))
        for s in range(draws):
            _, d = m.match(origin, otype, dcell, don, np.random.default_rng(s))
            np.add.at(per_platform[s], (platform[d], don[d].astype(int)), 1)
        result[cls.__name__] = per_platform
    a, b = result["PriorityMatcher"], result["ReferenceMatcher"]
    se = np.sqrt((a.var(axis=0) + b.var(axis=0)) / draws) + 1e-9
    z = (a.mean(axis=0) - b.mean(axis=0)) / se
    assert np.abs(z).max() < 4.5, z.round(2)
    assert a.sum() > 0.5 * draws * 20  # a busy market: the comparison has power


# --- 3. property tests ------------------------------------------------------------------------

PROPERTY_GRIDS = [GRID0, GRID1, GRID2, *SUBSET_GRIDS]
PROPERTY_MATCHERS = [PriorityMatcher(g) for g in PROPERTY_GRIDS]


@st.composite
def markets(draw):
    gi = draw(st.integers(0, len(PROPERTY_GRIDS) - 1))
    n = PROPERTY_GRIDS[gi].n_cells
    orders = draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(1, 3)), max_size=60))
    drivers = draw(st.lists(st.tuples(st.integers(0, n - 1), st.booleans()), max_size=60))
    seed = draw(st.integers(0, 2**32 - 1))
    orders.sort()
    origin = np.array([c for c, _ in orders], dtype=np.int64)
    otype = np.array([j for _, j in orders], dtype=np.int8)
    dcell = np.array([c for c, _ in drivers], dtype=np.int64)
    don = np.array([on for _, on in drivers], dtype=bool)
    return gi, origin, otype, dcell, don, seed


def check_invariants(grid, origin, otype, dcell, don, o_idx, d_idx) -> None:
    n_orders, n_drivers = len(origin), len(dcell)
    assert len(o_idx) == len(d_idx)
    # No order and no driver matched twice; indices in range.
    assert len(set(o_idx.tolist())) == len(o_idx), "an order matched twice"
    assert len(set(d_idx.tolist())) == len(d_idx), "a driver matched twice"
    assert np.all((0 <= o_idx) & (o_idx < n_orders)) and np.all((0 <= d_idx) & (d_idx < n_drivers))

    o_cell, o_type = origin[o_idx], otype[o_idx]
    d_cell, d_on = dcell[d_idx], don[d_idx]
    # Type 1 only to option-on drivers.
    assert np.all(d_on[o_type == 1]), "type 1 order served by an option-off driver"
    # Drivers only in the order's cell or an adjacent one.
    assert np.all(grid.distance[o_cell, d_cell] <= 1), "driver too far from the order"

    order_free = np.ones(n_orders, dtype=bool)
    order_free[o_idx] = False
    driver_free = np.ones(n_drivers, dtype=bool)
    driver_free[d_idx] = False
    free_on = np.bincount(dcell[driver_free & don], minlength=grid.n_cells)
    free_off = np.bincount(dcell[driver_free & ~don], minlength=grid.n_cells)
    free_any = free_on + free_off

    # Option-off first, per driver cell: a type 2/3 order served by an option-on driver of
    # cell D means no option-off driver of D is left free.
    on_served_23 = (o_type >= 2) & d_on
    assert np.all(free_off[d_cell[on_served_23]] == 0), "option-on used while option-off free"

    # Same cell first: an order served from a neighbour leaves no eligible driver free in its
    # own cell (type 1: option-on drivers; types 2 and 3: any driver).
    remote = d_cell != o_cell
    eligible_own = np.where(o_type == 1, free_on[o_cell], free_any[o_cell])
    assert np.all(eligible_own[remote] == 0), "served from a neighbour with own cell free"

    # Maximality: no unmatched order has an eligible free driver in its cell or a neighbour.
    for k in np.flatnonzero(order_free):
        c, j = int(origin[k]), int(otype[k])
        near = [c] + [int(x) for x in grid.neighbors[c] if x >= 0]
        pool = free_on if j == 1 else free_any
        assert pool[near].sum() == 0, f"order {k} (cell {c}, type {j}) left with a free driver"

    # First come, first served: within a (cell, type) group the matched orders are the
    # earliest ones.
    for c in np.unique(origin):
        for j in (1, 2, 3):
            group = np.flatnonzero((origin == c) & (otype == j))
            served = ~order_free[group]
            assert not np.any(served[1:] & ~served[:-1]), f"FCFS broken in ({c}, {j})"

    # Type priority within the cell pair's round: if a type 1 order of cell c stays unmatched,
    # no order of c of type 2 or 3 took an option-on driver; if a type 2 order of c stays
    # unmatched, no type 3 order of c was served at all.
    for c in np.unique(origin[order_free]):
        left = set(otype[order_free & (origin == c)].tolist())
        mine = o_cell == c
        if 1 in left:
            assert not np.any(mine & (o_type >= 2) & d_on), f"cell {c}: type 1 skipped"
        if 2 in left:
            assert not np.any(mine & (o_type == 3)), f"cell {c}: type 3 before type 2"


@settings(max_examples=200, deadline=None)
@given(markets())
def test_invariants_hold(market) -> None:
    gi, origin, otype, dcell, don, seed = market
    grid = PROPERTY_GRIDS[gi]
    o_idx, d_idx = PROPERTY_MATCHERS[gi].match(
        origin, otype, dcell, don, np.random.default_rng(seed)
    )
    check_invariants(grid, origin, otype, dcell, don, o_idx, d_idx)


@settings(max_examples=100, deadline=None)
@given(markets())
def test_reference_satisfies_the_same_invariants_and_counts(market) -> None:
    gi, origin, otype, dcell, don, seed = market
    grid = PROPERTY_GRIDS[gi]
    o2, d2 = ReferenceMatcher(grid).match(origin, otype, dcell, don, np.random.default_rng(seed))
    check_invariants(grid, origin, otype, dcell, don, o2, d2)
    o1, d1 = PROPERTY_MATCHERS[gi].match(origin, otype, dcell, don, np.random.default_rng(seed))
    np.testing.assert_array_equal(
        count_table(o1, d1, origin, otype, dcell, don, grid.n_cells),
        count_table(o2, d2, origin, otype, dcell, don, grid.n_cells),
    )


def test_invariant_checker_catches_violations() -> None:
    """The property checks are not vacuous: each one rejects a matching that breaks it."""
    grid = GRID1
    origin = np.array([0, 0, 1], dtype=np.int64)
    otype = np.array([1, 2, 2], dtype=np.int8)
    dcell = np.array([0, 0, 6], dtype=np.int64)
    don = np.array([False, True, False])
    bad = {
        "type 1 order served by an option-off": ([0], [0]),
        "driver matched twice": ([1, 2], [1, 1]),
        "too far": ([2], [2]),
        "option-on used while option-off free": ([1], [1]),
        "left with a free driver": ([0], [1]),
    }
    for message, (o, d) in bad.items():
        with pytest.raises(AssertionError, match=message):
            check_invariants(grid, origin, otype, dcell, don, np.array(o), np.array(d))
    # Served from a neighbour although the own cell had a free driver.
    with pytest.raises(AssertionError, match="served from a neighbour"):
        check_invariants(
            grid,
            np.array([1]),
            np.array([2], np.int8),
            np.array([0, 1]),
            np.array([False, False]),
            np.array([0]),
            np.array([0]),
        )
