"""Member-intervals per second of a population of pi-DDPG learners against solo runs.

``bench_train.py --population 1,2,5,10,20`` runs this, in one invocation, repetition by
repetition so that the shared host's drift hits every configuration alike:

* ``solo, 2 threads``: one learner in a process of its own at two torch threads (P solo runs
  one after another);
* ``2 solo side by side``: two such processes at one thread each, at the same time (the way
  ``tools/seed_table.py`` runs seeds); their rates add up;
* ``population P``: one process, P members as one ``agents.population.Population``, two
  threads.

Every configuration runs in a fresh process (a worker: this module with ``--worker``), which
reports its rate and its peak resident memory. One interval = every member's ``act`` (with
K_max = 10 refinement steps) and ``observe`` (one update on a batch of 128), on the default
market's (12, 7, 7) observation, with the shipped scenario's learner choices. Each member's
frame ring and replay buffer are written through once before timing, so the memory per member
is (nearly) that of a full buffer of 50,000 transitions.
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import agents  # noqa: E402
from agents.population import Population  # noqa: E402

# The shipped scenario's learner (scenarios/five_platforms.yaml, platform_1's params).
SHIPPED = {
    "gamma": 0.5,
    "noise_decay_episodes": 100,
    "per_beta_steps": 9600,
    "actor_output": "linear",
    "per_cell_credit": True,
    "noise_sigma": 0.3,
    "cell_bias": True,
    "action_echo": False,
    "per_alpha": 0.0,
    "refine_bound": "project",
}
PREFILL = 300
WARMUP = 5


def worker(members: int, threads: int, intervals: int, population: bool, profile: bool) -> dict:
    """Build ``members`` learners (batched if ``population``), time ``intervals`` intervals."""
    from bench_train import market_like

    torch.set_num_threads(threads)
    obs_space, act_space, layout, pool = market_like()
    learners = [
        agents.make("pi_ddpg", obs_space, act_space, seed=k, layout=layout, **SHIPPED)
        for k in range(members)
    ]
    for m in learners:
        # Write the whole frame ring (121 MB of the ~131 MB a full buffer takes, ddpg.py's
        # docstring): resident memory is then a full buffer's, not the prefill's.
        m.frames.frames.fill(0.0)
        m.params["learning_starts"] = PREFILL + 1
        m.episode = 9  # episode 10: K_refine = K_max = 10
    group = Population(learners) if population else None
    rewards = np.full(act_space.shape[0], 20.0 / act_space.shape[0], dtype=np.float32)

    def interval(k: int) -> None:
        obs = [pool[(k + 7 * i) % len(pool)] for i in range(members)]
        nxt = [pool[(k + 1 + 7 * i) % len(pool)] for i in range(members)]
        if group is None:
            for m, o, n in zip(learners, obs, nxt, strict=True):
                a = m.act(o, explore=True)
                m.observe(o, a, 20.0, n, False, False, reward_by_cell=rewards)
            return
        actions = group.act(obs, explore=True)
        group.observe(
            [
                dict(
                    obs=o,
                    action=a,
                    reward=20.0,
                    next_obs=n,
                    terminated=False,
                    truncated=False,
                    reward_by_cell=rewards,
                )
                for o, a, n in zip(obs, actions, nxt, strict=True)
            ]
        )

    for k in range(PREFILL):
        interval(k)
    for m in learners:
        m.params["learning_starts"] = 1
    for k in range(WARMUP):
        interval(PREFILL + k)
    if profile:
        return {"profile": _profile(interval, intervals)}
    t0 = time.perf_counter()
    for k in range(intervals):
        interval(PREFILL + WARMUP + k)
    seconds = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"rate": members * intervals / seconds, "peak_mb": peak_mb, "seconds": seconds}


def _profile(interval, n: int, rows: int = 14) -> list[str]:
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        for k in range(n):
            interval(10_000 + k)
    events = sorted(
        prof.key_averages(group_by_input_shape=True),
        key=lambda e: e.self_cpu_time_total,
        reverse=True,
    )
    total = sum(e.self_cpu_time_total for e in events)
    lines = [f"{total / n / 1e3:.1f} ms CPU per interval under torch.profiler"]
    for e in events[:rows]:
        share = e.self_cpu_time_total / total
        shapes = str(e.input_shapes)[:70]
        lines.append(
            f"{share:6.1%} {e.self_cpu_time_total / n / 1e3:7.2f} ms  {e.key:22s} {shapes}"
        )
    return lines


def matmul_check(members: int = 4, repeats: int = 20) -> str:
    """One thread: the hex layer's largest product against a square one, and a batch of
    ``members`` such products against one after another (what stacking members can gain)."""

    def ms(f) -> float:
        f()
        t0 = time.perf_counter()
        for _ in range(repeats):
            f()
        return (time.perf_counter() - t0) / repeats * 1e3

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    w, x = torch.randn(members, 48, 84), torch.randn(members, 84, 37 * 128 * 4)
    square = torch.randn(1024, 1024)
    thin = 2 * 48 * 84 * x.shape[2] / ms(lambda: w[0] @ x[0]) / 1e6
    big = 2 * 1024**3 / ms(lambda: square @ square) / 1e6
    batched = ms(lambda: torch.bmm(w, x))
    one_by_one = ms(lambda: [w[i] @ x[i] for i in range(members)])
    torch.set_num_threads(before)
    return (
        f"one thread: the hex layer's 48 x 84 by 84 x {x.shape[2]} product {thin:.0f} GFLOP/s, "
        f"a 1,024 x 1,024 product {big:.0f} GFLOP/s; {members} of the first batched (bmm) "
        f"{batched:.1f} ms, one after another {one_by_one:.1f} ms"
    )


def _start(members: int, threads: int, intervals: int, population: bool, profile=False):
    args = [
        sys.executable,
        __file__,
        "--worker",
        str(members),
        str(threads),
        str(intervals),
        "1" if population else "0",
        "1" if profile else "0",
    ]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parent)}
    return subprocess.Popen(args, stdout=subprocess.PIPE, text=True, env=env)


def _result(proc) -> dict:
    out, _ = proc.communicate()
    if proc.returncode:
        raise SystemExit(f"a benchmark worker failed (exit {proc.returncode})")
    return json.loads(out.strip().splitlines()[-1])


def compare(sizes: list[int], repeats: int, intervals: int, profile_size: int | None) -> None:
    """Print the table of ``bench_train.py --population``."""
    labels = ["solo, 2 threads", "2 solo side by side, 1 thread each"]
    labels += [f"population {p}, 2 threads" for p in sizes]
    rates: dict[str, list[float]] = {label: [] for label in labels}
    memory: dict[str, list[float]] = {label: [] for label in labels}
    load_before = os.getloadavg()[0]
    for _ in range(repeats):
        solo = _result(_start(1, 2, intervals, False))
        rates[labels[0]].append(solo["rate"])
        memory[labels[0]].append(solo["peak_mb"])
        pair = [_start(1, 1, intervals, False) for _ in range(2)]
        both = [_result(p) for p in pair]
        rates[labels[1]].append(sum(r["rate"] for r in both))
        memory[labels[1]].append(statistics.fmean(r["peak_mb"] for r in both))
        for p, label in zip(sizes, labels[2:], strict=True):
            # Fewer intervals for big populations: about the same time per configuration.
            got = _result(_start(p, 2, max(3, intervals // max(1, p // 2)), True))
            rates[label].append(got["rate"])
            memory[label].append(got["peak_mb"])
    load_after = os.getloadavg()[0]
    best = max(statistics.median(rates[labels[0]]), statistics.median(rates[labels[1]]))
    print(
        f"pi-DDPG member-intervals per second (shipped learner, K_max 10, batch 128), "
        f"median of {repeats} repetitions; {os.cpu_count()} cores; 1-min load average "
        f"{load_before:.2f} before, {load_after:.2f} after"
    )
    print(
        "| configuration | member-intervals/s (each repetition) | x best solo way "
        "| peak memory of a process | memory per further member |"
    )
    print("|---|---:|---:|---:|---:|")
    base = statistics.median(memory[f"population {sizes[0]}, 2 threads"])
    for label in labels:
        rate = statistics.median(rates[label])
        peak = statistics.median(memory[label])
        further = "-"
        if label.startswith("population") and not label.startswith(f"population {sizes[0]},"):
            members = int(label.split()[1].rstrip(","))
            further = f"{(peak - base) / (members - sizes[0]):.0f} MB"
        each = " ".join(f"{r:.1f}" for r in rates[label])
        print(f"| {label} | {rate:.1f} ({each}) | {rate / best:.2f} | {peak:.0f} MB | {further} |")
    print()
    print(matmul_check())
    if profile_size:
        result = _result(_start(profile_size, 2, 5, True, profile=True))
        print(f"\npopulation {profile_size}, 2 threads, where an interval goes:")
        print("\n".join(result["profile"]))


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        m, t, n, pop, prof = (int(x) for x in sys.argv[2:7])
        print(json.dumps(worker(m, t, n, bool(pop), bool(prof))))
    else:
        raise SystemExit("run it through benchmarks/bench_train.py --population 1,2,5,10,20")
