"""The control loop: robot ticks and assistance at the device rate, in a thread of its own.

The asyncio shell cannot hold a 1 kHz period (DESIGN §2: shells move data), so the
loop runs on a plain thread: every period it ticks the device, asks the
:class:`~services.haptics.controller.AssistanceController` for a force and commands
it. Everything the shell needs comes back as :class:`LoopBlock` s on a queue, one per
``chunk_n`` ticks; everything the shell wants done to the device or the controller
goes in with :meth:`ControlLoop.call` and runs in the loop thread between two ticks,
so the device is only ever touched by one thread.

Timing: tick ``k`` is due at ``start + k / rate`` on the station's monotonic clock
(:mod:`common.clock`: real time, or scaled for an all-simulated station); the loop
sleeps until then. Ticks are never skipped: a loop that fell behind runs its ticks
back to back until it has caught up (a simulated robot integrates each of them). How
late each tick started is recorded (:meth:`ControlLoop.timing`) for the benchmark and
the stats line.

A device or controller error is logged (the first few), counted, answered with a
zero force (and the controller told so, :meth:`AssistanceController.commanded`: its
intention filter takes the zero as the force applied over the next tick, its limiter
ramps back from it), and the loop carries on; a device that has *ended* (a replay)
ends it.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from common.clock import REAL, StationClock
from services.haptics.channels import N_CHANNELS
from services.haptics.controller import (
    AssistanceController,
    ControllerState,
    Movement,
    TaskContext,
)
from services.haptics.devices.base import HapticDevice

__all__ = ["ControlLoop", "LoopBlock", "context_of"]

log = logging.getLogger("mimics.haptics")

_MAX_LOGS = 5


@dataclass(slots=True)
class LoopBlock:
    """``n`` consecutive ticks: robot rows, commanded forces, task events, a state."""

    first_sample: int
    t0_ns: int  # wall-clock time of the first tick
    data: np.ndarray = field(repr=False)  # float32 (n, N_CHANNELS)
    forces: np.ndarray = field(repr=False)  # float64 (n, 3)
    events: list[object]
    state: ControllerState
    context: TaskContext | None = None  # the task as the block's last tick saw it
    movements: list[Movement] = field(default_factory=list)  # ended during the block


def context_of(device: HapticDevice) -> TaskContext:
    """The task context of a device that runs its own task (the simulated robot);
    an empty one for any other device (a replay: no targets, no assistance). While a
    ball is carried the candidates are the table's baskets and the load is the ball."""
    task = getattr(device, "task", None)
    if task is None:
        return TaskContext()
    phase = task.phase
    ball = task.ball_position(device.t) if phase == "rolling" else None  # type: ignore[attr-defined]
    carrying = phase == "carrying"
    g = task.geometry
    return TaskContext(
        target=tuple(device.target),  # type: ignore[attr-defined]
        ball=ball,
        phase=phase,
        line=task.reference_line,
        candidates=g.baskets if carrying else (),
        load_kg=g.ball_mass_kg if carrying else 0.0,
    )


