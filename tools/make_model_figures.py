"""Measure the built-in ``beijing`` profile and write ``docs/model.md`` with its figures.

Every number in ``docs/model.md`` is computed by this script (from the profile, the market's
defaults or the simulations below) and written into the markdown; rerun after any change to
the profile, the mechanics or the ``threshold`` rule:

    .venv/bin/python tools/make_model_figures.py            # 100 seeds, a few minutes
    .venv/bin/python tools/make_model_figures.py --seeds 20 # quicker, for a draft

It also runs the tuning sweep of the ``threshold`` rule (``tools/tune_threshold.py``, with its
own training and held-out days whatever ``--seeds`` says) and measures the ``beijing_sparse``
profile. Figures go to ``docs/figures/*.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import sys
import time
from pathlib import Path

import h3
import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from marketsim.core import profiles as mp  # noqa: E402
from marketsim.core.fares import trip_intervals  # noqa: E402
from marketsim.core.market import Market  # noqa: E402
from marketsim.env import OBSERVATION_CHANNELS  # noqa: E402
from marketsim.lab import facts  # noqa: E402

DOCS = ROOT / "docs"
FIGURES = DOCS / "figures"
SPARSE_SCENARIO = ROOT / "scenarios" / "beijing_sparse.yaml"
TYPE_LABELS = ("type 1: Discount only", "type 2: Standard only", "type 3: either")
DPI = 110

# Bars that tests/test_facts.py writes as literals (facts.py names the others): keep in step.
NEIGHBOUR_MIN_T = 5.0  # fact 3: t of 1.0 against each other constant ratio
ZERO_OR_ONE_MIN = 0.5  # fact 5c: "many" cells hold 0 or 1 of platform_5's idle drivers
MIN_DAILY_ORDERS = 10_000  # fact 6: "tens of thousands of orders a day"
NIGHT_HOURS = (1, 5)  # fact 4: the night the test reads the threshold rule's ratios in
# The large market the generation section describes (any radius and scale would do).
LARGE_RADIUS = 20
LARGE_SCALE = 3


# --- drawing helpers --------------------------------------------------------------------------


def new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save(fig: Figure, name: str) -> str:
    FIGURES.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIGURES / name, format="png", dpi=DPI)
    return f"figures/{name}"


def hex_map(ax, cells, values, cmap="viridis", label="", fmt="{:.0f}", vmin=None, vmax=None):
    """Each H3 cell as its polygon (``h3.cell_to_boundary``), coloured by its value."""
    polys = [[(lng, lat) for lat, lng in h3.cell_to_boundary(c)] for c in cells]
    values = np.asarray(values, dtype=np.float64)
    coll = PolyCollection(polys, cmap=colormaps[cmap], edgecolors="white", linewidths=0.8)
    coll.set_array(values)
    coll.set_clim(
        vmin if vmin is not None else values.min(), vmax if vmax is not None else values.max()
    )
    ax.add_collection(coll)
    for c, v, rgba in zip(cells, values, coll.to_rgba(values), strict=True):
        lat, lng = h3.cell_to_latlng(c)
        light = 0.299 * rgba[0] + 0.587 * rgba[1] + 0.114 * rgba[2] > 0.5
        ax.text(
            lng,
            lat,
            fmt.format(v),
            ha="center",
            va="center",
            fontsize=7,
            color="black" if light else "white",
        )
    ax.autoscale_view()
    ax.set_aspect(1.0 / np.cos(np.radians(np.mean([h3.cell_to_latlng(c)[0] for c in cells]))))
    ax.set_xlabel("longitude")
    ax.set_ylabel("latitude")
    ax.figure.colorbar(coll, ax=ax, label=label, shrink=0.8)


@functools.cache
def _load(relpath):
    """A script of the repository (not a package module) as a module, loaded once."""
    import importlib.util

    path = ROOT / relpath
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    # Registered before it runs: dataclasses look their module up in sys.modules.
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def _profile_script():
    """``tools/make_beijing_profile.py`` as a module (its seed and parameters)."""
    return _load("tools/make_beijing_profile.py")


def _tune_script():
    """``tools/tune_threshold.py`` as a module (its ``sweep`` and seeds)."""
    return _load("tools/tune_threshold.py")


def _test_days():
    """The days ``tests/test_facts.py`` measures each fact on (its module-level seed ranges),
    so that the page states them as the test has them."""
    mod = _load("tests/test_facts.py")
    return {
        "seeds": mod.SEEDS,
        "sweep": mod.SWEEP_SEEDS,
        "neighbour": mod.NEIGHBOUR_SEEDS,
        "threshold": mod.THRESHOLD_SEEDS,
    }


# --- measurements -----------------------------------------------------------------------------


def per_cell_day(profile, seeds, policy=1.0, hours=None):
    """Mean per cell over seeds of orders, and of idle drivers of every platform (summed over
    the intervals in ``hours``, or the whole day), with the focal platform at ``policy``."""
    m = Market(profile)
    n, P = m.n_cells, m.n_platforms
    ratios = np.full((P, n), facts.RIVALS_RATIO)
    ratios[facts.FOCAL] = policy
    per_hour = 60 // profile.interval_minutes
    orders = np.zeros(n)
    idle = np.zeros(n)
    for s in seeds:
        m.reset(int(s))
        while not m.done:
            t = m.t
            iv = m.step(ratios)
            if hours is None or hours[0] <= t // per_hour < hours[1]:
                orders += iv.orders.sum(axis=1)
                idle += iv.idle.sum(axis=(0, 2))
    return orders / len(seeds), idle / len(seeds)


def ring_type_mix(profile):
    """(rings, 3) shares of order types 1, 2, 3 among each ring's expected orders of the day."""
    ring = profile.grid.ring
    per_cell = profile.demand.sum(axis=0)  # (n, 3)
    mix = np.array([per_cell[ring == k].sum(axis=0) for k in range(int(ring.max()) + 1)])
    return mix / mix.sum(axis=1, keepdims=True)


def measure_sparse(seeds):
    """The ``beijing_sparse`` profile: density, match rate and the threshold rule with its
    defaults and with ``share=1``, on the same days."""
    prof = mp.beijing_sparse()
    default = facts.threshold_gain(seeds, prof)
    share1 = facts.threshold_gain(seeds, prof, share=1.0)
    return {
        "profile": prof,
        "seeds": seeds,
        "density": facts.platform_density(prof, seeds),
        "match_rate": facts.match_rate(prof, seeds),
        "default": default["paired"],
        "share1": share1["paired"],
        "share1_vs_default": facts.paired(share1["threshold"], default["threshold"]),
    }


