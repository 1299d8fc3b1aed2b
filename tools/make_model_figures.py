"""Measure the built-in ``beijing`` profile and write ``docs/model.md`` with its figures.

Every number in ``docs/model.md`` is computed by this script (from the profile, the market's
defaults or the simulations below) and written into the markdown; rerun after any change to
the profile, the mechanics or the ``threshold`` rule:

    .venv/bin/python tools/make_model_figures.py            # 100 seeds, a few minutes
    .venv/bin/python tools/make_model_figures.py --seeds 20 # quicker, for a draft

It also runs the tuning sweep of the ``threshold`` rule (``tools/tune_threshold.py``, with its
own training and held-out days whatever ``--seeds`` says) and measures the ``beijing_sparse``
profile. Figures go to ``docs/figures/*.png``.

The measurements are ``marketsim.lab.facts``' (the days and bars ``tests/test_facts.py``
asserts included); the figures are drawn with ``marketsim.plots``; the page's text is
``tools/templates/model*.md``, whose ``{fields}`` (``str.format``) this script fills.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import sys
import time
from pathlib import Path

import numpy as np
from matplotlib.ticker import AutoLocator

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from marketsim import plots  # noqa: E402
from marketsim.core import profiles as mp  # noqa: E402
from marketsim.core.fares import trip_intervals  # noqa: E402
from marketsim.core.market import Market  # noqa: E402
from marketsim.env import OBSERVATION_CHANNELS  # noqa: E402
from marketsim.lab import facts  # noqa: E402

DOCS = ROOT / "docs"
FIGURES = DOCS / "figures"
TEMPLATES = Path(__file__).resolve().parent / "templates"
SPARSE_SCENARIO = ROOT / "scenarios" / "beijing_sparse.yaml"
TYPE_LABELS = plots.ORDER_TYPE_LABELS
# The large market the generation section describes (any radius and scale would do).
LARGE_RADIUS = 20
LARGE_SCALE = 3


def fill(template, **values):
    """The page's text ``tools/templates/TEMPLATE`` with its fields filled (``str.format``)."""
    return (TEMPLATES / template).read_text(encoding="utf-8").format(**values)


# --- drawing helpers --------------------------------------------------------------------------


def save(fig, name):
    """Write ``fig`` as ``docs/figures/NAME`` and return its path from ``docs/``."""
    FIGURES.mkdir(parents=True, exist_ok=True)
    plots.save_figure(fig, FIGURES / name)
    return f"figures/{name}"


def hex_map(ax, grid, values, cmap="viridis", label="", fmt="{:.0f}", vmin=None, vmax=None):
    """``plots.hex_map`` with every cell annotated in the ink its fill needs, as this page's
    maps have always been drawn: axes labelled without units, matplotlib's own ticks, and a
    colour bar 0.8 of the axes' height (the run reports' maps: units, fewer ticks, 0.85)."""
    cells = plots.hex_map(
        ax, grid, values, cmap, vmin, vmax, annotate=True, fmt=fmt, ink="luminance"
    )
    ax.set_xlabel("longitude")
    ax.set_ylabel("latitude")
    ax.xaxis.set_major_locator(AutoLocator())
    ax.yaxis.set_major_locator(AutoLocator())
    ax.figure.colorbar(cells, ax=ax, label=label, shrink=0.8)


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
    """The days ``tests/test_facts.py`` asserts each fact on, so that the page states them."""
    return {
        "seeds": facts.TEST_SEEDS,
        "sweep": facts.SWEEP_SEEDS,
        "neighbour": facts.NEIGHBOUR_SEEDS,
        "threshold": facts.THRESHOLD_SEEDS,
    }


# --- measurements -----------------------------------------------------------------------------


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
    out["cells_day"] = facts.per_cell_day(prof, fact_seeds)
    pk = out["peaks"]["evening_peak"]
    out["evening_hours"] = (int(pk) - 1, int(pk) + 2)
    out["cells_evening"] = facts.per_cell_day(prof, fact_seeds, hours=out["evening_hours"])
    out["density"] = facts.platform_density(prof, fact_seeds)
    out["idle_hist"] = facts.idle_histogram(prof, fact_seeds, facts.DENSE_HOURS)
    out["ring_mix"] = facts.ring_type_mix(prof)
    # The tuning sweep with the script's own defaults (training and held-out days), so the
    # page shows what `tools/tune_threshold.py` prints.
    tune = _tune_script()
    out["tune"] = tune.sweep()
    out["tune_grid"] = (tune.SHARES, tune.FLOORS)
    out["sparse_run"] = facts.sparse_regime(mp.beijing_sparse(), sparse_seeds)
    out["seconds"] = time.time() - t0
    return out


