"""A folder of submissions is a ladder: its entrant folders, their hashes, and what changed
since a tournament folder was last played (``docs/tournaments.md``, "A ladder").

A tournament file's ``entrants_from: DIR`` makes every direct subfolder of DIR holding an
``agent.yaml`` an entrant named after the folder (``config`` validates the files; this module
finds the folders and hashes them):

- ``entrant_folders(root)``: the folders with an ``agent.yaml``, sorted by name, and those
  without (ignored, named in a warning);
- ``folder_hash(folder)``: SHA-256 over the sorted relative paths and the contents of the
  folder's files, skipping ``__pycache__/`` and every dot-folder (``.git/``, ``.state/``):
  what the submission is at load; a bot that keeps state in its folder keeps it in a
  dot-folder, or its next load looks changed;
- ``ladder_changes(recorded, current)``: the ladder entrants a rerun into a tournament folder
  adds, removes, changes or brings back, from the ``ladder`` (and ``removed``) entries of the
  folder's ``tournament.yaml`` and the tournament given (``play.prepare_out_dir`` acts on it).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from marketsim.lab.configfile import differences

AGENT_FILE = "agent.yaml"  # an entrant spec: the keys of entrants.EntrantConfig
SKIPPED_FOLDERS = ("__pycache__",)  # besides every dot-folder
HASH_SHOWN = 12  # hex digits of a hash in messages and the report
CHUNK = 1 << 20  # bytes read at a time while hashing


def entrant_folders(root: Path) -> tuple[list[Path], list[Path]]:
    """The direct subfolders of ``root`` holding an ``agent.yaml``, sorted by name, and the
    other subfolders (dot-folders and ``__pycache__`` left out of both)."""
    found: list[Path] = []
    without: list[Path] = []
    for folder in sorted(p for p in root.iterdir() if p.is_dir()):
        if _skipped(folder.name):
            continue
        (found if (folder / AGENT_FILE).is_file() else without).append(folder)
    return found, without


def folder_hash(folder: Path) -> str:
    """SHA-256 (hex) of a folder: each file's path relative to the folder (``/``-separated)
    and the SHA-256 of its content, in sorted path order; ``__pycache__`` and dot-folders are
    skipped, symbolic links to folders are not followed."""
    files: list[tuple[str, Path]] = []
    for top, dirs, names in os.walk(folder):
        dirs[:] = [d for d in dirs if not _skipped(d)]
        for name in names:
            path = Path(top) / name
            if path.is_file():
                files.append((path.relative_to(folder).as_posix(), path))
    digest = hashlib.sha256()
    for relative, path in sorted(files):
        content = hashlib.sha256()
        with open(path, "rb") as fh:
            while chunk := fh.read(CHUNK):
                content.update(chunk)
        digest.update(relative.encode("utf-8") + b"\0" + content.digest())
    return digest.hexdigest()


def short(digest: str) -> str:
    """A hash as shown in messages and the report: its first ``HASH_SHOWN`` hex digits."""
    return digest[:HASH_SHOWN]


@dataclass
class LadderChanges:
    """How the ladder entrants of a tournament differ from a folder's record of them.

    Attributes:
        added: entrants new to the folder (their matches are played).
        restored: entrants recorded as removed that are back with the same hash (their
            records count again).
        removed: name -> its last record (``folder``, ``hash``, the spec) for entrants
            recorded but no longer found; their records stay in ``matches/`` but are out of
            ``results.csv`` and the ranking.
        changed: name -> (recorded hash, current hash) for entrants whose folder (or resolved
            spec) differs from the record.
    """

    added: list[str] = field(default_factory=list)
    restored: list[str] = field(default_factory=list)
    removed: dict[str, dict[str, Any]] = field(default_factory=dict)
    changed: dict[str, tuple[str, str]] = field(default_factory=dict)

    def __bool__(self) -> bool:
        return bool(self.added or self.restored or self.removed or self.changed)


def ladder_changes(
    recorded: Mapping[str, Any], current: Mapping[str, dict[str, Any]]
) -> LadderChanges:
    """Compare a folder's ``tournament.yaml`` (``recorded``, parsed) with the ladder entrants
    of the tournament given (``current``: ``Tournament.to_dict()["ladder"]``).

    An entrant counts as changed if its folder hash differs, or if its resolved spec does
    with the same hash (the agent kind's defaults changed, say): either way its recorded
    matches are not its current ones.
    """
    before = dict(recorded.get("ladder") or {})
    gone = dict(recorded.get("removed") or {})
    changes = LadderChanges()
    for name, entry in current.items():
        old = before.get(name, gone.get(name))
        if old is None:
            changes.added.append(name)
        elif old.get("hash") != entry["hash"] or differences(old, entry, {"hash", "folder"}):
            changes.changed[name] = (str(old.get("hash", "")), entry["hash"])
        elif name not in before:
            changes.restored.append(name)
    for name, entry in {**gone, **before}.items():
        if name not in current:
            changes.removed[name] = entry
    return changes


def _skipped(name: str) -> bool:
    return name.startswith(".") or name in SKIPPED_FOLDERS
