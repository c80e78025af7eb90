"""Argument checks more than one core makes, written once so they say the same thing."""

from __future__ import annotations

import math

__all__ = ["check_rate"]


def check_rate(rate: object) -> float:
    """``rate`` as a float of Hz; ValueError unless it is a finite number > 0."""
    try:
        value = float(rate) if not isinstance(rate, bool | str | bytes) else math.nan  # type: ignore[arg-type]
    except (TypeError, ValueError):
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"rate must be a positive number of Hz, got {rate!r}")
    return value


