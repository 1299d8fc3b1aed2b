"""Answers act 1 with three values instead of one per cell."""

from botlib import accept, serve


def answer(message, cells):
    reply = accept(message, cells)
    if message["t"] == 1:
        reply["action"] = [1.0, 1.0, 1.0]
    return reply


serve(answer)
