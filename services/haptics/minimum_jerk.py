"""Minimum-jerk reference courses: the open-loop profile and its feedback form.

Open loop (Flash & Hogan 1985), written as the distance *still to go* to the target,
from ``x0`` at ``t0`` to 0 at ``tf``::

    tau   = clip((t - t0) / (tf - t0), 0, 1)
    x_r   = x0 (1 - 6 tau^5 + 15 tau^4 - 10 tau^3)
    x_r'  = -30 x0 (tau^4 - 2 tau^3 + tau^2) / T              T = tf - t0
    x_r'' = -60 x0 (2 tau^3 - 3 tau^2 + tau) / T^2

so ``x_r(t0) = x0``, ``x_r(tf) = 0`` and velocity and acceleration vanish at both ends
(and stay 0 outside ``[t0, tf]``).

Feedback form (Hoff & Arbib 1993): with the state ``Q = (distance travelled, its
velocity, its acceleration)`` and ``D = tf - t`` the time left, the jerk::

    Q''' = g0 (d - Q1) / D^3 - g1 Q2 / D^2 - g2 Q3 / D,     (g0, g1, g2) = (60, 36, 9)

is the initial jerk of the minimum-jerk path from the current state to ``(d, 0, 0)`` in
``D``; applied at every step it re-plans toward a target distance ``d`` that may move.

Integration. With ``e = d - Q1`` and ``s = D`` the closed loop is an Euler–Cauchy
equation ``s^3 e''' - g2 s^2 e'' + g1 s e' - g0 e = 0`` (derivatives in ``s``), solved by
``e = sum_i c_i s^m_i`` with ``m_i`` the roots of
``m(m-1)(m-2) - g2 m(m-1) + g1 m - g0``. For 60/36/9 they are 3, 4, 5: the quintic
itself. :class:`MinimumJerkTracker` (``method="exact"``) integrates that solution
exactly over each step with the target held for the step, so a fixed target gives the
open-loop profile to rounding; ``method="zoh"`` holds the jerk constant over the step
(exact integration of constant jerk), a first-order approximation that degrades as
``D`` approaches a few steps. Measured (1 s, 1 kHz, distance 0.3 m, max error over
the course relative to the distance): exact 60/36/9 1.0e-13, zoh 60/36/9 5.1e-4,
exact 1/1/1 0.77 (the 1/1/1 loop, exponents 0.38, 1, 2.62, is not minimum-jerk: it
lags far behind and is dragged onto the target only in the last instants).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "MINIMUM_JERK_GAINS",
    "MinimumJerkTracker",
    "minimum_jerk",
    "minimum_jerk_acceleration",
    "minimum_jerk_distance",
    "minimum_jerk_velocity",
]

MINIMUM_JERK_GAINS: tuple[float, float, float] = (60.0, 36.0, 9.0)


def _tau(t: ArrayLike, t0: float, tf: float) -> tuple[np.ndarray, float, np.ndarray]:
    if not tf > t0:
        raise ValueError(f"tf must be after t0, got t0={t0}, tf={tf}")
    t_arr = np.asarray(t, dtype=float)
    duration = float(tf - t0)
    raw = (t_arr - t0) / duration
    # the derivatives are 0 outside the course: mask them rather than rely on clipping
    inside = (raw > 0.0) & (raw < 1.0)
    return np.clip(raw, 0.0, 1.0), duration, inside


def minimum_jerk_distance(t: ArrayLike, x0: float, t0: float, tf: float) -> np.ndarray:
    """Distance still to go, ``x0 (1 - 6 tau^5 + 15 tau^4 - 10 tau^3)`` (vectorised)."""
    tau, _, _ = _tau(t, t0, tf)
    return x0 * (1.0 - tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2))


def minimum_jerk_velocity(t: ArrayLike, x0: float, t0: float, tf: float) -> np.ndarray:
    """Its time derivative, ``-30 x0 tau^2 (1 - tau)^2 / T`` (0 outside ``[t0, tf]``)."""
    tau, duration, inside = _tau(t, t0, tf)
    return np.where(inside, -30.0 * x0 * tau**2 * (1.0 - tau) ** 2 / duration, 0.0)


def minimum_jerk_acceleration(t: ArrayLike, x0: float, t0: float, tf: float) -> np.ndarray:
    """Second derivative, ``-60 x0 tau (1 - tau) (1 - 2 tau) / T^2`` (0 outside)."""
    tau, duration, inside = _tau(t, t0, tf)
    acc = -60.0 * x0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / duration**2
    return np.where(inside, acc, 0.0)


def minimum_jerk(
    t: ArrayLike, x0: float, t0: float, tf: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(distance to go, velocity, acceleration)`` of the open-loop course at ``t``."""
    return (
        minimum_jerk_distance(t, x0, t0, tf),
        minimum_jerk_velocity(t, x0, t0, tf),
        minimum_jerk_acceleration(t, x0, t0, tf),
    )


