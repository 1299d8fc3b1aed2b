"""Time one training interval of DDPG and pi-DDPG on the market's grid observation.

One interval = ``act(obs, explore=True)`` (for pi-DDPG including K_max = 10 refinement steps)
+ ``observe(...)`` (store the transition and one update on a batch of 128). The observation is
the default market's (12, 7, 7) grid with 37 cells, history L = 4, the learners' default
network sizes (``--hidden-channels`` and ``--batch-size`` override them), two threads.
Observations are synthetic (Poisson counts), which costs the networks the same.

Both agents run in the same process, alternating interval by interval so that drift in the
machine's speed (which moves within seconds on a shared host) affects both alike; the script
prints each repetition's median, the overall medians and the ratio pi-DDPG / DDPG, and counts
the floating-point work of one interval with ``torch.utils.flop_counter.FlopCounterMode``
(convolutions and matrix products; element-wise work is not counted) to give the FLOP rate
achieved.

``--profile`` also prints where pi-DDPG's intervals spend their time: the operations with the
most CPU time over one repetition, from ``torch.profiler`` (which slows them somewhat).

Usage: ``.venv/bin/python benchmarks/bench_train.py [--intervals 40] [--repeats 5]
[--threads 2] [--separate-encoders] [--hidden-channels H] [--batch-size N] [--profile]``;
``--population 1,2,5,10,20 [--repeats 3]`` times populations of learners instead
(``benchmarks/bench_population.py``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
import torch
import yaml
from gymnasium import spaces
from torch.utils.flop_counter import FlopCounterMode

import agents
from agents.base import ObservationLayout
from marketsim.core.grid import HexGrid
from marketsim.env import OBSERVATION_CHANNELS

CHANNELS = OBSERVATION_CHANNELS  # the market's grid observation
PREFILL = 1_000  # transitions in the buffer before timing (sampling cost barely depends on it)


def market_like(seed: int = 0) -> tuple[spaces.Box, spaces.Box, ObservationLayout, np.ndarray]:
    """Spaces, layout and a pool of synthetic observations shaped like the default market's."""
    grid = HexGrid.disk()
    h, w = grid.shape
    layout = ObservationLayout(CHANNELS, np.asarray(grid.ij), (h, w))
    obs_space = spaces.Box(0.0, np.inf, shape=(len(CHANNELS), h, w), dtype=np.float32)
    act_space = spaces.Box(0.0, 1.0, shape=(grid.n_cells,), dtype=np.float32)
    rng = np.random.default_rng(seed)
    pool = rng.poisson(8.0, size=(128, len(CHANNELS), h, w)).astype(np.float32)
    pool[:, CHANNELS.index("last_action")] = rng.random((128, h, w))
    t = rng.random(128) * 2 * np.pi
    pool[:, CHANNELS.index("time_sin")] = np.sin(t)[:, None, None]
    pool[:, CHANNELS.index("time_cos")] = np.cos(t)[:, None, None]
    pool[:, CHANNELS.index("mask")] = grid.mask
    pool *= grid.mask  # nothing off the grid
    return obs_space, act_space, layout, pool


def make_agent(kind: str, obs_space, act_space, layout, pool: np.ndarray, **params) -> agents.Agent:
    # learning_starts is set past the prefill so that filling the buffer runs no updates.
    agent = agents.make(
        kind, obs_space, act_space, seed=1, layout=layout, learning_starts=PREFILL + 1, **params
    )
    agent.begin_episode()
    for k in range(PREFILL):
        obs, nxt = pool[k % len(pool)], pool[(k + 1) % len(pool)]
        action = agent.act(obs, explore=True)
        observe(agent, obs, action, nxt)
    agent.params["learning_starts"] = 1
    if kind == "pi_ddpg":
        agent.episode = 9  # episode 10: K_refine = min(10, K_max) = K_max = 10 steps
    return agent


