"""The frame ring of a learner: each interval's observation stored once, shared by the
overlapping L-frame histories that the replay buffer's transitions refer to by serial number
(memory: docs/training.md, "How the learner is built")."""

from __future__ import annotations

from typing import Any

import numpy as np


class FrameStore:
    """A ring of observations addressed by serial number, shared by overlapping histories.

    Transitions refer to frames by serial; the ring grows (never silently overwrites) when a
    frame still referenced by a stored transition would be overwritten, which happens only with
    episodes much shorter than 32 intervals.

    Args:
        obs_shape: shape of one observation.
        capacity: initial number of frames.
        slots: number of replay slots whose references are tracked.
    """

    def __init__(self, obs_shape: tuple[int, ...], capacity: int, slots: int) -> None:
        self.frames = np.zeros((capacity, *obs_shape), dtype=np.float32)
        self.count = 0  # serial of the next frame
        # Earliest frame each replay slot refers to (int64 max: free slot).
        self._first = np.full(slots, np.iinfo(np.int64).max, dtype=np.int64)
        self._floor = 0  # lower bound of self._first.min(): it never decreases

    def append(self, obs: np.ndarray) -> int:
        """Store ``obs`` and return its serial."""
        victim = self.count - len(self.frames)
        if victim >= self._floor:
            self._floor = int(self._first.min())
            if victim >= self._floor:
                self._grow()
        self.frames[self.count % len(self.frames)] = obs
        self.count += 1
        return self.count - 1

    def get(self, serial: int) -> np.ndarray:
        return self.frames[serial % len(self.frames)]

    def reference(self, slot: int, first: int) -> None:
        """Replay slot ``slot`` now holds a transition whose history starts at frame ``first``."""
        self._first[slot] = first

    def windows(self, serial: np.ndarray, depth: np.ndarray, length: int) -> np.ndarray:
        """Frames serial-L+1 .. serial+1 per transition, (B, L+1, *obs), zero before the day.

        ``[:, :L]`` is the history of s_t, ``[:, 1:]`` that of s_{t+1}.
        """
        offsets = np.arange(-length + 1, 2)
        wanted = serial[:, None] + offsets
        out = self.frames[wanted % len(self.frames)]
        # Frames before the day's first (offset < -depth) are zero padding (section 4.3).
        out[offsets[None, :] < -depth[:, None].astype(np.int64)] = 0.0
        return out

    def _grow(self) -> None:
        old = self.frames
        size = len(old)
        serials = np.arange(self.count - size, self.count)
        self.frames = np.zeros((size + max(size // 2, 1), *old.shape[1:]), dtype=np.float32)
        self.frames[serials % len(self.frames)] = old[serials % size]

    def state_dict(self) -> dict[str, Any]:
        size = len(self.frames)
        serials = np.arange(max(0, self.count - size), self.count)
        return {
            "capacity": size,
            "count": self.count,
            "frames": self.frames[serials % size].copy(),
            "first": self._first.copy(),
            "floor": self._floor,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        size = int(state["capacity"])
        self.frames = np.zeros((size, *self.frames.shape[1:]), dtype=np.float32)
        self.count = int(state["count"])
        serials = np.arange(self.count - len(state["frames"]), self.count)
        self.frames[serials % size] = state["frames"]
        self._first[:] = state["first"]
        self._floor = int(state["floor"])
