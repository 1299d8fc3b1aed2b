"""How a run stops early: SIGINT / SIGTERM become a stop request that the run's loop honours
after the episode in flight (``StopRequests``), and the run then raises ``RunInterrupted``.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType
from typing import Any


class RunInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM during a run, after the finished episodes were written.

    Attributes:
        run_dir: the run folder (a seeds folder for a run over seeds).
        episodes_done: episodes fully written to ``metrics.csv``.
        checkpoint: episodes of the newest complete checkpoint (where ``--resume`` continues),
            or None if there is none yet.
        during: ``"training"`` or ``"evaluation"`` (the end-of-run greedy evaluation).
    """

    def __init__(
        self,
        run_dir: Path,
        episodes_done: int,
        checkpoint: int | None = None,
        during: str = "training",
    ) -> None:
        super().__init__(f"interrupted after {episodes_done} episode(s); results in {run_dir}")
        self.run_dir = run_dir
        self.episodes_done = episodes_done
        self.checkpoint = checkpoint
        self.during = during


class StopRequests:
    """SIGINT / SIGTERM handling of a run: the first signal asks the loop to stop after the
    episode in flight (``requested``); a second raises KeyboardInterrupt at once.

    Installed only in the main thread (Python delivers signals there), and the previous
    handlers come back on exit.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, enabled: bool, notice: Callable[[str], Any]) -> None:
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.notice = notice
        self.requested: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopRequests:
        if self.enabled:
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.requested is not None:
            raise KeyboardInterrupt
        self.requested = signum
        self.notice(
            f"marketsim: {signal.Signals(signum).name}: finishing the episode in flight, then "
            "saving a checkpoint (Ctrl-C again stops at once)"
        )


@contextlib.contextmanager
def sigint_deliverable() -> Iterator[None]:
    """SIGINT handled by Python (KeyboardInterrupt) inside the block if it was ignored; what
    starts there (Ray's processes) inherits that."""
    try:
        ignored = signal.getsignal(signal.SIGINT) == signal.SIG_IGN
        if ignored:
            signal.signal(signal.SIGINT, signal.default_int_handler)
    except ValueError:  # not the main thread: nothing to change
        ignored = False
    try:
        yield
    finally:
        if ignored:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
