"""Paired comparisons of two policies played on the same days (common random numbers).

With common random numbers, policy A and policy B face the same order arrivals on evaluation
day d, so the day's difference D_d = revenue_A(d) - revenue_B(d) removes the day-to-day
variation of demand that both share. ``paired_difference`` gives the mean of D, its Student t
95% confidence interval mean +- t(0.975, n - 1) * sd(D) / sqrt(n) (it assumes the days'
differences are independent draws of one distribution, which holds: days are seeded
independently), and the number of days A beats B.

The t quantile is computed here (no SciPy dependency) from the exact closed form of Student's
t distribution for integer degrees of freedom (Abramowitz and Stegun 26.7.3-4), inverted by
bisection.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PairedDifference:
    """Summary of the paired differences D = a - b.

    Attributes:
        n: number of pairs.
        mean: mean of D.
        std: sample standard deviation of D (n - 1 in the denominator); NaN if n < 2.
        low: lower end of the confidence interval of the mean; NaN if n < 2.
        high: upper end.
        confidence: level of the interval (0.95).
        wins: pairs with a > b.
        ties: pairs with a == b.
    """

    n: int
    mean: float
    std: float
    low: float
    high: float
    confidence: float
    wins: int
    ties: int


def paired_difference(
    a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray, confidence: float = 0.95
) -> PairedDifference:
    """Mean of a - b with its t confidence interval, and the wins of a over b.

    Args:
        a: values of the first policy, one per day.
        b: values of the second policy on the same days, in the same order.
        confidence: level of the interval, in (0, 1).

    Raises:
        ValueError: a and b differ in length or are empty, or confidence is outside (0, 1).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1 or a.size == 0:
        raise ValueError(f"need two equally long, non-empty series, got {a.shape} and {b.shape}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    d = a - b
    n = d.size
    mean = float(d.mean())
    if n < 2:
        std = low = high = math.nan
    else:
        std = float(d.std(ddof=1))
        half = t_quantile(0.5 + confidence / 2.0, n - 1) * std / math.sqrt(n)
        low, high = mean - half, mean + half
    return PairedDifference(
        n=n,
        mean=mean,
        std=std,
        low=low,
        high=high,
        confidence=confidence,
        wins=int((d > 0).sum()),
        ties=int((d == 0).sum()),
    )


def t_cdf(t: float, df: int) -> float:
    """P(T <= t) for Student's t with ``df`` (integer >= 1) degrees of freedom."""
    if isinstance(df, bool) or int(df) != df or df < 1:
        raise ValueError(f"degrees of freedom must be an integer >= 1, got {df}")
    df = int(df)
    theta = math.atan(abs(t) / math.sqrt(df))
    c2 = math.cos(theta) ** 2
    # A(t | df) = P(|T| <= t), A&S 26.7.3 (odd df) and 26.7.4 (even df).
    if df % 2 == 1:
        term, total = 1.0, 0.0
        if df > 1:
            total = 1.0
            for k in range(1, (df - 3) // 2 + 1):
                term *= c2 * (2 * k) / (2 * k + 1)
                total += term
        inside = 2.0 / math.pi * (theta + math.sin(theta) * math.cos(theta) * total)
    else:
        term, total = 1.0, 1.0
        for k in range(1, (df - 2) // 2 + 1):
            term *= c2 * (2 * k - 1) / (2 * k)
            total += term
        inside = math.sin(theta) * total
    inside = min(max(inside, 0.0), 1.0)
    return 0.5 + inside / 2.0 if t >= 0 else 0.5 - inside / 2.0


def t_quantile(p: float, df: int) -> float:
    """The t with P(T <= t) = p, for Student's t with ``df`` degrees of freedom."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must lie in (0, 1), got {p}")
    if p < 0.5:
        return -t_quantile(1.0 - p, df)
    lo, hi = 0.0, 1.0
    while t_cdf(hi, df) < p:  # the quantile grows without bound as df -> 1 and p -> 1
        lo, hi = hi, hi * 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12 * max(1.0, hi):
            break
    return 0.5 * (lo + hi)


# --------------------------------------------------------------------------- bootstrap
# Percentile bootstrap of a paired mean difference (tournament rankings,
# ``marketsim.lab.tournament.report``). Where the t interval above assumes the mean of the
# differences is close to normal, the bootstrap only assumes the pairs are independent draws:
# it resamples the pairs with replacement and reads the interval off the resampled means.


@dataclass(frozen=True)
class BootstrapDifference:
    """Percentile bootstrap interval of the mean of paired differences D = a - b.

    Attributes:
        n: number of pairs.
        mean: mean of D (the estimate).
        low: lower end of the interval: the (1 - confidence) / 2 quantile of the resampled
            means.
        high: upper end: the (1 + confidence) / 2 quantile.
        confidence: level of the interval.
        resamples: bootstrap resamples drawn.
        wins: pairs with a > b.
        ties: pairs with a == b.
    """

    n: int
    mean: float
    low: float
    high: float
    confidence: float
    resamples: int
    wins: int
    ties: int


def bootstrap_difference(
    a: Sequence[float] | np.ndarray,
    b: Sequence[float] | np.ndarray,
    confidence: float = 0.95,
    resamples: int = 10_000,
    seed: int = 0,
) -> BootstrapDifference:
    """Mean of a - b with a percentile bootstrap confidence interval, and the wins of a.

    The pairs (a_i, b_i) are resampled with replacement ``resamples`` times from a generator
    seeded with ``seed`` (the interval is reproducible); the interval is the central
    ``confidence`` range of the resampled means. A constant difference gives a zero-width
    interval; one pair gives the point itself.

    Args:
        a: values of the first policy, one per pair (day).
        b: values of the second policy on the same days, in the same order.
        confidence: level of the interval, in (0, 1).
        resamples: bootstrap resamples, >= 1.
        seed: seed of the resampling generator.

    Raises:
        ValueError: a and b differ in length or are empty, confidence is outside (0, 1),
            or resamples < 1.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1 or a.size == 0:
        raise ValueError(f"need two equally long, non-empty series, got {a.shape} and {b.shape}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    if isinstance(resamples, bool) or int(resamples) != resamples or resamples < 1:
        raise ValueError(f"resamples must be an integer >= 1, got {resamples}")
    d = a - b
    n = d.size
    rng = np.random.default_rng(seed)
    means = np.empty(int(resamples))
    chunk = max(1, 2_000_000 // n)  # resamples per block: at most ~16 MB of indices at once
    for start in range(0, int(resamples), chunk):
        stop = min(int(resamples), start + chunk)
        idx = rng.integers(0, n, size=(stop - start, n))
        means[start:stop] = d[idx].mean(axis=1)
    tail = (1.0 - confidence) / 2.0
    low, high = np.quantile(means, [tail, 1.0 - tail])
    mean = float(d.mean())
    # Resampled means of a constant are that constant up to rounding: report it exactly.
    if np.all(d == d[0]):
        low = high = mean
    return BootstrapDifference(
        n=n,
        mean=mean,
        low=float(low),
        high=float(high),
        confidence=confidence,
        resamples=int(resamples),
        wins=int((d > 0).sum()),
        ties=int((d == 0).sum()),
    )


def smooth(values: Sequence[float], window: int) -> np.ndarray:
    """Trailing moving average: point i is the mean of the last ``window`` values up to i
    (fewer at the start); NaNs are skipped."""
    x = np.asarray(values, dtype=np.float64)
    out = np.full(x.shape, np.nan)
    for i in range(len(x)):
        part = x[max(0, i - window + 1) : i + 1]
        part = part[np.isfinite(part)]
        if part.size:
            out[i] = part.mean()
    return out


def smoothing_window(n_episodes: int) -> int:
    """Episodes per moving average of the learning curves: n / 20, at least 1, at most 50."""
    return int(min(50, max(1, round(n_episodes / 20))))
