"""The gait station's levels: one table for the live gait service, the gait game and the
offline station (the gait twin of :mod:`common.ball_game`'s levels).

A gait "level" is a (speed, guidance) setting of the Lokomat, from easy to hard, in
one table, :data:`GAIT_LEVELS` (7 levels: the belt 1.0 -> 3.0 km/h in equal steps,
the guidance force 1.0 -> 0.4; no body-weight support at any level, so that the
hardest levels challenge impaired walkers: with the walker's demand model a healthy
walker stays below its band even at level 7, about -0.1 challenge, while walkers of
impairment ~0.4-0.65 cross theirs between levels 5 and 7):

=====  ==========  ========
level  speed km/h  guidance
=====  ==========  ========
1      1.00        1.0
2      1.33        0.9
3      1.67        0.8
4      2.00        0.7
5      2.33        0.6
6      2.67        0.5
7      3.00        0.4
=====  ==========  ========
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["GAIT_LEVELS", "GAIT_LEVEL_RANGE", "GaitLevel", "gait_level"]


@dataclass(frozen=True)
class GaitLevel:
    """One gait level: the Lokomat's belt speed (km/h), guidance and support (fractions)."""

    level: int
    speed_kmh: float
    guidance: float
    bws: float = 0.0


#: the gait levels, easy to hard (see the module docstring)
GAIT_LEVELS: tuple[GaitLevel, ...] = tuple(
    GaitLevel(i + 1, round(1.0 + 2.0 * i / 6, 4), round(1.0 - 0.1 * i, 4)) for i in range(7)
)
GAIT_LEVEL_RANGE: tuple[int, int] = (GAIT_LEVELS[0].level, GAIT_LEVELS[-1].level)


def gait_level(level: int) -> GaitLevel:
    """The setting of ``level`` (clipped to :data:`GAIT_LEVEL_RANGE`)."""
    lo, hi = GAIT_LEVEL_RANGE
    return GAIT_LEVELS[int(min(hi, max(lo, int(level)))) - lo]
