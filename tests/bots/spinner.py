"""Spins on the CPU from act 1 on: past its CPU limit (RLIMIT_CPU), the kernel kills it."""

from botlib import accept, serve


def answer(message, cells):
    if message["t"] == 1:
        while True:
            pass
    return accept(message, cells)


serve(answer)
