"""Device plumbing every device of every service shares (DESIGN §7, §10).

What a device streams (:class:`DeviceInfo`), a run of its samples
(:class:`DeviceChunk`), the ``with device:`` lifecycle, when sample 0 is due, and
the bus messages describing and carrying a device's samples
(:func:`to_stream_info`, :func:`to_sample_chunk`). The amplifier's polled protocol
is :mod:`services.acquisition.devices.base`, the robot's ticked one
:mod:`services.haptics.devices.base`; both build on this. Nothing here imports
zenoh or asyncio.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Literal, Self

import numpy as np

from common.checks import check_rate
from common.messages import NDArray, SampleChunk, StreamInfo

__all__ = [
    "DEFAULT_CHUNK_S",
    "DeviceChunk",
    "DeviceInfo",
    "DeviceLifecycle",
    "Source",
    "check_rate",
    "chunk_samples",
    "default_units",
    "start_time_ns",
    "to_sample_chunk",
    "to_stream_info",
]

Source = Literal["sim", "file", "lsl", "replay"]

#: default chunk duration, s (a g.USBamp-class amplifier delivers blocks of ~10-30 ms)
DEFAULT_CHUNK_S = 0.02


@dataclass(frozen=True, slots=True)
class DeviceInfo:
    """What a device streams. ``version`` changes whenever rate or channels change."""

    name: str
    channels: tuple[str, ...]
    units: tuple[str, ...]
    rate: float  # Hz, nominal
    source: Source
    dtype: str = "<f4"
    version: int = 0
    kind: str = "physio"

    def __post_init__(self) -> None:
        object.__setattr__(self, "rate", check_rate(self.rate))
        object.__setattr__(self, "channels", tuple(self.channels))
        object.__setattr__(self, "units", tuple(self.units))
        if not self.channels:
            raise ValueError("a device needs at least one channel")
        if len(self.units) != len(self.channels):
            raise ValueError(
                f"{len(self.channels)} channels but {len(self.units)} units: "
                f"{self.channels} / {self.units}"
            )
        if len(set(self.channels)) != len(self.channels):
            raise ValueError(f"duplicate channel names in {self.channels}")

    @property
    def n_channels(self) -> int:
        return len(self.channels)


@dataclass(frozen=True, slots=True)
class DeviceChunk:
    """Consecutive samples: ``data`` float32 ``(n_samples, n_channels)``.

    Sample ``i`` of the chunk is sample ``first_sample + i`` of the stream, at
    ``t0_ns + round(i * 1e9 / rate)``.
    """

    t0_ns: int
    first_sample: int
    data: np.ndarray = field(repr=False)

    @property
    def n_samples(self) -> int:
        return int(self.data.shape[0])



def chunk_samples(chunk_s: float, rate: float) -> int:
    """Samples per chunk: ``max(1, round(chunk_s * rate))``; ValueError if ``chunk_s <= 0``."""
    if not (math.isfinite(chunk_s) and chunk_s > 0):
        raise ValueError(f"chunk_s must be a positive number of seconds, got {chunk_s!r}")
    return max(1, round(chunk_s * rate))


class DeviceLifecycle:
    """``with device:`` for any device with ``running``, ``start()`` and ``stop()``."""

    running: bool

    def start(self, start_ns: int | None = None) -> Self:
        raise NotImplementedError

    def stop(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self if self.running else self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


class ClockedDevice(DeviceLifecycle):
    """The lifecycle of a ticked device (the simulated robots, the pointer): its ``info``,
    running from :meth:`start` to :meth:`stop`, sample 0 due at ``start_ns`` on its clock,
    never ``ended``. A subclass sets ``_info`` and ``_clock``; :meth:`_on_start` runs at each
    start (a fresh state); with ``restartable`` False a second start while running is an
    error, with True it only moves ``start_ns`` (the device goes on from where it was)."""

    _info: DeviceInfo
    _clock: Callable[[], int]
    _start_ns: int | None = None
    restartable: bool = False

    @property
    def info(self) -> DeviceInfo:
        return self._info

    @property
    def running(self) -> bool:
        return self._start_ns is not None

    @property
    def ended(self) -> bool:
        """Never: a simulation does not run out, and a stale stream may come back."""
        return False

    @property
    def start_ns(self) -> int | None:
        """When sample 0 is (or was) due; None before the first start and after stop."""
        return self._start_ns

    def start(self, start_ns: int | None = None) -> Self:
        """Begin: sample 0 is due at ``start_ns`` (default now by the device's clock)."""
        if self.running and not self.restartable:
            raise RuntimeError(f"device {self._info.name!r} is already running")
        t0 = start_time_ns(self._clock, start_ns)
        self._on_start()
        self._start_ns = t0
        return self

    def stop(self) -> None:
        self._start_ns = None

    def _on_start(self) -> None:
        """A fresh state at each start (none by default)."""


def start_time_ns(clock: Callable[[], int], start_ns: int | None) -> int:
    """When sample 0 is due: ``start_ns``, or now by ``clock``; never negative."""
    t0 = int(clock() if start_ns is None else start_ns)
    if t0 < 0:
        raise ValueError(f"start_ns must be >= 0, got {t0}")
    return t0



def to_stream_info(info: DeviceInfo, *, seq: int = 0, t_ns: int = 0) -> StreamInfo:
    """The :class:`~common.messages.StreamInfo` message describing a device."""
    return StreamInfo(
        seq=seq,
        t_ns=t_ns,
        device=info.name,
        kind=info.kind,
        source=info.source,
        rate=float(info.rate),
        channels=list(info.channels),
        units=list(info.units),
        dtype=info.dtype,
        version=info.version,
    )


def to_sample_chunk(
    chunk: DeviceChunk, info: DeviceInfo, *, seq: int = 0, t_ns: int = 0
) -> SampleChunk:
    """The :class:`~common.messages.SampleChunk` message carrying a device chunk."""
    if chunk.data.ndim != 2 or chunk.data.shape[1] != info.n_channels:
        raise ValueError(
            f"chunk of shape {chunk.data.shape} does not match {info.n_channels} channels"
        )
    return SampleChunk(
        seq=seq,
        t_ns=t_ns,
        device=info.name,
        t0_ns=chunk.t0_ns,
        rate=float(info.rate),
        first_sample=chunk.first_sample,
        data=NDArray.from_numpy(chunk.data.astype(np.dtype(info.dtype), copy=False)),
        info_version=info.version,
    )


def default_units(channels: Sequence[str]) -> tuple[str, ...]:
    """Conventional units for well-known channel names ("a.u." otherwise)."""
    return tuple(_UNITS.get(c.upper(), "a.u.") for c in channels)


_UNITS = {"ECG": "mV", "EDA": "uS", "GSR": "uS", "RSP": "a.u.", "TEMP": "degC", "PPG": "a.u."}
