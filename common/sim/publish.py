"""Drive a virtual subject from a wall clock and publish its latent state.

Pure (no asyncio, no zenoh): the shell calls :meth:`SubjectPublisher.tick` from
its own loop with the current time and hands ``put`` whatever publishes on
``sim/subject``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from common.messages import SubjectLatent
from common.sim.subject import VirtualSubject

__all__ = ["SubjectPublisher"]


class SubjectPublisher:
    """Keep a :class:`VirtualSubject` in step with a clock and publish it at a rate.

    The subject advances in whole steps of its ``dt`` on an integer-nanosecond
    clock of its own (``start + n * dt``), so however irregular the ticks, the
    simulated time never drifts from the clock. Publications fall on the grid
    ``start + k / rate_hz``; a tick that comes late publishes once and skips the
    slots it missed rather than sending a burst of stale states.

    Parameters
    ----------
    put : callable or None
        Called with each message to publish (the shell adapts it to the bus);
        None only returns the messages.
    subject : VirtualSubject
        The subject to drive.
    rate_hz : float
        Publication rate (> 0), default 10 Hz.
    start_ns : int, optional
        Clock origin (ns); default the time of the first :meth:`tick`.
    """

    def __init__(
        self,
        put: Callable[[SubjectLatent], object] | None,
        subject: VirtualSubject,
        *,
        rate_hz: float = 10.0,
        start_ns: int | None = None,
    ) -> None:
        if put is not None and not callable(put):
            raise ValueError("put must be callable or None")
        if not isinstance(subject, VirtualSubject):
            raise ValueError(f"subject must be a VirtualSubject, got {type(subject).__name__}")
        if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
        self.put = put
        self.subject = subject
        self.rate_hz = float(rate_hz)
        self.period_ns = max(1, round(1e9 / rate_hz))
        self.dt_ns = max(1, round(subject.dt * 1e9))
        self.start_ns: int | None = None if start_ns is None else _check_ns(start_ns)
        self.steps = 0
        self.seq = 0
        self._next_slot = 0

    @property
    def clock_ns(self) -> int | None:
        """The time the subject's state corresponds to (None before the first tick)."""
        return None if self.start_ns is None else self.start_ns + self.steps * self.dt_ns

    def tick(self, now_ns: int) -> SubjectLatent | None:
        """Advance the subject to ``now_ns``; publish and return the state if one is due.

        Parameters
        ----------
        now_ns : int
            The current time, ns (same clock as ``start_ns``). A time earlier than
            the subject's clock steps nothing.

        Returns
        -------
        SubjectLatent or None
            The published message (``seq`` counting from 0, ``t_ns`` the subject's
            clock), or None when no publication is due.
        """
        now_ns = _check_ns(now_ns)
        if self.start_ns is None:
            self.start_ns = now_ns
        start = self.start_ns
        due = (now_ns - start) // self.dt_ns - self.steps
        dt = self.dt_ns / 1e9
        for _ in range(max(0, due)):
            self.subject.advance(dt)
            self.steps += 1
        slot = (now_ns - start) // self.period_ns
        if now_ns < start or slot < self._next_slot:
            return None
        self._next_slot = slot + 1
        msg = self.subject.latent(seq=self.seq, t_ns=start + self.steps * self.dt_ns)
        self.seq += 1
        if self.put is not None:
            self.put(msg)
        return msg


def _check_ns(t: int) -> int:
    if isinstance(t, bool) or not isinstance(t, int | np.integer):
        raise ValueError(f"times must be integer nanoseconds, got {t!r}")
    return int(t)
