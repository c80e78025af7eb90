"""Argument checks more than one core makes, written once so they say the same thing."""

from __future__ import annotations

import math

__all__ = ["check_counts", "check_rate"]


def check_rate(rate: object) -> float:
    """``rate`` as a float of Hz; ValueError unless it is a finite number > 0."""
    try:
        value = float(rate) if not isinstance(rate, bool | str | bytes) else math.nan  # type: ignore[arg-type]
    except (TypeError, ValueError):
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"rate must be a positive number of Hz, got {rate!r}")
    return value


def check_counts(balls: object, caught: object, placed: object) -> tuple[int, int, int]:
    """A period's ball counts (played, caught, placed of the caught) as ints; ValueError
    unless each is a non-negative integer and ``placed <= caught <= balls``."""
    for name, v in (("balls", balls), ("caught", caught), ("placed", placed)):
        if isinstance(v, bool) or not hasattr(v, "__index__") or int(v) < 0:  # type: ignore[call-overload]
            raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
    n, c, p = int(balls), int(caught), int(placed)  # type: ignore[call-overload]
    if not p <= c <= n:
        raise ValueError(f"need placed <= caught <= balls, got {p}, {c}, {n}")
    return n, c, p
