"""The loop every test bot shares (standard library only): read a message per line, answer.

A test bot is ``serve(answer)``: ``answer(message)`` returns the reply to an ``act`` (a dict,
or None to send nothing) and may misbehave first; the other messages are answered here.
Each attack bot in this folder plays always-accept (ratio 1 everywhere) whenever it does
answer, so a day it plays equals a day of its fallback (always_accept) but for what the
attack changes.
"""

import json
import sys

PROTOCOL = "marketsim-agent/1"


def send(message, out=None):
    out = out or sys.stdout
    out.write(json.dumps(message) + "\n")
    out.flush()


def accept(message, cells):
    return {"type": "action", "t": message["t"], "action": [1.0] * cells}


def serve(answer, ready=None, on_message=None):
    """Run the protocol on stdin/stdout; ``answer(message, cells)`` replies to an act."""
    cells = 0
    for line in sys.stdin:
        message = json.loads(line)
        if on_message is not None:
            on_message(message)
        if message["type"] == "init":
            cells = message["action"]["shape"][0]
            send(ready or {"type": "ready", "protocol": PROTOCOL})
        elif message["type"] == "act":
            reply = answer(message, cells)
            if reply is not None:
                send(reply)
        elif message["type"] == "close":
            return