def measure(seeds, fact_seeds, sparse_seeds):
    prof = mp.beijing()
    out = {"profile": prof, "seeds": seeds, "fact_seeds": fact_seeds}
    t0 = time.time()
    out["type_shares"] = facts.type_shares(prof, fact_seeds)
    out["expected_type_shares"] = facts.expected_type_shares(prof)
    out["match_rate"] = facts.match_rate(prof, seeds)
    out["sweep"] = facts.constant_ratio_sweep(seeds, facts.RATIOS, prof)
    out["threshold"] = facts.threshold_gain(seeds, prof)
    out["peaks"] = facts.peaks(prof)
    out["sparse"] = facts.sparse_fleet(prof, fact_seeds)
    out["shapes"] = facts.hourly_shapes(prof)
    out["cells_day"] = per_cell_day(prof, fact_seeds)
    pk = out["peaks"]["evening_peak"]
    out["evening_hours"] = (int(pk) - 1, int(pk) + 2)
    out["cells_evening"] = per_cell_day(prof, fact_seeds, hours=out["evening_hours"])
    out["density"] = facts.platform_density(prof, fact_seeds)
    out["idle_hist"] = facts.idle_histogram(prof, fact_seeds, facts.DENSE_HOURS)
    out["ring_mix"] = ring_type_mix(prof)
    # The tuning sweep with the script's own defaults (training and held-out days), so the
    # page shows what `tools/tune_threshold.py` prints.
    tune = _tune_script()
    out["tune"] = tune.sweep()
    out["tune_grid"] = (tune.SHARES, tune.FLOORS)
    out["sparse_run"] = measure_sparse(sparse_seeds)
    out["seconds"] = time.time() - t0
    return out


# --- figures ----------------------------------------------------------------------------------


def fig_hourly(r):
    prof = r["profile"]
    sh = r["shapes"]
    hours = np.arange(24) + 0.5
    fig = new_figure(10, 3.8)
    ax1, ax2 = fig.subplots(1, 2)
    d = sh["demand"]
    ax1.stackplot(hours, d.T, labels=TYPE_LABELS, alpha=0.85)
    ax1.set_xlabel("hour of day")
    ax1.set_ylabel(f"mean orders per hour (all {prof.n_cells} cells)")
    ax1.set_title("Demand by order type")
    ax1.legend(loc="upper left", fontsize=8)
    ax1.set_xlim(0, 24)
    s = sh["supply"]
    for k, name in enumerate(prof.platforms):
        ax2.plot(hours, s[:, k], label=name)
    ax2.plot(hours, s.sum(axis=1), "k--", label="all platforms")
    ax2.set_xlabel("hour of day")
    ax2.set_ylabel("mean online drivers")
    ax2.set_title("Supply by platform")
    ax2.legend(loc="upper left", fontsize=8)
    ax2.set_xlim(0, 24)
    return save(fig, "hourly_demand_supply.png")


def fig_maps(r):
    prof = r["profile"]
    orders_day, _ = r["cells_day"]
    orders_ev, idle_ev = r["cells_evening"]
    h0, h1 = r["evening_hours"]
    fig = new_figure(11, 4.2)
    ax1, ax2 = fig.subplots(1, 2)
    hex_map(ax1, prof.cells, orders_day, cmap="magma", label="mean orders per day")
    ax1.set_title("Orders per cell and day")
    ratio = orders_ev / np.maximum(idle_ev, 1e-9)
    hex_map(
        ax2,
        prof.cells,
        ratio,
        cmap="RdYlBu_r",
        label="orders per idle driver",
        fmt="{:.1f}",
        vmin=0,
    )
    ax2.set_title(f"Orders per idle driver (all platforms), {h0}:00-{h1}:00")
    return save(fig, "demand_map.png")


def fig_sweep(r):
    sweep = r["sweep"]
    ratios = np.array(facts.RATIOS)
    mean = sweep.mean(axis=1)
    half = 1.96 * sweep.std(axis=1, ddof=1) / np.sqrt(sweep.shape[1])
    diffs = [facts.paired(sweep[k], sweep[-1]) for k in range(len(ratios))]
    fig = new_figure(10, 3.8)
    ax1, ax2 = fig.subplots(1, 2)
    ax1.errorbar(ratios, mean, yerr=half, fmt="o-", capsize=3)
    ax1.set_xlabel("constant ratio of platform_1")
    ax1.set_ylabel("mean daily revenue of platform_1")
    ax1.set_title(f"Mean daily revenue ± 95% CI ({sweep.shape[1]} seeds)")
    dm = np.array([d.mean for d in diffs])
    dh = np.array([1.96 * d.se for d in diffs])
    zoom = ratios >= 0.5
    ax2.errorbar(ratios[zoom], dm[zoom], yerr=dh[zoom], fmt="o-", capsize=3, color="C3")
    ax2.axhline(0, color="grey", lw=0.8)
    ax2.set_xlabel("constant ratio of platform_1")
    ax2.set_ylabel("paired difference to ratio 1.0")
    ax2.set_title("Paired difference to ratio 1.0 (95% CI)")
    return save(fig, "revenue_vs_ratio.png")


def fig_threshold(r):
    prof = r["profile"]
    th = r["threshold"]
    gain = th["threshold"] / th["always_accept"] - 1.0
    p = th["paired"]
    fig = new_figure(11, 4.0)
    ax1, ax2 = fig.subplots(1, 2, width_ratios=(1, 1.4))
    ax1.hist(100 * gain, bins=20, color="C2", alpha=0.8)
    lo, hi = p.relative_ci()
    ax1.axvline(100 * p.relative, color="k", label=f"gain of mean revenue {100 * p.relative:.1f}%")
    ax1.axvspan(100 * lo, 100 * hi, color="k", alpha=0.15, label="95% CI")
    ax1.axvline(100 * facts.MIN_THRESHOLD_GAIN, color="C3", ls="--", label="fact 4 threshold")
    ax1.set_xlabel("threshold rule vs always-accept, daily revenue gain per seed (%)")
    ax1.set_ylabel("seeds")
    ax1.legend(fontsize=8)
    ax1.set_title(f"Paired gain over {p.n} seeds")
    # The rule's mean ratio per cell (sorted by ring, centre at the bottom) and hour.
    ratio_t = np.mean([d["ratio_t"] for d in th["threshold_days"]], axis=0)  # (T, n)
    per_hour = 60 // prof.interval_minutes
    hourly = ratio_t.reshape(24, per_hour, -1).mean(axis=1).T  # (n, 24)
    im = ax2.imshow(
        hourly,
        aspect="auto",
        origin="lower",
        cmap="viridis",
        vmin=0,
        vmax=1,
        extent=(0, 24, -0.5, prof.n_cells - 0.5),
    )
    ring = prof.grid.ring
    for k in range(1, ring.max() + 1):
        ax2.axhline(np.flatnonzero(ring == k)[0] - 0.5, color="white", lw=0.6)
    ax2.set_xlabel("hour of day")
    ax2.set_ylabel("cell (action order: ring 0 at the bottom)")
    ax2.set_title("Threshold rule: mean ratio per cell and hour")
    fig.colorbar(im, ax=ax2, label="share of idle drivers with the option on")
    return save(fig, "threshold_rule.png")


