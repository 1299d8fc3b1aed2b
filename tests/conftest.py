"""Fixtures shared by the learners' tests (``test_learners.py``, ``test_population.py``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces

from agents.base import ObservationLayout
from marketsim.core.grid import HexGrid
from marketsim.env import OBSERVATION_CHANNELS as CHANNELS


@pytest.fixture
def one_thread():
    """One intra-op thread: these tests run tiny tensors, where a second thread only adds
    synchronisation (and, on a busy machine, waits for a descheduled thread)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def market():
    """Spaces, layout and a pool of synthetic observations shaped like the default market's."""
    grid = HexGrid.disk()
    h, w = grid.shape
    layout = ObservationLayout(CHANNELS, np.asarray(grid.ij), (h, w))
    obs_space = spaces.Box(0.0, np.inf, shape=(len(CHANNELS), h, w), dtype=np.float32)
    act_space = spaces.Box(0.0, 1.0, shape=(grid.n_cells,), dtype=np.float32)
    rng = np.random.default_rng(0)
    pool = rng.poisson(6.0, size=(16, len(CHANNELS), h, w)).astype(np.float32)
    pool[:, CHANNELS.index("last_action")] = rng.random((16, h, w))
    pool[:, CHANNELS.index("mask")] = 1.0
    pool *= grid.mask
    return obs_space, act_space, layout, pool
