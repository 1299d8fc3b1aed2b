"""Small helpers for the files a run or a tournament writes."""

from __future__ import annotations

import math
import os
import shutil
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO

if TYPE_CHECKING:
    import pandas as pd

try:
    import fcntl
except ImportError:  # not POSIX: folders are not locked
    fcntl = None  # type: ignore[assignment]

LOCK_FILE = ".marketsim.lock"
_held: dict[Path, int] = {}  # folders this process has locked -> how many times


class FolderInUse(ValueError):
    """Another process is writing the folder (``folder_lock``)."""


@contextmanager
def folder_lock(folder: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``folder`` (created if missing) while the block runs.

    The lock is ``flock`` on ``folder/.marketsim.lock``, which records the holder's pid; the
    operating system drops it when the process ends, however it ends, so a killed run leaves
    no stale lock. Re-entrant within a process (a run locks its folder, then its evaluation
    does again). Not POSIX: no lock.

    Raises:
        FolderInUse: another process holds it; the message names its pid.
    """
    key = Path(folder).resolve()
    if key in _held or fcntl is None:
        _held[key] = _held.get(key, 0) + 1
        try:
            yield
        finally:
            _held[key] -= 1
            if not _held[key]:
                del _held[key]
        return
    Path(folder).mkdir(parents=True, exist_ok=True)
    fd = os.open(key / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
            raise FolderInUse(
                f"{folder} is in use by another marketsim process (pid {holder}); wait for it "
                "to finish or stop it, then try again"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        _held[key] = 1
        try:
            yield
        finally:
            del _held[key]
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def write_atomic(path: Path, write: Callable[[BinaryIO], object], *, durable: bool = False) -> Path:
    """Write ``path`` through ``write(fh)`` on a temporary file beside it, renamed over
    ``path``: a reader (or a crash) sees the old content or the new, never half of it.
    ``durable``: the file and its folder are fsynced too, so the rename survives a power cut.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as fh:
        write(fh)
        if durable:
            fh.flush()
            os.fsync(fh.fileno())
    tmp.replace(path)
    if durable:
        fsync_dir(path.parent)
    return path


def write_folder_atomic(
    path: Path, fill: Callable[[Path], object], *, durable: bool = False
) -> Path:
    """Write the folder ``path`` through ``fill(tmp)`` on a temporary folder beside it, then
    renamed into place: a reader (or a crash) sees the old folder or the new one, whole. An
    existing ``path`` is moved aside first and removed after. ``durable``: every file and
    folder is fsynced before the rename and the parent after, so it survives a power cut."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    fill(tmp)
    if durable:
        _fsync_tree(tmp)
    if path.exists():
        # os.replace cannot overwrite a non-empty folder (or a file by a folder): move it aside.
        old = path.with_name(f"{path.name}.old-{os.getpid()}")
        os.replace(path, old)
        os.replace(tmp, path)
        shutil.rmtree(old) if old.is_dir() else old.unlink()
    else:
        os.replace(tmp, path)
    if durable:
        fsync_dir(path.parent)
    return path


def _fsync_tree(root: Path) -> None:
    """fsync every file and folder under ``root`` (the data must be on disk before the rename
    that makes it visible, or a power cut could expose empty files)."""
    for folder, _, files in os.walk(root):
        for name in files:
            fd = os.open(os.path.join(folder, name), os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        fsync_dir(Path(folder))


def write_text_atomic(path: Path, text: str) -> None:
    """``write_atomic`` of UTF-8 text."""
    write_atomic(path, lambda fh: fh.write(text.encode("utf-8")))


def csv_cells(row: Mapping[str, Any]) -> dict[str, Any]:
    """A row's CSV cells as metrics.csv writes them: floats to 12 significant digits, NaN as
    an empty cell, everything else unchanged."""
    out: dict[str, Any] = {}
    for key, value in row.items():
        if isinstance(value, float):
            out[key] = "" if math.isnan(value) else format(float(value), ".12g")
        else:
            out[key] = value
    return out


def fsync_dir(folder: Path) -> None:
    """Flush a folder's entries (a rename into it) to disk, where the platform allows."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # some platforms cannot open folders; the rename is still atomic
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def read_table(path: str | Path, columns: Sequence[str] = ()) -> pd.DataFrame:
    """A table this project wrote (``csv_cells``) as a DataFrame, or an empty one with
    ``columns`` if the file does not exist.

    Every table of a run or a tournament is read here, one rule for all: numbers read back
    exactly as written (pandas 3's parser rounds correctly), a column of True / False as
    booleans, an integer column as int64, an empty cell as NaN (its column then float or
    object), anything else as text.
    """
    import pandas as pd  # only to read results back: a run that only writes does without

    path = Path(path)
    if not path.exists():
        return pd.DataFrame(columns=list(columns))
    return pd.read_csv(path, keep_default_na=False, na_values=[""])
