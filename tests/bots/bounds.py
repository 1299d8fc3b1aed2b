"""Answers act 1 with a ratio of 2 (outside [0, 1]) in every cell."""

from botlib import accept, serve


def answer(message, cells):
    reply = accept(message, cells)
    if message["t"] == 1:
        reply["action"] = [2.0] * cells
    return reply


serve(answer)