class MinimumJerkTracker:
    """Feedback minimum-jerk reference re-planned every step toward a target distance.

    Parameters
    ----------
    gains : (g0, g1, g2)
        Jerk law ``Q''' = g0 (d - Q1)/D^3 - g1 Q2/D^2 - g2 Q3/D``. Only (60, 36, 9) is
        minimum-jerk; other gains exist to show that.
    method : "exact" or "zoh"
        ``"exact"``: the closed loop's Euler–Cauchy solution over each step (needs
        distinct characteristic exponents); ``"zoh"``: constant jerk over the step.

    Once less than one step is left (``D <= dt``) the tracker stops re-planning and
    lands on the target with zero velocity and acceleration; afterwards it holds the
    target (following it if it moves, at zero velocity).

    Attributes
    ----------
    position_, velocity_, acceleration_ : float
        The state ``Q`` (distance travelled from the start and its derivatives).
    jerk_ : float
        The jerk law at the start of the last step.
    time_ : float
        Time since :meth:`reset`, s.
    exponents_ : tuple of complex
        The characteristic exponents ``m_i`` of the closed loop.
    """

    def __init__(
        self,
        gains: tuple[float, float, float] = MINIMUM_JERK_GAINS,
        method: Literal["exact", "zoh"] = "exact",
    ) -> None:
        self.gains = gains
        self.method = method
        if len(gains) != 3 or not all(math.isfinite(g) for g in gains):
            raise ValueError(f"gains must be three finite numbers, got {gains!r}")
        if method not in ("exact", "zoh"):
            raise ValueError(f"method must be 'exact' or 'zoh', got {method!r}")
        g0, g1, g2 = (float(g) for g in gains)
        # m(m-1)(m-2) - g2 m(m-1) + g1 m - g0 = m^3 - (3 + g2) m^2 + (2 + g2 + g1) m - g0
        roots = np.roots([1.0, -(3.0 + g2), 2.0 + g2 + g1, -g0])
        # np.roots is off by ~1e-14 for 60/36/9; snapping to the integers 3, 4, 5 keeps
        # the fixed-target course on the open-loop one to rounding
        near = np.round(roots.real)
        snap = (np.abs(roots - near) < 1e-9) & (near != 0.0)
        roots = np.where(snap, near, roots).astype(complex)
        self.exponents_: tuple[complex, ...] = tuple(complex(r) for r in roots)
        self._real = bool(np.all(np.abs(roots.imag) < 1e-12))
        self._m: list[complex] | list[float] = [
            (float(r.real) if self._real else complex(r)) for r in roots
        ]
        self._minv: list[list[complex]] | list[list[float]] = []
        if method == "exact":
            m = np.asarray(roots, dtype=complex)
            # b_i = c_i s^m_i solves sum b = e, sum m b = s Q2, sum m(m-1) b = -s^2 Q3
            basis = np.vstack([np.ones(3), m, m * (m - 1.0)])
            if np.linalg.cond(basis) > 1e8:
                raise ValueError(
                    f"gains {gains!r} give repeated characteristic exponents "
                    f"{self.exponents_}; use method='zoh'"
                )
            inv = np.linalg.inv(basis)
            self._minv = (
                [[float(v.real) for v in row] for row in inv]
                if self._real
                else [[complex(v) for v in row] for row in inv]
            )
        self.reset(1.0)

    def reset(
        self,
        completion_time: float,
        position: float = 0.0,
        velocity: float = 0.0,
        acceleration: float = 0.0,
    ) -> MinimumJerkTracker:
        """Start a course of ``completion_time`` seconds from the given state."""
        if not (math.isfinite(completion_time) and completion_time > 0.0):
            raise ValueError(f"completion_time must be > 0, got {completion_time}")
        if not all(math.isfinite(v) for v in (position, velocity, acceleration)):
            raise ValueError("the initial state must be finite")
        self.completion_time = float(completion_time)
        self.position_ = float(position)
        self.velocity_ = float(velocity)
        self.acceleration_ = float(acceleration)
        self.jerk_ = 0.0
        self.time_ = 0.0
        return self

    @property
    def remaining_time(self) -> float:
        """``D = tf - t``, s (negative after the end)."""
        return self.completion_time - self.time_

    @property
    def finished(self) -> bool:
        return self.time_ >= self.completion_time

    def step(self, dt: float, target_distance: float) -> tuple[float, float, float]:
        """Advance by ``dt`` toward ``target_distance`` (held over the step).

        Returns the reference ``(distance travelled, velocity, acceleration)``.
        """
        if not dt > 0.0:
            if dt == 0.0:
                return self.position_, self.velocity_, self.acceleration_
            raise ValueError(f"dt must be >= 0, got {dt}")
        d = float(target_distance)
        s0 = self.completion_time - self.time_
        self.time_ += dt
        # the jerk law and the Euler–Cauchy ratio blow up as D -> 0: land instead
        if s0 <= dt * (1.0 + 1e-9):
            self.jerk_ = 0.0
            self.position_, self.velocity_, self.acceleration_ = d, 0.0, 0.0
            return d, 0.0, 0.0
        q1, q2, q3 = self.position_, self.velocity_, self.acceleration_
        e = d - q1
        g0, g1, g2 = self.gains
        self.jerk_ = g0 * e / s0**3 - g1 * q2 / s0**2 - g2 * q3 / s0
        if self.method == "zoh":
            j = self.jerk_
            self.position_ = q1 + dt * (q2 + dt * (0.5 * q3 + dt * j / 6.0))
            self.velocity_ = q2 + dt * (q3 + 0.5 * dt * j)
            self.acceleration_ = q3 + dt * j
        else:
            s1 = s0 - dt
            r = s1 / s0
            rhs1 = s0 * q2
            rhs2 = -s0 * s0 * q3
            # unrolled over the three exponents: this runs at the device rate
            (m0, m1, m2), (w0, w1, w2) = self._m, self._minv
            b0 = (w0[0] * e + w0[1] * rhs1 + w0[2] * rhs2) * r**m0
            b1 = (w1[0] * e + w1[1] * rhs1 + w1[2] * rhs2) * r**m1
            b2 = (w2[0] * e + w2[1] * rhs1 + w2[2] * rhs2) * r**m2
            e1 = b0 + b1 + b2
            v1 = m0 * b0 + m1 * b1 + m2 * b2
            a1 = m0 * (m0 - 1.0) * b0 + m1 * (m1 - 1.0) * b1 + m2 * (m2 - 1.0) * b2
            if not self._real:
                e1, v1, a1 = e1.real, v1.real, a1.real  # type: ignore[union-attr]
            self.position_ = d - e1
            self.velocity_ = v1 / s1
            self.acceleration_ = -a1 / (s1 * s1)
        return self.position_, self.velocity_, self.acceleration_