def fig_type_mix(r):
    """Order types per ring (the profile's expected orders) and the Standard-only share per
    cell: the spatial type mix of ``standard_decay``."""
    prof = r["profile"]
    mix = r["ring_mix"]
    fig = new_figure(11, 4.2)
    ax1, ax2 = fig.subplots(1, 2)
    rings = np.arange(mix.shape[0])
    bottom = np.zeros(mix.shape[0])
    for j, label in enumerate(TYPE_LABELS):
        ax1.bar(rings, 100 * mix[:, j], bottom=100 * bottom, label=label, alpha=0.85)
        for k in rings:
            if mix[k, j] >= 0.05:  # label only the segments tall enough to hold the text
                ax1.text(
                    k,
                    100 * (bottom[k] + mix[k, j] / 2),
                    f"{100 * mix[k, j]:.0f}%",
                    ha="center",
                    va="center",
                    fontsize=8,
                )
        bottom += mix[:, j]
    ax1.set_xticks(rings, [f"ring {k}" for k in rings])
    ax1.set_ylabel("share of the ring's orders (%)")
    ax1.set_ylim(0, 100)
    ax1.set_title("Order types by ring level (profile means)")
    ax1.legend(loc="lower right", fontsize=8, framealpha=0.9)
    per_cell = prof.demand.sum(axis=0)
    standard = per_cell[:, 1] / per_cell.sum(axis=1)
    hex_map(ax2, prof.cells, 100 * standard, cmap="viridis", label="type 2 share (%)")
    ax2.set_title("Standard-only (type 2) share of each cell's orders")
    return save(fig, "type_mix.png")


