"""The tournament's numbers: each entrant's standing against the reference, per day paired
(``standings``), and the entrant x background / seat grids of means and paired differences.
The statistics are explained in ``marketsim.lab.tournament.report``'s docstring.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from marketsim.lab.stats import BootstrapDifference, bootstrap_difference

CONFIDENCE = 0.95
RESAMPLES = 10_000  # bootstrap resamples of the paired differences
SLOT = ["seat", "background", "seed"]  # a match slot: what an entrant plays a match in
DAY = [*SLOT, "episode"]  # one evaluation day of a slot, the same for every entrant


@dataclass(frozen=True)
class Standing:
    """One entrant's line of the ranking.

    Attributes:
        entrant: its name.
        agent: its agent kind.
        learns: whether it trained in its matches.
        days: evaluation rows (seat x background x seed x day).
        mean_revenue: mean daily focal revenue.
        vs_reference: paired difference to the reference over market days (seed, day), None
            for the reference itself.
        matches_won: match slots (seat, background, seed) where its mean revenue over the
            days was the highest of all entrants (ties count for each tied entrant).
        beats_reference: slots where it earned more than the reference.
        slots: slots it played.
    """

    entrant: str
    agent: str
    learns: bool
    days: int
    mean_revenue: float
    vs_reference: BootstrapDifference | None
    matches_won: int
    beats_reference: int
    slots: int


def standings(results: pd.DataFrame, config: dict[str, Any]) -> list[Standing]:
    """The ranking of the entrants of ``config`` in ``results`` (``read_results``), best mean
    focal revenue first."""
    reference = config["reference"]
    played = results[results["entrant"].isin(list(config["entrants"]))]
    slots = _slot_means(played)
    won = slots >= slots.groupby(level=SLOT).transform("max")
    ref_slots = slots[slots.index.get_level_values("entrant") == reference].droplevel("entrant")
    beats = slots > ref_slots.reindex(slots.index.droplevel("entrant")).to_numpy()
    paired = _paired(played, reference)
    out = []
    for e, spec in config["entrants"].items():
        mine = played[played["entrant"] == e]
        if mine.empty:
            continue
        out.append(
            Standing(
                entrant=e,
                agent=spec["agent"],
                learns=bool(spec.get("learn")),
                days=len(mine),
                mean_revenue=_mean(mine["focal_revenue"]),
                vs_reference=None if e == reference else _by_day(paired[paired["entrant"] == e]),
                matches_won=int(won[e].sum()),
                beats_reference=int(beats[e].sum()),
                slots=len(slots[e]),
            )
        )
    return sorted(out, key=lambda s: -s.mean_revenue)


def _mean(values: pd.Series) -> float:
    """``np.mean`` of the values as floats. A groupby's own ``mean`` sums with compensation,
    which can move the last bit of a figure; this keeps the report's arithmetic as it was."""
    return float(np.mean(values.to_numpy(dtype=float)))


def _nanmean(values: pd.Series) -> float:
    """``_mean`` of the values that are not NaN (NaN if none is)."""
    return float(np.nanmean(values.to_numpy(dtype=float)))


def _paired(results: pd.DataFrame, reference: str) -> pd.DataFrame:
    """The rows of the days the reference played too, with ``difference``: the row's focal
    revenue minus the reference's on the same (seat, background, seed, day)."""
    ref = results.loc[results["entrant"] == reference, [*DAY, "focal_revenue"]]
    paired = results.merge(ref, on=DAY, how="inner", suffixes=("", "_reference"))
    return paired.assign(difference=paired["focal_revenue"] - paired["focal_revenue_reference"])


def _by_day(paired: pd.DataFrame) -> BootstrapDifference | None:
    """Bootstrap of one entrant's difference over market days (seed, day), each day's value
    the mean difference over the (seat, background) cells both played (``_paired`` rows)."""
    if paired.empty:
        return None
    d = paired.groupby(["seed", "episode"])["difference"].agg(_mean).to_numpy()
    return bootstrap_difference(d, np.zeros_like(d), CONFIDENCE, RESAMPLES, seed=0)


def _slot_means(results: pd.DataFrame) -> pd.Series:
    """Per (entrant, seat, background, seed), the mean focal revenue over the days."""
    return results.groupby(["entrant", *SLOT])["focal_revenue"].agg(_mean)


def _cells(means: pd.Series, row_names: Sequence[str], col_names: Sequence[str]) -> np.ndarray:
    """A Series by (row, column) as a row_names x col_names array, NaN where it has none."""
    table = means.unstack() if len(means) else pd.DataFrame()
    return table.reindex(index=list(row_names), columns=list(col_names)).to_numpy(dtype=float)


def grid(
    results: pd.DataFrame,
    rows_key: str,
    cols_key: str,
    value: str,
    row_names: Sequence[str],
    col_names: Sequence[str],
) -> np.ndarray:
    """Mean of ``value`` per (rows_key, cols_key) cell, NaN cells left out; NaN where nothing
    was played."""
    return _cells(results.groupby([rows_key, cols_key])[value].agg(_nanmean), row_names, col_names)


def difference_grid(
    results: pd.DataFrame,
    cols_key: str,
    entrants: Sequence[str],
    col_names: Sequence[str],
    reference: str,
) -> np.ndarray:
    """Mean paired difference of focal revenue to the reference, per entrant x column."""
    paired = _paired(results, reference)
    means = paired.groupby(["entrant", cols_key])["difference"].agg(_mean)
    return _cells(means, entrants, col_names)


@dataclass(frozen=True)
class EntrantFaults:
    """One entrant's faults as the focal platform (``faults.csv`` of the tournament).

    Attributes:
        entrant: its name.
        faults: faults over all its matches (every phase).
        by_kind: faults per kind, in the order they first occurred.
        disqualified: matches in which it was disqualified (``focal_disqualified``).
        matches: matches it played.
    """

    entrant: str
    faults: int
    by_kind: dict[str, int]
    disqualified: int
    matches: int


def entrant_faults(
    results: pd.DataFrame, faults: pd.DataFrame, entrants: Sequence[str]
) -> list[EntrantFaults]:
    """Each of ``entrants`` with a fault or a disqualification as the focal platform, in the
    given order; ``results`` is ``read_results``, ``faults`` the tournament's ``faults.csv``.
    Results written before the fault columns existed count as none."""
    focal = faults[faults["platform"] == faults["seat"]] if not faults.empty else faults
    out = []
    for e in entrants:
        mine = results[results["entrant"] == e]
        matches = mine.groupby(SLOT).ngroups
        disqualified = 0
        if "focal_disqualified" in mine and not mine.empty:
            flags = mine["focal_disqualified"].astype("boolean").fillna(False)
            disqualified = int(flags.groupby([mine[c] for c in SLOT]).any().sum())
        own = focal[focal["entrant"] == e]
        if own.empty and not disqualified:
            continue
        by_kind = {str(k): int(n) for k, n in own["kind"].value_counts(sort=False).items()}
        out.append(EntrantFaults(e, len(own), by_kind, disqualified, matches))
    return out
