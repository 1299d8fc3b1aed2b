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
6. learning curves (``learning.png``) of the entrants that trained.

Statistics. Entrant and reference play the same evaluation days (common random numbers), so
the difference of their focal revenue on one (seat, background, seed, day) removes the day's
demand. The resampling unit is a market day (seed, day): its value is the entrant's mean
difference over the seats and backgrounds of the tournament (a fixed design), and days are
independent draws (each is seeded on its own). For a learning entrant the days of one seed
share one training run, so the interval reflects training-seed variation only through the
seeds present; the matches-won column shows how consistent the ranking is across them.
"""

from __future__ import annotations

import base64
import html
import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from matplotlib import colormaps
from matplotlib.ticker import MaxNLocator

from marketsim import formatting as fmt
from marketsim import plots
from marketsim.core.profiles import interval_text
from marketsim.files import write_text_atomic
from marketsim.stats import BootstrapDifference, bootstrap_difference

REPORT_MD = "report.md"
REPORT_HTML = "report.html"
RANKING_PNG = "ranking.png"
CROSSPLAY_PNG = "crossplay.png"
SEATS_PNG = "seats.png"
WELFARE_PNG = "welfare.png"
LEARNING_PNG = "learning.png"
CONFIDENCE = 0.95
RESAMPLES = 10_000
REVENUE_UNIT = "fare units per day (a Standard trip to an adjacent cell pays 1)"


# --------------------------------------------------------------------------- a small document


@dataclass
class _Block:
    kind: str  # "h", "p", "table", "img", "ul"
    content: Any
    level: int = 2


class Document:
    """Headings, paragraphs, tables, lists and images, rendered as Markdown or as HTML."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.blocks: list[_Block] = []

    def h(self, text: str, level: int = 2) -> None:
        self.blocks.append(_Block("h", text, level))

    def p(self, *lines: str) -> None:
        self.blocks.append(_Block("p", " ".join(lines)))

    def ul(self, items: Sequence[str]) -> None:
        self.blocks.append(_Block("ul", list(items)))

    def table(self, header: Sequence[str], rows: Sequence[Sequence[str]], align: str) -> None:
        """``align``: one letter per column, ``l`` or ``r``."""
        self.blocks.append(_Block("table", (list(header), [list(r) for r in rows], align)))

    def img(self, name: str, alt: str) -> None:
        self.blocks.append(_Block("img", (name, alt)))

    def markdown(self) -> str:
        out: list[str] = []
        for b in self.blocks:
            if b.kind == "h":
                out.append(f"{'#' * b.level} {b.content}")
            elif b.kind == "p":
                out.append(b.content)
            elif b.kind == "ul":
                out.append("\n".join(f"- {item}" for item in b.content))
            elif b.kind == "table":
                header, rows, align = b.content
                rule = ["---:" if a == "r" else "---" for a in align]
                lines = [_md_row(header), _md_row(rule)] + [_md_row(r) for r in rows]
                out.append("\n".join(lines))
            elif b.kind == "img":
                name, alt = b.content
                out.append(f"![{alt}]({name})")
        return "\n\n".join(out) + "\n"

    def html(self, title: str) -> str:
        body: list[str] = []
        for b in self.blocks:
            if b.kind == "h":
                body.append(f"<h{b.level}>{_inline(b.content)}</h{b.level}>")
            elif b.kind == "p":
                body.append(f"<p>{_inline(b.content)}</p>")
            elif b.kind == "ul":
                items = "".join(f"<li>{_inline(i)}</li>" for i in b.content)
                body.append(f"<ul>{items}</ul>")
            elif b.kind == "table":
                header, rows, align = b.content
                style = [' style="text-align:right"' if a == "r" else "" for a in align]
                head = "".join(
                    f"<th{s}>{_inline(c)}</th>" for c, s in zip(header, style, strict=True)
                )
                cells = "".join(
                    "<tr>"
                    + "".join(f"<td{s}>{_inline(c)}</td>" for c, s in zip(r, style, strict=True))
                    + "</tr>"
                    for r in rows
                )
                body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{cells}</tbody></table>")
            elif b.kind == "img":
                name, alt = b.content
                data = base64.b64encode((self.folder / name).read_bytes()).decode("ascii")
                body.append(
                    f'<p><img alt="{html.escape(alt)}" src="data:image/png;base64,{data}"></p>'
                )
        style = (
            "body{font-family:sans-serif;max-width:1100px;margin:2em auto;line-height:1.45}"
            "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;"
            "padding:3px 8px}th{background:#f2f2f2}img{max-width:100%}"
            "code{background:#f4f4f4;padding:0 3px}"
        )
        return (
            '<!DOCTYPE html>\n<html><head><meta charset="utf-8">'
            f"<title>{html.escape(title)}</title><style>{style}</style></head><body>\n"
            + "\n".join(body)
            + "\n</body></html>\n"
        )


