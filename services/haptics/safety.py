"""The last stage before ``command(force)``: clamp, rate limit, fade out on a bad state.

Every control step :meth:`ForceLimiter.step` takes the wanted force and the robot
state it was computed from and returns the force to send:

1. *fault check*: the step is faulty when the force is not finite (``reason_ =
   "force"``), the state sample is not finite (``"nan"``), it jumped impossibly from
   the previous sample (``|p_k - p_(k-1)| > max(max_jump, max_speed * gap)``,
   ``"jump"``), or no new valid sample came for longer than ``stale_timeout``
   (``"stale"``);
2. *fault*: the output fades from its value ``F_f`` at the fault's detection to exactly
   zero ``fade_time`` later, linearly ``F_f (1 - s)`` or exponentially
   ``F_f (e^(-5 s) - e^(-5)) / (1 - e^(-5))`` with ``s = (t - t_fault) / fade_time``;
   the wanted force is ignored meanwhile. The fade is not rate limited: it is the safe
   direction and must end in time;
3. *normal*: the force is clamped to ``max_force`` keeping its direction, then its
   change is limited to ``max_rate * dt`` (norm of the vector change).

After a fault the limiter waits for ``recover_samples`` consecutive new valid samples
and then ramps back at the rate limit from wherever the fade is. A jump compares a
sample with the previous *sample* (valid or not), so a single spike costs two samples
and a genuine relocation (a re-homed robot) only one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = ["ForceLimiter", "LimiterSettings"]

_E5 = math.exp(-5.0)


@dataclass(frozen=True, slots=True)
class LimiterSettings:
    """Constants of :class:`ForceLimiter` (SI units)."""

    #: force magnitude clamp, N
    max_force: float = 40.0
    #: limit on the change of the force vector, N/s (40 N in 20 ms)
    max_rate: float = 2000.0
    #: fade to zero within this time of a fault's detection, s
    fade_time: float = 0.05
    fade: Literal["linear", "exponential"] = "linear"
    #: no new valid sample for longer than this is a fault, s
    stale_timeout: float = 0.01
    #: position change between consecutive samples that is always accepted, m
    max_jump: float = 0.05
    #: over a longer gap the accepted change grows as max_speed * gap, m/s
    max_speed: float = 10.0
    #: consecutive valid samples needed to leave a fault
    recover_samples: int = 5
    #: dt assumed at the first step (the device period), s
    period: float = 1e-3

    def __post_init__(self) -> None:
        for name in (
            "max_force",
            "max_rate",
            "fade_time",
            "stale_timeout",
            "max_jump",
            "max_speed",
            "period",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {v}")
        if self.fade not in ("linear", "exponential"):
            raise ValueError(f"fade must be 'linear' or 'exponential', got {self.fade!r}")
        if int(self.recover_samples) != self.recover_samples or self.recover_samples < 1:
            raise ValueError(f"recover_samples must be an integer >= 1, got {self.recover_samples}")


class ForceLimiter:
    """Clamp, rate-limit and fade the assistance force (see module doc).

    Attributes
    ----------
    output_ : ndarray (3,)
        The last force returned (the array :meth:`step` returns without ``out``
        is a fresh one).
    fault_ : bool
        Fading (or faded) because of a fault, not yet recovered.
    stale_ : bool
        No new valid sample for longer than ``stale_timeout`` at the last step.
    invalid_ : bool
        The last sample was rejected (NaN or jump) or the force was not finite.
    reason_ : str
        ``""`` when healthy, otherwise the fault's cause: ``"stale"``, ``"nan"``,
        ``"jump"`` or ``"force"`` (the latest cause while the fault lasts).
    clamped_, rate_limited_ : bool
        What shaped the last normal output.
    n_faults_ : int
        Faults entered since :meth:`reset`.
    """

    def __init__(self, settings: LimiterSettings | None = None) -> None:
        self.settings = settings
        self._s = settings if settings is not None else LimiterSettings()
        self.reset()

    def reset(self) -> ForceLimiter:
        """Zero output, no history: the first sample is taken as valid and fresh."""
        self.output_ = np.zeros(3)
        self._out = [0.0, 0.0, 0.0]
        self._fade_from = (0.0, 0.0, 0.0)
        self._t_prev: float | None = None
        self._t_fault = 0.0
        self._last_sample_t: float | None = None
        self._last_valid_t: float | None = None
        self._prev_pos: tuple[float, float, float] | None = None
        self._prev_pos_t = 0.0
        self._good_run = 0
        self.fault_ = self.stale_ = self.invalid_ = False
        self.clamped_ = self.rate_limited_ = False
        self.reason_ = ""
        self.n_faults_ = 0
        return self

    def set_output(self, force: list[float] | tuple[float, float, float]) -> None:
        """The force actually commanded instead of the last one returned (a zero after
        a failed tick): the next output is rate limited, or faded, from it."""
        fx, fy, fz = (float(v) for v in force)
        if not math.isfinite(fx + fy + fz):
            raise ValueError(f"the commanded force must be finite, got {force!r}")
        self._out[0], self._out[1], self._out[2] = fx, fy, fz
        self.output_[:] = self._out
        if self.fault_:
            self._fade_from = (fx, fy, fz)

    def _check_sample(self, pos: np.ndarray, vel: np.ndarray, ts: float) -> str:
        """Validate a new sample; return the fault reason or ``""``."""
        px, py, pz = pos.tolist() if isinstance(pos, np.ndarray) else pos
        vx, vy, vz = vel.tolist() if isinstance(vel, np.ndarray) else vel
        if not math.isfinite(px + py + pz + vx + vy + vz):
            # keep the last finite position as the one the next sample is compared to
            return "nan"
        prev, prev_t = self._prev_pos, self._prev_pos_t
        self._prev_pos, self._prev_pos_t = (px, py, pz), ts
        if prev is not None:
            jump = math.hypot(px - prev[0], py - prev[1], pz - prev[2])  # ** overflows
            if jump > max(self._s.max_jump, self._s.max_speed * (ts - prev_t)):
                return "jump"
        self._last_valid_t = ts
        return ""

    def step(
        self,
        t: float,
        force: np.ndarray,
        pos: np.ndarray,
        vel: np.ndarray,
        sample_time: float | None = None,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """The force to command at ``t`` (s) for the wanted ``force`` (N, ``(3,)``).

        ``pos``/``vel`` are the robot state the force was computed from, measured at
        ``sample_time`` (``None``: at ``t``); a sample whose time is not newer than the
        previous one is not new and only ages the state. ``out`` is filled and
        returned when given.
        """
        s = self._s
        ts = t if sample_time is None else sample_time
        if not (math.isfinite(t) and math.isfinite(ts)):
            # a NaN clock would disable the rate limit (every comparison is False)
            raise ValueError(f"t and sample_time must be finite, got {t}, {sample_time}")
        reason = ""
        if self._last_sample_t is None or ts > self._last_sample_t:
            reason = self._check_sample(pos, vel, ts)
            self._last_sample_t = ts
            self._good_run = self._good_run + 1 if not reason else 0
        self.invalid_ = bool(reason)
        self.stale_ = self._last_valid_t is None or t - self._last_valid_t > s.stale_timeout
        if self.stale_ and not reason:
            reason = "stale"
        fx, fy, fz = force.tolist() if isinstance(force, np.ndarray) else force
        if not reason and not math.isfinite(fx + fy + fz):
            reason = "force"
            self.invalid_ = True
        if reason:
            self._good_run = 0  # recovery needs a clean run after the last fault of any kind

        dt = s.period if self._t_prev is None else t - self._t_prev
        self._t_prev = t
        o = self._out
        if reason and not self.fault_:
            self.fault_ = True
            self.n_faults_ += 1
            self._t_fault = t
            self._fade_from = (o[0], o[1], o[2])
        if reason:
            self.reason_ = reason
        elif self.fault_ and self._good_run >= s.recover_samples:
            self.fault_ = False
            self.reason_ = ""

        self.clamped_ = self.rate_limited_ = False
        if self.fault_:
            frac = (t - self._t_fault) / s.fade_time
            if frac >= 1.0 - 1e-9:  # exactly 0 at fade_time despite float time steps
                g = 0.0
            elif s.fade == "linear":
                g = 1.0 - frac
            else:
                g = (math.exp(-5.0 * frac) - _E5) / (1.0 - _E5)
            g = min(g, 1.0)  # a clock stepping backward must not amplify
            a, b, c = self._fade_from
            o[0], o[1], o[2] = a * g, b * g, c * g
        else:
            norm = math.hypot(fx, fy, fz)
            if norm > s.max_force:
                k = s.max_force / norm
                fx, fy, fz = fx * k, fy * k, fz * k
                self.clamped_ = True
            step_max = s.max_rate * dt if dt > 0.0 else 0.0
            dx, dy, dz = fx - o[0], fy - o[1], fz - o[2]
            change = math.hypot(dx, dy, dz)
            if change > step_max:
                k = step_max / change
                fx, fy, fz = o[0] + dx * k, o[1] + dy * k, o[2] + dz * k
                self.rate_limited_ = True
            o[0], o[1], o[2] = fx, fy, fz
        res = np.empty(3) if out is None else out
        res[0], res[1], res[2] = o
        self.output_[:] = res
        return res
