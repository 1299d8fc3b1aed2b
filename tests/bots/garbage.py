"""Prints a line that is no JSON instead of its answer to act 1, then the answer (late)."""

import sys

from botlib import accept, serve


def answer(message, cells):
    if message["t"] == 1:
        sys.stdout.write("hello, this is not JSON\n")
    return accept(message, cells)


serve(answer)
