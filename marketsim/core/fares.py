"""Fares and trip durations (SPEC section 4)."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

BILLING_CHOICES = ("discount", "standard")


@dataclass(frozen=True)
class Fares:
    """Normalised fares: a Standard trip over grid distance d pays ``base + per_distance * d``.

    With the defaults f(1) = 1 (the paper's normalisation: a Standard trip to an adjacent cell
    pays 1) and f grows with d. A Discount trip pays ``discount_factor * f(d)`` (the paper's 0.7).

    Attributes:
        base: fare of a trip within one cell (d = 0).
        per_distance: fare per unit of grid distance.
        discount_factor: Discount Express fare as a share of the Standard fare, in (0, 1].
        type3_on_billing: how a type 3 order ("either") served by a driver with the discount
            option on is billed: "discount" (default) or "standard".
    """

    base: float = 0.6
    per_distance: float = 0.4
    discount_factor: float = 0.7
    type3_on_billing: str = "discount"

    def __post_init__(self) -> None:
        if not self.base > 0:
            raise ValueError(f"fares.base must be > 0, got {self.base}")
        if not self.per_distance >= 0:
            raise ValueError(f"fares.per_distance must be >= 0, got {self.per_distance}")
        if not 0 < self.discount_factor <= 1:
            raise ValueError(
                f"fares.discount_factor must lie in (0, 1], got {self.discount_factor}"
            )
        if self.type3_on_billing not in BILLING_CHOICES:
            raise ValueError(
                f"fares.type3_on_billing must be one of {BILLING_CHOICES}, "
                f"got {self.type3_on_billing!r}"
            )

    def standard(self, distance: np.ndarray | int) -> np.ndarray:
        """Standard Express fare f(d)."""
        return self.base + self.per_distance * np.asarray(distance, dtype=np.float64)

    def discount(self, distance: np.ndarray | int) -> np.ndarray:
        """Discount Express fare 0.7 f(d) (with the default factor)."""
        return self.discount_factor * self.standard(distance)

    def replace(self, **changes: Any) -> Fares:
        """A copy with some fields changed (validated)."""
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def trip_intervals(distance: np.ndarray, per_distance: float) -> np.ndarray:
    """Intervals a driver is busy on a trip of grid distance d: max(1, ceil(per_distance * d))."""
    raw = np.ceil(per_distance * np.asarray(distance, dtype=np.float64) - 1e-9)
    return np.maximum(1, raw).astype(np.int64)
