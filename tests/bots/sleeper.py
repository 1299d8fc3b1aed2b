"""Sleeps SECONDS (argument) before answering act 1: past the act limit."""

import sys
import time

from botlib import accept, serve


def answer(message, cells):
    if message["t"] == 1:
        time.sleep(float(sys.argv[1]))
    return accept(message, cells)


serve(answer)
