"""Checkpoints of a run folder: written atomically, found by episode, the last two kept
(and those of the episodes a scenario names).

A checkpoint after E finished episodes is the folder ``RUN_DIR/checkpoints/ep-<E:06d>/``::

    platform_1/ or platform_1     each platform's agent, as its ``save`` writes it (a learner
    ...                           writes a folder of data only: ``agents.checkpoint``)
    runner.npz                    the runner's arrays (running sums of traces.npz)
    runner.json                   the runner's state and ``files``, every other file of the
                                  folder with its size and SHA-256; written last, it marks
                                  the folder complete

Writing (``write_checkpoint``): everything goes into ``ep-<E>.tmp-<pid>/``; every file and the
folder are fsynced; the folder is renamed to ``ep-<E>/`` (atomic on POSIX) and the parent
fsynced. A crash at any point leaves either the previous checkpoints untouched beside a
``.tmp-*`` folder, or the new one complete. ``newest_checkpoint`` takes the highest ``ep-*``
folder whose ``runner.json`` parses, so even a half-copied folder (no ``runner.json``) is never
picked. After a successful write, older complete checkpoints beyond the last two (except those
of the episode counts a scenario keeps, ``training.keep_checkpoints``), incomplete folders and
leftover ``.tmp-*`` folders are removed.

Integrity (``intact``, ``newest_intact_checkpoint``): a complete checkpoint can still be
damaged afterwards (a full disk, a bad copy). Before a checkpoint is used, every file it lists
is compared with its size and SHA-256; a resume skips a damaged one, says which file is
damaged, and continues from the newest intact one.

The module knows nothing of what a runner or an agent stores: ``write_checkpoint`` takes a
function that fills the folder, and the runner's state as a JSON-ready mapping.
"""

from __future__ import annotations

import json
import re
import shutil
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from marketsim.files import write_folder_atomic
from marketsim.manifest import DamagedFile, check_files, describe

CHECKPOINTS_DIR = "checkpoints"
STATE_FILE = "runner.json"
KEEP = 2  # complete checkpoints kept: the newest, and one to fall back on
_NAME = re.compile(r"^ep-(\d{6,})$")


@dataclass(frozen=True)
class Checkpoint:
    """A complete checkpoint.

    Attributes:
        path: its folder.
        episodes: episodes finished when it was written (the next episode's index).
        state: the runner's state (``runner.json``).
    """

    path: Path
    episodes: int
    state: dict[str, Any]


def checkpoint_dir(run_dir: str | Path) -> Path:
    """``RUN_DIR/checkpoints``."""
    return Path(run_dir) / CHECKPOINTS_DIR


def checkpoint_name(episodes: int) -> str:
    """Folder name of the checkpoint after ``episodes`` episodes (``ep-000010``)."""
    return f"ep-{episodes:06d}"


def list_checkpoints(run_dir: str | Path) -> list[Checkpoint]:
    """The complete checkpoints of a run folder, oldest first (empty if there are none)."""
    folder = checkpoint_dir(run_dir)
    if not folder.is_dir():
        return []
    found = []
    for path in folder.iterdir():
        match = _NAME.match(path.name)
        if match is None or not path.is_dir():
            continue
        state = _read_state(path)
        if state is None or state.get("episodes_done") != int(match.group(1)):
            continue  # incomplete, or not written by this module
        found.append(Checkpoint(path, int(match.group(1)), state))
    return sorted(found, key=lambda c: c.episodes)


def newest_checkpoint(run_dir: str | Path) -> Checkpoint | None:
    """The complete checkpoint with the most episodes, or None."""
    found = list_checkpoints(run_dir)
    return found[-1] if found else None


def intact(checkpoint: Checkpoint) -> DamagedFile | None:
    """None if every file the checkpoint lists has its recorded size and SHA-256, else the
    problem with the first that has not (a checkpoint written before the lists existed has
    nothing to compare and counts as intact)."""
    files = checkpoint.state.get("files")
    if files is None:
        return None
    if not isinstance(files, dict):
        return DamagedFile(checkpoint.path / STATE_FILE, "its file list is not a mapping")
    try:
        check_files(checkpoint.path, files)
    except DamagedFile as err:
        return err
    return None


