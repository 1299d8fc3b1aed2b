"""How the reports write numbers: one rule for every report (a missing value is a dash)."""

from __future__ import annotations

import math

MISSING = "–"


def _missing(value: float | None) -> bool:
    return value is None or (isinstance(value, float) and math.isnan(value))


def num(value: float | None) -> str:
    """1,234.5 from 10 up, three significant digits below."""
    if _missing(value):
        return MISSING
    return f"{value:,.1f}" if abs(value) >= 10 else f"{value:.3g}"


def signed(value: float | None, unit: str = "") -> str:
    """``num`` with its sign (a true minus), then ``unit``."""
    if _missing(value):
        return MISSING
    return f"{'+' if value >= 0 else '−'}{num(abs(value))}{unit}"


def pct(value: float | None) -> str:
    """A share as a percentage with one decimal."""
    return MISSING if _missing(value) else f"{100 * value:.1f}%"


def interval(low: float | None, high: float | None) -> str:
    """[low, high], each signed."""
    if _missing(low) or _missing(high):
        return MISSING
    return f"[{signed(low)}, {signed(high)}]"
