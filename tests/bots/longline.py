"""Prints one line of 100 MB (no JSON) at act 1, then answers as usual."""

import sys

from botlib import accept, serve

CHUNK = "x" * (1 << 20)


def answer(message, cells):
    if message["t"] == 1:
        for _ in range(100):
            sys.stdout.write(CHUNK)
        sys.stdout.write("\n")
    return accept(message, cells)


serve(answer)
