"""File manifests: every file of a folder with its size and SHA-256, so that a damaged copy is
found before anything reads it.

A checkpoint (an agent's folder, a run's ``checkpoints/ep-<E>/``) lists its files in the file
it writes last; ``check_files`` compares the folder with that list and names the first file
that is missing, of another size, or of other content. Atomic writes protect a checkpoint
against a crash while it is written; the manifest protects it against what happens to it
afterwards (a full disk, a bad copy, a partial sync, a file edited by hand).

Standard library only: the agents and the harness both use it.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

MANIFEST_FILE = "manifest.json"
_CHUNK = 1 << 20


class DamagedFile(ValueError):
    """A file of a checkpoint is missing or differs from its manifest. ``str(err)`` is one
    line naming the file.

    Attributes:
        path: the damaged (or missing) file.
        problem: what is wrong with it.
    """

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


def sha256(path: str | Path) -> str:
    """The SHA-256 of a file's bytes, in hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(_CHUNK), b""):
            digest.update(chunk)
    return digest.hexdigest()


def describe(folder: str | Path, skip: Iterable[str] = (MANIFEST_FILE,)) -> dict[str, Any]:
    """Every file under ``folder`` (relative POSIX paths, sorted) with its size and SHA-256;
    the names in ``skip`` at the top level are left out."""
    folder = Path(folder)
    skipped = set(skip)
    files: dict[str, Any] = {}
    for root, dirs, names in os.walk(folder):
        dirs.sort()
        for name in sorted(names):
            path = Path(root) / name
            rel = path.relative_to(folder).as_posix()
            if rel in skipped:
                continue
            files[rel] = {"size": path.stat().st_size, "sha256": sha256(path)}
    return files


def write_manifest(folder: str | Path, **fields: Any) -> dict[str, Any]:
    """Write ``folder/manifest.json``: ``fields`` and ``files`` (``describe(folder)``).
    Call it after every other file of the folder is written. Returns what it wrote."""
    folder = Path(folder)
    manifest = {**fields, "files": describe(folder)}
    (folder / MANIFEST_FILE).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return manifest


def read_manifest(folder: str | Path) -> dict[str, Any]:
    """``folder/manifest.json``; ``DamagedFile`` if it is missing or unreadable."""
    path = Path(folder) / MANIFEST_FILE
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DamagedFile(path, "missing (the checkpoint is incomplete)") from None
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise DamagedFile(path, f"unreadable ({err})") from None
    if not isinstance(manifest, dict) or not isinstance(manifest.get("files"), dict):
        raise DamagedFile(path, "not a manifest (no file list)")
    return manifest


def check_files(folder: str | Path, files: dict[str, Any]) -> None:
    """Compare ``folder`` with a file list (``describe``'s form).

    Raises:
        DamagedFile: naming the first listed file that is missing, of another size, or whose
            SHA-256 differs.
    """
    folder = Path(folder)
    for rel, expected in files.items():
        path = folder / rel
        if not isinstance(expected, dict) or Path(rel).is_absolute() or ".." in Path(rel).parts:
            raise DamagedFile(folder / MANIFEST_FILE, f"bad entry {rel!r}")
        try:
            size = path.stat().st_size
        except FileNotFoundError:
            raise DamagedFile(path, "missing") from None
        if size != expected.get("size"):
            listed = expected.get("size")
            raise DamagedFile(path, f"damaged: {size} bytes, the manifest says {listed}")
        if sha256(path) != expected.get("sha256"):
            raise DamagedFile(path, "damaged: its SHA-256 differs from the manifest's")


def verify(folder: str | Path) -> dict[str, Any]:
    """Check a folder against its ``manifest.json``; returns the manifest."""
    manifest = read_manifest(folder)
    check_files(folder, manifest["files"])
    return manifest
