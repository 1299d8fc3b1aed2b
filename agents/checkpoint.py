"""Agent checkpoints that are safe to share: data only, checked before anything reads it.

A saved agent is a folder (format 3)::

    agent.json     kind, format, seed, parameters, the spaces and the grid layout, and the
                   agent's state apart from its arrays: counters, schedules, generator states
                   (numpy's bit-generator state is plain integers)
    arrays.npz     every array of the state (replay buffer, frame ring, priorities, the running
                   day's history, the spaces' bounds, the layout's cells), read with
                   ``allow_pickle=False``
    networks.pt    learners only: network and optimiser state dicts and torch's generator state,
                   tensors read with ``torch.load(..., weights_only=True)``
    manifest.json  written last: each file's size and SHA-256 (``marketsim.manifest``)

Loading a checkpoint therefore runs none of its content: JSON is parsed, arrays and tensors
are read as data (an object array or a pickled object in either file is refused), and every
file is compared with the manifest first, so a truncated, zeroed or altered file is named
before it is read. What loading can still do is build the agent the checkpoint describes: its
parameters go through the kind's parameter model like any others.

Older checkpoints (format 2 and before: ``kind.txt`` with ``config.pkl`` and ``state.pkl``, or a
rule agent pickled whole into one file) are pickles, which can run arbitrary code while they
load. They load only when the caller says they come from a trusted source:
``agents.load(path, trusted=True)``, or ``--trust-checkpoints`` on the command line (which sets
``MARKETSIM_TRUST_CHECKPOINTS=1`` for the process and the workers it starts); then with a
one-line warning. Saving one again writes format 3.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from marketsim.files import write_folder_atomic
from marketsim.manifest import MANIFEST_FILE, DamagedFile, verify, write_manifest

FORMAT = 3
AGENT_FILE = "agent.json"
ARRAYS_FILE = "arrays.npz"
TENSORS_FILE = "networks.pt"
LEGACY_KIND_FILE = "kind.txt"  # format 2 and before
TRUST_VARIABLE = "MARKETSIM_TRUST_CHECKPOINTS"


class CheckpointError(ValueError):
    """A folder or file that is no agent checkpoint, a damaged one, or an old one not trusted.
    ``str(err)`` is one line naming the file."""


class UntrustedCheckpointWarning(UserWarning):
    """An old, pickle-based checkpoint was loaded because the caller trusted it."""


@dataclass(frozen=True)
class Saved:
    """A checkpoint as read: what ``Agent.from_checkpoint`` builds the agent from.

    Attributes:
        path: its folder.
        kind: the agent kind.
        config: seed, params, observation_space, action_space (Box), layout (the keyword
            arguments of an ``ObservationLayout``, or None).
        state: the agent's state (arrays restored into it).
    """

    path: Path
    kind: str
    config: dict[str, Any]
    state: dict[str, Any]

    def tensors(self) -> Any:
        """The learner's ``networks.pt``, read as tensors only (``weights_only=True``)."""
        import torch  # only learners have tensors; rule agents load without torch

        path = self.path / TENSORS_FILE
        try:
            return torch.load(path, weights_only=True)
        except Exception as err:  # noqa: BLE001 (torch's unpickler raises many kinds)
            raise CheckpointError(f"{path}: not readable as tensors ({_first_line(err)})") from None


def trusted_by_default() -> bool:
    """Whether old checkpoints are trusted without asking (``MARKETSIM_TRUST_CHECKPOINTS``)."""
    return os.environ.get(TRUST_VARIABLE, "") not in ("", "0")


# --------------------------------------------------------------------------- writing


