"""Allocates MIB mebibytes (argument) at act 1: past its memory limit (RLIMIT_AS), so it dies
of a MemoryError."""

import sys

from botlib import accept, serve


def answer(message, cells):
    if message["t"] == 1:
        hoard = bytearray(int(sys.argv[1]) << 20)
        hoard[-1] = 1
    return accept(message, cells)


serve(answer)
