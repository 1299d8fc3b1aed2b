"""Exits in the middle of the day (at act 2)."""

import sys

from botlib import accept, serve


def answer(message, cells):
    if message["t"] == 2:
        sys.exit(3)
    return accept(message, cells)


serve(answer)
