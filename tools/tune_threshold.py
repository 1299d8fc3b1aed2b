"""Tune the ``threshold`` rule on training days and report it on held-out days.

The ``threshold`` rule is the yardstick that learners are held against (fact 4 of SPEC section
6): "the best simple rule" must be a number anyone can rerun, not a guess. This script tries
every (``share``, ``floor``) of a grid for the focal platform ``platform_1`` against four
platforms at 0.3, on training seeds, paired against always-accept on the same days (common
random numbers); it keeps the best, and then measures the tuned rule and the rule's defaults on
held-out seeds that played no part in the choice:

    .venv/bin/python tools/tune_threshold.py                       # beijing, about 3 minutes
    .venv/bin/python tools/tune_threshold.py --profile beijing_sparse
    .venv/bin/python tools/tune_threshold.py --train-seeds 1000-1019 --test-seeds 0-49

``tools/make_model_figures.py`` runs the same sweep (``sweep``) for ``docs/model.md``.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from marketsim import schema  # noqa: E402
from marketsim.core.profiles import Profile  # noqa: E402
from marketsim.core.profiles import get as get_profile  # noqa: E402
from marketsim.lab import facts  # noqa: E402

SHARES = (0.2, 0.3, 0.4, 0.5, 0.6, 0.75, 1.0)
FLOORS = (0.0, 0.25, 0.5)
TRAIN_SEEDS = range(1000, 1040)  # not the seeds docs/model.md reports on (0-99)
TEST_SEEDS = range(100)


@dataclass(frozen=True)
class Sweep:
    """The result of ``sweep``.

    Attributes:
        grid: per (share, floor), the ``facts.Paired`` gain over always-accept on the training
            seeds.
        best: the (share, floor) of the highest mean gain on the training seeds.
        tuned: the best rule's gain on the held-out seeds.
        default: the rule's default parameters' gain on the held-out seeds.
        defaults: those default parameters.
        train_seeds, test_seeds: the seeds used.
        seconds: wall time.
    """

    grid: dict[tuple[float, float], facts.Paired]
    best: tuple[float, float]
    tuned: facts.Paired
    default: facts.Paired
    defaults: tuple[float, float]
    train_seeds: tuple[int, ...]
    test_seeds: tuple[int, ...]
    seconds: float


def sweep(
    profile: str | Profile = "beijing",
    train_seeds: Sequence[int] = TRAIN_SEEDS,
    test_seeds: Sequence[int] = TEST_SEEDS,
    shares: Sequence[float] = SHARES,
    floors: Sequence[float] = FLOORS,
) -> Sweep:
    """Tune ``threshold`` on ``train_seeds``; measure it and its defaults on ``test_seeds``."""
    if set(train_seeds) & set(test_seeds):
        raise ValueError("the training and held-out seeds overlap")
    start = time.time()
    prof = get_profile(profile)
    grid = {
        (float(s), float(f)): facts.threshold_gain(train_seeds, prof, share=s, floor=f)["paired"]
        for s, f in itertools.product(shares, floors)
    }
    best = max(grid, key=lambda k: grid[k].mean)
    agent = facts.make_threshold(prof)
    defaults = (agent.params["share"], agent.params["floor"])
    tuned = facts.threshold_gain(test_seeds, prof, share=best[0], floor=best[1])["paired"]
    default = tuned if best == defaults else facts.threshold_gain(test_seeds, prof)["paired"]
    return Sweep(
        grid=grid,
        best=best,
        tuned=tuned,
        default=default,
        defaults=defaults,
        train_seeds=tuple(int(s) for s in train_seeds),
        test_seeds=tuple(int(s) for s in test_seeds),
        seconds=time.time() - start,
    )


def seed_span(seeds: Sequence[int]) -> str:
    """``range(1000, 1040)`` as "40 days, seeds 1000-1039" (or the list if not contiguous)."""
    seeds = list(seeds)
    contiguous = seeds == list(range(seeds[0], seeds[0] + len(seeds)))
    listed = f"{seeds[0]}-{seeds[-1]}" if contiguous else ",".join(map(str, seeds))
    return f"{len(seeds)} days, seeds {listed}"


def gain_text(p: facts.Paired) -> str:
    lo, hi = p.relative_ci()
    return f"{100 * p.relative:+.2f}% (95% CI {100 * lo:+.2f}% to {100 * hi:+.2f}%)"


def report(result: Sweep, shares: Sequence[float], floors: Sequence[float]) -> str:
    """The sweep as plain text: the training grid, then the held-out figures."""
    lines = [
        f"threshold gain over always-accept, training: {seed_span(result.train_seeds)}",
        "share   " + "".join(f"floor {f:<9g}" for f in floors),
    ]
    for s in shares:
        cells = "".join(f"{100 * result.grid[(s, f)].relative:+7.2f}%       " for f in floors)
        lines.append(f"{s:<8g}{cells}")
    share, floor = result.best
    lines += [
        "",
        f"best on training days: share={share:g}, floor={floor:g}",
        f"held-out ({seed_span(result.test_seeds)}):",
        f"  tuned    share={share:g}, floor={floor:g}: {gain_text(result.tuned)}",
        f"  defaults share={result.defaults[0]:g}, floor={result.defaults[1]:g}: "
        f"{gain_text(result.default)}",
        f"({result.seconds:.0f} s)",
    ]
    return "\n".join(lines)


def parse_seeds(text: str) -> list[int]:
    """``"0-4"`` or ``"0,3,7"`` as a list of seeds, at least two (a paired comparison)."""
    try:
        seeds = schema.parse_seeds(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    if len(seeds) < 2:
        raise argparse.ArgumentTypeError("need at least 2 seeds for a paired comparison")
    return seeds


def parse_values(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected numbers separated by commas, got {text!r}"
        ) from None


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--profile", default="beijing", help="built-in name or profile .npz")
    parser.add_argument("--train-seeds", type=parse_seeds, default=list(TRAIN_SEEDS))
    parser.add_argument("--test-seeds", type=parse_seeds, default=list(TEST_SEEDS))
    parser.add_argument("--shares", type=parse_values, default=list(SHARES))
    parser.add_argument("--floors", type=parse_values, default=list(FLOORS))
    args = parser.parse_args(argv)
    try:
        result = sweep(args.profile, args.train_seeds, args.test_seeds, args.shares, args.floors)
    except ValueError as exc:
        parser.error(str(exc))
    print(report(result, args.shares, args.floors))
    return 0


if __name__ == "__main__":
    sys.exit(main())
