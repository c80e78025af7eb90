"""The browser's pointer as a device: ``pointer`` frames → a uniform ``raw/pointer`` stream.

A browser samples the pointer once per animation frame (~60 Hz, jittery, with frames
dropped when the page is busy) on its own clock (``performance.now()``), and sends the
samples in batches (~every 50 ms). The station's consumers (haptics' trial parameters
and haptic variables) want a uniform stream on the station clock, like a robot's.
:class:`PointerResampler` makes one:

- **The clock mapping** is made once, at the first accepted sample of a connection:
  station time ``T(t) = T0 + (t - t0) * scale`` where ``t0`` is the *last* sample of that
  first frame (the freshest: the page sends a batch right after its last frame) and
  ``T0`` the station time the frame arrived. ``scale`` is the station clock's rate
  (``[clock] scale``), so that the pointer moves on the station's time like everything
  else. The mapping is thus late by the first frame's one-way delay (on loopback well
  under a millisecond; over Wi-Fi a few ms), and is never re-made on the same
  connection, so batching jitter does not warp time. A new connection (a reload restarts
  ``performance.now()``) makes a new mapping: :meth:`PointerResampler.reconnect`.
- **The grid** is ``grid0 + n / rate`` (``grid0`` the mapped time of the first sample
  ever), kept across connections, so ``first_sample`` counts grid points and a hole
  (a dropped connection) shows as a jump of ``first_sample``.
- **Interpolation** is linear between the two browser samples around a grid point; a
  grid point is emitted only once a sample after it has arrived (never extrapolated), so
  the stream lags the pointer by the batching (~50 ms) and no more.
- **The gap channel** is 1.0 where the nearest browser sample is more than
  ``gap_periods`` (2.5) grid periods away (a frame the browser dropped), else 0.0.
- **Refused, and counted** (:attr:`PointerResampler.refused_`, by reason): non-finite
  samples (``non_finite``), a position off the table by more than :data:`MAX_ABS_M`
  (``out_of_range``), a ``t`` not after the previous sample's (``out_of_order``), a
  sample whose mapped time is ahead of the station's now by more than ``ahead_s``
  (``ahead``: a page cannot send the future) or behind it by more than ``behind_s``
  (``behind``). A frame with more than ``max_batch`` samples is refused whole
  (``batch``). A silence longer than ``max_hole_s`` between two samples starts a new
  segment: the grid skips the hole instead of interpolating over it, so a hostile ``t``
  far ahead cannot make the bridge fill millions of grid points.

Pure: no zenoh, no asyncio.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from common.checks import check_rate
from common.messages import NDArray, SampleChunk, StreamInfo

__all__ = [
    "CHANNELS",
    "MAX_ABS_M",
    "UNITS",
    "PointerChunk",
    "PointerResampler",
    "pointer_stream_info",
    "to_chunk_message",
]

CHANNELS = ("x", "y", "gap")
UNITS = ("m", "m", "1")
DEVICE = "pointer"
#: a pointer farther than this from the table's origin is no table position
MAX_ABS_M = 5.0
#: a browser time beyond this (s; ~115 days of ``performance.now()``) is no frame time: refused
#: before the clock mapping, whose nanoseconds it would overflow
MAX_ABS_T_S = 1e7


@dataclass(frozen=True, slots=True)
class PointerChunk:
    """Grid samples ``first_sample ..``, the first at ``t0_ns``: ``data`` (n, 3) x, y, gap."""

    t0_ns: int
    first_sample: int
    data: np.ndarray = field(repr=False)


class PointerResampler:
    """Browser pointer samples → uniform chunks on the station clock (module docstring).

    Parameters
    ----------
    rate : float
        The grid's rate, Hz.
    scale : float
        The station clock's rate relative to the browser's (``[clock] scale``).
    max_batch : int
        Most samples one frame may carry.
    gap_periods : float
        A grid point farther than this many periods from every browser sample is a gap.
    max_hole_s, ahead_s, behind_s : float
        Station seconds; see the module docstring.
    """

    def __init__(
        self,
        rate: float = 60.0,
        *,
        scale: float = 1.0,
        max_batch: int = 64,
        gap_periods: float = 2.5,
        max_hole_s: float = 1.0,
        ahead_s: float = 1.0,
        behind_s: float = 10.0,
    ) -> None:
        self.rate = check_rate(rate)
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be a positive number, got {scale!r}")
        if max_batch < 1:
            raise ValueError(f"max_batch must be >= 1, got {max_batch}")
        self.scale = float(scale)
        self.max_batch = int(max_batch)
        self.period_ns = 1e9 / self.rate
        self.gap_ns = gap_periods * self.period_ns
        self.max_hole_ns = max_hole_s * 1e9
        self.ahead_ns = ahead_s * 1e9
        self.behind_ns = behind_s * 1e9
        self.refused_: Counter[str] = Counter()
        self.accepted_ = 0
        self.emitted_ = 0
        self.connections_ = 0
        self.grid0_ns: int | None = None  # the grid's origin, kept across connections
        self.offset: tuple[float, int] | None = None  # (t0 browser s, T0 station ns)
        self._next_n = 0  # the next grid point to emit
        self._prev: tuple[int, float, float] | None = None  # last sample: station ns, x, y
        self._segment_start_ns = 0  # before this, no grid point of the segment is due

    # -- the clock mapping ----------------------------------------------------------------

    def to_station_ns(self, t: float) -> int:
        """A browser time, s, on the station clock, ns (after the first frame only)."""
        if self.offset is None:
            raise ValueError("no clock mapping yet: no pointer frame on this connection")
        t0, s0 = self.offset
        return s0 + round((t - t0) * self.scale * 1e9)

    def to_browser_s(self, t_ns: int) -> float | None:
        """A station time, ns, on the browser's clock, s; None before the mapping."""
        if self.offset is None:
            return None
        t0, s0 = self.offset
        return t0 + (t_ns - s0) / (self.scale * 1e9)

    def reconnect(self) -> None:
        """A new connection: its browser clock is another; the grid goes on."""
        self.offset = None
        self._prev = None

    # -- samples in, chunks out -----------------------------------------------------------

    def feed(self, samples: Sequence[Sequence[float]], now_ns: int) -> list[PointerChunk]:
        """Take one frame's samples (``[t, x, y]``), arrived at station time ``now_ns``.

        Returns the grid points now complete, as at most one chunk per segment.
        """
        if len(samples) > self.max_batch:
            self.refused_["batch"] += len(samples)
            return []
        good: list[tuple[float, float, float]] = []
        for s in samples:
            if len(s) != 3:
                self.refused_["invalid"] += 1
                continue
            t, x, y = float(s[0]), float(s[1]), float(s[2])
            if not (math.isfinite(t) and math.isfinite(x) and math.isfinite(y)):
                self.refused_["non_finite"] += 1
            elif abs(x) > MAX_ABS_M or abs(y) > MAX_ABS_M or abs(t) > MAX_ABS_T_S:
                self.refused_["out_of_range"] += 1
            else:
                good.append((t, x, y))
        if not good:
            return []
        if self.offset is None:
            self.offset = (good[-1][0], int(now_ns))
            self.connections_ += 1
        out: list[PointerChunk] = []
        rows: list[tuple[int, float, float]] = []  # this call's grid points of one segment
        first_n = -1
        for t, x, y in good:
            ts_ns = self.to_station_ns(t)
            if ts_ns > now_ns + self.ahead_ns:
                self.refused_["ahead"] += 1
                continue
            if ts_ns < now_ns - self.behind_ns:
                self.refused_["behind"] += 1
                continue
            prev = self._prev
            if prev is not None and ts_ns <= prev[0]:
                self.refused_["out_of_order"] += 1
                continue
            self.accepted_ += 1
            if self.grid0_ns is None:
                self.grid0_ns = ts_ns
                self._next_n = 0
            if prev is None or ts_ns - prev[0] > self.max_hole_ns:
                # a new segment: the grid resumes at the first point at or after ts_ns
                if rows:
                    out.append(self._chunk(first_n, rows))
                    rows = []
                self._next_n = max(
                    self._next_n, math.ceil((ts_ns - self.grid0_ns) / self.period_ns)
                )
                self._prev = (ts_ns, x, y)
                self._segment_start_ns = ts_ns
                # a sample exactly on the grid is that grid point
                if self._grid_ns(self._next_n) == ts_ns:
                    if not rows:
                        first_n = self._next_n
                    rows.append((0, x, y))
                    self._next_n += 1
                continue
            tp_ns, x_prev, y_prev = prev
            while (g := self._grid_ns(self._next_n)) <= ts_ns:
                w = (g - tp_ns) / (ts_ns - tp_ns)
                nearest = min(g - tp_ns, ts_ns - g)
                gap = 1 if nearest > self.gap_ns else 0
                if not rows:
                    first_n = self._next_n
                rows.append((gap, x_prev + w * (x - x_prev), y_prev + w * (y - y_prev)))
                self._next_n += 1
            self._prev = (ts_ns, x, y)
        if rows:
            out.append(self._chunk(first_n, rows))
        return out

    def _grid_ns(self, n: int) -> int:
        assert self.grid0_ns is not None
        return self.grid0_ns + round(n * self.period_ns)

    def _chunk(self, first_n: int, rows: list[tuple[int, float, float]]) -> PointerChunk:
        data = np.empty((len(rows), 3), dtype=np.float32)
        for i, (gap, x, y) in enumerate(rows):
            data[i] = (x, y, gap)
        self.emitted_ += len(rows)
        return PointerChunk(t0_ns=self._grid_ns(first_n), first_sample=first_n, data=data)


def pointer_stream_info(rate: float, *, seq: int = 0, t_ns: int = 0) -> StreamInfo:
    """``info/pointer``: the browser's pointer, x, y in metres and the gap flag."""
    return StreamInfo(
        seq=seq,
        t_ns=t_ns,
        device=DEVICE,
        kind="pointer",
        source="browser",
        rate=float(rate),
        channels=list(CHANNELS),
        units=list(UNITS),
    )


def to_chunk_message(chunk: PointerChunk, rate: float) -> SampleChunk:
    """The ``raw/pointer`` message of a chunk."""
    return SampleChunk(
        seq=0,
        t_ns=0,
        device=DEVICE,
        t0_ns=chunk.t0_ns,
        rate=float(rate),
        first_sample=chunk.first_sample,
        data=NDArray.from_numpy(chunk.data),
    )
