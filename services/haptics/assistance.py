"""Adaptive assistance: a minimum-jerk reference and a stiffness that grows with the lag.

Local frame. At every step the axis ``u`` is the unit vector from the hand to the
target in the robot frame (:mod:`services.haptics.channels`) and the hand is described
by its *distance still to go* ``x = |p_target - p_hand|`` and ``x' = -u . v_hand`` (the
rate at which that distance changes through the hand's own motion). The reference is
the distance still to go of a minimum-jerk course (:mod:`services.haptics.minimum_jerk`),
``x_r = d - Q1`` with ``d = |p_target - p_start|`` the length of the straight reach
from where the trial started and ``Q1`` the reference distance travelled, from
``x_0 = d`` at ``t_0`` (trial start) to 0 at ``t_0 + t_f``. For a fixed target that is
exactly ``x_0 (1 - 6 tau^5 + 15 tau^4 - 10 tau^3)``; a moving target
(:meth:`AdaptiveAssistance.update_target`) is followed by the feedback form, which
re-plans every step.

Force, positive toward the target, along ``u``::

    F = K_dx (x' - x_r') + K_x (x - x_r) [x > x_r]          f = F u

The damping term pushes a hand slower than the reference and brakes one that outruns
it (``allow_braking=False`` keeps only the pushing part, ``F >= 0``); the stiffness term
acts only while the hand lags (is farther from the target than the reference). With
``horizontal_only`` every distance, the axis and the force live in the ``x``-``y``
plane (the vertical, load-force axis is left to the patient).

Adaptation, every control step of length ``dt`` (the device period, 1 ms at 1 kHz)::

    K_x <- exp(-eta dt) K_x + K_0 dt |x - x_r|    while x - x_r > eps   (lagging)
    K_x <- exp(-eta dt) K_x                        otherwise

``eta`` (1/s) and ``K_0`` (N/m per m of lag per s) are per-second rates so the dynamics
do not depend on the loop rate; the source's per-step ``(1 - eta)`` and ``K_0`` are the
Euler step of ``dK/dt = -eta K + K_0 |x - x_r|`` (per-step ``eta_step = eta dt``,
``K0_step = K_0 dt``). The source's inequality signs contradict each other; what is
implemented is their stated intent: support grows while the patient cannot move
effectively (lags the reference by more than ``eps``) and fades when they can. At a
steady lag ``e`` the stiffness settles at ``K_0 e / eta``; it is capped at
``stiffness_max``.

Completion time: ``t_f`` is the mean of the last ``n_trials`` successful completion
times (all of them while fewer exist); before any success it is
``settings.completion_time``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from services.haptics.minimum_jerk import MinimumJerkTracker

__all__ = ["AdaptiveAssistance", "AssistanceSettings"]


@dataclass(frozen=True, slots=True)
class AssistanceSettings:
    """Constants of :class:`AdaptiveAssistance` (SI units)."""

    #: initial t_f, s (used until the first successful trial)
    completion_time: float = 2.0
    #: bounds on t_f so one odd trial cannot make the reference degenerate, s
    completion_time_min: float = 0.3
    completion_time_max: float = 10.0
    #: successful trials averaged for t_f
    n_trials: int = 5
    #: K_dx, N s/m
    damping: float = 20.0
    #: K_x at the first trial, N/m
    stiffness_init: float = 0.0
    #: cap on K_x, N/m
    stiffness_max: float = 1000.0
    #: K_0, growth rate, N/m per m of lag per s
    stiffness_gain: float = 4000.0
    #: eta, forgetting rate, 1/s
    forgetting: float = 0.5
    #: eps, lag below which the stiffness only decays, m
    lag_tolerance: float = 0.01
    #: below this distance to the target the axis is kept from the previous step, m
    min_distance: float = 1e-3
    horizontal_only: bool = False
    allow_braking: bool = True

    def __post_init__(self) -> None:
        positive = ("completion_time", "completion_time_min", "completion_time_max")
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {v}")
        if not self.completion_time_min <= self.completion_time <= self.completion_time_max:
            raise ValueError(
                "completion_time must lie in [completion_time_min, completion_time_max], "
                f"got {self.completion_time} not in "
                f"[{self.completion_time_min}, {self.completion_time_max}]"
            )
        if int(self.n_trials) != self.n_trials or self.n_trials < 1:
            raise ValueError(f"n_trials must be an integer >= 1, got {self.n_trials}")
        non_negative = (
            "damping",
            "stiffness_init",
            "stiffness_max",
            "stiffness_gain",
            "forgetting",
            "lag_tolerance",
            "min_distance",
        )
        for name in non_negative:
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v}")
        if self.stiffness_init > self.stiffness_max:
            raise ValueError(
                f"stiffness_init ({self.stiffness_init}) exceeds stiffness_max "
                f"({self.stiffness_max})"
            )


def _xyz(v: np.ndarray, name: str) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {a.shape}")
    x, y, z = a.tolist()
    return x, y, z


class AdaptiveAssistance:
    """Assistive force toward the target with a lag-adapted stiffness (see module doc).

    Attributes
    ----------
    stiffness_ : float
        K_x, N/m; carried over from trial to trial.
    completion_time_ : float
        t_f for the next (or current) trial, s.
    completion_times_ : tuple of float
        The successful completion times kept for t_f.
    in_trial_ : bool
    distance_, reference_, lag_ : float
        ``x``, ``x_r`` and ``x - x_r`` at the last step, m.
    axis_ : ndarray (3,)
        ``u`` at the last step.
    """

    def __init__(self, settings: AssistanceSettings | None = None) -> None:
        self.settings = settings
        s = self._settings = settings if settings is not None else AssistanceSettings()
        self._mask_z = 0.0 if s.horizontal_only else 1.0
        self._tracker = MinimumJerkTracker()
        self._times: deque[float] = deque(maxlen=int(s.n_trials))
        self.stiffness_ = float(s.stiffness_init)
        self.completion_time_ = float(s.completion_time)
        self.in_trial_ = False
        self.distance_ = self.reference_ = self.lag_ = math.nan
        self._t0 = self._t_prev = 0.0
        self._start = (0.0, 0.0, 0.0)
        self._target = (0.0, 0.0, 0.0)
        self._u = (0.0, 0.0, 0.0)

    @property
    def completion_times_(self) -> tuple[float, ...]:
        return tuple(self._times)

    def _reach(self) -> float:
        sx, sy, sz = self._start
        tx, ty, tz = self._target
        return math.hypot(tx - sx, ty - sy, (tz - sz) * self._mask_z)

    def start_trial(
        self,
        t0: float,
        hand_pos: np.ndarray,
        target_pos: np.ndarray,
        hand_vel: np.ndarray | None = None,
    ) -> None:
        """Begin a reach from ``hand_pos`` to ``target_pos`` at time ``t0`` (s).

        ``hand_vel`` (m/s): a reach that starts on the way (re-planned toward a new
        target while the hand moves): the reference starts at the hand's speed toward
        the target instead of at rest, so the hand neither lags nor leads it at once.
        Called during a trial, it starts the trial again (the stiffness is kept).
        """
        if not math.isfinite(t0):
            raise ValueError(f"t0 must be finite, got {t0}")
        start, target = _xyz(hand_pos, "hand_pos"), _xyz(target_pos, "target_pos")
        if not all(math.isfinite(v) for v in start + target):
            raise ValueError("hand_pos and target_pos must be finite to start a trial")
        self._start, self._target = start, target
        self._t0 = self._t_prev = float(t0)
        d = self._reach()
        self._u = self._axis(start, d) if d > self._settings.min_distance else (0.0, 0.0, 0.0)
        speed = 0.0
        if hand_vel is not None:
            vx, vy, vz = _xyz(hand_vel, "hand_vel")
            ux, uy, uz = self._u
            speed = ux * vx + uy * vy + uz * vz
            if not math.isfinite(speed):
                raise ValueError("hand_vel must be finite")
        self._tracker.reset(self.completion_time_, velocity=speed)
        self.distance_, self.reference_, self.lag_ = d, d, 0.0
        self.in_trial_ = True

    def cap_stiffness(self, value: float) -> None:
        """``K_x <- min(K_x, value)``: drop what it grew beyond ``value`` (N/m, >= 0)."""
        v = float(value)
        if not (math.isfinite(v) and v >= 0.0):
            raise ValueError(f"the stiffness cap must be a finite number >= 0, got {value!r}")
        self.stiffness_ = min(self.stiffness_, v)

    def _axis(self, hand: tuple[float, float, float], dist: float) -> tuple[float, float, float]:
        tx, ty, tz = self._target
        hx, hy, hz = hand
        return ((tx - hx) / dist, (ty - hy) / dist, (tz - hz) * self._mask_z / dist)

    def update_target(self, target_pos: np.ndarray) -> None:
        """Move the target; the reference re-plans toward it from the next step."""
        target = _xyz(target_pos, "target_pos")
        if not all(math.isfinite(v) for v in target):
            raise ValueError("target_pos must be finite")
        self._target = target

    def step(
        self,
        t: float,
        hand_pos: np.ndarray,
        hand_vel: np.ndarray,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """The assistance force (robot frame, N, shape ``(3,)``) at time ``t``.

        Zero outside a trial and when the hand state is not finite (a NaN state
        neither moves the reference's clock backward nor adapts the stiffness).
        ``out`` is filled and returned when given (no allocation).
        """
        f = np.empty(3) if out is None else out
        f[0] = f[1] = f[2] = 0.0
        if not self.in_trial_:
            return f
        hx, hy, hz = hand_pos.tolist() if isinstance(hand_pos, np.ndarray) else hand_pos
        vx, vy, vz = hand_vel.tolist() if isinstance(hand_vel, np.ndarray) else hand_vel
        if not (
            math.isfinite(hx + hy + hz + vx + vy + vz) and math.isfinite(t)
        ):  # one sum catches NaN and inf in any component
            return f
        s = self._settings
        dt = t - self._t_prev
        reach = self._reach()
        if dt > 0.0:
            self._t_prev = t
            q1, q1_dot, _ = self._tracker.step(dt, reach)
        else:
            dt = 0.0
            q1, q1_dot = self._tracker.position_, self._tracker.velocity_
        x_r = reach - q1
        xr_dot = -q1_dot

        tx, ty, tz = self._target
        dz = (tz - hz) * self._mask_z
        x = math.hypot(tx - hx, ty - hy, dz)
        if x > s.min_distance:
            # at the target the direction is noise: keep the last one
            self._u = ((tx - hx) / x, (ty - hy) / x, dz / x)
        ux, uy, uz = self._u
        x_dot = -(ux * vx + uy * vy + uz * vz)
        lag = x - x_r

        if dt > 0.0:
            k = self.stiffness_ * math.exp(-s.forgetting * dt)
            if lag > s.lag_tolerance:
                k += s.stiffness_gain * dt * lag
            self.stiffness_ = min(k, s.stiffness_max)

        force = s.damping * (x_dot - xr_dot)
        if lag > 0.0:
            force += self.stiffness_ * lag
        if force < 0.0 and not s.allow_braking:
            force = 0.0
        self.distance_, self.reference_, self.lag_ = x, x_r, lag
        f[0], f[1], f[2] = force * ux, force * uy, force * uz
        return f

    @property
    def axis_(self) -> np.ndarray:
        """``u`` at the last step (a copy)."""
        return np.array(self._u)

    def end_trial(self, success: bool, t_end: float) -> None:
        """Close the trial; a success at ``t_end`` enters the ``t_f`` average."""
        if not self.in_trial_:
            raise ValueError("end_trial called outside a trial")
        self.in_trial_ = False
        if not success:
            return
        duration = float(t_end) - self._t0
        if not (math.isfinite(duration) and duration > 0.0):
            raise ValueError(f"t_end ({t_end}) must be after the trial start ({self._t0})")
        s = self._settings
        self._times.append(duration)
        mean = sum(self._times) / len(self._times)
        self.completion_time_ = min(max(mean, s.completion_time_min), s.completion_time_max)