def fig_density(r):
    """Fact 6: how many idle drivers a cell holding any holds, per platform."""
    prof = r["profile"]
    hist = r["idle_hist"][:, 1:].astype(np.float64)  # cell-intervals holding 1, 2, ... drivers
    share = hist / hist.sum(axis=1, keepdims=True)
    k = np.arange(1, hist.shape[1] + 1)
    dens = r["density"]
    dense, sparse = facts.FOCAL, r["sparse"]["platform"]
    h0, h1 = facts.DENSE_HOURS
    fig = new_figure(11, 4.0)
    ax1, ax2 = fig.subplots(1, 2)
    width = 0.4
    colour = {p: f"C{p}" for p in range(prof.n_platforms)}  # one colour per platform, both panels
    for off, p in ((-width / 2, dense), (width / 2, sparse)):
        d = dens[p]
        ax1.bar(
            k + off,
            100 * share[p],
            width=width,
            color=colour[p],
            label=f"{prof.platforms[p]}: median {d.median}, {100 * d.one_of_held:.0f}% hold one",
        )
    for p, bound, word in (
        (dense, facts.DENSE_MAX_ONE, "at most"),
        (sparse, facts.SPARSE_MIN_ONE, "at least"),
    ):
        ax1.axhline(
            100 * bound,
            color=colour[p],
            ls=":",
            lw=1,
            label=f"fact 6: {prof.platforms[p]} {word} this share at 1",
        )
    last = int(np.max(np.flatnonzero(share[dense] >= 0.001))) + 2  # where the tail is empty
    ticks = np.arange(1, last + 1, max(1, last // 10))
    ax1.set_xlim(0.4, last + 0.6)
    ax1.set_xticks(ticks)
    ax1.set_xlabel("idle drivers of the platform in the cell")
    ax1.set_ylabel("share of cell-intervals holding any (%)")
    ax1.set_title(f"Idle drivers per cell, {h0:g}:00-{h1:g}:00 ({len(r['fact_seeds'])} days)")
    ax1.legend(fontsize=8)
    for p, name in enumerate(prof.platforms):
        ax2.plot(
            k,
            100 * np.cumsum(share[p]),
            "o-",
            ms=3,
            color=colour[p],
            label=f"{name}: median {dens[p].median} (mean over all cells {dens[p].mean:.1f})",
        )
    ax2.axhline(50, color="grey", lw=0.8)
    ax2.set_xlim(0.5, last + 0.5)
    ax2.set_xticks(ticks)
    ax2.set_xlabel("idle drivers of the platform in the cell (k)")
    ax2.set_ylabel("share holding k or fewer (%)")
    ax2.set_title("All platforms: cumulative share (the median crosses 50%)")
    ax2.legend(fontsize=8, loc="lower right")
    return save(fig, "idle_per_cell.png")


# --- the markdown -----------------------------------------------------------------------------


def fmt_ci(x, digits=3):
    m, h = facts.mean_ci(x)
    return f"{m:.{digits}f} ± {h:.{digits}f}"


def days_text(seeds):
    """``range(0, 20)`` as "20 days, seeds 0-19"."""
    return f"{len(seeds)} days, seeds {seeds.start}-{seeds.stop - 1}"


def param_text(value):
    """A ``SyntheticParams`` value as it reads in the text (tuples of floats compactly)."""
    if isinstance(value, tuple):
        return "(" + ", ".join(f"{v:g}" for v in value) + ")"
    return f"{value:g}" if isinstance(value, float) else str(value)


def threshold_by_ring(r, hours):
    """The threshold rule's mean ratio per ring over the hours [start, end) of fact 4's days."""
    prof = r["profile"]
    ratio_t = np.mean([d["ratio_t"] for d in r["threshold"]["threshold_days"]], axis=0)  # (T, n)
    per_hour = 60 // prof.interval_minutes
    hourly = ratio_t.reshape(24, per_hour, -1).mean(axis=1)  # (24, n)
    ring = prof.grid.ring
    part = hourly[hours[0] : hours[1]]
    return {k: float(part[:, ring == k].mean()) for k in range(int(ring.max()) + 1)}


def tune_section(r, seeds, test_days):
    """The tuning sweep of ``tools/tune_threshold.py``: training grid and held-out gains."""
    tune = _tune_script()
    res = r["tune"]
    shares, floors = r["tune_grid"]
    header = "| share | " + " | ".join(f"floor {f:g}" for f in floors) + " |"
    rule = "|---|" + "---|" * len(floors)

    def cell(s, f):
        txt = f"{100 * res.grid[(s, f)].relative:+.2f}%"
        return f"**{txt}**" if (s, f) == res.best else txt

    rows = "\n".join(f"| {s:g} | " + " | ".join(cell(s, f) for f in floors) + " |" for s in shares)
    share, floor = res.best
    same = (
        " The defaults are the best on the training days, so both are one measurement."
        if res.best == res.defaults
        else ""
    )
    same_days = (
        " The defaults' held-out figure is fact 4's: the same rule on the same days."
        if list(res.test_seeds) == list(seeds)
        else ""
    )
    # The profile's parameters were chosen on days of their own (make_beijing_profile.py's
    # TUNING_SEEDS), so say whether this page's and the sweep's held-out days avoid them.
    tuned_on = set(_profile_script().TUNING_SEEDS)
    reported = set(res.test_seeds) | set(seeds)
    profile_days = (
        "Nor are they, or any day this page reports on, among the days the profile's "
        f"parameters were chosen on ({tune.seed_span(sorted(tuned_on))}): they played no part in "
        "choosing the profile or the rule."
        if not tuned_on & reported
        else f"{len(tuned_on & reported)} of the days reported on here are among those the "
        "profile's parameters were chosen on."
    )
    return f"""### Tuning the threshold rule

`tools/tune_threshold.py` tries every `share` in {{{", ".join(f"{s:g}" for s in shares)}}} and
`floor` in {{{", ".join(f"{f:g}" for f in floors)}}} for platform_1 (rivals at {facts.RIVALS_RATIO})
on training days ({tune.seed_span(res.train_seeds)}), each paired against always-accept on the
same days, and keeps the rule of the highest mean gain. Gain in mean daily revenue over
always-accept on the training days:

{header}
{rule}
{rows}

The best on the training days is share={share:g}, floor={floor:g}. On held-out days
({tune.seed_span(res.test_seeds)}) the tuned rule earns {tune.gain_text(res.tuned)} more than
always-accept, and the defaults (share={res.defaults[0]:g}, floor={res.defaults[1]:g})
{tune.gain_text(res.default)}.{same}{same_days} The held-out days are not the days the rule was
tuned on (the sweep refuses overlapping days). {profile_days}
Rerun it with `.venv/bin/python tools/tune_threshold.py` ({res.seconds:.0f} s here; `--profile
beijing_sparse` for the sparse profile).
"""


def density_section(r, figs):
    """Fact 6: idle drivers per cell of the dense and the sparse platform."""
    prof = r["profile"]
    dens = r["density"]
    dense, sparse = facts.FOCAL, r["sparse"]["platform"]
    d1, d5 = dens[dense], dens[sparse]
    h0, h1 = facts.DENSE_HOURS
    means = ", ".join(f"{d.mean:.1f}" for d in dens)
    n1, n5 = prof.platforms[dense], prof.platforms[sparse]
    return f"""## Dense and sparse platforms

![Idle drivers per cell of each platform, {h0:g}:00-{h1:g}:00]({figs["density"]})

From {h0:g}:00 to {h1:g}:00, with {n1} always accepting and the others at
{facts.RIVALS_RATIO} ({days_text(r["fact_seeds"])}), {n1} holds an idle driver in
{100 * d1.held:.0f}% of the cell-intervals; where it holds any, the median is {d1.median} and
{100 * d1.one_of_held:.0f}% hold exactly one, so its ratio is a share of several drivers in most
cells (the paper's platforms of "medium or large driver supply"). The smallest fleet, {n5},
holds any in {100 * d5.held:.0f}% of them, and {100 * d5.one_of_held:.0f}% of those hold exactly one
(median {d5.median}): there its ratio switches a single driver on or off (the paper's "often ...
a single driver"). Mean idle drivers per cell-interval, {prof.platforms[0]} to
{prof.platforms[-1]}: {means}.
"""


def sparse_section(r):
    """The ``beijing_sparse`` profile: what differs and a few measurements."""
    sr = r["sparse_run"]
    sprof = sr["profile"]
    prof = r["profile"]
    base = mp.SyntheticParams()
    differs = [
        f"- `{f.name}={param_text(getattr(mp.SPARSE_PARAMS, f.name))}` "
        f"(`beijing`: {param_text(getattr(base, f.name))})"
        for f in dataclasses.fields(mp.SyntheticParams)
        if getattr(mp.SPARSE_PARAMS, f.name) != getattr(base, f.name)
    ]
    differs_txt = "\n".join(differs)
    orders, sorders = prof.demand.sum(), sprof.demand.sum()
    peak, speak = prof.supply.sum(axis=0).max(), sprof.supply.sum(axis=0).max()
    dens = sr["density"]
    d1, d5 = dens[facts.FOCAL], dens[r["sparse"]["platform"]]
    n1, n5 = sprof.platforms[facts.FOCAL], sprof.platforms[r["sparse"]["platform"]]
    h0, h1 = facts.DENSE_HOURS
    tune = _tune_script()
    better = sr["share1_vs_default"]
    lo, hi = better.relative_ci()
    if lo > 0:
        verdict = "share=1 does better there"
    elif better.mean > 0:
        verdict = "share=1 does better there, though within the noise of these days"
    else:
        verdict = "share=1 does not do better here"
    scenario = SPARSE_SCENARIO.relative_to(ROOT)
    return f"""## The `beijing_sparse` profile

`beijing_sparse` (`marketsim/core/data/beijing_sparse.npz`, built by the same script from the same
seed) is the first `beijing` profile, kept as a named profile. Its parameters,
`SPARSE_PARAMS`, differ from the defaults in

{differs_txt}

It has the same {sprof.n_cells} cells at about a tenth of the volume: {sorders:,.0f} orders a
day ({100 * sorders / orders:.0f}% of `beijing`'s {orders:,.0f}) and {speak:.0f} drivers online
at the busiest interval (against {peak:.0f}).

There every platform is as sparse as the paper's platform 5. From {h0:g}:00 to {h1:g}:00
({n1} always accepting, the others at {facts.RIVALS_RATIO}, {days_text(sr["seeds"])}), {n1} holds an
idle driver in {100 * d1.held:.0f}% of the cell-intervals; where it holds any the median is
{d1.median} and {100 * d1.one_of_held:.0f}% hold exactly one ({n5}:
{100 * d5.one_of_held:.0f}%). On the same days
{n1}'s match rate always accepting is {fmt_ci(sr["match_rate"])} (95% CI); the threshold rule
earns {tune.gain_text(sr["share1"])} over always-accept with share=1 and
{tune.gain_text(sr["default"])} with its defaults: {verdict} (share=1 against the defaults, paired:
{100 * better.relative:+.2f}%, 95% CI {100 * lo:+.2f}% to {100 * hi:+.2f}%). In a cell of one
idle driver, one waiting standard-paying order is enough for share=1 to keep it off.

`{scenario}` runs the five-platform scenario on it (`marketsim run {scenario}`).
"""


def fact_table(r, test_days):
    """The stylised-facts table (SPEC section 6), each fact judged as the test judges it."""
    prof = r["profile"]
    seeds, fact_seeds = r["seeds"], r["fact_seeds"]
    seeds_txt, fseeds_txt = days_text(seeds), days_text(fact_seeds)
    ts, ets = r["type_shares"], r["expected_type_shares"]
    mr = r["match_rate"]
    sweep = r["sweep"]
    best = facts.RATIOS[int(np.argmax(sweep.mean(axis=1)))]
    d09 = facts.paired(sweep[-1], sweep[-2])
    t_others = min(facts.paired(sweep[-1], sweep[k]).t for k in range(len(facts.RATIOS) - 1))
    # t grows as the square root of the days: the days at which 1.0 - 0.9 reaches the test's bar.
    days_needed = int(np.ceil(d09.n * (NEIGHBOUR_MIN_T / d09.t) ** 2)) if d09.t > 0 else None
    th = r["threshold"]["paired"]
    lo4, hi4 = th.relative_ci()
    pk, sp = r["peaks"], r["sparse"]
    dens = r["density"]
    dense, sparse = facts.FOCAL, sp["platform"]
    d1, d5 = dens[dense], dens[sparse]
    orders = prof.demand.sum()
    lo_mr, hi_mr = facts.MATCH_RATE_RANGE
    slack = 0.05  # tests/test_facts.py: no seed further than this outside the range

    f1 = ts[0] + ts[2]
    ok1 = abs(f1 - facts.DISCOUNT_TARGET) <= 0.01 and ts[0] == ts.max()
    ok2 = lo_mr <= mr.mean() <= hi_mr and bool(np.all((mr > lo_mr - slack) & (mr < hi_mr + slack)))
    ok3 = best == 1.0 and d09.mean > 0 and t_others > NEIGHBOUR_MIN_T
    ok4 = th.relative >= facts.MIN_THRESHOLD_GAIN and lo4 >= facts.MIN_THRESHOLD_GAIN
    ok5a = pk["morning_peak"] < 12 <= pk["evening_peak"] and pk["midday_trough"] < 0.8
    ok5b = pk["supply_change_into_evening"] < 1.0
    ok5c = (
        sp["platform"] == prof.n_platforms - 1
        and sp["zero_or_one"] >= ZERO_OR_ONE_MIN
        and sp["one_of_held"] >= facts.SPARSE_MIN_ONE
    )
    mean_idle = [d.mean for d in dens]
    ok6 = (
        d1.median >= facts.DENSE_MIN_MEDIAN
        and d1.one_of_held <= facts.DENSE_MAX_ONE
        and d5.one_of_held >= facts.SPARSE_MIN_ONE
        and mean_idle == sorted(mean_idle, reverse=True)
        and orders >= MIN_DAILY_ORDERS
    )

    def yes(ok):
        return "yes" if ok else "**NO**"

    needed = (
        f"; at this spread t = {NEIGHBOUR_MIN_T:g} takes about {days_needed}" if days_needed else ""
    )
    closest = (
        "0.9 is the closest of the other ratios"
        if t_others == d09.t
        else f"t ≥ {t_others:.1f} against every other ratio"
    )
    h0, h1 = facts.DENSE_HOURS
    n1, n5 = prof.platforms[dense], prof.platforms[sparse]
    rows = (
        (
            "1. share of orders requesting Discount Express (types 1 + 3); type 1 largest",
            f"{100 * facts.DISCOUNT_TARGET:.1f}% ± 1%",
            f"{100 * f1:.2f}% (types 1/2/3: {ts[0]:.3f}/{ts[1]:.3f}/{ts[2]:.3f}; "
            f"profile means {ets[0]:.3f}/{ets[1]:.3f}/{ets[2]:.3f})",
            fseeds_txt,
            yes(ok1),
        ),
        (
            "2. idle-driver match rate of platform_1 always accepting",
            f"{lo_mr:g} to {hi_mr:g} (paper ≈ 0.79)",
            f"{fmt_ci(mr)} (95% CI; per seed {mr.min():.3f} to {mr.max():.3f})",
            seeds_txt,
            yes(ok2),
        ),
        (
            "3. best constant ratio among 0, 0.1, ..., 1",
            "1.0",
            f"{best:.1f}; paired 1.0 − 0.9 = {d09.mean:+.1f} ± {1.96 * d09.se:.1f} per day "
            f"(95% CI; 1.0 earns {100 * d09.relative:.2f}% more; t = {d09.t:.1f}; {closest})",
            f"{seeds_txt}, paired: the sweep's days (0.9 and 1.0 are close: the test separates "
            f"them, t > {NEIGHBOUR_MIN_T:g}, over {len(test_days['neighbour'])} paired days"
            f"{needed})",
            yes(ok3),
        ),
        (
            "4. gain of the threshold rule over always-accept",
            f"≥ {100 * facts.MIN_THRESHOLD_GAIN:.0f}%",
            f"{100 * th.relative:.1f}% (95% CI {100 * lo4:.1f}% to {100 * hi4:.1f}%)",
            f"{seeds_txt}, paired",
            yes(ok4),
        ),
        (
            "5a. demand peaks in the morning and the evening",
            "two peaks",
            f"{pk['morning_peak']:.1f} h and {pk['evening_peak']:.1f} h, "
            f"midday trough {100 * pk['midday_trough']:.0f}% of the lower peak",
            "none (the profile's means)",
            yes(ok5a),
        ),
        (
            "5b. supply does not follow the evening peak",
            "falls into it",
            f"supply at the evening peak {100 * pk['supply_change_into_evening']:.0f}% of "
            f"2 h before, {100 * pk['supply_at_evening']:.0f}% of its maximum",
            "none (the profile's means)",
            yes(ok5b),
        ),
        (
            "5c. platform_5 smallest; cells holding 0 or 1 of its idle drivers (whole day)",
            f"many (≥ {100 * ZERO_OR_ONE_MIN:.0f}%); of those holding any, "
            f"≥ {100 * facts.SPARSE_MIN_ONE:.0f}% hold exactly 1",
            f"smallest fleet: {prof.platforms[sp['platform']]}; {100 * sp['zero_or_one']:.1f}% "
            f"of cell-intervals hold 0 or 1; {100 * sp['one_of_held']:.0f}% of those "
            "holding any hold exactly 1",
            fseeds_txt,
            yes(ok5c),
        ),
        (
            f"6. dense and sparse platforms, {h0:g}:00-{h1:g}:00, cells holding any of the "
            "platform's idle drivers; volume",
            f"{n1}: median ≥ {facts.DENSE_MIN_MEDIAN}, ≤ {100 * facts.DENSE_MAX_ONE:.0f}% hold "
            f"exactly 1; {n5}: ≥ {100 * facts.SPARSE_MIN_ONE:.0f}% hold exactly 1; tens of "
            f"thousands of orders a day (≥ {MIN_DAILY_ORDERS:,})",
            f"{n1}: median {d1.median}, {100 * d1.one_of_held:.1f}% hold 1; {n5}: "
            f"{100 * d5.one_of_held:.1f}% hold 1 (median {d5.median}); mean idle per cell falls "
            f"from {mean_idle[0]:.1f} ({prof.platforms[0]}) to {mean_idle[-1]:.1f} "
            f"({prof.platforms[-1]}); {orders:,.0f} orders a day",
            fseeds_txt + " (volume: the profile's means)",
            yes(ok6),
        ),
    )
    table = "\n".join("| " + " | ".join(cells) + " |" for cells in rows)
    td = test_days
    days = (
        f"`tests/test_facts.py` asserts the facts on fewer days: {len(td['seeds'])} seeds for "
        f"facts 1, 2, 5 and 6; for fact 3 every ratio over {len(td['sweep'])} seeds and 0.8, "
        f"0.9 and 1.0 over {len(td['neighbour'])} paired days; fact 4 over "
        f"{len(td['threshold'])} seeds."
    )
    return table, days


def write_markdown(r, figs, command):
    prof = r["profile"]
    grid = prof.grid
    fares = prof.fares
    script = _profile_script()
    params = script.PARAMS
    PROFILE_SEED = script.SEED  # noqa: N806
    test_days = _test_days()

    seeds, fact_seeds = r["seeds"], r["fact_seeds"]
    seeds_txt, fseeds_txt = days_text(seeds), days_text(fact_seeds)
    sweep = r["sweep"]
    means = sweep.mean(axis=1)
    best = facts.RATIOS[int(np.argmax(means))]
    d09 = facts.paired(sweep[-1], sweep[-2])
    d08 = facts.paired(sweep[-1], sweep[-3])
    th = r["threshold"]["paired"]
    thr_params = facts.make_threshold(prof).params
    pk = r["peaks"]
    supply = prof.supply
    peak_drivers = supply.sum(axis=0).max()
    trip = trip_intervals(np.arange(grid.distance.max() + 1), prof.trip_per_distance)
    demand_day = prof.demand.sum()
    patience = Market(prof).patience
    cells_large = 3 * LARGE_RADIUS * (LARGE_RADIUS + 1) + 1  # cells of a grid disk
    drivers_large = params.peak_drivers_per_cell * cells_large
    channels = ", ".join(f"`{c}`" for c in OBSERVATION_CHANNELS)
    orders_ev, idle_ev = r["cells_evening"]
    ring = grid.ring
    scarcity = {
        k: orders_ev[ring == k].sum() / max(idle_ev[ring == k].sum(), 1e-9)
        for k in range(int(ring.max()) + 1)
    }
    scarcity_txt = ", ".join(f"ring {k}: {v:.1f}" for k, v in scarcity.items())

    def bumps(b):
        return ", ".join(f"({c:g} h, width {w:g} h, weight {a:g})" for c, w, a in b)

    def ring_list(values, rings):
        return ", ".join(f"ring {k}: {values[k]:.2f}" for k in rings)

    sweep_rows = "\n".join(
        f"| {r_:.1f} | {means[k]:.1f} | {1.96 * sweep[k].std(ddof=1) / np.sqrt(sweep.shape[1]):.1f}"
        f" | {facts.paired(sweep[k], sweep[-1]).mean:+.1f} ± "
        f"{1.96 * facts.paired(sweep[k], sweep[-1]).se:.1f} |"
        if k < len(facts.RATIOS) - 1
        else f"| {r_:.1f} | {means[k]:.1f} | "
        f"{1.96 * sweep[k].std(ddof=1) / np.sqrt(sweep.shape[1]):.1f} | 0 |"
        for k, r_ in enumerate(facts.RATIOS)
    )
    fact_rows, test_days_txt = fact_table(r, test_days)
    type_shares = tuple(round(x, 3) for x in params.type_shares)
    evening_drop = 100 * (1 - pk["supply_change_into_evening"])
    per_driver = pk["demand_per_driver_evening_vs_morning"]

    # The spatial type mix (the profile's own demand array, per ring).
    mix = r["ring_mix"]
    outer = int(ring.max())
    if params.standard_decay is None:
        mix_txt = (
            f"- **Which type**: the same mix in every cell, the type shares {type_shares}.\n"
            "- **Demand**: d[t, i, j] = "
            f"{params.peak_orders_per_cell:g} orders per cell and interval at the peak · shape(t)"
            " · w_i · share_j."
        )
    else:
        t1, t3 = params.type_shares[0], params.type_shares[2]
        mix_txt = f"""\
- **Which type** (a modelling choice the paper does not state): the Standard-only (type 2)
  share of cell i is s_i ∝ exp(−ring_i / ({params.standard_decay:g} · radius)), scaled so
  that its demand-weighted mean is the type 2 share {type_shares[1]:g}; types 1 and 3 share
  the rest 1 − s_i in their ratio {t1:g} : {t3:g}. The paper gives only the city-wide shares;
  the spatial mix is taken from its story: central cells rich in Standard-paying riders and
  short of drivers, a periphery of discount riders with drivers to spare. Type 2 makes
  {100 * mix[0, 1]:.0f}% of the orders of the centre (ring 0) and {100 * mix[outer, 1]:.0f}%
  of the outer ring's (ring {outer}); over the grid the shares are {type_shares}.
- **Demand**: d[t, i, j] = {params.peak_orders_per_cell:g} orders per cell and interval at
  the peak · shape(t) · w_i · m_ij, where cell i's type mix is
  m_i = (1 − s_i) · ({t1:g}, 0, {t3:g}) / {t1 + t3:g} + (0, s_i, 0)."""

    # Where the threshold rule turns the option on, by ring: evening peak and night.
    ev_hours = r["evening_hours"]
    ev_ring = threshold_by_ring(r, ev_hours)
    night_ring = threshold_by_ring(r, NIGHT_HOURS)
    periphery = [k for k in ev_ring if k >= 2]  # the test's periphery: rings 2 and beyond
    centre_night_off = 100 * (1 - night_ring[0])

    text = f"""# The market model

`marketsim` simulates one day of a ride-hailing market in which {prof.n_platforms} platforms sell
Express rides through one third-party integrator (the setting of the source paper, section 6).
Every {prof.interval_minutes} minutes each platform decides, for every hexagonal grid cell, what
share of its idle drivers accept cheap "Discount Express" orders. This page explains the model
for a new reader and shows what the built-in `beijing` profile looks like (and, near the end,
the sparse `beijing_sparse`).

> **The `beijing` profile is SYNTHETIC.** The paper's Beijing data is private. The profile that
> ships with the package (`marketsim/core/data/beijing.npz`) is generated by
> `tools/make_beijing_profile.py` from a fixed seed ({PROFILE_SEED}) with
> `marketsim.profiles.synthetic_profile`; its parameters were chosen so that the simulated market
> shows the paper's stylised facts (table at the end), at the volume of an integrator's five
> biggest platforms in central Beijing ({demand_day:,.0f} orders a day). It is not real data.

All numbers on this page were computed by `{command}`
({r["seconds"]:.0f} s); rerun it after changing the profile, the mechanics or the rules.

## Grid

- {grid.n_cells} H3 cells of resolution {grid.resolution}: the grid disk of radius
  {int(grid.ring.max())} around the cell `{grid.center}` (central Beijing).
- Action order of the cells: by ring level (grid distance to the centre), then by H3 local IJ
  coordinates. Cell k of every per-cell array (action, observation, profile) is `env.grid.cells[k]`.
- For observations the cells sit on a {grid.shape[0]} x {grid.shape[1]} matrix built from H3
  local IJ coordinates (`env.grid.ij`, with a validity `mask`). In local IJ the six neighbours
  of a cell are at (+1,0), (-1,0), (0,+1), (0,-1), (+1,+1), (-1,-1).
- Trip distance is the H3 grid distance d between origin and destination cells
  (0 to {int(grid.distance.max())} here).

## Time

A day (an episode) is T = {prof.n_intervals} intervals of {prof.interval_minutes} minutes.

## Demand

- Three order types: 1 = Discount Express only, 2 = Standard Express only, 3 = either.
- Orders of type j in cell i during interval t arrive as Poisson(d[t, i, j]). The profile's
  `demand` array holds d; the `beijing` profile expects {demand_day:,.0f} orders per day.
- The mix of types differs between cells: Standard-only orders are concentrated in the centre
  (see "How the synthetic `beijing` profile is generated").
- Each order draws a destination from the origin-destination distribution `od[i, :]` of its
  origin cell. Every order is offered to every platform (one shared pool).
- An order not matched within its patience expires (default {patience} interval: it expires at
  the end of the interval in which it arrived; configurable).
- A day's orders are drawn when the day starts, from the demand generator alone: two policies
  run with the same seed face the same orders (common random numbers).

## Supply

Platform m has a mean online driver count n[m, t] (the profile's `supply`). Between t and t+1:

- new drivers: Poisson(λ) with λ = max(0, n[m,t+1] − n[m,t]), placed uniformly over cells;
- each idle driver goes offline with probability p(t) = max(0, (n[m,t] − n[m,t+1]) / n[m,t]);
  busy drivers finish their trip first;
- the day starts with n[m, 0] drivers, placed uniformly.

Each driver has a fixed preference for discount orders drawn when it comes online. When a
platform sets ratio a for a cell holding k of its idle drivers, the option goes on for the
round(a·k) drivers of highest preference (stochastic rounding, so the expected count is a·k) and
off for the others. A driver keeps its setting while busy; new drivers start with it off.

## The integrator: the priority rule

In every interval the integrator matches waiting orders with idle drivers of all platforms:

1. type 1 orders go only to drivers with the discount option **on**;
2. type 2 orders go first to drivers with the option **off**, then to drivers with it on;
3. type 3 orders go to the drivers still free, option-off drivers first.

Drivers of different platforms with the same setting are equally likely to be picked. Every
cell first matches its own orders with its own drivers (all three steps above); then orders still
unmatched look for eligible drivers in the six adjacent cells, in six rounds (one per H3
direction, in an order shuffled every interval; each round repeats the three steps).

## Fares and trips

- A Standard trip over grid distance d pays f(d) = {fares.base:g} + {fares.per_distance:g} d
  (normalised: f(1) = {float(fares.standard(1)):g}); a Discount trip pays {fares.discount_factor:g}
  f(d). A type 3 order served by a driver with the option on is billed as
  {fares.type3_on_billing.capitalize()}; type 2 orders always pay the Standard fare.
- A matched driver is busy for max(1, ceil({prof.trip_per_distance:g} d)) intervals
  ({", ".join(f"d={d}: {int(x)}" for d, x in enumerate(trip))}) and then becomes idle at the
  destination cell.
- A platform's reward for an interval is the sum of the fares of the orders its drivers were
  matched to.

## What a platform sees and does

- **Observation** (`MarketEnv`, per platform, its own view only): a float32 array
  (C, {grid.shape[0]}, {grid.shape[1]}) on the matrix above with the channels
  `env.observation_channels` ({channels}): own idle drivers with the option on / off, waiting
  orders of each type, its last action, its own matches of the last interval per type, sin and
  cos of the time of day, and the cell mask. It never sees other platforms' drivers.
- **Action**: a vector of {grid.n_cells} ratios in [0, 1], one per cell in action order.
- **Reward**: the interval's fares earned by the platform's drivers.

## Order of events in one interval t

1. (Already done at decision time) the interval's orders have arrived and drivers have come
   online or gone offline; each platform observes the market.
2. Every platform's action sets the discount option of its idle drivers, cell by cell.
3. The integrator matches orders and drivers (priority rule, own cell then neighbours).
4. Trips are billed; matched drivers become busy and move to their destinations.
5. Unmatched orders whose patience ran out expire.
6. Move to t + 1: idle drivers may go offline, new drivers come online, new orders arrive.

The last interval ends the episode (`terminations` True).

## How the synthetic `beijing` profile is generated

`synthetic_profile(radius={int(grid.ring.max())}, seed={PROFILE_SEED}, params=SyntheticParams())`:

- **Where orders start**: cell weight w_i = exp(−ring_i / ({params.demand_decay:g} · radius)) ·
  LogNormal(0, {params.cell_noise:g}), normalised to mean 1, so demand is concentrated in the
  centre.
- **When**: an hourly shape, the maximum of which is 1: {mp.DEMAND_NIGHT:g} (night floor) +
  Gaussian bumps {bumps(mp.DEMAND_BUMPS)}: a morning and an evening peak, a broad midday shoulder.
{mix_txt}
- **Destinations**: od[i, k] ∝ w_k^{params.od_pull:g} · exp(−d(i, k) / {params.od_decay:g}):
  mostly short trips, drawn towards busy cells less strongly than demand is concentrated
  (od_pull = {params.od_pull:g} < 1), so drivers end up less concentrated in the centre than the
  orders.
- **Supply**: n[m, t] = {params.peak_drivers_per_cell:g} drivers per cell at the peak ·
  {grid.n_cells} cells · platform share_m · shape_s(t), with platform shares
  {tuple(params.platform_shares)} and the supply shape {mp.SUPPLY_NIGHT:g} (night floor) + bumps
  {bumps(mp.SUPPLY_BUMPS)}: supply rises in the morning and does not follow the evening peak.
  At its busiest interval the market has {peak_drivers:,.0f} drivers online.
- Trips last max(1, ceil({params.trip_per_distance:g} d)) intervals.

![Order types by ring level and the Standard-only share per cell]({figs["type_mix"]})

Left: the share of each order type among the expected orders of each ring (the profile's
`demand` array). Right: the Standard-only share of each cell's orders.

The same function builds markets of any size with the same densities per cell
({params.peak_orders_per_cell:g} orders and {params.peak_drivers_per_cell:g} drivers at the
busiest interval): radius {LARGE_RADIUS} gives {cells_large:,} cells and about
{round(drivers_large, -3):,.0f} drivers at the peak, and `supply_scale={LARGE_SCALE}` (with
`demand_scale={LARGE_SCALE}` for the orders) about {round(LARGE_SCALE * drivers_large, -3):,.0f}.

![Hourly demand by type and supply by platform]({figs["hourly"]})

Demand peaks at {pk["morning_peak"]:.1f} h and {pk["evening_peak"]:.1f} h; the midday trough is
{100 * pk["midday_trough"]:.0f}% of the lower peak and the night {100 * pk["night_to_peak"]:.0f}%
of the highest. Supply peaks at {pk["supply_peak"]:.1f} h; at the evening demand peak it is
{100 * pk["supply_at_evening"]:.0f}% of its maximum and {evening_drop:.0f}% lower
than two hours earlier, so orders per online driver are {per_driver:.1f}
times as many at the evening peak as at the morning peak.

![Orders per cell and day, and orders per idle driver in the evening]({figs["maps"]})

Left: mean orders per cell and day ({fseeds_txt}). Right: orders per idle driver of all
platforms at decision time, {ev_hours[0]}:00-{ev_hours[1]}:00, with
platform_1 always accepting and the others at {facts.RIVALS_RATIO} (same days): the centre is
shorter of drivers than the periphery ({scarcity_txt}).

## Constant ratios and a state-dependent rule

The focal platform is `platform_1`; the other four keep a constant ratio of {facts.RIVALS_RATIO}
in every cell (the paper's rivals). Days are paired: every policy runs on the same
{seeds_txt}, so the paired differences below are free of the day-to-day noise that
dominates the confidence intervals of the means.

![Revenue against the constant ratio]({figs["sweep"]})

| constant ratio | mean daily revenue | 95% CI ± | paired difference to 1.0 (95% CI) |
|---|---|---|---|
{sweep_rows}

Ratio {best:.1f} earns the most. Paired, 1.0 earns {d09.mean:.1f} ± {1.96 * d09.se:.1f} (95% CI;
t = {d09.t:.1f}) more per day than 0.9, and {d08.mean:.1f} ± {1.96 * d08.se:.1f} more than 0.8.

The `threshold` rule ({", ".join(f"{k}={v:g}" for k, v in thr_params.items())}) uses only the
platform's own observation: in each cell it keeps off the option as many of its idle drivers as
`share` × the waiting type 2 and 3 orders (those that pay an option-off driver the full fare),
and turns it on for the rest. Where standard orders are plentiful it keeps many drivers off: its
mean ratio at {ev_hours[0]}:00-{ev_hours[1]}:00 is {ring_list(ev_ring, ev_ring)}. At night
({NIGHT_HOURS[0]}:00-{NIGHT_HOURS[1]}:00) the periphery turns the option on for nearly all its
idle drivers ({ring_list(night_ring, periphery)}), while the centre cell, rich in
Standard-only riders, still keeps about {centre_night_off:.0f}% of them off (ratio
{night_ring[0]:.2f}) and ring 1 about {100 * (1 - night_ring[1]):.0f}% ({night_ring[1]:.2f}).

![Threshold rule against always-accept]({figs["threshold"]})

Over the same {seeds_txt} the threshold rule earns {100 * th.relative:.1f}% (95% CI
{100 * th.relative_ci()[0]:.1f}% to {100 * th.relative_ci()[1]:.1f}%) more mean daily revenue than
always-accept ({th.mean:+.1f} per day, paired).

{tune_section(r, seeds, test_days)}
{density_section(r, figs)}
{sparse_section(r)}
## The stylised facts

Measured by `{command}` and asserted by `tests/test_facts.py`
(`.venv/bin/python -m pytest tests/test_facts.py`; the many-seed version of fact 3:
`-m slow`). Focal platform `platform_1`, rivals at {facts.RIVALS_RATIO}. The "seeds" column
gives the days behind each figure; comparisons of two policies are paired over the same days.

| fact | required | measured | seeds | holds |
|---|---|---|---|---|
{fact_rows}

{test_days_txt}
"""
    DOCS.mkdir(exist_ok=True)
    (DOCS / "model.md").write_text(text)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100, help="days for facts 2-4 (seeds 0..N-1)")
    ap.add_argument("--fact-seeds", type=int, default=20, help="days for facts 1, 5 and 6")
    ap.add_argument(
        "--sparse-seeds", type=int, default=40, help="days for the beijing_sparse measurements"
    )
    args = ap.parse_args(argv)
    command = (
        "python tools/make_model_figures.py"
        + (f" --seeds {args.seeds}" if args.seeds != 100 else "")
        + (f" --fact-seeds {args.fact_seeds}" if args.fact_seeds != 20 else "")
        + (f" --sparse-seeds {args.sparse_seeds}" if args.sparse_seeds != 40 else "")
    )
    if not SPARSE_SCENARIO.exists():
        print(f"warning: {SPARSE_SCENARIO} does not exist; docs/model.md names it", file=sys.stderr)
    r = measure(range(args.seeds), range(args.fact_seeds), range(args.sparse_seeds))
    figs = {
        "hourly": fig_hourly(r),
        "type_mix": fig_type_mix(r),
        "maps": fig_maps(r),
        "sweep": fig_sweep(r),
        "threshold": fig_threshold(r),
        "density": fig_density(r),
    }
    write_markdown(r, figs, command)
    print(f"wrote {DOCS / 'model.md'} and {len(figs)} figures ({r['seconds']:.0f} s)")


if __name__ == "__main__":
    main()