def interval(agent: agents.Agent, pool: np.ndarray, k: int) -> None:
    obs, nxt = pool[k % len(pool)], pool[(k + 1) % len(pool)]
    action = agent.act(obs, explore=True)
    observe(agent, obs, action, nxt)


def observe(agent: agents.Agent, obs: np.ndarray, action: np.ndarray, nxt: np.ndarray) -> None:
    """A reward of 20, spread evenly over the cells for a learner that wants it per cell."""
    extra = {}
    if agent.uses_reward_by_cell:
        extra["reward_by_cell"] = np.full(len(action), 20.0 / len(action), dtype=np.float32)
    agent.observe(obs, action, 20.0, nxt, terminated=False, truncated=False, **extra)


def time_intervals(agent: agents.Agent, pool: np.ndarray, n: int, start: int) -> list[float]:
    times = []
    for k in range(start, start + n):
        t0 = time.perf_counter()
        interval(agent, pool, k)
        times.append(time.perf_counter() - t0)
    return times


def time_act(agent: agents.Agent, pool: np.ndarray, n: int) -> float:
    times = []
    for k in range(n):
        t0 = time.perf_counter()
        agent.act(pool[k % len(pool)], explore=True)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def flops_per_interval(agent: agents.Agent, pool: np.ndarray) -> int:
    counter = FlopCounterMode(display=False)
    with counter:
        interval(agent, pool, 0)
    return counter.get_total_flops()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--intervals", type=int, default=40, help="intervals per repetition")
    parser.add_argument("--repeats", type=int, default=5, help="repetitions per agent")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--separate-encoders",
        action="store_true",
        help="shared_encoder=False: the actor runs a ConvLSTM of its own (the paper's layout)",
    )
    defaults = agents.param_defaults("pi_ddpg")
    parser.add_argument("--hidden-channels", type=int, default=defaults["hidden_channels"])
    parser.add_argument("--batch-size", type=int, default=defaults["batch_size"])
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a learner parameter (YAML value), e.g. --param per_cell_credit=true; repeatable",
    )
    parser.add_argument(
        "--against-preset",
        default=None,
        metavar="NAME",
        help="also time both learners with preset NAME (e.g. paper), interleaved, and print "
        "the ratios",
    )
    parser.add_argument(
        "--profile", action="store_true", help="print pi-DDPG's most expensive operations"
    )
    parser.add_argument(
        "--population",
        metavar="SIZES",
        help="instead: member-intervals per second of populations of these sizes (e.g. "
        "1,2,5,10,20) against solo runs (benchmarks/bench_population.py); with --profile, "
        "where the largest population's interval goes",
    )
    args = parser.parse_args()
    if args.population:
        import bench_population

        sizes = [int(p) for p in args.population.split(",")]
        intervals = args.intervals if args.intervals != 40 else 20
        profile = max(sizes) if args.profile else None
        bench_population.compare(sizes, args.repeats, intervals, profile)
        return
    torch.set_num_threads(args.threads)

    obs_space, act_space, layout, pool = market_like()
    kinds = ("ddpg", "pi_ddpg")
    params = {"hidden_channels": args.hidden_channels, "batch_size": args.batch_size}
    if args.separate_encoders:
        params["shared_encoder"] = False
    for item in args.param:
        key, sep, value = item.partition("=")
        if not sep:
            parser.error(f"--param takes KEY=VALUE, got {item!r}")
        params[key] = yaml.safe_load(value)
    set_by_param = {item.partition("=")[0] for item in args.param}
    refiner_only = {k for k in params if k not in agents.param_names("ddpg")}
    variants = {"": params}
    if args.against_preset:  # the same sizes, every learner choice from the preset
        sizes = {k: v for k, v in params.items() if k in ("hidden_channels", "batch_size")}
        variants[f" ({args.against_preset})"] = {**sizes, "preset": args.against_preset}
    learners = {
        kind + suffix: make_agent(
            kind,
            obs_space,
            act_space,
            layout,
            pool,
            **{k: v for k, v in given.items() if kind == "pi_ddpg" or k not in refiner_only},
        )
        for suffix, given in variants.items()
        for kind in kinds
    }
    labels = list(learners)
    for label in labels:  # warm-up: first calls allocate and pick kernels
        time_intervals(learners[label], pool, 10, 0)

    medians: dict[str, list[float]] = {label: [] for label in labels}
    cpu: dict[str, float] = {label: 0.0 for label in labels}
    load_before = os.getloadavg()[0]
    for rep in range(args.repeats):
        times: dict[str, list[float]] = {label: [] for label in labels}
        for k in range(rep * args.intervals, (rep + 1) * args.intervals):
            for label in labels:  # interleaved, so the host's drift hits all alike
                c0, t0 = time.process_time(), time.perf_counter()
                interval(learners[label], pool, k)
                times[label].append(time.perf_counter() - t0)
                cpu[label] += (time.process_time() - c0) / (args.intervals * args.repeats)
        for label in labels:
            medians[label].append(statistics.median(times[label]))
    load_after = os.getloadavg()[0]

    p = learners["ddpg"].params
    print(
        f"one training interval, grid {obs_space.shape}, {act_space.shape[0]} cells, "
        f"batch {p['batch_size']}, L = {p['history_length']}, "
        f"{p['hidden_channels']} hidden channels, shared_encoder = {p['shared_encoder']}, "
        f"{''.join(f'{k} = {v}, ' for k, v in params.items() if k in set_by_param)}"
        f"{torch.get_num_threads()} threads, {args.repeats} x {args.intervals} intervals; "
        f"1-min load average {load_before:.2f} before, {load_after:.2f} after "
        f"(other processes on the {os.cpu_count()} cores slow small parallel ops a lot)"
    )
    overall = {}
    for kind in labels:
        overall[kind] = statistics.median(medians[kind])
        per_rep = " ".join(f"{m * 1e3:.1f}" for m in medians[kind])
        act = time_act(learners[kind], pool, 50)
        flops = flops_per_interval(learners[kind], pool)
        print(
            f"  {kind:16s} median {overall[kind] * 1e3:6.1f} ms per interval "
            f"(repetitions: {per_rep} ms); CPU {cpu[kind] * 1e3:.1f} ms; "
            f"act alone {act * 1e3:.2f} ms; "
            f"{flops / 1e9:.2f} GFLOP per interval, {flops / overall[kind] / 1e9:.1f} GFLOP/s"
        )
    ratio = overall["pi_ddpg"] / overall["ddpg"]
    print(f"  ratio pi-DDPG / DDPG = {ratio:.3f} (goal <= 1.15)")
    for suffix in list(variants)[1:]:
        for kind in kinds:
            ratio = overall[kind] / overall[kind + suffix]
            print(f"  ratio {kind} / {kind}{suffix} = {ratio:.3f}")
    for kind in kinds:
        hours = 96_000 * overall[kind] / 3600
        print(f"  the paper's 1,000 days (96,000 intervals) of {kind}: {hours:.2f} h")
    if args.profile:
        print_profile(learners["pi_ddpg"], pool, args.intervals)


def print_profile(agent: agents.Agent, pool: np.ndarray, n: int, rows: int = 15) -> None:
    """The operations with the most CPU time (their own, not their callees') over n intervals,
    grouped by input shapes, per interval."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        time_intervals(agent, pool, n, 0)
    events = sorted(
        prof.key_averages(group_by_input_shape=True),
        key=lambda e: e.self_cpu_time_total,
        reverse=True,
    )
    total = sum(e.self_cpu_time_total for e in events)
    print(f"pi_ddpg, {n} intervals under torch.profiler: {total / n / 1e3:.1f} ms CPU per interval")
    for e in events[:rows]:
        share = e.self_cpu_time_total / total
        per = e.self_cpu_time_total / n / 1e3
        shapes = str(e.input_shapes)[:60]
        print(f"  {share:6.1%} {per:6.2f} ms  {e.count / n:5.1f} calls  {e.key:24s} {shapes}")


if __name__ == "__main__":
    main()
