"""The line protocol a process agent speaks (``agents.process``): its messages and encodings.

One JSON object per line, UTF-8, each way; the host writes the bot's stdin and reads its
stdout. Version ``PROTOCOL`` (``marketsim-agent/1``); ``docs/agents.md`` is the guide.

host -> bot                                                  bot -> host
``{"type": "init", "protocol", "platform", "observation",    ``{"type": "ready", "protocol"}``
"action", "grid", "interval_minutes", "horizon", "limits",
"episode", "learn"}``
``{"type": "begin", "episode": e}``                           nothing
``{"type": "act", "t": k, "obs": B64, "explore": bool,        ``{"type": "action", "t": k,
["reward": r, "fares": B64]}``                                "action": [floats]}`` (or
                                                             ``"action_b64": B64``)
``{"type": "end", "episode": e, ["reward": r, "fares": B64]}`` nothing
``{"type": "close"}``                                         nothing (exit)

B64 is the base64 of an array's float32 little-endian bytes in C order (``encode_array``):
the observation is (C, H, W), ``fares`` the last interval's fares per cell in action order.
``reward`` and ``fares`` come with an act (and the day's end) only on learning days of an
agent whose parameter ``rewards`` is true. A reply whose ``t`` is not the act's is a late
answer to an earlier act: the host discards it and keeps waiting within the deadline.

This module only encodes and checks; the process, its pipes and its limits are
``agents.process``. Standard library and numpy only.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
from typing import Any

import numpy as np

PROTOCOL = "marketsim-agent/1"
# float32, little-endian: the wire's one array type, whatever the host's byte order
WIRE_DTYPE = np.dtype("<f4")
_NUMBERS = {int, float}


class ProtocolFault(Exception):
    """A reply that breaks the protocol. ``kind`` is the ``agents.Fault`` kind
    (``malformed``, ``bounds``), ``str(err)`` one line saying what was wrong."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


def encode_array(values: np.ndarray) -> str:
    """``values`` as base64 of float32 little-endian C-order bytes."""
    wire = np.ascontiguousarray(values, dtype=WIRE_DTYPE)
    return base64.b64encode(wire.data).decode("ascii")


def decode_array(text: str, shape: tuple[int, ...]) -> np.ndarray:
    """The float32 array of ``shape`` that ``encode_array`` wrote as ``text``.

    Raises:
        ValueError: not base64, or not ``prod(shape)`` float32 values.
    """
    try:
        raw = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError, TypeError) as err:
        raise ValueError(f"not base64 ({err})") from None
    size = int(np.prod(shape)) if shape else 1
    if len(raw) != size * WIRE_DTYPE.itemsize:
        raise ValueError(f"{len(raw)} bytes, expected {size} float32 values ({shape})")
    return np.frombuffer(raw, dtype=WIRE_DTYPE).reshape(shape).astype(np.float32)


def act_line(t: int, obs: np.ndarray, explore: bool) -> bytes:
    """The line of an act message without reward (the common one), written directly: the
    same bytes as ``line({"type": "act", "t": t, "obs": ..., "explore": explore})``."""
    return b'{"type":"act","t":%d,"obs":"%s","explore":%s}\n' % (
        t,
        base64.b64encode(np.ascontiguousarray(obs, dtype=WIRE_DTYPE).data),
        b"true" if explore else b"false",
    )


def line(message: dict[str, Any]) -> bytes:
    """A message as one line of the wire (compact JSON, a newline at the end)."""
    return (json.dumps(message, separators=(",", ":"), allow_nan=False) + "\n").encode()


def init_message(
    *,
    platform: str | None,
    observation_shape: tuple[int, ...],
    channels: tuple[str, ...] | None,
    action_shape: tuple[int, ...],
    action_low: np.ndarray,
    action_high: np.ndarray,
    grid_shape: tuple[int, int] | None,
    cells: np.ndarray | None,
    interval_minutes: float | None,
    horizon: int | None,
    limits: dict[str, Any],
    episode: int,
    learn: bool,
) -> dict[str, Any]:
    """The init message: what a bot knows of its seat before it answers ``ready``. Values
    the host does not know (a platform name, a horizon, for an agent built from spaces
    alone) are null."""
    return {
        "type": "init",
        "protocol": PROTOCOL,
        "platform": platform,
        "observation": {
            "shape": list(observation_shape),
            "dtype": "float32",
            "channels": None if channels is None else list(channels),
            "encoding": "base64 float32 little-endian C-order",
        },
        "action": {
            "shape": list(action_shape),
            "low": [float(x) for x in np.ravel(action_low)],
            "high": [float(x) for x in np.ravel(action_high)],
        },
        "grid": {
            "shape": None if grid_shape is None else list(grid_shape),
            "cells": None if cells is None else np.asarray(cells).tolist(),
        },
        "interval_minutes": interval_minutes,
        "horizon": horizon,
        "limits": limits,
        "episode": episode,
        "learn": learn,
    }