# --- figures ----------------------------------------------------------------------------------


def fig_hourly(r):
    prof = r["profile"]
    sh = r["shapes"]
    hours = np.arange(24) + 0.5
    fig = plots.new_figure(10, 3.8)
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
    fig = plots.new_figure(11, 4.2)
    ax1, ax2 = fig.subplots(1, 2)
    hex_map(ax1, prof.grid, orders_day, cmap="magma", label="mean orders per day")
    ax1.set_title("Orders per cell and day")
    ratio = orders_ev / np.maximum(idle_ev, 1e-9)
    hex_map(
        ax2,
        prof.grid,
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
    fig = plots.new_figure(10, 3.8)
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
    fig = plots.new_figure(11, 4.0)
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
    fig = plots.new_figure(11, 4.2)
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
    hex_map(ax2, prof.grid, 100 * standard, cmap="viridis", label="type 2 share (%)")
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
    fig = plots.new_figure(11, 4.0)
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
    return fill(
        "model_tuning.md",
        default_gain=tune.gain_text(res.default),
        facts=facts,
        floor=floor,
        floors_text=", ".join(f"{f:g}" for f in floors),
        header=header,
        held_out_days=tune.seed_span(res.test_seeds),
        profile_days=profile_days,
        res=res,
        rows=rows,
        rule=rule,
        same=same,
        same_days=same_days,
        share=share,
        shares_text=", ".join(f"{s:g}" for s in shares),
        train_days=tune.seed_span(res.train_seeds),
        tuned_gain=tune.gain_text(res.tuned),
    )


def density_section(r, figs):
    """Fact 6: idle drivers per cell of the dense and the sparse platform."""
    prof = r["profile"]
    dens = r["density"]
    dense, sparse = facts.FOCAL, r["sparse"]["platform"]
    d1, d5 = dens[dense], dens[sparse]
    h0, h1 = facts.DENSE_HOURS
    means = ", ".join(f"{d.mean:.1f}" for d in dens)
    n1, n5 = prof.platforms[dense], prof.platforms[sparse]
    return fill(
        "model_density.md",
        d1=d1,
        d1_held_pct=100 * d1.held,
        d1_one_pct=100 * d1.one_of_held,
        d5=d5,
        d5_held_pct=100 * d5.held,
        d5_one_pct=100 * d5.one_of_held,
        days=days_text(r["fact_seeds"]),
        facts=facts,
        figs=figs,
        h0=h0,
        h1=h1,
        last_platform=prof.platforms[-1],
        means=means,
        n1=n1,
        n5=n5,
        prof=prof,
    )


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
    return fill(
        "model_sparse.md",
        better_pct=100 * better.relative,
        d1=d1,
        d1_held_pct=100 * d1.held,
        d1_one_pct=100 * d1.one_of_held,
        d5_one_pct=100 * d5.one_of_held,
        days=days_text(sr["seeds"]),
        default_gain=tune.gain_text(sr["default"]),
        differs_txt=differs_txt,
        facts=facts,
        h0=h0,
        h1=h1,
        high_pct=100 * hi,
        low_pct=100 * lo,
        match_rate=fmt_ci(sr["match_rate"]),
        n1=n1,
        n5=n5,
        orders=orders,
        peak=peak,
        scenario=scenario,
        share1_gain=tune.gain_text(sr["share1"]),
        sorders=sorders,
        sparse_orders_pct=100 * sorders / orders,
        speak=speak,
        sprof=sprof,
        verdict=verdict,
    )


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
    days_needed = int(np.ceil(d09.n * (facts.NEIGHBOUR_MIN_T / d09.t) ** 2)) if d09.t > 0 else None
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
    ok3 = best == 1.0 and d09.mean > 0 and t_others > facts.NEIGHBOUR_MIN_T
    ok4 = th.relative >= facts.MIN_THRESHOLD_GAIN and lo4 >= facts.MIN_THRESHOLD_GAIN
    ok5a = pk["morning_peak"] < 12 <= pk["evening_peak"] and pk["midday_trough"] < 0.8
    ok5b = pk["supply_change_into_evening"] < 1.0
    ok5c = (
        sp["platform"] == prof.n_platforms - 1
        and sp["zero_or_one"] >= facts.ZERO_OR_ONE_MIN
        and sp["one_of_held"] >= facts.SPARSE_MIN_ONE
    )
    mean_idle = [d.mean for d in dens]
    ok6 = (
        d1.median >= facts.DENSE_MIN_MEDIAN
        and d1.one_of_held <= facts.DENSE_MAX_ONE
        and d5.one_of_held >= facts.SPARSE_MIN_ONE
        and mean_idle == sorted(mean_idle, reverse=True)
        and orders >= facts.MIN_DAILY_ORDERS
    )

    def yes(ok):
        return "yes" if ok else "**NO**"

    needed = (
        f"; at this spread t = {facts.NEIGHBOUR_MIN_T:g} takes about {days_needed}"
        if days_needed
        else ""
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
            f"them, t > {facts.NEIGHBOUR_MIN_T:g}, over {len(test_days['neighbour'])} paired days"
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
            f"many (≥ {100 * facts.ZERO_OR_ONE_MIN:.0f}%); of those holding any, "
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
            f"thousands of orders a day (≥ {facts.MIN_DAILY_ORDERS:,})",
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
    ev_ring = facts.threshold_by_ring(prof, r["threshold"], ev_hours)
    night_ring = facts.threshold_by_ring(prof, r["threshold"], facts.NIGHT_HOURS)
    periphery = [k for k in ev_ring if k >= 2]  # the test's periphery: rings 2 and beyond
    centre_night_off = 100 * (1 - night_ring[0])

    text = fill(
        "model.md",
        # what the page describes
        prof=prof,
        grid=grid,
        fares=fares,
        params=params,
        mp=mp,
        facts=facts,
        figs=figs,
        command=command,
        seconds=r["seconds"],
        PROFILE_SEED=PROFILE_SEED,
        LARGE_RADIUS=LARGE_RADIUS,
        LARGE_SCALE=LARGE_SCALE,
        NIGHT_HOURS=facts.NIGHT_HOURS,
        radius=int(grid.ring.max()),
        max_distance=int(grid.distance.max()),
        standard_fare_1=float(fares.standard(1)),
        type3_billing=fares.type3_on_billing.capitalize(),
        trip_text=", ".join(f"d={d}: {int(x)}" for d, x in enumerate(trip)),
        demand_day=demand_day,
        patience=patience,
        channels=channels,
        mix_txt=mix_txt,
        demand_bumps=bumps(mp.DEMAND_BUMPS),
        supply_bumps=bumps(mp.SUPPLY_BUMPS),
        platform_shares=tuple(params.platform_shares),
        peak_drivers=peak_drivers,
        cells_large=cells_large,
        drivers_large=round(drivers_large, -3),
        drivers_large_scaled=round(LARGE_SCALE * drivers_large, -3),
        # what it measured
        pk=pk,
        midday_trough_pct=100 * pk["midday_trough"],
        night_to_peak_pct=100 * pk["night_to_peak"],
        supply_at_evening_pct=100 * pk["supply_at_evening"],
        evening_drop=evening_drop,
        per_driver=per_driver,
        fseeds_txt=fseeds_txt,
        seeds_txt=seeds_txt,
        ev_hours=ev_hours,
        scarcity_txt=scarcity_txt,
        sweep_rows=sweep_rows,
        best=best,
        d09=d09,
        d08=d08,
        d09_half=1.96 * d09.se,
        d08_half=1.96 * d08.se,
        threshold_params=", ".join(f"{k}={v:g}" for k, v in thr_params.items()),
        evening_ratios=ring_list(ev_ring, ev_ring),
        night_ratios=ring_list(night_ring, periphery),
        night_ring=night_ring,
        centre_night_off=centre_night_off,
        ring1_night_off=100 * (1 - night_ring[1]),
        th=th,
        threshold_gain_pct=100 * th.relative,
        threshold_low_pct=100 * th.relative_ci()[0],
        threshold_high_pct=100 * th.relative_ci()[1],
        tuning=tune_section(r, seeds, test_days),
        density=density_section(r, figs),
        sparse=sparse_section(r),
        fact_rows=fact_rows,
        test_days_txt=test_days_txt,
    )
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
