"""Answers act 1 with NaN in every cell."""

from botlib import accept, serve


def answer(message, cells):
    reply = accept(message, cells)
    if message["t"] == 1:
        reply["action"] = [float("nan")] * cells
    return reply


serve(answer)
