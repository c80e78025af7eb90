"""The simulated Lokomat: a gait robot with the virtual walker in it (a device core).

A ticked device like the simulated HapticMaster (``services/haptics/devices``):
``tick(k)`` advances the robot and the walker in it from tick ``k - 1`` to ``k``
(``dt = 1 / rate``) and returns what the robot streams, a float64
``(N_CHANNELS,)`` row (:data:`CHANNELS`). ``command(speed_kmh=, guidance=, bws=)``
sets the robot's setpoints within its safety rules; the belt, the guidance force and
the body-weight support then ramp toward them, tick by tick. Pure: numpy only, no
zenoh, no asyncio. The models, equations and constants are in
``services/gait/README.md``.

Safety rules
------------
* **Limits** (refused, ``ValueError`` naming the limit, nothing applied): speed
  ``0..3.2 km/h`` (the Lokomat's own maximum), guidance ``0..1`` (0-100 %),
  body-weight support ``0..0.6`` (0-60 %); non-finite values too.
* **Step per command**: at most ``±0.5 km/h``, ``±0.2`` guidance and ``±0.1`` BWS
  from the current setpoint; by default a larger step is clipped to the limit and the
  returned :class:`Command` says so in ``limited`` (the station's difficulty rule,
  ``max_step``, clips too); ``step_policy="refuse"`` refuses it instead.
* **Ramps**: the belt never jumps, it moves toward its setpoint at ``0.2 km/h/s``; the
  guidance at ``0.2 /s``, the support at ``0.05 /s``.
* **Stop**: :meth:`SimulatedLokomat.stop_belt` sets the belt's setpoint to 0 whatever
  the step limit and brakes at ``0.5 km/h/s``; it is the operator's, not a controller's.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Literal

import msgspec
import numpy as np

from common.devices.base import ClockedDevice, DeviceInfo
from common.sim.walker import (
    GAIT_TEMPLATE,
    HIP_OFFSET_DEG,
    VirtualWalker,
    WalkerParams,
    cadence_spm,
    stride_frequency_hz,
)

__all__ = [
    "BWS_LIMIT",
    "CHANNELS",
    "GUIDANCE_LIMIT",
    "N_CHANNELS",
    "SPEED_LIMIT_KMH",
    "UNITS",
    "Command",
    "LokomatSettings",
    "SimulatedLokomat",
]

#: the Lokomat's maximum treadmill speed, km/h: a command above it is refused
SPEED_LIMIT_KMH = 3.2
#: guidance force, fraction of full (0-100 %)
GUIDANCE_LIMIT = 1.0
#: body-weight support, fraction of body weight (0-60 %)
BWS_LIMIT = 0.6

CHANNELS: tuple[str, ...] = (
    "phase",
    "speed_kmh",
    "cadence_spm",
    "guidance",
    "bws",
    "hip_l_deg",
    "knee_l_deg",
    "hip_r_deg",
    "knee_r_deg",
    "torque_hip_l_nm",
    "torque_knee_l_nm",
    "torque_hip_r_nm",
    "torque_knee_r_nm",
    "power_w",
)
UNITS: tuple[str, ...] = (
    "cycles", "km/h", "steps/min", "1", "1",
    "deg", "deg", "deg", "deg",
    "N m", "N m", "N m", "N m",
    "W",
)  # fmt: skip
N_CHANNELS = len(CHANNELS)
_IDX = {name: i for i, name in enumerate(CHANNELS)}

StepPolicy = Literal["clip", "refuse"]


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive number, got {value!r}")


class LokomatSettings(msgspec.Struct, frozen=True, kw_only=True):
    """The simulated Lokomat's rate, safety rules and noise (see the module docstring).

    ``rate`` is the stream's, Hz (200: ten times the fastest content of gait kinematics
    and interaction torques, ~20 Hz, at a tenth of the robot's internal 1 kHz).
    """

    rate: float = 200.0
    speed_step_kmh: float = 0.5
    guidance_step: float = 0.2
    bws_step: float = 0.1
    speed_ramp_kmh_s: float = 0.2
    guidance_ramp_per_s: float = 0.2
    bws_ramp_per_s: float = 0.05
    stop_ramp_kmh_s: float = 0.5
    step_policy: StepPolicy = "clip"
    angle_noise_deg: float = 0.2
    torque_noise_nm: float = 0.3
    start_guidance: float = 1.0
    start_bws: float = 0.3

    def __post_init__(self) -> None:
        if not (isinstance(self.rate, int | float) and 0 < self.rate <= 2000):
            raise ValueError(f"rate must lie in (0, 2000] Hz, got {self.rate!r}")
        for name in (
            "speed_step_kmh", "guidance_step", "bws_step", "speed_ramp_kmh_s",
            "guidance_ramp_per_s", "bws_ramp_per_s", "stop_ramp_kmh_s",
        ):  # fmt: skip
            _positive(name, getattr(self, name))
        for name in ("angle_noise_deg", "torque_noise_nm"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a number >= 0, got {v!r}")
        if self.step_policy not in ("clip", "refuse"):
            raise ValueError(f"step_policy must be 'clip' or 'refuse', got {self.step_policy!r}")
        _check_command("start_guidance", self.start_guidance, GUIDANCE_LIMIT, "guidance")
        _check_command("start_bws", self.start_bws, BWS_LIMIT, "body-weight support")


class Command(msgspec.Struct, frozen=True, kw_only=True):
    """A command as accepted: the setpoints now in force, and which were step-limited."""

    speed_kmh: float
    guidance: float
    bws: float
    limited: tuple[str, ...] = ()


def _check_command(name: str, value: object, limit: float, what: str, unit: str = "") -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise ValueError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    pct = "" if unit else f" ({100 * limit:.0f} %)"
    if v > limit:
        raise ValueError(
            f"{name} {v:g}{unit} refused: above the Lokomat's {what} limit of {limit:g}{unit}{pct}"
        )
    if v < 0.0:
        raise ValueError(f"{name} {v:g}{unit} refused: the {what} cannot be negative")
    return v


def _ramp(x: float, target: float, step: float) -> float:
    d = target - x
    return target if abs(d) <= step else x + math.copysign(step, d)


class SimulatedLokomat(ClockedDevice):
    """A seeded simulated Lokomat with a :class:`~common.sim.walker.VirtualWalker` in it.

    Parameters
    ----------
    walker : VirtualWalker, optional
        The walker; default a noiseless healthy one (``impairment``) seeded by ``seed``.
    seed : int
        Seeds the sensor noise (and the default walker).
    settings : LokomatSettings, optional
    impairment : float
        The default walker's impairment.
    name : str
    clock : callable, optional
        Now in ns for ``start()`` without a time; default wall clock.

    Every tick the walker is stepped by ``1 / rate`` at the belt's actual speed,
    guidance and support.
    """

    def __init__(
        self,
        walker: VirtualWalker | None = None,
        *,
        seed: int = 0,
        settings: LokomatSettings | None = None,
        impairment: float = 0.0,
        name: str = "sim-lokomat",
        clock: Callable[[], int] | None = None,
    ) -> None:
        self.settings = settings if settings is not None else LokomatSettings()
        self._info = DeviceInfo(
            name=name, channels=CHANNELS, units=UNITS, rate=self.settings.rate,
            source="sim", kind="gait",
        )  # fmt: skip
        if walker is None:
            walker = VirtualWalker(
                WalkerParams(subject="sim", population="healthy", seed=seed, impairment=impairment),
                noise=0.0,
            )
        self.walker = walker
        self._seed = int(seed)
        self._clock = clock if clock is not None else time.time_ns
        self._start_ns: int | None = None
        self._dt = 1.0 / self._info.rate
        self.reset()

    # --- lifecycle -------------------------------------------------------------

    restartable = True  # a start after stop goes on from where it was

    def reset(self) -> None:
        """Back to tick 0: belt still, the start guidance and support, the walker reset."""
        s = self.settings
        self.rng = np.random.default_rng(np.random.SeedSequence(self._seed).spawn(1)[0])
        self.walker.reset()
        self._k = 0
        self._phase = 0.0
        self._speed = 0.0
        self._guidance = s.start_guidance
        self._bws = s.start_bws
        self._set = Command(speed_kmh=0.0, guidance=s.start_guidance, bws=s.start_bws)
        self._braking = False
        self._row = self._render(0.0)

    # --- commands --------------------------------------------------------------

    @property
    def setpoint(self) -> Command:
        """The setpoints in force."""
        return self._set

    def command(
        self,
        *,
        speed_kmh: float | None = None,
        guidance: float | None = None,
        bws: float | None = None,
    ) -> Command:
        """Set new setpoints (None keeps one); returns the command as accepted.

        Raises
        ------
        ValueError
            For a value beyond a limit (speed above 3.2 km/h, guidance outside
            [0, 1], BWS outside [0, 0.6]) or not finite, and with
            ``step_policy="refuse"`` for a step beyond the step limits. A refused
            command changes nothing.
        """
        s, cur = self.settings, self._set
        new = {"speed_kmh": cur.speed_kmh, "guidance": cur.guidance, "bws": cur.bws}
        asked = {
            "speed_kmh": (speed_kmh, SPEED_LIMIT_KMH, "speed", " km/h", s.speed_step_kmh),
            "guidance": (guidance, GUIDANCE_LIMIT, "guidance", "", s.guidance_step),
            "bws": (bws, BWS_LIMIT, "body-weight support", "", s.bws_step),
        }
        limited: list[str] = []
        for key, (value, limit, what, unit, step) in asked.items():
            if value is None:
                continue
            v = _check_command(key, value, limit, what, unit)
            d = v - new[key]
            if abs(d) > step + 1e-12:
                if s.step_policy == "refuse":
                    raise ValueError(
                        f"{key} {v:g}{unit} refused: a step of {d:+g}{unit} exceeds the "
                        f"limit of ±{step:g}{unit} per command (setpoint {new[key]:g}{unit})"
                    )
                v = new[key] + math.copysign(step, d)
                limited.append(key)
            new[key] = v
        self._set = Command(**new, limited=tuple(limited))
        if speed_kmh is not None:
            self._braking = False
        return self._set

    def reach(
        self,
        *,
        speed_kmh: float | None = None,
        guidance: float | None = None,
        bws: float | None = None,
    ) -> Command:
        """Command a setting in steps each within the step limits (so also under
        ``step_policy="refuse"``), for a caller whose decision is already bounded (a level
        of the bridge's, a session's start): the robot's limits still refuse a value
        beyond them (``ValueError``, nothing past the last allowed step applied)."""
        s = self.settings
        steps = {"speed_kmh": s.speed_step_kmh, "guidance": s.guidance_step, "bws": s.bws_step}
        target = {k: v for k, v in
                  (("speed_kmh", speed_kmh), ("guidance", guidance), ("bws", bws))
                  if v is not None}  # fmt: skip
        for _ in range(64):  # a few steps reach any setting within the limits
            now = {k: getattr(self._set, k) for k in target}
            if all(abs(now[k] - v) <= 1e-12 for k, v in target.items()):
                break
            self.command(**{k: now[k] + max(-steps[k], min(steps[k], v - now[k]))
                            for k, v in target.items()})  # fmt: skip
        return self._set

    def stop_belt(self) -> Command:
        """Bring the belt to a stop (setpoint 0, whatever the step limit; braking ramp)."""
        self._set = Command(speed_kmh=0.0, guidance=self._set.guidance, bws=self._set.bws)
        self._braking = True
        return self._set

    # --- state -----------------------------------------------------------------

    @property
    def t(self) -> float:
        """Simulated time of the last tick, s."""
        return self._k * self._dt

    @property
    def speed_kmh(self) -> float:
        """The belt's actual speed, km/h."""
        return self._speed

    @property
    def guidance(self) -> float:
        return self._guidance

    @property
    def bws(self) -> float:
        return self._bws

    @property
    def phase(self) -> float:
        """Cycles walked (the right leg's gait phase, unwrapped; heel strike at integers)."""
        return self._phase

    # --- ticking ---------------------------------------------------------------

    def tick(self, k: int) -> np.ndarray:
        """The robot's state at sample ``k`` (ticks ``k - 1`` to ``k``; ``k`` never goes back)."""
        if k < self._k:
            raise ValueError(f"tick {k} is before the last tick {self._k}: ticks go forward")
        while self._k < k:
            self._advance()
        return self._row.copy()

    def read(self, n: int) -> np.ndarray:
        """The next ``n`` samples, float64 ``(n, N_CHANNELS)``."""
        out = np.empty((n, N_CHANNELS))
        for i in range(n):
            self._advance()
            out[i] = self._row
        return out

    def run(self, seconds: float) -> np.ndarray:
        """:meth:`read` the samples of the next ``seconds``."""
        return self.read(round(seconds * self._info.rate))

    def _advance(self) -> None:
        s, dt = self.settings, self._dt
        v0 = self._speed
        ramp = s.stop_ramp_kmh_s if self._braking else s.speed_ramp_kmh_s
        self._speed = _ramp(v0, self._set.speed_kmh, ramp * dt)
        if self._braking and self._speed == 0.0:
            self._braking = False
        self._guidance = _ramp(self._guidance, self._set.guidance, s.guidance_ramp_per_s * dt)
        self._bws = _ramp(self._bws, self._set.bws, s.bws_ramp_per_s * dt)
        self.walker.step(dt, self._speed, self._guidance, self._bws)
        wr = self.walker.params.walk_ratio
        self._phase += stride_frequency_hz(0.5 * (v0 + self._speed), wr) * dt
        self._k += 1
        self._row = self._render(self._phase)

    def _render(self, phase: float) -> np.ndarray:
        w, p = self.walker, self.walker.params
        v, g, b = self._speed, self._guidance, self._bws
        f = stride_frequency_hz(v, p.walk_ratio)
        active = w.active_fraction(v, g, b) if v > 0 else 0.0
        d_par, d_oth = w.deviations()
        damp = w.joint_damping()
        row = np.empty(N_CHANNELS)
        row[_IDX["phase"]] = phase % 1.0
        row[_IDX["speed_kmh"]] = v
        row[_IDX["cadence_spm"]] = cadence_spm(v, p.walk_ratio)
        row[_IDX["guidance"]] = g
        row[_IDX["bws"]] = b
        power = 0.0
        for side, ph in (("r", phase), ("l", phase + 0.5)):
            dev = d_par if p.paretic_side == ("right" if side == "r" else "left") else d_oth
            k = 1.0 - (1.0 - g) * dev  # guidance pulls the walker's shrunk range to the reference
            hip, knee, dhip, dknee = GAIT_TEMPLATE.at(ph)
            angles = (HIP_OFFSET_DEG + k * (hip - HIP_OFFSET_DEG), k * knee)
            # angular velocities, rad/s; the torque the gait needs is damping-like
            omegas = (math.radians(k * dhip * f), math.radians(k * dknee * f))
            for joint, angle, omega, d in zip(("hip", "knee"), angles, omegas, damp, strict=True):
                need = d * omega
                own = active * need
                power += max(own * omega, 0.0)
                row[_IDX[f"{joint}_{side}_deg"]] = angle
                row[_IDX[f"torque_{joint}_{side}_nm"]] = g * (need - own)
        # lifting the unsupported body twice a stride: z = -dh/2 cos(4 pi phase)
        dh = w.lift_amplitude_m(v)
        zdot = 0.5 * dh * 4.0 * math.pi * f * math.sin(4.0 * math.pi * phase)
        power += w.lift_share(active) * p.body_mass_kg * 9.81 * (1.0 - b) * max(zdot, 0.0)
        row[_IDX["power_w"]] = power
        s = self.settings
        if s.angle_noise_deg > 0:
            row[5:9] += s.angle_noise_deg * self.rng.standard_normal(4)
        if s.torque_noise_nm > 0:
            row[9:13] += s.torque_noise_nm * self.rng.standard_normal(4)
        return row
