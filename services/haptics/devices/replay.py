"""The replayed robot: recorded ``raw/haptic`` samples returned tick by tick.

``tick(k)`` returns recorded sample ``k`` (float64, as recorded) and ignores
commands: the recording cannot react to assistance, so a replay tests what
*consumes* the stream (features, the controller's input handling), not the loop.
After the last sample ``ended`` is True and ticks beyond it are all-NaN (the robot
has no valid value).

From a recording, :meth:`ReplayRobot.from_mcap` reads the SampleChunks of
``<prefix>/<station>/raw/<device>`` with the acquisition service's MCAP replay
(:class:`~common.devices.replay.McapReplayDevice`: torn files replay up
to their last complete chunk); gaps in the recording are rows of NaN, so row ``k``
stays recorded sample ``k``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Self

import numpy as np

from common.devices.base import DeviceInfo, DeviceLifecycle, start_time_ns
from common.devices.replay import McapReplayDevice
from services.haptics.channels import CHANNELS, N_CHANNELS, UNITS

__all__ = ["ReplayRobot"]


class ReplayRobot(DeviceLifecycle):
    """Replays a ``(n_samples, N_CHANNELS)`` block of haptic samples at ``rate``.

    Parameters
    ----------
    data : array
        The samples, one row per tick, the channels of :mod:`services.haptics.channels`.
    rate : float
        Their rate, Hz.
    name : str
    clock : callable, optional
        Now in ns for ``start()`` without a time; default wall clock.
    """

    def __init__(
        self,
        data: np.ndarray | Sequence[Sequence[float]],
        rate: float,
        *,
        name: str = "replay-robot",
        clock: Callable[[], int] | None = None,
    ) -> None:
        arr = np.array(data, dtype=np.float64)  # a copy: the caller may reuse its buffer
        if arr.ndim != 2 or arr.shape[1] != N_CHANNELS or arr.shape[0] == 0:
            raise ValueError(
                f"data must be (n_samples >= 1, {N_CHANNELS}) for channels {CHANNELS}, "
                f"got shape {arr.shape}"
            )
        self._data = arr
        self._info = DeviceInfo(
            name=name, channels=CHANNELS, units=UNITS, rate=rate, source="replay", kind="haptic"
        )
        self._clock = clock if clock is not None else time.time_ns
        self._start_ns: int | None = None
        self._ended = False
        self._nan = np.full(N_CHANNELS, math.nan)
        self.last_command: np.ndarray | None = None

    @classmethod
    def from_array(
        cls,
        data: np.ndarray | Sequence[Sequence[float]],
        rate: float,
        *,
        name: str = "replay-robot",
        clock: Callable[[], int] | None = None,
    ) -> ReplayRobot:
        """A replay of an in-memory block (the same as the constructor)."""
        return cls(data, rate, name=name, clock=clock)

    @classmethod
    def from_mcap(
        cls,
        path: str | Path,
        *,
        device: str = "haptic",
        key: str | None = None,
        name: str | None = None,
        clock: Callable[[], int] | None = None,
    ) -> ReplayRobot:
        """A replay of the ``raw/<device>`` chunks of an MCAP recording (ValueError when the
        file has none or their width is not ``N_CHANNELS``)."""
        mcap = McapReplayDevice(
            path,
            device=device,
            key=key,
            channels=CHANNELS,
            units=dict(zip(CHANNELS, UNITS, strict=True)),
        )
        return cls(
            mcap.read_all(fill=math.nan),
            mcap.info.rate,
            name=name if name is not None else device,
            clock=clock,
        )

    # -- protocol ---------------------------------------------------------------

    @property
    def info(self) -> DeviceInfo:
        return self._info

    @property
    def running(self) -> bool:
        return self._start_ns is not None

    @property
    def ended(self) -> bool:
        """The last recorded sample has been returned."""
        return self._ended

    @property
    def n_samples(self) -> int:
        return int(self._data.shape[0])

    @property
    def start_ns(self) -> int | None:
        return self._start_ns

    def start(self, start_ns: int | None = None) -> Self:
        if self.running:
            raise RuntimeError(f"device {self._info.name!r} is already running")
        self._start_ns = start_time_ns(self._clock, start_ns)
        self._ended = False
        return self

    def stop(self) -> None:
        self._start_ns = None

    def tick(self, k: int) -> np.ndarray:
        """Recorded sample ``k`` (all-NaN past the end); ValueError for ``k < 0``."""
        if self._start_ns is None:
            raise RuntimeError(f"device {self._info.name!r} is not running: call start()")
        k = int(k)
        if k < 0:
            raise ValueError(f"tick must be >= 0, got {k}")
        n = self._data.shape[0]
        if k >= n - 1:
            self._ended = True
            if k >= n:
                return self._nan.copy()
        return self._data[k].copy()

    def command(self, force: np.ndarray | Sequence[float]) -> None:
        """Ignored (a recording cannot react); checked like a real robot's, and kept in
        :attr:`last_command`."""
        a = np.asarray(force, dtype=np.float64)
        if a.shape != (3,) or not np.isfinite(a).all():
            raise ValueError(f"force must be 3 finite numbers (N), got {force!r}")
        self.last_command = a.copy()
