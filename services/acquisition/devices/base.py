"""The amplifier device protocol every acquisition device follows (DESIGN §7, §10).

Like mne-lsl's ``Player``: :meth:`~AmplifierDevice.start` returns the device,
:meth:`~AmplifierDevice.stop` ends it, the device is a context manager, and chunks
of consecutive samples come out. A device is *polled*: the (later, async) shell
calls ``read(now_ns)`` from its loop and publishes what comes back. Nothing here
imports zenoh or asyncio.

Timing against a target clock
-----------------------------
A device started at ``start_ns`` puts sample ``k`` at exactly
``start_ns + round(k * 1e9 / rate)`` ns. ``read(now_ns)`` returns every *whole*
chunk of ``chunk_n = max(1, round(chunk_s * rate))`` samples whose last sample is
due at or before ``now_ns``, in order. Sample times are computed from the sample
index, never accumulated, so the stream cannot drift, and it never skips: after a
long pause ``read`` catches up with several chunks at once. A finite source (a
file) ends with one shorter chunk.

========================  ======================================================
``info``                  :class:`DeviceInfo`: name, channels, units, rate, …
``start(start_ns=None)``  begin streaming (``None``: the clock's now); returns self
``stop()``                stop; ``read`` then raises; ``start`` again restarts
``read(now_ns=None)``     the chunks due by ``now_ns`` (``None``: the clock's now);
                          ``ClockedDevice.read`` also takes ``max_chunks``
``running``               between ``start`` and ``stop``
``with device: …``        ``start`` on entry (if not running), ``stop`` on exit
========================  ======================================================
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from types import TracebackType
from typing import Protocol, Self, runtime_checkable

import numpy as np

from common.devices.base import (
    DeviceChunk,
    DeviceInfo,
    DeviceLifecycle,
    chunk_samples,
    start_time_ns,
)

__all__ = ["AmplifierDevice", "ClockedDevice"]


@runtime_checkable
class AmplifierDevice(Protocol):
    """What every amplifier device offers (simulated, LSL inlet, file replay)."""

    @property
    def info(self) -> DeviceInfo: ...

    @property
    def running(self) -> bool: ...

    def start(self, start_ns: int | None = None) -> Self: ...

    def stop(self) -> None: ...

    def read(self, now_ns: int | None = None) -> list[DeviceChunk]: ...

    def __enter__(self) -> Self: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...



class ClockedDevice(DeviceLifecycle, ABC):
    """A device whose samples are produced on demand against the target clock.

    Subclasses set ``self._info`` and implement :meth:`_generate` (and
    :meth:`_reset` when they hold state); the timing, start/stop and context
    manager live here, so a simulated device goes through exactly the path a
    replayed one does.

    Parameters
    ----------
    chunk_s : float
        Chunk duration, s; chunks hold ``max(1, round(chunk_s * rate))`` samples.
    clock : callable, optional
        Returns now in ns; used when ``start``/``read`` get no time. Default
        :func:`time.time_ns`.
    """

    _info: DeviceInfo

    def __init__(self, *, chunk_s: float, clock: Callable[[], int] | None = None) -> None:
        self._chunk_s = float(chunk_s)
        self._clock = clock if clock is not None else time.time_ns
        self._start_ns: int | None = None
        self._next_sample = 0
        self._ended = False

    # -- protocol ---------------------------------------------------------------

    @property
    def info(self) -> DeviceInfo:
        return self._info

    @property
    def running(self) -> bool:
        return self._start_ns is not None

    @property
    def chunk_n(self) -> int:
        """Samples per chunk."""
        return chunk_samples(self._chunk_s, self._info.rate)

    @property
    def start_ns(self) -> int | None:
        """When sample 0 is (or was) due; None before the first start."""
        return self._start_ns

    @property
    def samples_read(self) -> int:
        """Samples delivered since start (the next chunk's ``first_sample``)."""
        return self._next_sample

    @property
    def ended(self) -> bool:
        """A finite source has delivered its last sample."""
        return self._ended

    def start(self, start_ns: int | None = None) -> Self:
        """Start streaming with sample 0 due at ``start_ns`` (default now); returns self."""
        if self.running:
            raise RuntimeError(f"device {self._info.name!r} is already running")
        t0 = start_time_ns(self._clock, start_ns)
        self._reset()
        self._next_sample = 0
        self._ended = False
        self._start_ns = t0
        return self

    def stop(self) -> None:
        """Stop streaming (idempotent)."""
        self._start_ns = None

    def sample_time_ns(self, k: int) -> int:
        """When sample ``k`` is due (the device must have been started)."""
        if self._start_ns is None:
            raise RuntimeError(f"device {self._info.name!r} is not running")
        return self._start_ns + round(k * 1e9 / self._info.rate)

    def samples_due(self, now_ns: int) -> int:
        """How many samples are due at ``now_ns`` (those with time <= now)."""
        if self._start_ns is None:
            raise RuntimeError(f"device {self._info.name!r} is not running")
        elapsed = int(now_ns) - self._start_ns
        if elapsed < 0:
            return 0
        rate = self._info.rate
        # float estimate, then exact integer correction against sample_time_ns
        k = math.floor(elapsed * rate / 1e9)
        while k > 0 and round(k * 1e9 / rate) > elapsed:
            k -= 1
        while round((k + 1) * 1e9 / rate) <= elapsed:
            k += 1
        return k + 1

    def read(
        self, now_ns: int | None = None, *, max_chunks: int | None = None
    ) -> list[DeviceChunk]:
        """Every whole chunk due by ``now_ns`` (default now), oldest first.

        ``max_chunks`` bounds the work of one call (a shell catching up after a
        stall); the rest comes with the next calls, nothing is skipped.
        """
        if self._start_ns is None:
            raise RuntimeError(f"device {self._info.name!r} is not running: call start()")
        if max_chunks is not None and max_chunks < 1:
            raise ValueError(f"max_chunks must be >= 1 or None, got {max_chunks}")
        now = int(self._clock() if now_ns is None else now_ns)
        due = self.samples_due(now)
        n = self.chunk_n
        limit = math.inf if max_chunks is None else max_chunks
        out: list[DeviceChunk] = []
        while not self._ended and due - self._next_sample >= n and len(out) < limit:
            k = self._next_sample
            take = self._available(k, n)
            if take < n:
                self._ended = True
            if take <= 0:
                break
            data = np.ascontiguousarray(self._generate(k, take), dtype=np.float32)
            if data.shape != (take, self._info.n_channels):
                raise RuntimeError(
                    f"{type(self).__name__}._generate returned shape {data.shape}, "
                    f"expected {(take, self._info.n_channels)}"
                )
            out.append(DeviceChunk(t0_ns=self.sample_time_ns(k), first_sample=k, data=data))
            self._next_sample = k + take
        return out

    # -- for subclasses ---------------------------------------------------------

    @abstractmethod
    def _generate(self, first_sample: int, n: int) -> np.ndarray:
        """Samples ``first_sample .. first_sample + n - 1``, shape ``(n, n_channels)``.

        Called with consecutive, non-overlapping ranges from 0 after each start.
        """

    def _available(self, first_sample: int, n: int) -> int:
        """How many of the ``n`` samples from ``first_sample`` exist (a file may end)."""
        return n

    def _reset(self) -> None:
        """Return to the state before sample 0 (called by ``start``)."""