def write(
    path: str | Path,
    kind: str,
    config: dict[str, Any],
    state: dict[str, Any],
    tensors: Any = None,
) -> None:
    """Write a checkpoint folder at ``path`` (replacing one that is there).

    Args:
        path: the folder.
        kind: the agent kind.
        config: seed, params, observation_space, action_space, layout (``Box`` spaces and an
            ``ObservationLayout`` are encoded here).
        state: the agent's state: JSON-ready values, numpy arrays and generator states.
        tensors: a learner's state dicts of tensors, for ``networks.pt``.
    """
    arrays: dict[str, np.ndarray] = {}
    body = {
        "format": FORMAT,
        "kind": kind,
        "config": _encode(_config_tree(config), arrays, "config"),
        "state": _encode(state, arrays, "state"),
    }

    def fill(tmp: Path) -> None:
        (tmp / AGENT_FILE).write_text(json.dumps(body, indent=1, sort_keys=True) + "\n")
        np.savez(tmp / ARRAYS_FILE, **arrays)
        if tensors is not None:
            import torch  # only learners have tensors

            torch.save(tensors, tmp / TENSORS_FILE)
        write_manifest(tmp, format=FORMAT, kind=kind)

    write_folder_atomic(Path(path), fill)


def _config_tree(config: dict[str, Any]) -> dict[str, Any]:
    tree = dict(config)
    for name in ("observation_space", "action_space"):
        space = tree[name]
        if not isinstance(space, spaces.Box):
            raise TypeError(f"cannot save a {type(space).__name__} {name}: only Box spaces")
        tree[name] = {
            "type": "Box",
            "low": np.asarray(space.low),
            "high": np.asarray(space.high),
            "dtype": np.dtype(space.dtype).str,
        }
    layout = tree.get("layout")
    if layout is not None:
        tree["layout"] = {
            "channels": list(layout.channels),
            "cell_ij": np.asarray(layout.cell_ij),
            "shape": [int(d) for d in layout.shape],
        }
    return tree


# --------------------------------------------------------------------------- reading


