"""From robot samples and task events to trials: the glue between the loop and the cores.

Pure (numpy only). :class:`TrialAssembler` keeps the last ``horizon_s`` of robot
rows, indexed by sample, and follows the task's events (``spawn``, ``centre``,
``catch``, ``grasp``, ``release``, ``place``, ``miss``) to cut one
:class:`~services.haptics.parameters.TrialRecord` per ball: from its spawn to its
place or miss (plus ``tail_s`` for the grasp force to fall), with the transport's
reference line as the task gave it while the ball was carried. Completed trials come
out of :meth:`TrialAssembler.completed` with their parameters; the counts of the
current period (balls, caught, placed) feed
:func:`~services.haptics.parameters.period_parameters`.

Times are in seconds of the robot stream (sample index / rate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from common.devices.history import History
from services.haptics.channels import N_CHANNELS
from services.haptics.parameters import TrialRecord, TrialResult, trial_parameters
from services.haptics.task import TaskEvent

__all__ = ["RowHistory", "Trial", "TrialAssembler"]


class RowHistory:
    """The last ``capacity`` robot rows, indexed absolutely (one History per channel)."""

    def __init__(self, capacity: int) -> None:
        self._cols = [History(capacity) for _ in range(N_CHANNELS)]

    @property
    def n(self) -> int:
        return self._cols[0].n

    def extend(self, rows: np.ndarray) -> None:
        if rows.ndim != 2 or rows.shape[1] != N_CHANNELS:
            raise ValueError(f"rows must have shape (n, {N_CHANNELS}), got {rows.shape}")
        for j, h in enumerate(self._cols):
            h.extend(np.asarray(rows[:, j], dtype=np.float64))

    def get(self, i0: int, i1: int) -> tuple[int, np.ndarray]:
        """Rows with indices in ``[i0, i1)`` still held, shape (n, N_CHANNELS)."""
        first, col0 = self._cols[0].get(i0, i1)
        out = np.empty((len(col0), N_CHANNELS))
        out[:, 0] = col0
        for j in range(1, N_CHANNELS):
            out[:, j] = self._cols[j].get(i0, i1)[1]
        return first, out


@dataclass(slots=True)
class Trial:
    """A ball being followed: phase times (s), geometry, outcome."""

    index: int
    period: int
    t_spawn: float
    t_centre: float = math.nan
    t_catch: float = math.nan
    t_grasp: float = math.nan
    t_release: float = math.nan
    t_place: float = math.nan
    t_end: float = math.nan
    caught: bool = False
    placed: bool = False
    ball_x: float = math.nan
    line: tuple[tuple[float, ...], tuple[float, ...]] | None = None
    result: TrialResult | None = field(default=None, repr=False)
    error: str = ""


class TrialAssembler:
    """Cuts trials out of the robot stream (see the module docstring).

    Parameters
    ----------
    rate : float
        Robot rate, Hz.
    horizon_s : float
        Rows kept; a trial longer than this loses its beginning (and is flagged by the
        parameter cores as missing phases).
    tail_s : float
        Kept after a place or miss so that the grasp-force fall is inside the record.
    """

    def __init__(self, rate: float, *, horizon_s: float = 60.0, tail_s: float = 0.3) -> None:
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"rate must be a positive number, got {rate!r}")
        self.rate = float(rate)
        self.tail_s = float(tail_s)
        self.rows = RowHistory(max(1, round(horizon_s * rate)))
        self.current: Trial | None = None
        self._closing: list[Trial] = []
        self._done: list[Trial] = []
        self.period = -1
        self.balls = self.caught = self.placed = 0

    def new_period(self, period: int) -> None:
        """Start counting a new period's balls."""
        self.period = int(period)
        self.balls = self.caught = self.placed = 0

    def feed(self, rows: np.ndarray, events: list[TaskEvent], line: object = None) -> None:
        """Append ``rows`` (the next samples) and apply the ``events`` that came with them.

        ``line`` is the task's transport reference line at the end of these rows (None
        unless the ball is carried).
        """
        self.rows.extend(rows)
        for ev in events:
            self._apply(ev)
        if line is not None and self.current is not None and self.current.line is None:
            self.current.line = line  # type: ignore[assignment]
        now = self.rows.n / self.rate
        still: list[Trial] = []
        for tr in self._closing:
            (self._finish(tr) if now >= tr.t_end + self.tail_s else still.append(tr))
        self._closing = still

    def completed(self) -> list[Trial]:
        """Trials finished since the last call, with ``result`` set (or ``error``)."""
        out, self._done = self._done, []
        return out

    def _apply(self, ev: TaskEvent) -> None:
        kind, t = ev.kind, float(ev.t)
        if kind == "spawn":
            if self.current is not None:  # no place or miss seen: close it where it is
                self._close(self.current, t)
            self.current = Trial(index=ev.trial, period=self.period, t_spawn=t)
            self.balls += 1
            return
        tr = self.current
        if tr is None or ev.trial != tr.index:
            return  # an event of a trial we did not see start
        if kind == "centre":
            tr.t_centre = t
        elif kind == "catch":
            tr.t_catch, tr.caught = t, True
            tr.ball_x = float(ev.position[0])
            # a ball counts in the period it was thrown in: one thrown before a period
            # began is no ball of this period, so neither is its catch or placement
            self.caught += int(tr.period == self.period)
        elif kind == "grasp":
            tr.t_grasp = t
        elif kind == "release":
            tr.t_release = t
        elif kind == "place":
            tr.t_place, tr.placed = t, bool(ev.success)
            self.placed += int(tr.placed and tr.caught and tr.period == self.period)
            self._close(tr, t)
        elif kind == "miss":
            self._close(tr, t)

    def _close(self, tr: Trial, t: float) -> None:
        tr.t_end = t
        self._closing.append(tr)
        if self.current is tr:
            self.current = None

    def _finish(self, tr: Trial) -> None:
        i0 = math.floor(tr.t_spawn * self.rate)
        i1 = math.ceil((tr.t_end + self.tail_s) * self.rate) + 1
        first, data = self.rows.get(i0, i1)
        try:
            if len(data) < 2:
                raise ValueError("no samples left for this trial")
            line = tr.line or ((math.nan,) * 3, (math.nan,) * 3)
            rec = TrialRecord(
                t=(first + np.arange(len(data))) / self.rate,
                data=data,
                t_spawn=tr.t_spawn,
                t_centre=tr.t_centre,
                t_catch=tr.t_catch,
                t_grasp=tr.t_grasp,
                t_release=tr.t_release,
                t_place=tr.t_place,
                caught=tr.caught,
                placed=tr.placed,
                ball_x=tr.ball_x,
                line_start=np.asarray(line[0], dtype=float),
                line_end=np.asarray(line[1], dtype=float),
                target=np.asarray(line[1], dtype=float),
            )
            tr.result = trial_parameters(rec)
        except ValueError as exc:  # a record the cores refuse: reported, not raised
            tr.error = str(exc)
        self._done.append(tr)
