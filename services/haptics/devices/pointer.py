"""The pointer as a haptics device: a person's mouse (or touch) in the browser game.

Input only. The browser streams the pointer to the scenario bridge, which resamples it
onto a uniform grid on the station clock and publishes ``raw/pointer`` (channels ``x``,
``y`` in the table frame, m, and ``gap``: 1.0 where the nearest browser frame was more
than 2.5 nominal periods away). The haptics shell hands those chunks to
:meth:`PointerRobot.feed` (in the control-loop thread) and the loop ticks the device like
any robot: ``tick(k)`` returns the ten channels of :mod:`services.haptics.channels`.

Rate and timing
---------------
The device ticks at ``rate``, by default the bridge's grid rate (60 Hz): one row per
pointer sample, nothing upsampled, because everything downstream (the controller, the
trial parameters, the variables) is defined in seconds and needs no more than the grid
holds. Row ``k`` is the pointer at ``start_ns - delay_s + k / rate`` (station clock): the
chunks arrive late (the browser batches ~50 ms, then the bridge and the bus), so a row
is taken ``delay_s`` behind the tick, where the samples have arrived. The tick and the
grid are not in phase, so a row interpolates the two grid samples around its time
linearly; at ``rate`` equal to the grid's each row is within half a period of a sample.
A row whose time is past the newest sample is **missing**: NaN, never extrapolated or
held; a stopped stream (the tab closed) gives NaN rows only.

Velocity is the central difference of the grid positions, ``(p[i+1] - p[i-1]) / 2Δ``,
interpolated like the positions: the derivative of a quadratic through three samples,
second order, without the step changes of the segment slopes. It needs both neighbours:
next to a gap or the newest sample it is NaN, not a one-sided guess.

Gaps: a grid sample flagged ``gap`` (or with a non-finite ``x``/``y``) is no sample; a
row that would use it (its position's bracket, or its velocity's neighbours) is NaN.
The haptics cores then flag or repair it by their own rules (``variables.py``: NaN runs
up to 50 ms and 5 % of a window are interpolated, more flags ``nan``; trial parameters
over NaN rows are ``non_finite_data``). :attr:`PointerRobot.counts` says how many rows
were valid, in a gap or missing.

What a planar pointer cannot measure
------------------------------------
``z = vz = 0``: a mouse moves in the table's plane (the task's targets are projected
onto it, :meth:`PointerRobot.context`). ``fx fy fz`` and ``grasp`` are NaN: a mouse
exerts no force and has no gripper. So the force-based haptic variables
(``force_mean_n``, ``work_total_j``, ``force_mean_freq_hz``) and the trial parameters
that use force or grip (``reach_force_n``, ``work_*``, ``grasp_*``, ``corr_*``) are
undefined, flagged ``not_measured`` (:data:`UNMEASURED_VARIABLES`,
:data:`UNMEASURED_PARAMETERS`), never zeros. ``command(force)`` is checked and kept in
:attr:`PointerRobot.last_command` (the force the assistance *would* apply, for the game
to draw); nothing is applied.

The game's trial
----------------
The robot plays its own task; the pointer plays the game's. :meth:`PointerRobot.game_event`
takes ``game/events`` (Spawn, Catch, Place, Miss) at their station times and plays them
back in row time, so the task events reach the trial assembler in step with the rows:
``spawn``; ``centre`` at the ball's analytic crossing of the table centre (from the
Spawn's ``speed``); ``catch`` and at once ``grasp`` (the game's catch is the hold: a
mouse has no grip to close); ``release`` and ``place`` at the Place; ``miss``. The
transport's reference line is the pointer at the catch → the basket nearest the pointer
at the place (the game does not say which basket it showed), both in the plane.

:func:`movement_parameters` adds what a pointer does measure per trial: duration, path
length and peak speed of the reach (spawn → catch) and of the transport (catch → place).
"""

from __future__ import annotations

import bisect
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np

from common.ball_game import TaskGeometry, Vec3
from common.devices.base import ClockedDevice, DeviceInfo
from services.haptics.channels import CHANNELS, N_CHANNELS, UNITS
from services.haptics.controller import TaskContext
from services.haptics.task import TaskEvent

__all__ = [
    "MOVEMENT_NAMES",
    "UNMEASURED_PARAMETERS",
    "UNMEASURED_VARIABLES",
    "PointerRobot",
    "movement_parameters",
]

