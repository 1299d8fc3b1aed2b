"""The per-cell reference: what a learner could find in this market, cell by cell.

A diagnostic, not an entrant. It fits, on days of uniformly random per-cell ratios for the
focal platform (``platform_1``; the other platforms at 0.3), a regression of **each cell's own
fares** (``Interval.revenue_by_cell``: the platform's drivers matched in that cell, the paper's
per-grid matching results b_{i,t}) on the cell's local state and its ratio a:

    fares_i ~ phi(s_i) . w0 + a_i phi(s_i) . w1 + a_i^2 phi(s_i) . w2

where phi(s_i) holds what the platform itself observes of the cell: its own idle drivers, the
cell's waiting orders per type, its six neighbours' waiting orders per type, the time of day
and the cell's ring (``--with-rivals`` adds the rivals' idle drivers in the cell, which the
platform does not observe). Played greedily, it sets in every cell the ratio of {0, 0.1, ...,
1} with the highest predicted fares. Its gain over always-accept on fresh days, paired, is
what per-cell credit assignment can reach with this information; a learner that trains on
the platform's total reward must find the same effects among the other cells' noise.

    .venv/bin/python tools/percell_reference.py                     # 100 random days, 20 test
    .venv/bin/python tools/percell_reference.py --fit-days 20 --test-seeds 0-9
    .venv/bin/python tools/percell_reference.py --profile beijing_sparse

Fit days are seeded 5000, 5001, ...; the test days (default 0-19) are other days.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))  # tune_threshold's seed parsing and figures of gain

from tune_threshold import gain_text, parse_seeds, seed_span  # noqa: E402

from marketsim.core.market import Market  # noqa: E402
from marketsim.core.profiles import Profile  # noqa: E402
from marketsim.core.profiles import get as get_profile  # noqa: E402
from marketsim.lab import facts  # noqa: E402

FOCAL = facts.FOCAL
GRID = np.round(np.linspace(0.0, 1.0, 11), 1)  # the ratios the greedy policy chooses from
FIT_SEED0 = 5000  # fit day k is seeded FIT_SEED0 + k: not a day the docs report on
RIDGE = 1e-3  # relative ridge penalty: keeps rarely seen feature combinations finite


def cell_features(market: Market, with_rivals: bool = False) -> np.ndarray:
    """(n, F) features of every cell at decision time (before the action).

    Columns: 1; own idle drivers, and log1p of it; the cell's waiting orders of types 1-3
    (log1p); its neighbours' (log1p of the sum over the six); the cell's Discount-only and
    Standard-paying (types 2 and 3) orders per own idle driver (what the ``threshold`` rule
    reads); sin and cos of the time of day; one column per ring level above 0; with
    ``with_rivals``, log1p of the rivals' idle drivers.
    """
    grid = market.grid
    idle = market.idle_counts().sum(axis=2)  # (P, n)
    own = idle[FOCAL].astype(np.float64)
    orders = market.waiting_orders().astype(np.float64)  # (n, 3)
    nb = grid.neighbors  # (n, 6), -1 where none
    padded = np.vstack([orders, np.zeros((1, 3))])
    around = padded[nb].sum(axis=1)  # index -1 reads the zero row
    phase = 2.0 * np.pi * market.t / market.horizon
    n = grid.n_cells
    rings = (grid.ring[:, None] == np.arange(1, int(grid.ring.max()) + 1)[None, :]).astype(float)
    cols = [
        np.ones(n),
        own,
        np.log1p(own),
        np.log1p(orders),
        np.log1p(around),
        orders[:, 0] / np.maximum(own, 1.0),
        (orders[:, 1] + orders[:, 2]) / np.maximum(own, 1.0),
        np.full(n, np.sin(phase)),
        np.full(n, np.cos(phase)),
        rings,
    ]
    if with_rivals:
        cols.append(np.log1p(idle.sum(axis=0) - idle[FOCAL]))
    return np.column_stack(cols)


def design(phi: np.ndarray, ratio: np.ndarray) -> np.ndarray:
    """(rows, 3F): phi, a phi and a^2 phi side by side."""
    a = ratio[:, None]
    return np.hstack([phi, a * phi, a * a * phi])


@dataclass(frozen=True)
class Reference:
    """A fitted per-cell model: ``weights`` of ``design`` (3F,), and how it was fitted."""

    weights: np.ndarray
    with_rivals: bool
    r2: float
    rows: int

    def predict(self, phi: np.ndarray, ratio: np.ndarray) -> np.ndarray:
        """Predicted fares per row for the given features and ratios."""
        return design(phi, ratio) @ self.weights

    def best_ratios(self, phi: np.ndarray) -> np.ndarray:
        """Per cell, the ratio of ``GRID`` with the highest predicted fares."""
        F = phi.shape[1]
        w0, w1, w2 = self.weights[:F], self.weights[F : 2 * F], self.weights[2 * F :]
        value = (phi @ w0)[:, None] + np.outer(phi @ w1, GRID) + np.outer(phi @ w2, GRID**2)
        return GRID[np.argmax(value, axis=1)]

    def policy(self):
        """The greedy policy as a ``facts.focal_day`` callable of the market."""
        return lambda market: self.best_ratios(cell_features(market, self.with_rivals))


def collect(
    profile: Profile, days: int, seed0: int = FIT_SEED0, with_rivals: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Features, ratios and per-cell fares of ``days`` days of uniformly random per-cell
    ratios for the focal platform (its ratio generator is seeded with the day's seed, apart
    from the market's own generators), the others at 0.3."""
    market = Market(profile)
    P, n = market.n_platforms, market.n_cells
    phis, ratios, fares = [], [], []
    for day in range(days):
        seed = seed0 + day
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(9,)))
        market.reset(seed)
        action = np.full((P, n), facts.RIVALS_RATIO)
        while not market.done:
            phis.append(cell_features(market, with_rivals))
            action[FOCAL] = rng.random(n)
            ratios.append(action[FOCAL].copy())
            iv = market.step(action)
            fares.append(iv.revenue_by_cell[FOCAL])
    return np.vstack(phis), np.concatenate(ratios), np.concatenate(fares)


