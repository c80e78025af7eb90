"""The ball-catching task: table geometry and a seeded scripted trial sequence.

Pure and seeded (the standard library and numpy's Generator only). It is the task
the simulated robot plays when no game runs, and the game's geometry when one does.

The table (:class:`~common.ball_game.TaskGeometry`) and the speeds and ranges of
the levels live in :mod:`common.ball_game`, shared with the game.

Trial: ``spawn`` (ball at ``(x, y_far)``, ``x`` uniform in ``±half_range``) → the
ball rolls toward the patient at ``speed`` (``centre`` when it crosses the table
centre, at the exact analytic time) → ``catch`` (or ``miss``) → ``grasp`` when the
grasp force first reaches ``grasp_threshold_n`` (within ``grasp_timeout_s`` of the
catch, else a ``miss`` "not grasped") → the hand carries the ball → ``release`` when
the grasp force falls below ``release_threshold_n`` (or after ``carry_timeout_s``)
and at once ``place`` with ``success`` and the 3-D ``error_m`` from the basket
centre → the next ``spawn`` ``iti_s`` later, the target being home meanwhile.

"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from common.ball_game import (
    TASK_LEVELS,
    TaskGeometry,
    Vec3,
    ball_speed,
    clip_task_level,
    lateral_half_range,
)

__all__ = ["BallTask", "EventKind", "Phase", "TaskEvent", "TrialPlan"]

EventKind = Literal["spawn", "centre", "catch", "miss", "grasp", "release", "place"]
Phase = Literal["wait", "rolling", "caught", "carrying"]

@dataclass(frozen=True, slots=True)
class TrialPlan:
    """One trial: the ball rolls from ``(x, y_far)`` at ``speed`` from ``t_spawn``."""

    index: int
    t_spawn: float
    x: float
    speed: float
    basket: Vec3
    level: float

    def ball_y(self, t: float, geometry: TaskGeometry) -> float:
        return geometry.y_far - self.speed * max(t - self.t_spawn, 0.0)

    def time_at(self, y: float, geometry: TaskGeometry) -> float:
        """When the rolling ball's centre reaches the line ``y``."""
        return self.t_spawn + (geometry.y_far - y) / self.speed

    def catch_point(self, geometry: TaskGeometry) -> Vec3:
        return (self.x, geometry.y_catch, geometry.ball_radius)


@dataclass(frozen=True, slots=True)
class TaskEvent:
    """Something that happened, at ``t`` (s since the task's start)."""

    kind: EventKind
    t: float
    trial: int
    position: Vec3  # the ball's (spawn, centre, miss) or the hand's position
    success: bool | None = None  # place only
    error_m: float | None = None  # place only: distance from the basket centre
    detail: str = ""  # why a miss or a failed place happened


