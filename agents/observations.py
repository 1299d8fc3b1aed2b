"""What a learner reads of an observation: checked, its action echo removed if asked, scaled.

Observation scaling (``ObservationScaler``: fixed and deterministic, rebuilt from the layout or
the observation space that the checkpoint stores; the agent applies it once per observation,
so stored frames are scaled once, not once per replay sample):

* grid: channels holding counts (every channel except ``last_action``, ``time_sin``,
  ``time_cos`` and ``mask``) become log1p(x), which maps the default market's 0-140 orders
  or 0-30 drivers per cell onto 0-5 and keeps one driver distinguishable from none (computed as
  sign(x) log1p(|x|), so a stray negative value gives no NaN); the other channels are already
  in [-1, 1] and pass unchanged.
* flat: each dimension with finite Box bounds is mapped affinely onto [-1, 1]; a dimension with
  an infinite bound gets sign(x) * log1p(|x|).

Without the action echo (``action_echo=False``, docs/training.md "How the learner is built"),
the learner reads the total of idle drivers in ``idle_on``; ``idle_off`` and ``last_action``
are zero.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from gymnasium import spaces

from agents.base import ObservationLayout

# Channels of the market observation that are not counts (already in [-1, 1] or {0, 1}).
UNSCALED_CHANNELS = frozenset({"last_action", "time_sin", "time_cos", "mask"})
# The channels that carry a platform's previous action (``action_echo``).
ECHO_CHANNELS = ("idle_on", "idle_off", "last_action")


class ObservationScaler:
    """The fixed observation scaling of the module docstring, applied once to each observation
    as it enters the agent (so stored frames are scaled once, not once per replay sample).

    Per element: ``(x - centre) / half_range`` where ``symlog`` is False, else
    sign(x) * log1p(|x|) (= log1p(x) for the non-negative counts). Build it with ``for_grid``
    or ``for_box``.
    """

    def __init__(self, symlog: np.ndarray, centre: np.ndarray, half_range: np.ndarray) -> None:
        self.symlog = np.asarray(symlog, dtype=bool)
        self.centre = np.asarray(centre, dtype=np.float32)
        self.half_range = np.asarray(half_range, dtype=np.float32)

    @classmethod
    def for_grid(cls, channels: Sequence[str], shape: tuple[int, int]) -> ObservationScaler:
        """log1p on the count channels; the others (already in [-1, 1]) unchanged."""
        counts = np.array([name not in UNSCALED_CHANNELS for name in channels])
        symlog = np.broadcast_to(counts[:, None, None], (len(channels), *shape))
        return cls(symlog, np.zeros(symlog.shape), np.ones(symlog.shape))

    @classmethod
    def for_box(cls, low: np.ndarray, high: np.ndarray) -> ObservationScaler:
        """Finite bounds mapped onto [-1, 1]; sign(x) log1p(|x|) where a bound is infinite."""
        low = np.asarray(low, dtype=np.float64)
        high = np.asarray(high, dtype=np.float64)
        finite = np.isfinite(low) & np.isfinite(high) & (high > low)
        lo, hi = np.where(finite, low, -1.0), np.where(finite, high, 1.0)  # no inf arithmetic
        return cls(~finite, (lo + hi) / 2, (hi - lo) / 2)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        affine = (obs - self.centre) / self.half_range
        return np.where(self.symlog, np.sign(obs) * np.log1p(np.abs(obs)), affine).astype(
            np.float32
        )


class ObservationReader:
    """A learner's observations as it reads them: shape checked, echo removed, scaled.

    Args:
        kind: the agent kind, for messages.
        observation_space: a Box; (C, H, W) needs ``layout``, anything else is flat.
        layout: the grid layout of a (C, H, W) observation, or None.
        n_actions: the action's size (a grid's cells).
        action_echo: False to remove the previous action from the observation (needs a grid
            with ``ECHO_CHANNELS``).

    Raises:
        TypeError: not a Box.
        ValueError: a grid observation without a layout, a layout that does not fit, or no
            echo channels to remove.
    """

    def __init__(
        self,
        kind: str,
        observation_space: spaces.Space,
        layout: ObservationLayout | None,
        n_actions: int,
        action_echo: bool = True,
    ) -> None:
        if not isinstance(observation_space, spaces.Box):
            raise TypeError(f"{kind}: observation space must be a Box, got {observation_space}")
        self.kind = kind
        self.obs_shape = tuple(int(d) for d in observation_space.shape)
        if layout is None and len(self.obs_shape) == 3:
            raise ValueError(
                f"{kind}: a grid observation {self.obs_shape} needs its layout: "
                "agents.make(kind, env=env, platform=p), or layout=ObservationLayout.of_env(env) "
                "(flatten the observation for an MLP learner)"
            )
        self.grid = layout is not None and len(self.obs_shape) == 3
        if self.grid:
            _check_layout(kind, layout, self.obs_shape, n_actions)
            self.scaler = ObservationScaler.for_grid(layout.channels, layout.shape)
        else:
            self.scaler = ObservationScaler.for_box(observation_space.low, observation_space.high)
        self.echo_channels: tuple[int, int, int] | None = None
        if not action_echo:
            channels = list(layout.channels) if self.grid and layout is not None else []
            if not all(c in channels for c in ECHO_CHANNELS):
                raise ValueError(
                    f"{kind}: action_echo false needs a grid observation with the channels "
                    f"{', '.join(ECHO_CHANNELS)}"
                )
            on, off, last = (channels.index(c) for c in ECHO_CHANNELS)
            self.echo_channels = (on, off, last)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The observation checked and scaled (float32)."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape != self.obs_shape:
            raise ValueError(
                f"{self.kind}: observation of shape {obs.shape}, expected {self.obs_shape}"
            )
        if self.echo_channels is not None:
            on, off, last = self.echo_channels
            obs = obs.copy()
            obs[on] += obs[off]
            obs[off] = 0.0
            obs[last] = 0.0
        return self.scaler(obs)


def _check_layout(kind: str, layout: ObservationLayout, obs_shape: tuple[int, ...], n: int) -> None:
    c, h, w = obs_shape
    if len(layout.channels) != c or tuple(layout.shape) != (h, w):
        raise ValueError(
            f"{kind}: layout has {len(layout.channels)} channels on {tuple(layout.shape)}, "
            f"observation is {obs_shape}"
        )
    ij = np.asarray(layout.cell_ij)
    if ij.shape != (n, 2):
        raise ValueError(f"{kind}: layout.cell_ij has shape {ij.shape}, expected ({n}, 2)")
    if ij.min() < 0 or np.any(ij.max(axis=0) >= (h, w)):
        raise ValueError(f"{kind}: layout.cell_ij lies outside the {h} x {w} matrix")
    if len({(int(a), int(b)) for a, b in ij}) != n:
        raise ValueError(f"{kind}: layout.cell_ij repeats a cell")
