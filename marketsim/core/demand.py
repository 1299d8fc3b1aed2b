"""Order arrivals (SPEC section 3): Poisson counts per interval, cell and type; OD destinations.

A day's orders are drawn at once when an episode starts, from the demand generator alone, so
two policies run with one seed face exactly the same orders (common random numbers).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from marketsim.core.profiles import N_TYPES, Profile


@dataclass(frozen=True)
class DayOrders:
    """All orders of one day, sorted by (interval, origin cell, type).

    Attributes:
        origin, dest: (n_orders,) cell indices (action order).
        otype: (n_orders,) order type 1, 2 or 3.
        start: (T + 1,) orders of interval t are ``start[t]:start[t + 1]``.
        counts: (T, n_cells, 3) arrivals per interval, cell and type.
    """

    origin: np.ndarray
    dest: np.ndarray
    otype: np.ndarray
    start: np.ndarray
    counts: np.ndarray

    def interval(self, t: int) -> slice:
        return slice(int(self.start[t]), int(self.start[t + 1]))


def draw_day(profile: Profile, horizon: int, rng: np.random.Generator) -> DayOrders:
    """Draw the arrivals of intervals 0 .. horizon-1 and each order's destination."""
    n = profile.n_cells
    counts = rng.poisson(profile.demand[:horizon])  # (T, n, 3)
    flat = counts.reshape(-1)
    total = int(flat.sum())
    group = np.repeat(np.arange(flat.size), flat)  # (t, cell, type) of each order, sorted
    t_of = group // (n * N_TYPES)
    origin = (group // N_TYPES) % n
    otype = (group % N_TYPES + 1).astype(np.int8)

    # Inverse-CDF sampling of destinations, all origins at once: row o of the cumulative OD
    # matrix is shifted by o so that one searchsorted over the flattened rows serves every order.
    if profile.od.ndim == 2:
        row = origin
        cdf = np.cumsum(profile.od, axis=1)
    else:
        row = t_of * n + origin
        cdf = np.cumsum(profile.od[:horizon].reshape(-1, n), axis=1)
    cdf[:, -1] = 1.0
    shifted = (cdf + np.arange(cdf.shape[0])[:, None]).reshape(-1)
    u = rng.random(total)
    pos = np.searchsorted(shifted, row + u, side="right")
    dest = np.minimum(pos - row * n, n - 1)

    start = np.zeros(horizon + 1, dtype=np.int64)
    np.cumsum(counts.reshape(horizon, -1).sum(axis=1), out=start[1:])
    return DayOrders(
        origin=origin.astype(np.int64),
        dest=dest.astype(np.int64),
        otype=otype,
        start=start,
        counts=counts,
    )
