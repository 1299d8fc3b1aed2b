"""A marketsim process bot in plain Python (standard library only): a teaching example.

The host (``agent: process``) starts this file, writes one JSON message per line to its
stdin and reads one JSON message per line from its stdout (protocol ``marketsim-agent/1``,
``docs/agents.md``, "Process agents"). Anything printed to stdout must be a protocol line:
write notes to stderr (the host keeps it in a log file) and flush every answer.

The policy is the threshold rule of ``agents/rules.py``, computed per cell from the
observation's channels:

    keep_off = min(idle, SHARE * (orders_2 + orders_3))
    ratio    = 1 - keep_off / idle       (1 where the cell has no idle driver)

With ``SHARE = 0`` it is always-accept (ratio 1 everywhere). Put your own policy in
``policy()``: it gets the observation as (channel -> list of values per cell) and returns
one ratio in [0, 1] per cell.
"""

import base64
import json
import struct
import sys

PROTOCOL = "marketsim-agent/1"
# Drivers kept option-off per waiting standard-paying order (0: always accept), as
# ``threshold``'s default. The host passes the bot no settings: they live in its folder
# (edit this line, or read a file beside bot.py).
SHARE = 0.5


class Seat:
    """What the init message says about our seat: the grid and the channels."""

    def __init__(self, init):
        obs = init["observation"]
        self.channels = {name: k for k, name in enumerate(obs["channels"])}
        self.n_channels, self.height, self.width = obs["shape"]
        # cells[i] = [row, col] of action index i in the (H, W) matrix
        self.cells = [row * self.width + col for row, col in init["grid"]["cells"]]
        self.low = init["action"]["low"]
        self.high = init["action"]["high"]

    def per_cell(self, obs, name):
        """The values of channel ``name`` at each cell, in action order."""
        plane = self.channels[name] * self.height * self.width
        return [obs[plane + c] for c in self.cells]


def decode(text):
    """base64 of float32 little-endian values (C order) -> a flat list of floats."""
    raw = base64.b64decode(text)
    return struct.unpack(f"<{len(raw) // 4}f", raw)


def encode(values):
    """A list of floats -> base64 of float32 little-endian values: the action as
    ``action_b64``. (A JSON list under ``"action"`` works too; it is slower to print and
    to parse, and the host rounds it to float32 all the same.)"""
    return base64.b64encode(struct.pack(f"<{len(values)}f", *values)).decode("ascii")


def policy(seat, obs):
    """The threshold rule, one ratio per cell."""
    idle_on = seat.per_cell(obs, "idle_on")
    idle_off = seat.per_cell(obs, "idle_off")
    orders_2 = seat.per_cell(obs, "orders_2")
    orders_3 = seat.per_cell(obs, "orders_3")
    ratios = []
    for on, off, o2, o3 in zip(idle_on, idle_off, orders_2, orders_3, strict=True):
        idle = on + off
        if idle > 0:
            keep_off = min(idle, SHARE * (o2 + o3))
            ratios.append(1.0 - keep_off / idle)
        else:
            ratios.append(1.0)
    return ratios


def send(message):
    sys.stdout.write(json.dumps(message, separators=(",", ":")) + "\n")
    sys.stdout.flush()  # the host waits for this line: never leave it in a buffer


def main():
    seat = None
    for line in sys.stdin:  # one message per line, until the host closes our input
        message = json.loads(line)
        kind = message["type"]
        if kind == "init":
            if message["protocol"] != PROTOCOL:
                print("unknown protocol " + message["protocol"], file=sys.stderr)
            seat = Seat(message)
            send({"type": "ready", "protocol": PROTOCOL})
        elif kind == "act":
            ratios = policy(seat, decode(message["obs"]))
            # the action must lie in [low, high] per cell: clip, as the host checks it
            ratios = [
                min(max(r, lo), hi) for r, lo, hi in zip(ratios, seat.low, seat.high, strict=True)
            ]
            # "t" names the act answered: the host discards an answer to an earlier act
            send({"type": "action", "t": message["t"], "action_b64": encode(ratios)})
        elif kind in ("begin", "end"):
            pass  # a learning bot would reset or update here ("reward", "fares" on "end")
        elif kind == "close":
            break


if __name__ == "__main__":
    main()
