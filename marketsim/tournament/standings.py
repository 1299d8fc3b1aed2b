"""The tournament's numbers: each entrant's standing against the reference, per day paired
(``standings``), and the entrant x background / seat grids of means and paired differences.
The statistics are explained in ``marketsim.tournament.report``'s docstring.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from marketsim.stats import BootstrapDifference, bootstrap_difference

CONFIDENCE = 0.95
RESAMPLES = 10_000  # bootstrap resamples of the paired differences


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


def standings(rows: Sequence[dict[str, Any]], config: dict[str, Any]) -> list[Standing]:
    """The ranking, best mean focal revenue first."""
    entrants = list(config["entrants"])
    reference = config["reference"]
    by_entrant: dict[str, dict[tuple, float]] = {e: {} for e in entrants}
    for r in rows:
        key = (r["seat"], r["background"], r["seed"], r["episode"])
        by_entrant.setdefault(r["entrant"], {})[key] = float(r["focal_revenue"])
    slots = _slot_means(rows)
    best = {}
    for slot in {s for means in slots.values() for s in means}:
        values = [slots[e][slot] for e in entrants if slot in slots.get(e, {})]
        best[slot] = max(values)

    out = []
    ref = by_entrant.get(reference, {})
    for e in entrants:
        mine = by_entrant.get(e, {})
        if not mine:
            continue
        vs = None
        if e != reference:
            vs = _paired_by_day(mine, ref)
        own_slots = slots.get(e, {})
        ref_slots = slots.get(reference, {})
        spec = config["entrants"][e]
        out.append(
            Standing(
                entrant=e,
                agent=spec["agent"],
                learns=bool(spec.get("learn")),
                days=len(mine),
                mean_revenue=float(np.mean(list(mine.values()))),
                vs_reference=vs,
                matches_won=sum(v >= best[s] for s, v in own_slots.items()),
                beats_reference=sum(
                    v > ref_slots[s] for s, v in own_slots.items() if s in ref_slots
                ),
                slots=len(own_slots),
            )
        )
    return sorted(out, key=lambda s: -s.mean_revenue)


def _paired_by_day(mine: dict[tuple, float], ref: dict[tuple, float]) -> BootstrapDifference | None:
    """Bootstrap of the difference over market days (seed, day), each day's value the mean
    difference over the (seat, background) cells both played."""
    per_day: dict[tuple, list[float]] = {}
    for key, value in mine.items():
        if key in ref:
            seat, background, seed, day = key
            per_day.setdefault((seed, day), []).append(value - ref[key])
    if not per_day:
        return None
    days = sorted(per_day)
    d = np.array([np.mean(per_day[k]) for k in days])
    return bootstrap_difference(d, np.zeros_like(d), CONFIDENCE, RESAMPLES, seed=0)


def _slot_means(rows: Sequence[dict[str, Any]]) -> dict[str, dict[tuple, float]]:
    """Per entrant, per (seat, background, seed), the mean focal revenue over the days."""
    sums: dict[str, dict[tuple, list[float]]] = {}
    for r in rows:
        slot = (r["seat"], r["background"], r["seed"])
        sums.setdefault(r["entrant"], {}).setdefault(slot, []).append(float(r["focal_revenue"]))
    return {e: {s: float(np.mean(v)) for s, v in m.items()} for e, m in sums.items()}


def grid(
    rows: Sequence[dict[str, Any]],
    rows_key: str,
    cols_key: str,
    value: str,
    row_names: Sequence[str],
    col_names: Sequence[str],
) -> np.ndarray:
    """Mean of ``value`` per (rows_key, cols_key) cell; NaN where nothing was played."""
    cells: dict[tuple, list[float]] = {}
    for r in rows:
        cells.setdefault((r[rows_key], r[cols_key]), []).append(float(r[value]))
    out = np.full((len(row_names), len(col_names)), np.nan)
    for i, a in enumerate(row_names):
        for j, b in enumerate(col_names):
            if (a, b) in cells:
                out[i, j] = float(np.nanmean(cells[(a, b)]))
    return out


def difference_grid(
    rows: Sequence[dict[str, Any]],
    cols_key: str,
    entrants: Sequence[str],
    col_names: Sequence[str],
    reference: str,
) -> np.ndarray:
    """Mean paired difference of focal revenue to the reference, per entrant x column."""
    ref = {
        (r["seat"], r["background"], r["seed"], r["episode"]): float(r["focal_revenue"])
        for r in rows
        if r["entrant"] == reference
    }
    cells: dict[tuple, list[float]] = {}
    for r in rows:
        key = (r["seat"], r["background"], r["seed"], r["episode"])
        if key in ref:
            diff = float(r["focal_revenue"]) - ref[key]
            cells.setdefault((r["entrant"], r[cols_key]), []).append(diff)
    out = np.full((len(entrants), len(col_names)), np.nan)
    for i, e in enumerate(entrants):
        for j, c in enumerate(col_names):
            if (e, c) in cells:
                out[i, j] = float(np.mean(cells[(e, c)]))
    return out