#: haptic variables (``features/haptic``) a pointer cannot give: they need a force sensor
UNMEASURED_VARIABLES: Final[tuple[str, ...]] = (
    "force_mean_n",
    "work_total_j",
    "force_mean_freq_hz",
)
#: trial parameters a pointer cannot give: they need the hand's force or a gripper
UNMEASURED_PARAMETERS: Final[tuple[str, ...]] = (
    "reach_force_n",
    "work_toward_j",
    "work_away_j",
    "grasp_rise_s",
    "grasp_fall_s",
    "corr_grasping",
    "corr_transport",
    "corr_release",
)
#: the pointer's own per-trial kinematics (:func:`movement_parameters`), in this order
MOVEMENT_NAMES: Final[tuple[str, ...]] = (
    "reach_duration_s",
    "reach_path_m",
    "reach_peak_speed_ms",
    "transport_duration_s",
    "transport_path_m",
    "transport_peak_speed_ms",
)

_NAN = math.nan


@dataclass(slots=True)
class _Ball:
    """The game's ball being played, in row time (s)."""

    index: int
    t_spawn: float
    x: float
    speed: float
    t_catch: float = _NAN
    catch_point: Vec3 | None = None
    basket: Vec3 | None = None


class PointerRobot(ClockedDevice):
    """The browser's pointer as a 10-channel, input-only haptic device (module doc).

    Parameters
    ----------
    rate : float
        Rows per second (the tick rate), Hz.
    delay_s : float
        How far behind the tick a row is taken (the samples' transport delay), s.
    stale_s : float
        No chunk for this long (station time) makes the device :attr:`stale`.
    geometry : TaskGeometry, optional
    name : str
    clock : callable, optional
        Now in ns for ``start()`` without a time; default wall clock.
    """

    def __init__(
        self,
        rate: float = 60.0,
        *,
        delay_s: float = 0.15,
        stale_s: float = 1.0,
        geometry: TaskGeometry | None = None,
        name: str = "pointer",
        clock: Callable[[], int] | None = None,
    ) -> None:
        for label, v in (("delay_s", delay_s), ("stale_s", stale_s)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{label} must be a number >= 0, got {v!r}")
        self._info = DeviceInfo(
            name=name, channels=CHANNELS, units=UNITS, rate=rate,
            source="pointer", kind="haptic",  # type: ignore[arg-type]
        )  # fmt: skip
        self.geometry = geometry if geometry is not None else TaskGeometry()
        self.delay_ns = round(delay_s * 1e9)
        self.stale_s = float(stale_s)
        self._clock = clock if clock is not None else time.time_ns
        self._start_ns: int | None = None
        self._reset()

    def _reset(self) -> None:
        # grid samples, oldest first: station time (ns), x, y, valid
        self._t: list[int] = []
        self._x: list[float] = []
        self._y: list[float] = []
        self._ok: list[bool] = []
        self._period_ns = 0.0  # the input grid's period (from its chunks)
        self._next_first = -1  # first_sample expected next (overlaps are dropped)
        self._k = 0
        self._last_fed_s = -math.inf  # row time (s) of the tick when the last chunk came
        self._row = np.full(N_CHANNELS, _NAN)
        self._pending: list[tuple[float, int, str, tuple[float, ...], bool]] = []
        self._seq = 0
        self._ball: _Ball | None = None
        self._phase = "wait"
        self._centre_sent = False
        self._events: list[TaskEvent] = []
        self._lines: dict[int, tuple[Vec3, Vec3]] = {}
        self.last_command: np.ndarray = np.zeros(3)
        self.counts: dict[str, int] = {
            "rows_valid": 0, "rows_gap": 0, "rows_missing": 0,
            "chunks": 0, "samples": 0, "samples_gap": 0, "rejected": 0,
        }  # fmt: skip

    # -- protocol ---------------------------------------------------------------

    def _on_start(self) -> None:
        self._reset()

    def command(self, force: np.ndarray | Sequence[float]) -> None:
        """Kept, not applied (a mouse feels no force); ValueError unless 3 finite numbers."""
        a = np.asarray(force, dtype=np.float64)
        if a.shape != (3,) or not np.isfinite(a).all():
            raise ValueError(f"force must be 3 finite numbers (N), got {force!r}")
        self.last_command = a

    # -- time ---------------------------------------------------------------------

    def row_time_ns(self, k: int) -> int:
        """Station time of row ``k``."""
        if self._start_ns is None:
            raise RuntimeError(f"device {self._info.name!r} is not running: call start()")
        return self._start_ns - self.delay_ns + round(k * 1e9 / self._info.rate)

    def stream_s(self, t_ns: int) -> float:
        """A station time as row time (s since row 0)."""
        if self._start_ns is None:
            raise RuntimeError(f"device {self._info.name!r} is not running: call start()")
        return (t_ns - (self._start_ns - self.delay_ns)) / 1e9

    @property
    def t(self) -> float:
        """Row time of the last tick, s."""
        return self._k / self._info.rate

    @property
    def stale(self) -> bool:
        """No chunk has come for ``stale_s`` (or none ever)."""
        return self.t - self._last_fed_s > self.stale_s

    # -- input ----------------------------------------------------------------------

    def feed(
        self, t0_ns: int, rate: float, first_sample: int, data: np.ndarray, channels: Sequence[str]
    ) -> int:
        """Take one ``raw/pointer`` chunk; returns the samples kept.

        ValueError (nothing kept) for a chunk that is not ``x``, ``y`` (and optionally
        ``gap``) columns at a positive rate. Samples the device already has (by
        ``first_sample``) or older than its newest are dropped: the grid only goes forward.
        """
        try:
            ix, iy = channels.index("x"), channels.index("y")
        except ValueError:
            self.counts["rejected"] += 1
            raise ValueError(
                f"a pointer chunk needs channels x and y, got {list(channels)}"
            ) from None
        ig = channels.index("gap") if "gap" in channels else -1
        d = np.asarray(data, dtype=np.float64)
        if d.ndim != 2 or d.shape[1] != len(channels) or not (math.isfinite(rate) and rate > 0):
            self.counts["rejected"] += 1
            raise ValueError(f"a pointer chunk must be (n, {len(channels)}) at a rate > 0")
        if self._start_ns is None:
            raise RuntimeError(f"device {self._info.name!r} is not running: call start()")
        self._last_fed_s = self.t
        self.counts["chunks"] += 1
        period = 1e9 / rate
        skip = max(0, self._next_first - int(first_sample)) if self._next_first >= 0 else 0
        kept = 0
        for i in range(skip, d.shape[0]):
            t = int(t0_ns) + round(i * period)
            if self._t and t <= self._t[-1]:
                continue
            x, y = float(d[i, ix]), float(d[i, iy])
            ok = math.isfinite(x) and math.isfinite(y) and not (ig >= 0 and d[i, ig] != 0.0)
            self._t.append(t)
            self._x.append(x if ok else _NAN)
            self._y.append(y if ok else _NAN)
            self._ok.append(ok)
            kept += 1
            self.counts["samples_gap"] += not ok
        self.counts["samples"] += kept
        self._period_ns = period
        self._next_first = max(self._next_first, int(first_sample) + d.shape[0])
        return kept

    def game_event(self, kind: str, t_ns: int, *, ball: int = -1, x: float = _NAN,
                   speed: float = _NAN, success: bool = False) -> None:  # fmt: skip
        """A game event (``spawn``, ``catch``, ``place``, ``miss``) at station time ``t_ns``;
        it takes effect when the rows reach it (ValueError for another kind)."""
        if kind not in ("spawn", "catch", "place", "miss"):
            raise ValueError(f"unknown game event {kind!r}")
        t = self.stream_s(int(t_ns))
        # stable in time, then in arrival: a catch stamped with its spawn's time stays after it
        self._seq += 1
        bisect.insort(self._pending, (t, self._seq, kind, (float(ball), x, speed), bool(success)))

    # -- the tick ---------------------------------------------------------------------

    def tick(self, k: int) -> np.ndarray:
        """Row ``k`` (float64 ``(N_CHANNELS,)``): NaN where the pointer has no value."""
        if self._start_ns is None:
            raise RuntimeError(f"device {self._info.name!r} is not running: call start()")
        k = int(k)
        if k < self._k:
            raise ValueError(f"tick {k} is before the last tick {self._k}: ticks go forward")
        self._k = k
        row = self._row
        row[:] = _NAN
        state = self._interpolate(self.row_time_ns(k))
        if state == "ok":
            self.counts["rows_valid"] += 1
        else:
            self.counts["rows_gap" if state == "gap" else "rows_missing"] += 1
        self._play(self.t)
        self._trim(self.row_time_ns(k))
        return row.copy()

    def _interpolate(self, t: int) -> str:
        ts = self._t
        j = bisect.bisect_right(ts, t)  # ts[j-1] <= t < ts[j]
        if j == 0 or not ts:
            return "missing"
        if j == len(ts):
            if ts[-1] != t:
                return "missing"  # newer than the newest sample: not extrapolated
            j -= 1
        i0 = j - 1 if ts[j] > t else j
        i1 = min(i0 + 1, len(ts) - 1)
        ok = self._ok
        if not (ok[i0] and ok[i1]) or ts[i1] - ts[i0] > 1.5 * self._period_ns:
            return "gap"
        w = (t - ts[i0]) / (ts[i1] - ts[i0]) if i1 != i0 else 0.0
        row = self._row
        row[0] = self._x[i0] + w * (self._x[i1] - self._x[i0])
        row[1] = self._y[i0] + w * (self._y[i1] - self._y[i0])
        row[2] = 0.0
        v0, v1 = self._velocity(i0), self._velocity(i1)
        if v0 is not None and v1 is not None:
            row[3] = v0[0] + w * (v1[0] - v0[0])
            row[4] = v0[1] + w * (v1[1] - v0[1])
            row[5] = 0.0
        return "ok"

    def _velocity(self, i: int) -> tuple[float, float] | None:
        ts, ok = self._t, self._ok
        if i < 1 or i + 1 >= len(ts) or not (ok[i - 1] and ok[i + 1]):
            return None
        dt = (ts[i + 1] - ts[i - 1]) / 1e9
        if dt > 3.0 * self._period_ns / 1e9:
            return None  # the neighbours are not the grid's: a hole between chunks
        return ((self._x[i + 1] - self._x[i - 1]) / dt, (self._y[i + 1] - self._y[i - 1]) / dt)

    def _trim(self, t: int) -> None:
        # keep a second behind the current row: enough for the brackets, bounded memory
        n = bisect.bisect_left(self._t, t - 1_000_000_000) - 2
        if n > 0:
            del self._t[:n], self._x[:n], self._y[:n], self._ok[:n]

    # -- the game's trial, in row time ------------------------------------------------

    def _play(self, now: float) -> None:
        pending = self._pending
        while pending and pending[0][0] <= now:
            t, _, kind, (ball_f, x, speed), success = pending.pop(0)
            self._emit_centre(t)  # a centre crossed before this event comes first
            self._apply(kind, t, int(ball_f), x, speed, success)
        self._emit_centre(now)

    def _emit_centre(self, now: float) -> None:
        b, g = self._ball, self.geometry
        if b is None or self._phase != "rolling" or self._centre_sent:
            return
        if not (math.isfinite(b.speed) and b.speed > 0):
            return
        t_centre = b.t_spawn + (g.y_far - g.y_centre) / b.speed
        if now >= t_centre:
            self._centre_sent = True
            self._events.append(TaskEvent("centre", t_centre, b.index, (b.x, g.y_centre, 0.0)))

    def _here(self) -> Vec3:
        return (float(self._row[0]), float(self._row[1]), 0.0)

    def _apply(self, kind: str, t: float, ball: int, x: float, speed: float, ok: bool) -> None:
        g, ev = self.geometry, self._events
        b = self._ball
        if kind == "spawn":
            self._ball = _Ball(ball, t, x, speed)
            self._phase, self._centre_sent = "rolling", False
            ev.append(TaskEvent("spawn", t, ball, (x, g.y_far, 0.0)))
            return
        if b is None or b.index != ball:
            return  # a ball whose spawn was not seen
        here = self._here()
        if kind == "catch" and self._phase == "rolling":
            self._phase, b.t_catch = "carrying", t
            b.catch_point = here if math.isfinite(here[0]) else (b.x, g.y_catch, 0.0)
            b.basket = self._nearest_basket(b.catch_point)
            ev.append(TaskEvent("catch", t, ball, b.catch_point))
            ev.append(TaskEvent("grasp", t, ball, b.catch_point))
        elif kind == "place" and self._phase == "carrying":
            at = here if math.isfinite(here[0]) else (b.basket or g.baskets[0])
            basket = self._nearest_basket(at)
            assert b.catch_point is not None
            self._lines[ball] = (b.catch_point, basket)
            err = math.dist(at[:2], basket[:2])
            ev.append(TaskEvent("release", t, ball, at))
            ev.append(TaskEvent("place", t, ball, at, ok, err))
            self._ball, self._phase = None, "wait"
        elif kind == "miss":
            ev.append(TaskEvent("miss", t, ball, here, detail="not caught"))
            self._ball, self._phase = None, "wait"

    def _nearest_basket(self, p: Vec3) -> Vec3:
        bx, by, _ = min(self.geometry.baskets, key=lambda q: math.dist(q[:2], p[:2]))
        return (bx, by, 0.0)

    def drain_events(self) -> list[TaskEvent]:
        """The game's task events played back since the last call, oldest first."""
        out, self._events = self._events, []
        return out

    def trial_line(self, trial: int) -> tuple[Vec3, Vec3] | None:
        """The transport's reference line of a placed ball: pointer at the catch → basket."""
        return self._lines.pop(trial, None)

    def context(self) -> TaskContext:
        """The game's task as the controller sees it, in the table's plane (z = 0)."""
        b, g = self._ball, self.geometry
        if b is None:
            hx, hy, _ = g.home
            return TaskContext(target=(hx, hy, 0.0), phase="wait")
        if self._phase == "rolling":
            y = g.y_far - (b.speed if math.isfinite(b.speed) else 0.0) * max(
                0.0, self.t - b.t_spawn
            )
            x = b.x if math.isfinite(b.x) else 0.0
            return TaskContext(target=(x, g.y_catch, 0.0), ball=(x, y, 0.0), phase="rolling")
        assert b.catch_point is not None and b.basket is not None
        return TaskContext(
            target=b.basket,
            phase="carrying",
            line=(b.catch_point, b.basket),
            candidates=tuple((bx, by, 0.0) for bx, by, _ in g.baskets),
        )


def pointer_context(device: object) -> TaskContext:
    """:meth:`PointerRobot.context` as the control loop's ``context`` callable."""
    assert isinstance(device, PointerRobot)
    return device.context()


def movement_parameters(
    t: np.ndarray, data: np.ndarray, t_spawn: float, t_catch: float, t_place: float
) -> tuple[tuple[float, ...], tuple[tuple[str, ...], ...]]:
    """Duration (s), planar path length (m) and peak speed (m/s) of the reach
    (``t_spawn → t_catch``) and the transport (``t_catch → t_place``), in
    :data:`MOVEMENT_NAMES` order, with the flags of an invalid value (then NaN).

    ``t`` are the rows' times (s), ``data`` the ``(n, 10)`` rows. The path is the sum of
    the distances between consecutive rows in the window, the peak the largest speed of
    the velocity channels: a window holding a NaN row (a gap, a stopped stream) is
    flagged ``gap``, not bridged; a missing phase time is ``missing_phase`` (duration
    too); fewer than 3 rows ``too_few_samples``.
    """
    tt = np.asarray(t, dtype=np.float64)
    d = np.asarray(data, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != N_CHANNELS or tt.shape != (d.shape[0],):
        raise ValueError(f"data must be (n, {N_CHANNELS}) with one time per row")
    values: list[float] = []
    flags: list[tuple[str, ...]] = []
    for a, b in ((t_spawn, t_catch), (t_catch, t_place)):
        if not (math.isfinite(a) and math.isfinite(b) and b > a):
            values += [_NAN] * 3
            flags += [("missing_phase",)] * 3
            continue
        values.append(b - a)
        flags.append(())
        sel = (tt >= a) & (tt <= b)
        w = d[sel]
        if len(w) < 3:
            values += [_NAN] * 2
            flags += [("too_few_samples",)] * 2
            continue
        pos, vel = w[:, 0:2], w[:, 3:5]
        if not np.isfinite(pos).all():
            values.append(_NAN)
            flags.append(("gap",))
        else:
            values.append(float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum()))
            flags.append(())
        if not np.isfinite(vel).all():
            values.append(_NAN)
            flags.append(("gap",))
        else:
            values.append(float(np.linalg.norm(vel, axis=1).max()))
            flags.append(())
    return tuple(values), tuple(flags)