def parse(raw: bytes) -> dict[str, Any]:
    """One line from the bot as a JSON object.

    Raises:
        ProtocolFault: ``malformed``: not UTF-8 JSON, or not an object with a string ``type``.
    """
    try:
        message = json.loads(raw)
    except (ValueError, UnicodeDecodeError):
        raise ProtocolFault("malformed", f"not a JSON line: {_shown(raw)}") from None
    if not isinstance(message, dict) or not isinstance(message.get("type"), str):
        raise ProtocolFault("malformed", f"not a message object with a type: {_shown(raw)}")
    return message


def check_ready(message: dict[str, Any]) -> None:
    """``message`` is the ``ready`` reply of this protocol version.

    Raises:
        ProtocolFault: ``malformed``, naming what came and both versions where they differ.
    """
    if message["type"] != "ready":
        raise ProtocolFault("malformed", f"expected a 'ready' message, got {message['type']!r}")
    theirs = message.get("protocol")
    if theirs != PROTOCOL:
        raise ProtocolFault(
            "malformed", f"the bot speaks protocol {theirs!r}, the host speaks {PROTOCOL!r}"
        )


def action_of(
    message: dict[str, Any], t: int, low: np.ndarray, high: np.ndarray
) -> np.ndarray | None:
    """The action of an ``action`` reply to act ``t``: float32 of ``low``'s shape, or None for
    a late reply to another act (``t`` differs).

    Raises:
        ProtocolFault: ``malformed`` (another type, no or a non-integer ``t``, no action, the
            wrong length, not numbers, NaN or inf) or ``bounds`` (outside [low, high]).
    """
    if message["type"] != "action":
        raise ProtocolFault("malformed", f"expected an 'action' message, got {message['type']!r}")
    got_t = message.get("t")
    if isinstance(got_t, bool) or not isinstance(got_t, int):
        raise ProtocolFault("malformed", f"an action without an integer 't' (got {got_t!r})")
    if got_t != t:
        return None
    shape = low.shape
    if "action_b64" in message:
        try:
            action = decode_array(message["action_b64"], shape)
        except (ValueError, TypeError) as err:
            raise ProtocolFault("malformed", f"action_b64: {err}") from None
    elif isinstance(message.get("action"), list):
        values = message["action"]
        if len(values) != low.size:
            raise ProtocolFault("malformed", f"{len(values)} action values, expected {low.size}")
        if not set(map(type, values)) <= _NUMBERS:  # type(): a JSON true is no number here
            raise ProtocolFault("malformed", "action values must be numbers")
        action = np.asarray(values, dtype=np.float64).reshape(shape)
    else:
        raise ProtocolFault(
            "malformed", "an action message needs 'action' (a list) or 'action_b64'"
        )
    inside = (action >= low) & (action <= high)  # False for NaN too: one pass when all is well
    if inside.all():
        return action.astype(np.float32)
    if not np.all(np.isfinite(action)):
        bad = next(float(v) for v in np.ravel(action) if not math.isfinite(v))
        raise ProtocolFault("malformed", f"action values must be finite, got {bad}")
    k = int(np.flatnonzero(~np.ravel(inside))[0])
    raise ProtocolFault(
        "bounds",
        f"action[{k}] = {float(np.ravel(action)[k]):g} outside "
        f"[{float(np.ravel(low)[k]):g}, {float(np.ravel(high)[k]):g}]",
    )


def _shown(raw: bytes, limit: int = 60) -> str:
    """The start of a bad line, for a one-line message."""
    text = raw[:limit].decode("utf-8", "replace").rstrip("\n")
    return repr(text + ("..." if len(raw) > limit else ""))
