"""The station's clock: real time, or ``scale`` times faster for an all-simulated station.

Every shell reads time here instead of :mod:`time`, so that a station whose devices,
game and player are all simulated can run several times faster than real time (the
end-to-end tests, dry runs of a protocol) with every duration in its settings meaning
*station* seconds: a 120 s period lasts 30 wall seconds at ``scale = 4``, the
amplifier produces 4 s of samples per wall second, the robot ticks 4000 times a wall
second at 1 kHz, deadlines and waits shrink alike.

Two readings:

- :meth:`StationClock.time_ns` is the station's wall clock in ns since the Unix epoch
  (message ``t_ns``, device sample times). It equals ``time.time_ns()`` at
  ``epoch_ns`` and runs ``scale`` times faster from there; every process of a station
  is given the same ``epoch_ns`` (``mimics up`` sets it), so their clocks agree.
- :meth:`StationClock.monotonic` is a monotonic clock in station seconds, for
  durations inside one process.

:meth:`StationClock.real_s` turns a station duration into the wall seconds to sleep.
With ``scale = 1`` (the default, and the only choice with a real device or a real
game) both readings are :func:`time.time_ns` and :func:`time.monotonic` exactly.

Pure: the standard library only.
"""

from __future__ import annotations

import math
import time

__all__ = ["REAL", "StationClock"]


class StationClock:
    """The clock of one station (see the module docstring).

    Parameters
    ----------
    scale : float
        Station seconds per wall second (> 0); 1 is real time.
    epoch_ns : int, optional
        The wall time (ns since the Unix epoch) at which the station's clock equals the
        wall clock. Required when ``scale != 1`` so that every process agrees.
    """

    __slots__ = ("_mono0", "epoch_ns", "scale")

    def __init__(self, scale: float = 1.0, epoch_ns: int | None = None) -> None:
        if isinstance(scale, bool) or not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be a positive number, got {scale!r}")
        if scale != 1.0 and not epoch_ns:
            raise ValueError("a scaled clock needs the station's epoch_ns (mimics up sets it)")
        self.scale = float(scale)
        self.epoch_ns = int(epoch_ns) if epoch_ns else 0
        self._mono0 = time.monotonic()

    @property
    def real(self) -> bool:
        """True when the station runs in real time."""
        return self.scale == 1.0

    def time_ns(self) -> int:
        """Now on the station's wall clock, ns since the Unix epoch."""
        now = time.time_ns()
        if self.scale == 1.0:
            return now
        return self.epoch_ns + round((now - self.epoch_ns) * self.scale)

    def monotonic(self) -> float:
        """A monotonic reading in station seconds (only differences mean anything)."""
        now = time.monotonic()
        if self.scale == 1.0:
            return now
        return self._mono0 + (now - self._mono0) * self.scale

    def monotonic_ns(self) -> int:
        """:meth:`monotonic` in ns."""
        if self.scale == 1.0:
            return time.monotonic_ns()
        return round(self.monotonic() * 1e9)

    def real_s(self, station_s: float) -> float:
        """The wall seconds that ``station_s`` station seconds take."""
        return station_s / self.scale

    def __repr__(self) -> str:
        return f"StationClock(scale={self.scale:g}, epoch_ns={self.epoch_ns})"


#: the real-time clock (what every shell uses unless the station is scaled)
REAL = StationClock()