def newest_intact_checkpoint(
    run_dir: str | Path, warn: Callable[[str], None] | None = None
) -> Checkpoint | None:
    """The newest complete checkpoint whose files are intact, or None. Each damaged one
    passed over is reported through ``warn`` (one line naming the file)."""
    for found in reversed(list_checkpoints(run_dir)):
        problem = intact(found)
        if problem is None:
            return found
        if warn is not None:
            warn(f"skipping the damaged checkpoint {found.path.name}: {problem}")
    return None


def due(episodes: int, every: int, kept: Collection[int] = ()) -> bool:
    """Whether a checkpoint is due after ``episodes`` finished episodes: every ``every``
    episodes (0: never on a schedule), and at each episode count in ``kept``."""
    return bool(every and episodes % every == 0) or episodes in kept


def write_checkpoint(
    run_dir: str | Path,
    episodes: int,
    fill: Callable[[Path], None],
    state: Mapping[str, Any],
    kept: Collection[int] = (),
) -> Checkpoint:
    """Write the checkpoint after ``episodes`` episodes, atomically, and prune old ones.

    Args:
        run_dir: the run folder.
        episodes: episodes finished; names the folder and is stored as ``episodes_done``.
        fill: writes the checkpoint's files into the (temporary) folder it is given.
        state: the runner's state, JSON-ready; ``runner.json`` is written after ``fill``.
        kept: episode counts whose checkpoints the pruning keeps beside the newest two
            (``training.keep_checkpoints``).

    Returns:
        The new checkpoint.
    """
    final = checkpoint_dir(run_dir) / checkpoint_name(episodes)
    full_state: dict[str, Any] = {**state, "episodes_done": episodes}

    def fill_all(tmp: Path) -> None:
        fill(tmp)
        full_state["files"] = describe(tmp, skip=(STATE_FILE,))
        (tmp / STATE_FILE).write_text(json.dumps(full_state, indent=1, sort_keys=True) + "\n")

    # A checkpoint of the same episode (a rerun after resume) is replaced.
    write_folder_atomic(final, fill_all, durable=True)
    prune(run_dir, kept=kept)
    return Checkpoint(final, episodes, full_state)


def prune(
    run_dir: str | Path,
    keep: int = KEEP,
    *,
    newer_than: int | None = None,
    kept: Collection[int] = (),
) -> None:
    """Remove all but the ``keep`` newest complete checkpoints and those of the episode
    counts in ``kept``, and every other entry of ``checkpoints/`` that looks like ours
    (incomplete ``ep-*`` folders, ``.tmp-*`` and ``.old-*`` leftovers of a crash).

    Args:
        run_dir: the run folder.
        keep: complete checkpoints to keep.
        newer_than: also remove complete checkpoints with more episodes than this (a resume
            from an older one makes them stale).
        kept: episode counts whose complete checkpoints are kept however old.
    """
    folder = checkpoint_dir(run_dir)
    if not folder.is_dir():
        return
    complete = list_checkpoints(run_dir)
    if newer_than is not None:
        complete = [c for c in complete if c.episodes <= newer_than]
    names = {c.path.name for c in complete[-keep:]} if keep > 0 else set()
    names |= {c.path.name for c in complete if c.episodes in kept}
    for path in folder.iterdir():
        ours = _NAME.match(path.name) or re.match(r"^ep-\d{6,}\.(tmp|old)-\d+$", path.name)
        if ours and path.name not in names:
            if path.is_dir():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)


def _read_state(path: Path) -> dict[str, Any] | None:
    try:
        state = json.loads((path / STATE_FILE).read_text())
    except (OSError, ValueError):
        return None
    return state if isinstance(state, dict) else None