def _md_row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _inline(text: str) -> str:
    """Markdown's **bold** and `code` as HTML, the rest escaped."""
    text = html.escape(text, quote=False)
    text = re.sub(r"`([^`]+)`", r"<code>\1</code>", text)
    return re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", text)


# --------------------------------------------------------------------------- the numbers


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


def _grid(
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


def _difference_grid(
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


# --------------------------------------------------------------------------- the report


def write_report(out_dir: str | Path) -> Path:
    """Write ``report.md``, ``report.html`` and the figures into a tournament folder.

    Returns:
        The path of ``report.md``.

    Raises:
        FileNotFoundError: ``out_dir`` has no ``tournament.yaml`` or ``results.csv``.
    """
    from marketsim.tournament.matches import RESULTS_FILE, TOURNAMENT_FILE, read_results

    out = Path(out_dir)
    config_path = out / TOURNAMENT_FILE
    if not config_path.is_file() or not (out / RESULTS_FILE).is_file():
        raise FileNotFoundError(f"{out} is not a tournament folder (no {TOURNAMENT_FILE})")
    config = yaml.safe_load(config_path.read_text(encoding="utf-8"))
    rows = read_results(out)
    training = _read_training(out)
    doc = Document(out)
    title = f"Tournament report: {config['name']}"
    doc.h(title, 1)

    entrants = [e for e in config["entrants"] if any(r["entrant"] == e for r in rows)]
    total = (
        len(config["entrants"])
        * len(config["seats"])
        * len(config["backgrounds"])
        * len(config["seeds"])
    )
    played = len({(r["entrant"], r["seat"], r["background"], r["seed"]) for r in rows})
    if not rows:
        doc.p("No match has finished yet, so there is nothing to report.")
        return _write(out, doc, title)

    table = standings(rows, config)
    entrants = [s.entrant for s in table]  # the ranking's order, the winner first
    reference = config["reference"]
    _headline(doc, table, reference, config, played, total)

    doc.h("Ranking")
    _ranking_figure(out / RANKING_PNG, table, reference)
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

    backgrounds = list(config["backgrounds"])
    seats = list(config["seats"])
    doc.h("Cross-play: entrant x background")
    revenue = _grid(rows, "entrant", "background", "focal_revenue", entrants, backgrounds)
    diff = _difference_grid(rows, "background", entrants, backgrounds, reference)
    _heatmaps(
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
    by_seat = _grid(rows, "entrant", "seat", "focal_revenue", entrants, seats)
    seat_diff = _difference_grid(rows, "seat", entrants, seats, reference)
    _seat_figure(out / SEATS_PNG, by_seat, entrants, seats)
    doc.img(SEATS_PNG, "Mean focal revenue per entrant and seat")
    _grid_table(doc, entrants, seats, by_seat, seat_diff, reference, "in")
    doc.p(
        "The seats differ in fleet size (platform 5 has the smallest), so revenue is compared",
        "within a seat: the columns `vs` are the paired differences to the reference in that",
        "seat.",
    )

    doc.h("Market welfare per lineup")
    service = _grid(rows, "entrant", "background", "market_service_rate", entrants, backgrounds)
    market = _grid(rows, "entrant", "background", "market_revenue", entrants, backgrounds)
    gini = _grid(rows, "entrant", "background", "market_gini", entrants, backgrounds)
    _heatmaps(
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
        _learning_figure(out / LEARNING_PNG, training, learners, backgrounds)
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
    from marketsim.tournament.matches import MATCHES_DIR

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
    from marketsim.tournament.matches import MATCHES_DIR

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


# --------------------------------------------------------------------------- figures


def _ranking_figure(path: Path, table: list[Standing], reference: str) -> None:
    names = [s.entrant for s in table][::-1]  # best at the top
    fig = plots.new_figure(8.5, 1.0 + 0.45 * len(names))
    revenue_ax, diff_ax = fig.subplots(1, 2, sharey=True)
    y = np.arange(len(names))
    stand = {s.entrant: s for s in table}
    revenue_ax.barh(y, [stand[n].mean_revenue for n in names], color="C0")
    revenue_ax.set_yticks(y, names)
    revenue_ax.set_xlabel("mean daily focal revenue (fare units)")
    revenue_ax.set_title("Mean focal revenue")
    for k, n in enumerate(names):
        vs = stand[n].vs_reference
        if vs is None:
            diff_ax.plot([0], [k], "D", color="black")
            continue
        colour = "C2" if vs.low > 0 else "C3" if vs.high < 0 else "C7"
        diff_ax.errorbar(
            vs.mean,
            k,
            xerr=[[vs.mean - vs.low], [vs.high - vs.mean]],
            fmt="o",
            color=colour,
            capsize=4,
        )
    diff_ax.axvline(0.0, color="black", linewidth=0.8)
    diff_ax.set_xlabel(f"difference to {reference} (fare units / day)")
    diff_ax.set_title("Paired difference, 95% bootstrap CI")
    for ax in (revenue_ax, diff_ax):
        ax.grid(alpha=0.3, axis="x")
    plots.save_figure(fig, path)


def _heatmaps(
    path: Path,
    panels: list[tuple[np.ndarray, str, str, str]],
    rows: Sequence[str],
    cols: Sequence[str],
    xlabel: str,
) -> None:
    width = 1.6 + len(panels) * (1.4 + 1.1 * len(cols))
    fig = plots.new_figure(max(6.0, width), 1.4 + 0.5 * len(rows))
    axes = np.atleast_1d(fig.subplots(1, len(panels)))
    for ax, (values, title, cmap, pattern) in zip(axes, panels, strict=True):
        finite = values[np.isfinite(values)]
        if cmap == "RdBu" and finite.size:
            bound = float(np.abs(finite).max()) or 1.0
            vmin, vmax = -bound, bound
        else:
            vmin = float(finite.min()) if finite.size else 0.0
            vmax = float(finite.max()) if finite.size else 1.0
        image = ax.imshow(
            np.ma.masked_invalid(values), cmap=cmap, vmin=vmin, vmax=vmax, aspect="auto"
        )
        ax.set_xticks(range(len(cols)), cols, rotation=20, ha="right")
        ax.set_yticks(range(len(rows)), rows)
        ax.set_xlabel(xlabel)
        ax.set_title(title)
        for i in range(len(rows)):
            for j in range(len(cols)):
                v = values[i, j]
                if np.isfinite(v):
                    ax.text(
                        j,
                        i,
                        pattern.format(v),
                        ha="center",
                        va="center",
                        fontsize=8,
                        color=_text_colour(cmap, float(image.norm(v))),
                    )
        fig.colorbar(image, ax=ax, shrink=0.8)
    plots.save_figure(fig, path)


def _text_colour(cmap: str, shade: float) -> str:
    """Black or white, whichever reads on the colour at ``shade`` (0-1) of ``cmap``."""
    r, g, b, _ = colormaps[cmap](shade)
    return "black" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "white"


def _seat_figure(
    path: Path, values: np.ndarray, entrants: Sequence[str], seats: Sequence[str]
) -> None:
    fig = plots.new_figure(max(6.0, 1.5 + 1.3 * len(seats) * max(1, len(entrants)) / 3), 4.2)
    ax = fig.add_subplot()
    width = 0.8 / max(len(entrants), 1)
    x = np.arange(len(seats))
    for k, e in enumerate(entrants):
        ax.bar(x - 0.4 + width * (k + 0.5), values[k], width, label=e, color=f"C{k % 10}")
    ax.set_xticks(x, seats)
    ax.set_ylabel("mean daily focal revenue (fare units)")
    ax.set_title("Focal revenue by seat")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8, ncols=min(4, len(entrants)))
    plots.save_figure(fig, path)


def _learning_figure(
    path: Path,
    training: dict[str, dict[str, list[list[dict[str, Any]]]]],
    learners: Sequence[str],
    backgrounds: Sequence[str],
) -> None:
    from marketsim.stats import smooth, smoothing_window

    fig = plots.new_figure(10.0, 3.2 * len(learners))
    axes = fig.subplots(len(learners), 2, squeeze=False)
    for row, e in enumerate(learners):
        gain_ax, action_ax = axes[row]
        for k, b in enumerate(backgrounds):
            curves = training[e].get(b)
            if not curves:
                continue
            n = min(len(c) for c in curves)
            x = np.arange(1, n + 1)
            window = smoothing_window(n)
            # Revenue minus always_accept's in the same seat on the same day: comparable
            # across seats of different fleet sizes.
            gain = np.array(
                [[d["revenue"] - d["always_accept_revenue"] for d in c[:n]] for c in curves]
            )
            act = np.array([[d["mean_action"] for d in c[:n]] for c in curves])
            colour = f"C{k % 10}"
            mean = gain.mean(axis=0)
            gain_ax.plot(x, mean, "o", color=colour, markersize=2.5, alpha=0.35)
            gain_ax.plot(x, smooth(mean, window), color=colour, linewidth=2, label=f"vs {b}")
            action_ax.plot(x, act.mean(axis=0), color=colour, linewidth=2, label=f"vs {b}")
        gain_ax.axhline(0.0, color="black", linewidth=0.8)
        gain_ax.set_title(f"{e}: revenue minus always_accept's, per training day")
        gain_ax.set_ylabel("fare units per day")
        action_ax.set_title(f"{e}: mean discount ratio played")
        action_ax.set_ylim(0, 1.02)
        for ax in (gain_ax, action_ax):
            ax.set_xlabel("training day")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    plots.save_figure(fig, path)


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
