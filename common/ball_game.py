"""The ball game's table and levels: one place for the live robot, the game and the offline station.

Geometry (robot frame of :mod:`services.haptics.channels`, metres, table top ``z = 0``)
=====================  ===========================================================
origin                 the near edge of the table, centred on the patient
home                   ``(0, 0.05, 0.05)``: the hand rests near the patient, 5 cm up
far edge               ``y_far = 0.60``: balls spawn here, centre at ``z = r_ball``
table centre           ``y_centre = 0.35``: the line the ball crosses half-way
catch line             ``y_catch = 0.20``: where the hand meets the ball
catch                  the hand within ``catch_radius = 0.04`` of the ball centre
                       while it rolls; ``miss`` once the ball is past
                       ``y_catch - catch_radius`` uncaught
baskets                ``(∓0.25, 0.10, 0.15)``: left and right of the patient, 15 cm
                       above the table (the transport is a lift); one drawn per trial
placed                 released within ``basket_radius = 0.06`` of the basket centre
=====================  ===========================================================

Robot task levels (``TASK_LEVELS`` = 1..10, clipped; a new level applies from the next spawn)
``speed = 0.15 + 0.05 (level - 1)`` m/s (0.15 .. 0.60: the 0.40 m roll to the catch
line takes 2.7 .. 0.67 s, bracketing a healthy reach of ~0.5-0.7 s with reaction
time) and ``half_range = 0.05 + 0.15 (level - 1) / 9`` m (0.05 .. 0.20: the lateral
reach to the catch point grows with the level).

Levels
------
The game has 7 levels (``GAME_LEVELS = (1, 7)``); the virtual subject plays on the
same range (its skill, drawn on the reference 1..10 scale, is mapped linearly onto
1..7 by :class:`~common.sim.subject.VirtualSubject`, so one game level is 1.5
reference levels). Ball speed and lateral range are those of the robot's task
(:func:`ball_speed`, :func:`lateral_half_range`) at the task level
``1 + 9 (level - lo) / (hi - lo)`` (:func:`level_spec`), i.e. the game's 7 levels
span the robot's 1..10: the live robot follows a game level through
:func:`level_spec` as the offline station does. Higher levels: faster, smaller
balls, wider spread, more often.

=====  =========  ==========  ==========  ==========  ===========
level  task lvl   speed m/s   radius m    ± x m       spawn every
=====  =========  ==========  ==========  ==========  ===========
1      1.0        0.150       0.045       0.050       5.0 s
2      2.5        0.225       0.041       0.075       4.6 s
3      4.0        0.300       0.037       0.100       4.2 s
4      5.5        0.375       0.033       0.125       3.8 s
5      7.0        0.450       0.029       0.150       3.4 s
6      8.5        0.525       0.025       0.175       3.0 s
7      10.0       0.600       0.021       0.200       2.6 s
=====  =========  ==========  ==========  ==========  ===========

(Other level ranges interpolate the same table linearly.)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from common.sim.subject import check_levels

__all__ = [
    "GAME_LEVELS",
    "TASK_LEVELS",
    "LevelSpec",
    "TaskGeometry",
    "Vec3",
    "ball_speed",
    "clip_task_level",
    "lateral_half_range",
    "level_spec",
]

Vec3 = tuple[float, float, float]

#: the game's lowest and highest level (every controller's range defaults to it)
GAME_LEVELS: tuple[int, int] = (1, 7)
#: the robot's scripted task levels, on which speeds and ranges are defined
TASK_LEVELS: tuple[float, float] = (1.0, 10.0)

RADIUS_EASIEST_M = 0.045
RADIUS_HARDEST_M = 0.021
INTERVAL_EASIEST_S = 5.0
INTERVAL_HARDEST_S = 2.6

def _vec3(v: Sequence[float], name: str) -> Vec3:
    if len(v) != 3 or not all(math.isfinite(float(c)) for c in v):
        raise ValueError(f"{name} must be 3 finite numbers, got {v!r}")
    return (float(v[0]), float(v[1]), float(v[2]))


def _positive(value: float, name: str) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive number, got {value!r}")


@dataclass(frozen=True, slots=True)
class TaskGeometry:
    """The table, in metres (see the module docstring), and the task's thresholds."""

    home: Vec3 = (0.0, 0.05, 0.05)
    y_far: float = 0.60
    y_centre: float = 0.35
    y_catch: float = 0.20
    ball_radius: float = 0.03
    ball_mass_kg: float = 0.2  # a tennis-ball-sized soft ball: a load the impaired can lift
    catch_radius: float = 0.04
    baskets: tuple[Vec3, ...] = ((-0.25, 0.10, 0.15), (0.25, 0.10, 0.15))
    basket_radius: float = 0.06
    grasp_threshold_n: float = 2.0  # below a weak impaired grip (~4 N), above the noise
    release_threshold_n: float = 1.0  # hysteresis against grip noise
    grasp_timeout_s: float = 1.5
    carry_timeout_s: float = 8.0
    iti_s: float = 1.0
    first_spawn_s: float = 1.0  # the hand settles at home first

    def __post_init__(self) -> None:
        object.__setattr__(self, "home", _vec3(self.home, "home"))
        if not self.baskets:
            raise ValueError("at least one basket is needed")
        object.__setattr__(
            self, "baskets", tuple(_vec3(b, f"baskets[{i}]") for i, b in enumerate(self.baskets))
        )
        for name in (
            "ball_radius", "ball_mass_kg", "catch_radius", "basket_radius",
            "grasp_threshold_n", "release_threshold_n", "grasp_timeout_s",
            "carry_timeout_s", "iti_s",
        ):  # fmt: skip
            _positive(float(getattr(self, name)), name)
        if not (self.y_far > self.y_centre > self.y_catch):
            raise ValueError(
                f"need y_far > y_centre > y_catch, got {self.y_far}, {self.y_centre}, "
                f"{self.y_catch}"
            )
        if self.release_threshold_n >= self.grasp_threshold_n:
            raise ValueError("release_threshold_n must be below grasp_threshold_n")
        if not (math.isfinite(self.first_spawn_s) and self.first_spawn_s >= 0):
            raise ValueError(f"first_spawn_s must be >= 0, got {self.first_spawn_s}")


