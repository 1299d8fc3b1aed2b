"""From act 1 on, writes to stdout without end and without a newline."""

import sys

from botlib import accept, serve

CHUNK = "x" * (1 << 16)


def answer(message, cells):
    if message["t"] == 1:
        while True:
            sys.stdout.write(CHUNK)
    return accept(message, cells)


serve(answer)