class BallTask:
    """The scripted trial sequence; :meth:`step` it with the hand's state.

    Parameters
    ----------
    geometry : TaskGeometry
    level : float
        Difficulty, 1..10 (clipped); see :func:`ball_speed`, :func:`lateral_half_range`.
    seed : int
        Seeds the lateral spawn positions and the basket choices.
    """

    def __init__(
        self, geometry: TaskGeometry | None = None, *, level: float = 5.0, seed: int = 0
    ) -> None:
        self.geometry = geometry if geometry is not None else TaskGeometry()
        self._geometry0 = self.geometry
        self._level = clip_task_level(level)
        self.reset(seed=seed)

    # -- control --------------------------------------------------------------

    def reset(self, seed: int | None = None) -> None:
        """Back to before the first trial (``seed``: a new seed, else the same again)."""
        if seed is not None:
            self._seed = int(seed)
        self._rng = np.random.default_rng(self._seed)
        self._phase: Phase = "wait"
        self._trial: TrialPlan | None = None
        self._n_trials = 0
        self._next_spawn = self.geometry.first_spawn_s
        self._t_phase = 0.0  # when the current phase began
        self._centre_done = False
        self._catch_pos: Vec3 | None = None
        self._game = False
        self._pending_throw: tuple[float, float, float, int | None] | None = None

    @property
    def follows_game(self) -> bool:
        """Balls come from a game's ``throw`` calls only (no scripted spawns)."""
        return self._game

    def throw(self, t: float, *, ball: int | None = None, x: float = math.nan,
              speed: float = math.nan) -> None:  # fmt: skip
        """A game threw a ball at ``t``: lateral ``x`` (m, clipped to the table; NaN: drawn
        as the task would) at ``speed`` (m/s; NaN: the level's). From the first call on
        the task stops spawning balls of its own. A trial still under way is dropped
        without events (the game moved on). ``ball`` numbers the trial (default: next).
        """
        self._game = True
        half = lateral_half_range(self._level)
        if self._phase != "wait":
            self._enter("wait", t)
        xx = float(self._rng.uniform(-half, half)) if not math.isfinite(x) else float(x)
        sp = ball_speed(self._level) if not (math.isfinite(speed) and speed > 0) else speed
        limit = lateral_half_range(TASK_LEVELS[1])  # the widest the task itself ever throws
        self._pending_throw = (t, max(-limit, min(limit, xx)), float(sp), ball)

    def abort(self, t: float) -> None:
        """Drop the current trial without events; the next spawn is ``iti_s`` after ``t``
        (after the task was paused, e.g. while a game drove the robot)."""
        self._enter("wait", t)
        self._next_spawn = t + self.geometry.iti_s

    @property
    def level(self) -> float:
        return self._level

    def set_grasp_threshold(self, threshold_n: float | None) -> None:
        """The grasp force that takes hold of the ball (None: the geometry's default).

        0 is the *sticky* ball: it is held as soon as the gripper closes at all (a
        quarter of the default release level, above the sensor noise) and until the
        hand opens at the basket. Otherwise the release level is half the grasp level
        (hysteresis against grip noise).
        """
        g0 = self._geometry0
        if threshold_n is None:
            self.geometry = g0
            return
        t = float(threshold_n)
        if not (math.isfinite(t) and t >= 0):
            raise ValueError(f"grasp threshold must be a number >= 0 N, got {threshold_n!r}")
        if t == 0:
            grasp, release = 0.25 * g0.release_threshold_n, 0.125 * g0.release_threshold_n
        else:
            grasp, release = t, 0.5 * t
        self.geometry = dataclasses.replace(
            g0, grasp_threshold_n=grasp, release_threshold_n=release
        )

    def set_level(self, level: float) -> None:
        """The difficulty of the trials spawned from now on."""
        self._level = clip_task_level(level)

    # -- state ----------------------------------------------------------------

    @property
    def phase(self) -> Phase:
        return self._phase

    @property
    def trial(self) -> TrialPlan | None:
        """The current (or last) trial."""
        return self._trial

    @property
    def n_trials(self) -> int:
        return self._n_trials

    @property
    def target(self) -> Vec3:
        """Where the hand should go: the catch point while the ball rolls or waits to be
        grasped, the basket while carrying, home otherwise."""
        g = self.geometry
        tr = self._trial
        if tr is None or self._phase == "wait":
            return g.home
        if self._phase == "carrying":
            return tr.basket
        return tr.catch_point(g)

    @property
    def reference_line(self) -> tuple[Vec3, Vec3] | None:
        """The transport's straight reference, catch point → basket (None unless carrying)."""
        if self._phase != "carrying" or self._trial is None:
            return None
        return self._trial.catch_point(self.geometry), self._trial.basket

    def ball_position(self, t: float, hand_pos: Sequence[float] | None = None) -> Vec3 | None:
        """Where the ball is: rolling on the table, in the hand once caught, None between
        trials."""
        tr = self._trial
        if tr is None or self._phase == "wait":
            return None
        if self._phase == "rolling":
            return (tr.x, tr.ball_y(t, self.geometry), self.geometry.ball_radius)
        if hand_pos is None:
            return self._catch_pos
        return (float(hand_pos[0]), float(hand_pos[1]), float(hand_pos[2]))

    # -- stepping -------------------------------------------------------------

    def step(self, t: float, hand_pos: Sequence[float], grasp_force: float) -> list[TaskEvent]:
        """Advance to time ``t`` (s, non-decreasing) given the hand; the events that happened.

        Cheap enough for every 1 kHz tick: scalar math, an empty list most of the time.
        """
        g = self.geometry
        hx, hy, hz = float(hand_pos[0]), float(hand_pos[1]), float(hand_pos[2])
        hand: Vec3 = (hx, hy, hz)
        events: list[TaskEvent] = []
        phase = self._phase
        if phase == "wait":
            throw = self._pending_throw
            if throw is not None:
                self._pending_throw = None
                self._spawn(throw[0], events, x=throw[1], speed=throw[2], index=throw[3])
            elif not self._game and t >= self._next_spawn:
                self._spawn(self._next_spawn, events)
            return events
        tr = self._trial
        assert tr is not None
        if phase == "rolling":
            if not self._centre_done and t >= tr.time_at(g.y_centre, g):
                self._centre_done = True
                events.append(
                    TaskEvent("centre", tr.time_at(g.y_centre, g), tr.index,
                              (tr.x, g.y_centre, g.ball_radius))
                )  # fmt: skip
            by = tr.ball_y(t, g)
            d2 = (hx - tr.x) ** 2 + (hy - by) ** 2 + (hz - g.ball_radius) ** 2
            if d2 <= g.catch_radius**2:
                self._enter("caught", t)
                self._catch_pos = hand
                events.append(TaskEvent("catch", t, tr.index, hand))
            elif by < g.y_catch - g.catch_radius:
                y_miss = g.y_catch - g.catch_radius
                events.append(
                    TaskEvent("miss", tr.time_at(y_miss, g), tr.index,
                              (tr.x, y_miss, g.ball_radius), detail="not caught")
                )  # fmt: skip
                self._end_trial(t)
        elif phase == "caught":
            if grasp_force >= g.grasp_threshold_n:
                self._enter("carrying", t)
                events.append(TaskEvent("grasp", t, tr.index, hand))
            elif t - self._t_phase > g.grasp_timeout_s:
                events.append(TaskEvent("miss", t, tr.index, hand, detail="not grasped"))
                self._end_trial(t)
        elif phase == "carrying":
            timeout = t - self._t_phase > g.carry_timeout_s
            if grasp_force < g.release_threshold_n or timeout:
                bx, by_, bz = tr.basket
                err = math.sqrt((hx - bx) ** 2 + (hy - by_) ** 2 + (hz - bz) ** 2)
                ok = err <= g.basket_radius and not timeout
                why = "carry timeout" if timeout else ("" if ok else "outside the basket")
                events.append(TaskEvent("release", t, tr.index, hand))
                events.append(TaskEvent("place", t, tr.index, hand, ok, err, why))
                self._end_trial(t)
        return events

    def _spawn(
        self,
        t: float,
        events: list[TaskEvent],
        *,
        x: float | None = None,
        speed: float | None = None,
        index: int | None = None,
    ) -> None:
        g = self.geometry
        half = lateral_half_range(self._level)
        if x is None:
            x = float(self._rng.uniform(-half, half))
        basket = g.baskets[int(self._rng.integers(len(g.baskets)))]
        sp = ball_speed(self._level) if speed is None else speed
        i = self._n_trials if index is None else int(index)
        self._trial = TrialPlan(i, t, x, sp, basket, self._level)
        self._n_trials += 1
        self._centre_done = False
        self._catch_pos = None
        self._enter("rolling", t)
        events.append(TaskEvent("spawn", t, self._trial.index, (x, g.y_far, g.ball_radius)))

    def _end_trial(self, t: float) -> None:
        self._enter("wait", t)
        self._next_spawn = t + self.geometry.iti_s

    def _enter(self, phase: Phase, t: float) -> None:
        self._phase = phase
        self._t_phase = t