def read(path: str | Path) -> Saved:
    """Read a format-3 checkpoint folder, its files checked against the manifest first.

    Raises:
        CheckpointError: not a checkpoint, a damaged file (named), or an old format.
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such checkpoint")
    if is_legacy(path):
        raise CheckpointError(
            f"{path}: an old checkpoint format (pickle), which can run code when loaded; load "
            "it only if you trust its source: agents.load(path, trusted=True) or "
            "--trust-checkpoints"
        )
    if not path.is_dir() or not (path / AGENT_FILE).exists():
        raise CheckpointError(f"{path}: not an agent checkpoint (no {AGENT_FILE})")
    try:
        verify(path)
    except DamagedFile as err:
        raise CheckpointError(str(err)) from None
    try:
        body = json.loads((path / AGENT_FILE).read_text(encoding="utf-8"))
    except ValueError as err:
        raise CheckpointError(f"{path / AGENT_FILE}: not JSON ({err})") from None
    if not isinstance(body, dict) or body.get("format") != FORMAT:
        found = body.get("format") if isinstance(body, dict) else None
        raise CheckpointError(f"{path / AGENT_FILE}: format {found!r}, this version reads {FORMAT}")
    try:
        with np.load(path / ARRAYS_FILE, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (OSError, ValueError) as err:
        raise CheckpointError(f"{path / ARRAYS_FILE}: not readable ({_first_line(err)})") from None
    try:
        config = _config_back(_decode(body["config"], arrays))
        state = _decode(body["state"], arrays)
    except (KeyError, TypeError, ValueError) as err:
        raise CheckpointError(f"{path / AGENT_FILE}: inconsistent ({_first_line(err)})") from None
    return Saved(path, str(body["kind"]), config, state)


def kind_of(path: str | Path) -> str:
    """The kind a checkpoint holds, read from ``agent.json`` (or an old ``kind.txt``)."""
    path = Path(path)
    if (path / AGENT_FILE).is_file():
        try:
            return str(json.loads((path / AGENT_FILE).read_text(encoding="utf-8"))["kind"])
        except (ValueError, KeyError, TypeError):
            raise CheckpointError(f"{path / AGENT_FILE}: not an agent description") from None
    if (path / LEGACY_KIND_FILE).is_file():
        return (path / LEGACY_KIND_FILE).read_text().strip()
    raise CheckpointError(f"{path}: not an agent checkpoint (no {AGENT_FILE})")


def is_legacy(path: str | Path) -> bool:
    """Whether ``path`` is a pickle-based checkpoint of format 2 or before."""
    path = Path(path)
    if path.is_file():
        return path.name.endswith(".pkl") or _looks_pickled(path)
    return (path / LEGACY_KIND_FILE).is_file() and not (path / AGENT_FILE).exists()


def warn_legacy(path: Path) -> None:
    """The one-line warning of a trusted old checkpoint."""
    warnings.warn(
        f"{path}: loading an old pickle-based checkpoint because it is trusted; save it again "
        "to get the safe format",
        UntrustedCheckpointWarning,
        stacklevel=3,
    )


def _looks_pickled(path: Path) -> bool:
    with open(path, "rb") as fh:
        head = fh.read(2)
    return len(head) == 2 and head[0] == 0x80  # the PROTO opcode that starts pickles >= 2


def _config_back(tree: dict[str, Any]) -> dict[str, Any]:
    config = dict(tree)
    for name in ("observation_space", "action_space"):
        box = config[name]
        if box.get("type") != "Box":
            raise ValueError(f"{name} is a {box.get('type')!r}, only Box is known")
        config[name] = spaces.Box(box["low"], box["high"], dtype=np.dtype(box["dtype"]))
    layout = config.get("layout")
    if layout is not None:  # the agents' ObservationLayout takes these as keyword arguments
        config["layout"] = {
            "channels": tuple(layout["channels"]),
            "cell_ij": np.asarray(layout["cell_ij"]),
            "shape": tuple(int(d) for d in layout["shape"]),
        }
    return config


# --------------------------------------------------------------------------- the JSON tree

_ARRAY, _TUPLE, _INTKEYS = "__array__", "__tuple__", "__int_keys__"


def _encode(value: Any, arrays: dict[str, np.ndarray], key: str) -> Any:
    """``value`` as JSON-ready data; numpy arrays go to ``arrays`` under ``key``-derived names
    and are referenced as ``{"__array__": name}``; tuples and int-keyed dicts are marked so
    they come back as they were."""
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            raise TypeError(f"{key}: cannot save an object array")
        name = key.replace("/", "_")
        arrays[name] = value
        return {_ARRAY: name}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple):
        return {_TUPLE: [_encode(v, arrays, f"{key}.{i}") for i, v in enumerate(value)]}
    if isinstance(value, list):
        return [_encode(v, arrays, f"{key}.{i}") for i, v in enumerate(value)]
    if isinstance(value, dict):
        if value and all(isinstance(k, int) and not isinstance(k, bool) for k in value):
            return {_INTKEYS: [[k, _encode(v, arrays, f"{key}.{k}")] for k, v in value.items()]}
        if not all(isinstance(k, str) for k in value):
            raise TypeError(f"{key}: mapping keys must be strings or integers")
        return {k: _encode(v, arrays, f"{key}.{k}") for k, v in value.items()}
    if value is None or isinstance(value, bool | int | float | str):
        return value
    raise TypeError(f"{key}: cannot save a {type(value).__name__} in a checkpoint")


def _decode(value: Any, arrays: dict[str, np.ndarray]) -> Any:
    if isinstance(value, list):
        return [_decode(v, arrays) for v in value]
    if isinstance(value, dict):
        if set(value) == {_ARRAY}:
            return arrays[value[_ARRAY]].copy()
        if set(value) == {_TUPLE}:
            return tuple(_decode(v, arrays) for v in value[_TUPLE])
        if set(value) == {_INTKEYS}:
            return {int(k): _decode(v, arrays) for k, v in value[_INTKEYS]}
        return {k: _decode(v, arrays) for k, v in value.items()}
    return value


def _first_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__


__all__ = [
    "AGENT_FILE",
    "ARRAYS_FILE",
    "FORMAT",
    "MANIFEST_FILE",
    "TENSORS_FILE",
    "CheckpointError",
    "Saved",
    "UntrustedCheckpointWarning",
    "is_legacy",
    "kind_of",
    "read",
    "trusted_by_default",
    "write",
]
