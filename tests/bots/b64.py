"""Always-accept, its actions sent as base64 float32 (``action_b64``), with a late duplicate
of each answer to the previous act first."""

import base64
import struct

from botlib import send, serve


def answer(message, cells):
    t = message["t"]
    raw = struct.pack(f"<{cells}f", *([1.0] * cells))
    if t > 0:
        send({"type": "action", "t": t - 1, "action": [0.0] * cells})  # stale: discarded
    return {"type": "action", "t": t, "action_b64": base64.b64encode(raw).decode()}


serve(answer)
