"""The robot device protocol: a closed-loop device stepped by the control loop.

An amplifier is polled for chunks (``services.acquisition.devices.base``); a robot is
*ticked*. The control loop (its own thread, at the device rate) calls
``tick(k)`` for sample ``k`` (due at ``start_ns + round(k * 1e9 / rate)``), computes
the assistance from the returned state, and hands it back with ``command(force)``;
the device applies that force from the next tick on. A simulated robot integrates
its physics from tick ``k - 1`` to ``k`` under the last command; a replayed one
returns the recorded sample ``k`` and ignores commands; a real HapticMaster would
return its latest state and send the force to its controller.

========================  ======================================================
``info``                  ``DeviceInfo`` (``kind="haptic"``, channels of
                          :mod:`services.haptics.channels`)
``start(start_ns=None)``  begin; returns self
``stop()``                stop (idempotent)
``tick(k)``               the state at sample ``k``: float64 ``(N_CHANNELS,)``;
                          NaN where the robot has no valid value
``command(force)``        assistance force, robot frame, N, shape ``(3,)``
``ended``                 a finite source (a replay) has no more samples
========================  ======================================================
"""

from __future__ import annotations

from typing import Protocol, Self, runtime_checkable

import numpy as np

from common.devices.base import DeviceInfo

__all__ = ["HapticDevice"]


@runtime_checkable
class HapticDevice(Protocol):
    """What every robot device offers (simulated, replayed, real)."""

    @property
    def info(self) -> DeviceInfo: ...

    @property
    def running(self) -> bool: ...

    @property
    def ended(self) -> bool: ...

    def start(self, start_ns: int | None = None) -> Self: ...

    def stop(self) -> None: ...

    def tick(self, k: int) -> np.ndarray: ...

    def command(self, force: np.ndarray) -> None: ...