def fit(
    profile: str | Profile = "beijing",
    days: int = 100,
    with_rivals: bool = False,
    seed0: int = FIT_SEED0,
) -> Reference:
    """Fit the per-cell model on ``days`` random-play days (ridge least squares)."""
    phi, ratio, y = collect(get_profile(profile), days, seed0, with_rivals)
    X = design(phi, ratio)
    gram = X.T @ X
    gram[np.diag_indices_from(gram)] += RIDGE * np.mean(np.diag(gram))
    w = np.linalg.solve(gram, X.T @ y)
    resid = y - X @ w
    r2 = 1.0 - float(resid @ resid) / float(((y - y.mean()) ** 2).sum())
    return Reference(weights=w, with_rivals=with_rivals, r2=r2, rows=len(y))


def evaluate(
    reference: Reference, profile: str | Profile = "beijing", seeds: Sequence[int] = range(20)
) -> dict:
    """The greedy reference against always-accept on ``seeds``, paired (``facts.Paired``),
    with the two policies' day records."""
    prof = get_profile(profile)
    market = Market(prof)
    policy = reference.policy()
    ref = [facts.focal_day(prof, policy, int(s), market=market) for s in seeds]
    always = [facts.focal_day(prof, 1.0, int(s), market=market) for s in seeds]
    gain = facts.paired([d["revenue"] for d in ref], [d["revenue"] for d in always])
    return {"paired": gain, "reference_days": ref, "always_days": always}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--profile", default="beijing", help="built-in name or profile .npz")
    parser.add_argument("--fit-days", type=int, default=100, help="random-play days to fit on")
    parser.add_argument("--test-seeds", type=parse_seeds, default=list(range(20)))
    parser.add_argument(
        "--with-rivals",
        action="store_true",
        help="also use the rivals' idle drivers in the cell (not in the platform's observation)",
    )
    args = parser.parse_args(argv)
    if args.fit_days < 1:
        parser.error("--fit-days must be >= 1")
    start = time.time()
    reference = fit(args.profile, args.fit_days, args.with_rivals)
    result = evaluate(reference, args.profile, args.test_seeds)
    days = result["reference_days"]
    ratio = np.mean([d["ratio_t"] for d in days], axis=0)  # (T, n)
    ring = get_profile(args.profile).grid.ring
    per_hour = ratio.shape[0] // 24
    hourly = ratio.reshape(24, per_hour, -1).mean(axis=1)
    print(
        f"per-cell reference on {args.profile}: fitted on {args.fit_days} random days "
        f"({reference.rows:,} cell-intervals, R^2 {reference.r2:.3f}"
        f"{', with the rivals idle drivers' if args.with_rivals else ''})"
    )
    print(f"greedy vs always-accept, {seed_span(args.test_seeds)}: {gain_text(result['paired'])}")
    for k in range(int(ring.max()) + 1):
        cells = ring == k
        print(
            f"  ring {k}: mean ratio {ratio[:, cells].mean():.2f}; 17:00-20:00 "
            f"{hourly[17:20, cells].mean():.2f}, 1:00-5:00 {hourly[1:5, cells].mean():.2f}"
        )
    print(f"({time.time() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