class ControlLoop:
    """Runs ``device`` + ``controller`` at the device rate in a thread (see module doc).

    Parameters
    ----------
    device : HapticDevice
    controller : AssistanceController
    chunk_n : int
        Ticks per :class:`LoopBlock`.
    context : callable, optional
        ``context(device) -> TaskContext`` each tick; default :func:`context_of`.
    timing_window : int
        How many tick latenesses :meth:`timing` keeps.
    clock : StationClock
        The station's clock: ticks are due on it (at ``scale`` 4, 4000 wall ticks a
        second at 1 kHz) and blocks are stamped with its time.
    """

    def __init__(
        self,
        device: HapticDevice,
        controller: AssistanceController,
        *,
        chunk_n: int,
        context: Callable[[HapticDevice], TaskContext] = context_of,
        timing_window: int = 60_000,
        clock: StationClock = REAL,
    ) -> None:
        if chunk_n < 1:
            raise ValueError(f"chunk_n must be >= 1, got {chunk_n}")
        self.device = device
        self.controller = controller
        self.chunk_n = int(chunk_n)
        self.context = context
        self.clock = clock
        self.out: queue.SimpleQueue[LoopBlock] = queue.SimpleQueue()
        self._calls: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._late_ns: deque[int] = deque(maxlen=timing_window)
        self.ticks = 0
        self.errors = 0
        self.ended = False

    # -- lifecycle --------------------------------------------------------------

    def start(self) -> ControlLoop:
        if self._thread is not None:
            raise RuntimeError("the control loop is already running")
        self._stop.clear()
        if not self.device.running:
            self.device.start()
        self._thread = threading.Thread(target=self._run, name="haptics-control", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 1.0) -> None:
        """Stop after the current tick; commands a zero force on the way out."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def call(self, fn: Callable[[], None]) -> None:
        """Run ``fn()`` in the loop thread before the next tick (errors are logged)."""
        self._calls.put(fn)

    def drain(self) -> list[LoopBlock]:
        out: list[LoopBlock] = []
        while True:
            try:
                out.append(self.out.get_nowait())
            except queue.Empty:
                return out

    def timing(self) -> dict[str, float]:
        """Tick start lateness (µs) over the last ticks: p50, p99, max; and tick count."""
        late = np.fromiter(self._late_ns, dtype=np.int64) if self._late_ns else None
        if late is None:
            return {"ticks": 0.0, "p50_us": math.nan, "p99_us": math.nan, "max_us": math.nan}
        p50, p99 = np.percentile(late, [50, 99])
        return {
            "ticks": float(self.ticks),
            "p50_us": float(p50) / 1e3,
            "p99_us": float(p99) / 1e3,
            "max_us": float(late.max()) / 1e3,
        }

    # -- the thread -------------------------------------------------------------

    def _run(self) -> None:
        dev, ctl = self.device, self.controller
        rate = dev.info.rate
        period_ns = 1e9 / rate
        real_period_ns = period_ns / self.clock.scale  # wall time between ticks
        n = self.chunk_n
        rows = np.empty((n, N_CHANNELS), dtype=np.float32)
        forces = np.empty((n, 3))
        zero = np.zeros(3)
        events: list[object] = []
        drain = getattr(dev, "drain_events", None)
        moves = getattr(ctl, "drain_movements", None)
        commanded = getattr(ctl, "commanded", None)
        mono0 = time.monotonic_ns()
        wall0 = self.clock.time_ns()
        k = i = 0
        block_k = 0
        ctx = TaskContext()
        try:
            while not self._stop.is_set():
                due = mono0 + round(k * real_period_ns)
                now = time.monotonic_ns()
                if now < due:
                    time.sleep((due - now) / 1e9)
                    now = time.monotonic_ns()
                self._late_ns.append(now - due)
                self._run_calls()
                try:
                    row = dev.tick(k)
                    ctx = self.context(dev)
                    force = ctl.step(k / rate, row, ctx)
                    dev.command(force)
                except Exception as exc:  # a bad tick: no force, go on
                    row = np.full(N_CHANNELS, np.nan)
                    force = zero
                    self._error("tick %d failed: %s", k, exc)
                    try:
                        dev.command(zero)
                    except Exception as exc2:
                        self._error("zero force refused: %s", exc2)
                    if commanded is not None:
                        # not the force the controller returned (if it returned one): its
                        # intention filter and limiter go on from the zero sent
                        commanded(zero)
                rows[i] = row
                forces[i] = force
                if drain is not None:
                    events.extend(drain())
                i += 1
                k += 1
                self.ticks = k
                if i == n or dev.ended:
                    self.out.put(
                        LoopBlock(
                            first_sample=block_k,
                            t0_ns=wall0 + round(block_k * period_ns),
                            data=rows[:i].copy(),
                            forces=forces[:i].copy(),
                            events=events,
                            state=ctl.state(),
                            context=ctx,
                            movements=moves() if moves is not None else [],
                        )
                    )
                    events = []
                    i, block_k = 0, k
                if dev.ended:
                    self.ended = True
                    return
        finally:
            try:
                dev.command(zero)
            except Exception as exc:
                self._error("zero force on stop refused: %s", exc)

    def _run_calls(self) -> None:
        while True:
            try:
                fn = self._calls.get_nowait()
            except queue.Empty:
                return
            try:
                fn()
            except Exception as exc:
                self._error("a call into the control loop failed: %s", exc)

    def _error(self, fmt: str, *args: object) -> None:
        self.errors += 1
        if self.errors <= _MAX_LOGS:
            log.warning("haptics control loop: " + fmt, *args)
