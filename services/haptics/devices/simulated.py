"""The simulated robot: the virtual subject's arm on a HapticMaster playing the ball task.

A :class:`~services.haptics.devices.base.HapticDevice`: ``tick(k)`` integrates the
:class:`~services.haptics.arm.VirtualArm` from tick ``k - 1`` to ``k`` (semi-implicit
Euler, ``ceil(dt / max_dt_s)`` substeps of ``dt = 1 / rate``) under the last
``command(force)``, then returns what the sensors read. The arm follows the latest
:class:`~common.messages.SubjectLatent` given to :meth:`SimulatedRobot.set_latent`
(impairment, effort, fatigue, arousal), or the fixed ``subject`` of the constructor.

Who sets the targets
--------------------
By default the robot plays its own seeded :class:`~services.haptics.task.BallTask`
(no game running): its events come out of :meth:`~SimulatedRobot.drain_events`.
When a game drives the robot it calls :meth:`~SimulatedRobot.set_target` with the
target and whether the hand holds the ball; the task is then not stepped (no events:
the game has its own) until ``set_target(None)``. Either way the subject closes the
hand while ``holding``, the robot renders the ball's mass once the grip is above the
grasp threshold, and the subject opens the hand when it has arrived at the target.

Artefacts (for testing what consumes the stream)
------------------------------------------------
``inject(kind, duration_s)`` from the next tick on, for ``round(duration_s * rate)``
ticks (at least one), on what is *reported* only (the physics goes on):
``"nan"`` NaN positions; ``"jump"`` positions offset by ``magnitude_m`` along ``x``
(an encoder glitch: a step there and back); ``"frozen"`` the last sample repeated (a
stale stream).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Literal

import numpy as np

from common.ball_game import TaskGeometry
from common.devices.base import ClockedDevice, DeviceInfo
from common.messages import SubjectLatent
from services.haptics.arm import ArmSettings, SubjectState, VirtualArm
from services.haptics.channels import CHANNELS, N_CHANNELS, UNITS
from services.haptics.task import BallTask, TaskEvent

__all__ = ["Artefact", "SimulatedRobot"]

Artefact = Literal["nan", "jump", "frozen"]
_ARTEFACTS: tuple[str, ...] = ("nan", "jump", "frozen")


def _force3(force: object, name: str) -> tuple[float, float, float]:
    # scalar unpacking, not np.asarray: this runs every tick and numpy costs ~8 µs here
    if isinstance(force, np.ndarray) and force.shape != (3,):
        raise ValueError(f"{name} must be 3 finite numbers (N), got shape {force.shape}")
    try:
        x, y, z = force  # type: ignore[misc]
        fx, fy, fz = float(x), float(y), float(z)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be 3 finite numbers (N), got {force!r}") from None
    if not (math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)):
        raise ValueError(f"{name} must be 3 finite numbers (N), got {force!r}")
    return (fx, fy, fz)


class SimulatedRobot(ClockedDevice):
    """A seeded simulated HapticMaster with the virtual subject's arm on it.

    Parameters
    ----------
    rate : float
        Tick rate, Hz (1 kHz: the HapticMaster's control rate).
    seed : int
        Seeds the arm (tremor, path deviations, noise) and the task.
    subject : SubjectState, optional
        The subject expressed until :meth:`set_latent` gives one.
    settings : ArmSettings, optional
    geometry : TaskGeometry, optional
    level : float
        The scripted task's difficulty (1..10).
    max_force_n : float
        The assistance command is norm-limited to this (a safety limit of the robot).
    max_dt_s : float
        Longest integration substep, s (stability of the stiff hand feedback).
    name : str
    clock : callable, optional
        Now in ns for ``start()`` without a time; default wall clock.
    """

    def __init__(
        self,
        rate: float = 1000.0,
        seed: int = 0,
        *,
        subject: SubjectState | None = None,
        settings: ArmSettings | None = None,
        geometry: TaskGeometry | None = None,
        level: float = 5.0,
        max_force_n: float = 60.0,
        max_dt_s: float = 1e-3,
        name: str = "sim-robot",
        clock: Callable[[], int] | None = None,
    ) -> None:
        self._info = DeviceInfo(
            name=name, channels=CHANNELS, units=UNITS, rate=rate, source="sim", kind="haptic"
        )
        if not (math.isfinite(max_force_n) and max_force_n > 0):
            raise ValueError(f"max_force_n must be a positive number, got {max_force_n!r}")
        if not (math.isfinite(max_dt_s) and max_dt_s > 0):
            raise ValueError(f"max_dt_s must be a positive number, got {max_dt_s!r}")
        self._seed = int(seed)
        self._default_subject = subject if subject is not None else SubjectState()
        self._settings = settings if settings is not None else ArmSettings()
        self.geometry = geometry if geometry is not None else TaskGeometry()
        self._max_force = float(max_force_n)
        period = 1.0 / self._info.rate
        self._substeps = max(1, math.ceil(period / max_dt_s - 1e-9))
        self._dt = period / self._substeps
        self._clock = clock if clock is not None else time.time_ns
        self._start_ns: int | None = None
        self._latent: SubjectLatent | None = None
        ss = np.random.SeedSequence(self._seed)
        arm_seed, task_seed = ss.spawn(2)
        self._arm_seed = arm_seed
        self.task = BallTask(self.geometry, level=level, seed=int(task_seed.generate_state(1)[0]))
        self._subject = self._default_subject
        self._reset()

    def _reset(self) -> None:
        # a restart replays the same seeded run, with the subject expressed now
        self.arm = VirtualArm(
            self._settings,
            self._subject,
            rng=np.random.default_rng(self._arm_seed),
            position=self.geometry.home,
        )
        self.task.reset()
        self._k = 0
        self._assist: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._external: tuple[float, float, float] | None = None
        self._external_holding = False
        self._released = False  # the subject opened the hand on arrival
        self._events: list[TaskEvent] = []
        self._out = np.zeros(N_CHANNELS)
        self._last = np.zeros(N_CHANNELS)
        self._artefact: str | None = None
        self._artefact_left = 0
        self._jump_m = 0.0
        self.arm.measure(self._out)

    # -- protocol ---------------------------------------------------------------

    def _on_start(self) -> None:
        self._reset()

    def tick(self, k: int) -> np.ndarray:
        """The sensors' reading at tick ``k`` (float64 ``(N_CHANNELS,)``).

        Integrates every tick from the last one up to ``k`` (a loop that fell behind
        catches up); ``k`` equal to the last tick returns that tick again; going back
        is a ValueError.
        """
        if self._start_ns is None:
            raise RuntimeError(f"device {self._info.name!r} is not running: call start()")
        k = int(k)
        if k < self._k:
            raise ValueError(f"tick {k} is before the last tick {self._k}: ticks go forward")
        while self._k < k:
            self._advance()
        return self._last.copy()

    def command(self, force: np.ndarray | Sequence[float]) -> None:
        """Apply the assistance ``force`` (N, robot frame) from the next tick on.

        ValueError unless it is 3 finite numbers; norm-limited to ``max_force_n``.
        """
        fx, fy, fz = _force3(force, "force")
        n = math.sqrt(fx * fx + fy * fy + fz * fz)
        if n > self._max_force:
            s = self._max_force / n
            fx, fy, fz = fx * s, fy * s, fz * s
        self._assist = (fx, fy, fz)

    # -- inputs -----------------------------------------------------------------

    def set_latent(self, latent: SubjectLatent | None) -> None:
        """Express ``latent`` from the next tick on (None: back to the default subject).

        ValueError, keeping the previous subject, if a field it uses is not finite.
        """
        subject = SubjectState.from_latent(latent) if latent is not None else None
        self._latent = latent  # after the check: a bad latent leaves the previous one
        self._subject = subject if subject is not None else self._default_subject
        self.arm.set_subject(self._subject)

    @property
    def latent(self) -> SubjectLatent | None:
        return self._latent

    @property
    def subject(self) -> SubjectState:
        return self.arm.subject

    def set_target(
        self, target: Sequence[float] | np.ndarray | None, *, holding: bool = False
    ) -> None:
        """Let a game drive the hand: go to ``target`` (m), holding the ball or not.

        ``None`` hands control back to the scripted task: it drops the trial it was
        in (no events) and spawns the next one ``iti_s`` from now.
        """
        if target is None:
            if self._external is not None:
                self.task.abort(self.t)
            self._external = None
            self._external_holding = False
            return
        a = np.asarray(target, dtype=np.float64)
        if a.shape != (3,) or not np.isfinite(a).all():
            raise ValueError(f"target must be 3 finite numbers (m), got {target!r}")
        self._external = (float(a[0]), float(a[1]), float(a[2]))
        self._external_holding = bool(holding)

    def throw(
        self, *, ball: int | None = None, x: float = math.nan, speed: float = math.nan
    ) -> None:
        """A game threw a ball now (see :meth:`BallTask.throw`): the task follows the game."""
        self.task.throw(self.t, ball=ball, x=x, speed=speed)

    def set_level(self, level: float) -> None:
        """The scripted task's difficulty from its next spawn on."""
        self.task.set_level(level)

    @property
    def assistance(self) -> tuple[float, float, float]:
        """The force being applied, N (after the safety limit)."""
        return self._assist

    @property
    def target(self) -> tuple[float, float, float]:
        """Where the subject is reaching now."""
        return self._external if self._external is not None else self.task.target

    @property
    def t(self) -> float:
        """Simulated time, s, at the last tick."""
        return self._k / self._info.rate

    def drain_events(self) -> list[TaskEvent]:
        """The scripted task's events since the last call, oldest first."""
        out, self._events = self._events, []
        return out

    def inject(self, kind: Artefact, duration_s: float = 0.1, *, magnitude_m: float = 0.05) -> None:
        """Corrupt the reported stream from the next tick on (see the module docstring)."""
        if kind not in _ARTEFACTS:
            raise ValueError(f"unknown artefact {kind!r}: one of {_ARTEFACTS}")
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"duration_s must be a positive number, got {duration_s!r}")
        if not math.isfinite(magnitude_m):
            raise ValueError(f"magnitude_m must be finite, got {magnitude_m!r}")
        self._artefact = kind
        self._artefact_left = max(1, round(duration_s * self._info.rate))
        self._jump_m = float(magnitude_m)

    # -- the simulation -----------------------------------------------------------

    def _advance(self) -> None:
        arm, task = self.arm, self.task
        external = self._external
        if external is not None:
            target = external
            holding = self._external_holding
            carrying = holding and arm.grasp >= self.geometry.grasp_threshold_n
        else:
            target = task.target
            phase = task.phase
            holding = phase == "caught" or phase == "carrying"
            carrying = phase == "carrying"
        if not holding:
            self._released = False
        grip = holding and not self._released
        load = self.geometry.ball_mass_kg if (carrying and not self._released) else 0.0
        for _ in range(self._substeps):
            arm.step(self._dt, target, self._assist, holding=grip, load_kg=load)
        if carrying and arm.arrived:
            # after the step: the arm has seen this target, so "arrived" is about it
            self._released = True  # the subject lets go once at the target
        self._k += 1
        if external is None:
            events = task.step(self._k / self._info.rate, arm.position, arm.grasp)
            if events:
                self._events.extend(events)
        out = self._out
        arm.measure(out)
        left = self._artefact_left
        if left:
            kind = self._artefact
            if kind == "nan":
                out[0] = out[1] = out[2] = math.nan
            elif kind == "jump":
                out[0] += self._jump_m
            self._artefact_left = left - 1
            if kind == "frozen":
                return  # _last keeps the stale sample
        self._last[:] = out
