"""The tournament report: who won, by how much, against whom, and what it did to the market.

``write_report(out_dir)`` reads ``tournament.yaml``, ``results.csv`` and the match records of a
tournament folder and writes ``report.md`` and a self-contained ``report.html`` (the same
content, figures embedded as base64 PNG) with the figures beside them:

1. the headline: the winner and its margin over the reference entrant, first;
2. the ranking (``ranking.png``): mean focal revenue; the paired difference to the reference
   on the same (seat, background, seed, day) with a 95% percentile bootstrap interval; the
   matches won;
3. cross-play (``crossplay.png``): entrant x background, mean focal revenue and difference
   to the reference;
4. seats (``seats.png``): the same per seat the entrant took;
5. market welfare per lineup (``welfare.png``): service rate, total revenue, driver-earnings
   Gini, for each entrant x background;
6. learning curves (``learning.png``) of the entrants that trained;
7. for a ladder (``entrants_from``), each entrant's folder and hash, and the entrants removed
   since their matches were recorded (kept in ``matches/``, out of the ranking).

Statistics. Entrant and reference play the same evaluation days (common random numbers), so
the difference of their focal revenue on one (seat, background, seed, day) removes the day's
demand. The resampling unit is a market day (seed, day): its value is the entrant's mean
difference over the seats and backgrounds of the tournament (a fixed design), and days are
independent draws (each is seeded on its own). For a learning entrant the days of one seed
share one training run, so the interval reflects training-seed variation only through the
seeds present; the matches-won column shows how consistent the ranking is across them.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from marketsim.core.profiles import interval_text
from marketsim.files import write_text_atomic
from marketsim.lab.reports import formatting as fmt
from marketsim.lab.reports.document import Document
from marketsim.lab.tournament.entrant_sections import faults_section, ladder_section
from marketsim.lab.tournament.figures import heatmaps, learning_figure, ranking_figure, seat_figure
from marketsim.lab.tournament.matches import (
    MATCHES_DIR,
    RESULTS_FILE,
    TOURNAMENT_FILE,
    read_faults,
    read_results,
)
from marketsim.lab.tournament.standings import (
    RESAMPLES,
    SLOT,
    Standing,
    difference_grid,
    grid,
    standings,
)

REPORT_MD = "report.md"
REPORT_HTML = "report.html"
RANKING_PNG = "ranking.png"
CROSSPLAY_PNG = "crossplay.png"
SEATS_PNG = "seats.png"
WELFARE_PNG = "welfare.png"
LEARNING_PNG = "learning.png"
REVENUE_UNIT = "fare units per day (a Standard trip to an adjacent cell pays 1)"


# --------------------------------------------------------------------------- the report


def write_report(out_dir: str | Path) -> Path:
    """Write ``report.md``, ``report.html`` and the figures into a tournament folder.

    Returns:
        The path of ``report.md``.

    Raises:
        FileNotFoundError: ``out_dir`` has no ``tournament.yaml`` or ``results.csv``.
    """
    out = Path(out_dir)
    config_path = out / TOURNAMENT_FILE
    if not config_path.is_file() or not (out / RESULTS_FILE).is_file():
        raise FileNotFoundError(f"{out} is not a tournament folder (no {TOURNAMENT_FILE})")
    config = yaml.safe_load(config_path.read_text(encoding="utf-8"))
    # A ladder's entrants are recorded apart (``Tournament.to_dict``); the report ranks all.
    config = {**config, "entrants": {**config["entrants"], **(config.get("ladder") or {})}}
    results = read_results(out)
    training = _read_training(out)
    doc = Document(out)
    title = f"Tournament report: {config['name']}"
    doc.h(title, 1)

    total = (
        len(config["entrants"])
        * len(config["seats"])
        * len(config["backgrounds"])
        * len(config["seeds"])
    )
    played = len(results[["entrant", *SLOT]].drop_duplicates())
    if results.empty:
        doc.p("No match has finished yet, so there is nothing to report.")
        return _write(out, doc, title)

    table = standings(results, config)
    entrants = [s.entrant for s in table]  # the ranking's order, the winner first
    reference = config["reference"]
    _headline(doc, table, reference, config, played, total)

    doc.h("Ranking")
    ranking_figure(out / RANKING_PNG, table, reference)
    _ranking_table(doc, table, reference)
    doc.img(RANKING_PNG, "Paired difference of daily focal revenue to the reference")
    doc.p(
        f"Mean daily revenue of the focal platform (the entrant's seat), in {REVENUE_UNIT},",
        "over every seat, background, seed and evaluation day it played. `vs reference`: the",
        f"mean of the paired daily differences to the reference entrant `{reference}`, which",
        "played the same seats, backgrounds and days (common random numbers: the same order",
        "arrivals); the 95% interval is a percentile bootstrap over the market days",
        f"(seed, day), {RESAMPLES:,} resamples. Matches won: match slots (seat, background,",
        "seed) where the entrant's mean revenue over the days was the highest of all entrants",
        "(a tie counts for each). Beats reference: slots where it earned more than the",
        "reference.",
    )

    faults_section(doc, results, read_faults(out), entrants)

    backgrounds = list(config["backgrounds"])
    seats = list(config["seats"])
    doc.h("Cross-play: entrant x background")
    revenue = grid(results, "entrant", "background", "focal_revenue", entrants, backgrounds)
    diff = difference_grid(results, "background", entrants, backgrounds, reference)
    heatmaps(
        out / CROSSPLAY_PNG,
        [
            (revenue, "mean daily focal revenue", "viridis", "{:.1f}"),
            (diff, f"difference to {reference}", "RdBu", "{:+.1f}"),
        ],
        entrants,
        backgrounds,
        "background (the other platforms' policy)",
    )
    doc.img(CROSSPLAY_PNG, "Mean focal revenue per entrant and background")
    _grid_table(doc, entrants, backgrounds, revenue, diff, reference, "on")
    doc.p(
        "Mean daily focal revenue per entrant (rows) and background (columns), over seats,",
        "seeds and days; right panel: the mean paired difference to the reference on the",
        "same days (blue: more than the reference).",
    )

    doc.h("By seat")
    by_seat = grid(results, "entrant", "seat", "focal_revenue", entrants, seats)
    seat_diff = difference_grid(results, "seat", entrants, seats, reference)
    seat_figure(out / SEATS_PNG, by_seat, entrants, seats)
    doc.img(SEATS_PNG, "Mean focal revenue per entrant and seat")
    _grid_table(doc, entrants, seats, by_seat, seat_diff, reference, "in")
    doc.p(
        "The seats differ in fleet size (platform 5 has the smallest), so revenue is compared",
        "within a seat: the columns `vs` are the paired differences to the reference in that",
        "seat.",
    )

    doc.h("Market welfare per lineup")
    service = grid(results, "entrant", "background", "market_service_rate", entrants, backgrounds)
    market = grid(results, "entrant", "background", "market_revenue", entrants, backgrounds)
    gini = grid(results, "entrant", "background", "market_gini", entrants, backgrounds)
    heatmaps(
        out / WELFARE_PNG,
        [
            (service, "service rate (served / orders)", "viridis", "{:.3f}"),
            (market, "total revenue, all platforms", "viridis", "{:.0f}"),
            (gini, "driver-earnings Gini", "magma_r", "{:.3f}"),
        ],
        entrants,
        backgrounds,
        "background",
    )
    doc.img(WELFARE_PNG, "Service rate, total revenue and Gini per lineup")
    lineups = []
    for i, e in enumerate(entrants):
        for j, b in enumerate(backgrounds):
            if not math.isnan(service[i, j]):
                lineups.append(
                    [
                        f"`{e}`",
                        f"`{b}`",
                        fmt.pct(service[i, j]),
                        fmt.num(market[i, j]),
                        f"{gini[i, j]:.3f}",
                    ]
                )
    doc.table(
        ["entrant (focal)", "background", "service rate", "total revenue", "Gini"],
        lineups,
        "llrrr",
    )
    doc.p(
        "A lineup is the entrant in the focal seat and the background on the other platforms;",
        "means over seats, seeds and days. Service rate: orders served / orders placed, all",
        "types. Total revenue: all five platforms' fares. Gini: of drivers' earnings over the",
        "day (0 = equal).",
    )

    learners = [e for e in entrants if training.get(e)]
    if learners:
        doc.h("Learning curves")
        learning_figure(out / LEARNING_PNG, training, learners, backgrounds)
        doc.img(LEARNING_PNG, "Training revenue of the learning entrants")
        items = []
        for e in learners:
            curves = training[e]
            last = [curve[-1] for per_bg in curves.values() for curve in per_bg if curve]
            items.append(
                f"`{e}`: {config['entrants'][e]['train_episodes']} training days in each of "
                f"{sum(len(per_bg) for per_bg in curves.values())} matches; last day "
                f"{fmt.num(np.mean([x['revenue'] for x in last]))} (exploring), always_accept on "
                f"the same days {fmt.num(np.mean([x['always_accept_revenue'] for x in last]))}."
            )
        doc.ul(items)
        doc.p(
            "Left: the learning entrant's revenue in its seat per training day (exploring)",
            "minus what always_accept earns in that seat on the same day (the runner's",
            "reference day), mean over its matches with each background (points) and its",
            "moving average (line); above 0, training already beats always accepting. Right:",
            "the mean discount ratio it played (exploration noise included).",
        )

    if "entrants_from" in config:
        ladder_section(doc, config, entrants)
    _setup_section(doc, config, played, total, out)
    return _write(out, doc, title)


def _headline(
    doc: Document,
    table: list[Standing],
    reference: str,
    config: dict[str, Any],
    played: int,
    total: int,
) -> None:
    winner = table[0]
    ref = next((s for s in table if s.entrant == reference), None)
    margin = ""
    if winner.entrant == reference:
        runner = table[1] if len(table) > 1 else None
        if runner is not None and runner.vs_reference is not None:
            vs = runner.vs_reference
            margin = (
                f" It is the reference itself; the runner-up `{runner.entrant}` earns "
                f"{fmt.num(runner.mean_revenue)} ({fmt.signed(vs.mean)} per day, "
                f"95% CI {fmt.interval(vs.low, vs.high)})."
            )
    elif winner.vs_reference is not None and ref is not None:
        vs = winner.vs_reference
        share = 100.0 * vs.mean / ref.mean_revenue if ref.mean_revenue else math.nan
        verdict = (
            "more than"
            if vs.low > 0
            else "less than"
            if vs.high < 0
            else "not distinguishable from"
        )
        margin = (
            f" That is {fmt.signed(vs.mean)} per day ({fmt.signed(share, '%')}) over the reference "
            f"`{reference}` ({fmt.num(ref.mean_revenue)}) on the same days, 95% bootstrap CI "
            f"{fmt.interval(vs.low, vs.high)}: {verdict} the reference."
        )
    partial = "" if played == total else f" Partial: {played} of {total} matches recorded."
    doc.p(
        f"**Winner: `{winner.entrant}`** (`{winner.agent}`"
        + (", trained in its matches" if winner.learns else "")
        + f"), mean focal revenue **{fmt.num(winner.mean_revenue)}** per day, best in "
        f"{winner.matches_won} of {winner.slots} matches.{margin}{partial}"
    )


def _ranking_table(doc: Document, table: list[Standing], reference: str) -> None:
    rows = []
    for rank, s in enumerate(table, 1):
        vs = s.vs_reference
        rows.append(
            [
                str(rank),
                f"**`{s.entrant}`**" if rank == 1 else f"`{s.entrant}`",
                f"`{s.agent}`" + (" (trained)" if s.learns else ""),
                fmt.num(s.mean_revenue),
                "(reference)"
                if s.entrant == reference
                else ("–" if vs is None else fmt.signed(vs.mean)),
                "" if vs is None else fmt.interval(vs.low, vs.high),
                f"{s.matches_won}/{s.slots}",
                "" if s.entrant == reference else f"{s.beats_reference}/{s.slots}",
            ]
        )
    doc.table(
        [
            "rank",
            "entrant",
            "agent",
            "mean focal revenue",
            f"vs {reference}",
            "95% CI",
            "matches won",
            "beats reference",
        ],
        rows,
        "rllrrlrr",
    )


def _setup_section(
    doc: Document, config: dict[str, Any], played: int, total: int, out: Path
) -> None:
    market = config["market"]
    horizon = market.get("horizon")
    profile = str(market["profile"])
    doc.h("Set-up")
    entrants = []
    for name, spec in config["entrants"].items():
        train = spec.get("train_episodes", 0)
        entrants.append(
            f"`{name}`: `{_label(spec)}`" + (f", {train} training days per match" if train else "")
        )
    backgrounds = [f"`{n}`: `{_label(s)}`" for n, s in config["backgrounds"].items()]
    doc.ul(
        [
            f"Market: profile `{Path(profile).name if '/' in profile else profile}`, "
            f"{'the whole day' if horizon is None else interval_text(profile, horizon)}, "
            f"matching `{market['matching']}`.",
            "Entrants: " + "; ".join(entrants) + ".",
            "Seats: "
            + ", ".join(config["seats"])
            + "; backgrounds: "
            + "; ".join(backgrounds)
            + ".",
            f"Seeds {', '.join(map(str, config['seeds']))}; {config['eval_episodes']} greedy "
            f"evaluation days per match; {played} of {total} matches recorded; torch threads "
            f"per match {config.get('threads', 1)}.",
        ]
    )
    seconds = _match_seconds(out)
    doc.p(
        "A match is (entrant, seat, background, seed): the entrant trains in its seat if it",
        "learns, then every platform plays the evaluation days greedily. Training and",
        "evaluation days derive from the seed only, so all entrants of a seed face the same",
        "market days.",
        f"Compute: {seconds / 60:.1f} worker-minutes (the matches' wall times, summed)."
        if seconds
        else "",
    )
    doc.p(
        "Files: `results.csv` (one row per evaluation day; columns in `docs/tournaments.md`),",
        "`matches/*.json` (one record per match, with training curves), `tournament.yaml`.",
    )


def _label(spec: dict[str, Any]) -> str:
    params = spec.get("params") or {}
    shown = {k: v for k, v in params.items() if k in ("ratio", "share", "floor")}
    text = spec["agent"]
    if shown:
        text += "(" + ", ".join(f"{k}={v}" for k, v in shown.items()) + ")"
    if spec.get("checkpoint"):
        text += f" from {Path(spec['checkpoint']).name}"
    return text


def _read_training(out: Path) -> dict[str, dict[str, list[list[dict[str, Any]]]]]:
    """Per learning entrant, per background, the training curves of its matches."""
    found: dict[str, dict[str, list[list[dict[str, Any]]]]] = {}
    for path in sorted((out / MATCHES_DIR).glob("*.json")):
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if data.get("training"):
            m = data["match"]
            found.setdefault(m["entrant"], {}).setdefault(m["background"], []).append(
                data["training"]
            )
    return found


def _match_seconds(out: Path) -> float:
    total = 0.0
    for path in (out / MATCHES_DIR).glob("*.json"):
        try:
            total += float(json.loads(path.read_text(encoding="utf-8")).get("seconds", 0.0))
        except (OSError, ValueError):
            continue
    return total


def _write(out: Path, doc: Document, title: str) -> Path:
    path = out / REPORT_MD
    for name, text in ((REPORT_MD, doc.markdown()), (REPORT_HTML, doc.html(title))):
        write_text_atomic(out / name, text)
    return path


# --------------------------------------------------------------------------- text


def _grid_table(
    doc: Document,
    entrants: list[str],
    columns: list[str],
    revenue: np.ndarray,
    diff: np.ndarray,
    reference: str,
    preposition: str,
) -> None:
    """Entrants (rows) by ``columns``: mean revenue, then the difference to the reference."""
    doc.table(
        ["entrant", *columns, *(f"vs {reference} {preposition} {c}" for c in columns)],
        [
            [
                f"`{e}`",
                *(fmt.num(v) for v in revenue[i]),
                *(("(reference)" if e == reference else fmt.signed(v)) for v in diff[i]),
            ]
            for i, e in enumerate(entrants)
        ],
        "l" + "r" * 2 * len(columns),
    )