def ball_speed(level: float) -> float:
    """Rolling speed at a difficulty level, m/s (levels clipped to 1..10)."""
    return 0.15 + 0.05 * (clip_task_level(level) - 1.0)


def lateral_half_range(level: float) -> float:
    """Half-width of the lateral spawn range at a difficulty level, m."""
    return 0.05 + 0.15 * (clip_task_level(level) - 1.0) / 9.0


def clip_task_level(level: float) -> float:
    """``level`` clipped to the robot's task levels; ValueError unless finite."""
    if not math.isfinite(level):
        raise ValueError(f"level must be a finite number, got {level!r}")
    return min(max(float(level), TASK_LEVELS[0]), TASK_LEVELS[1])


@dataclass(frozen=True, slots=True)
class LevelSpec:
    """What a level means at the table (see the module's level table)."""

    level: int
    task_level: float  # the simulated robot's level 1..10
    speed_m_s: float
    radius_m: float
    half_range_m: float
    interval_s: float


def level_spec(level: int, levels: tuple[int, int] = GAME_LEVELS) -> LevelSpec:
    """The ball speed, size, lateral range and spawn interval of ``level`` (clipped)."""
    lo, hi = check_levels(levels)
    lv = min(max(int(level), lo), hi)
    frac = (lv - lo) / (hi - lo)
    task_level = 1.0 + 9.0 * frac
    return LevelSpec(
        level=lv,
        task_level=task_level,
        speed_m_s=ball_speed(task_level),
        radius_m=RADIUS_EASIEST_M + (RADIUS_HARDEST_M - RADIUS_EASIEST_M) * frac,
        half_range_m=lateral_half_range(task_level),
        interval_s=INTERVAL_EASIEST_S + (INTERVAL_HARDEST_S - INTERVAL_EASIEST_S) * frac,
    )


