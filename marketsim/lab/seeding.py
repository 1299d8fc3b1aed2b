"""The seeds of a run, all derived from its root seed: one ``np.random.SeedSequence`` per
stream, told apart by its spawn key, so no stream depends on another or on call order.

- spawn key ``(0, e)``: the env of training episode ``e`` (``episode_seed``);
- spawn key ``(1, i)``: the agent of the ``i``-th platform (``agent_seed``);
- spawn key ``(2, d)``: the env of evaluation day ``d`` (``evaluation_seed``).

Runs, evaluations and tournaments take their seeds from here; a change here changes every
result.
"""

from __future__ import annotations

import numpy as np


def agent_seed(root_seed: int, platform_index: int) -> int:
    """Seed of the agent of the ``platform_index``-th platform (0-based) in a run.

    Derived with ``np.random.SeedSequence(root_seed, spawn_key=(1, platform_index))`` so every
    platform's generators are independent of the others' and of the env's (spawn key 0).
    """
    seq = np.random.SeedSequence(root_seed, spawn_key=(1, platform_index))
    return int(seq.generate_state(1, dtype=np.uint32)[0])


def episode_seed(root_seed: int, episode: int) -> int:
    """Env seed of episode ``episode`` (0-based) in a run: ``SeedSequence(root_seed,
    spawn_key=(0, episode))``. Two runs with one root seed face the same order arrivals in
    episode e whatever their policies (common random numbers)."""
    seq = np.random.SeedSequence(root_seed, spawn_key=(0, episode))
    return int(seq.generate_state(1, dtype=np.uint32)[0])


def evaluation_seed(root_seed: int, day: int) -> int:
    """Env seed of evaluation day ``day`` (0-based): ``SeedSequence(root_seed,
    spawn_key=(2, day))``. Spawn key 2 keeps evaluation days apart from the training episodes
    (key 0) and the agents' streams (key 1), so a policy is never scored on a day it trained on;
    every policy evaluated with one root seed faces the same days (common random numbers)."""
    seq = np.random.SeedSequence(root_seed, spawn_key=(2, day))
    return int(seq.generate_state(1, dtype=np.uint32)[0])
