"""Always-accept over the protocol; with an argument FILE, every message it gets is appended
to FILE (one JSON line each, in its own folder) for the test to read."""

import json
import sys

from botlib import accept, serve

log = open(sys.argv[1], "a") if len(sys.argv) > 1 else None  # noqa: SIM115


def record(message):
    if log is not None:
        log.write(json.dumps(message) + "\n")
        log.flush()


serve(accept, on_message=record)
