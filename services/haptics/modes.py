"""The fixed (non-adaptive) haptic force modes: catching and the tunnel.

All forces are in the robot frame (:mod:`services.haptics.channels`), N.

Catching (:class:`CatchingAssist`): a spring-damper pulling the hand to the catch
point whose strength rises as the ball comes in::

    a = clip(1 - d_ball / d_ball0, 0, 1)            d_ball: ball to catch point
    f = a (K (p_catch - p_hand) - B v_hand)

``d_ball0`` is the ball's distance when the throw started, so the pull is 0 at the
throw and full when the ball arrives; the damping is scaled with it so the hand is
not dragged at the start either.

Grasping is not a force and has no class here: the controller's ``grasping`` mode
changes what counts as holding the ball (:mod:`services.haptics.controller`).

Tunnel (:class:`Tunnel`): a centre line, a B-spline through the control points
(chord-length parameter, cubic with >= 4 points, otherwise of degree ``n - 1``),
sampled densely into a polyline for the closest-point projection. With ``r`` the
offset of the hand from its closest centre-line point perpendicular to the line,
``n = r / |r|`` and ``R`` the tunnel radius::

    f = -K (|r| - R) n - B max(v . n, 0) n           when |r| > R, else 0

The damping acts only on outward motion so the force always points back toward the
centre line and never holds a hand that is returning.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import make_interp_spline

__all__ = ["CatchingAssist", "Tunnel"]


def _finite_non_negative(name: str, v: float) -> float:
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"{name} must be a finite number >= 0, got {v}")
    return float(v)


def _vec3(v: ArrayLike, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {a.shape}")
    return a


class CatchingAssist:
    """Spring-damper to the catch point, stronger as the ball approaches."""

    def __init__(self, stiffness: float = 300.0, damping: float = 10.0) -> None:
        self.stiffness = stiffness
        self.damping = damping
        _finite_non_negative("stiffness", stiffness)
        _finite_non_negative("damping", damping)
        self.catch_point_ = np.zeros(3)
        self.initial_distance_ = math.nan
        self.scale_ = 0.0

    def start(self, catch_point: ArrayLike, ball_pos: ArrayLike) -> CatchingAssist:
        """A throw begins: the ball at ``ball_pos`` will arrive at ``catch_point``."""
        self.catch_point_ = _vec3(catch_point, "catch_point").copy()
        d0 = float(np.linalg.norm(_vec3(ball_pos, "ball_pos") - self.catch_point_))
        if not (math.isfinite(d0) and d0 > 0.0):
            raise ValueError(f"the ball must start away from the catch point, got {d0} m")
        self.initial_distance_ = d0
        self.scale_ = 0.0
        return self

    def update_catch_point(self, catch_point: ArrayLike) -> None:
        self.catch_point_[:] = _vec3(catch_point, "catch_point")

    def force(self, hand_pos: ArrayLike, hand_vel: ArrayLike, ball_pos: ArrayLike) -> np.ndarray:
        if math.isnan(self.initial_distance_):
            raise ValueError("call start() before force()")
        d = float(np.linalg.norm(_vec3(ball_pos, "ball_pos") - self.catch_point_))
        # a lost ball (NaN) keeps the last scale rather than snapping the pull on or off
        if math.isfinite(d):
            self.scale_ = min(max(1.0 - d / self.initial_distance_, 0.0), 1.0)
        f = self.stiffness * (self.catch_point_ - _vec3(hand_pos, "hand_pos"))
        f -= self.damping * _vec3(hand_vel, "hand_vel")
        f *= self.scale_
        return np.where(np.isfinite(f), f, 0.0)


class Tunnel:
    """Virtual tunnel around a B-spline centre line (see module doc).

    Parameters
    ----------
    control_points : (n, 3) array, n >= 2
        Points the centre line passes through, in order, m.
    radius : float
        Free half-width, m.
    stiffness, damping : float
        Wall impedance, N/m and N s/m.
    n_samples : int
        Polyline points for the projection; the polyline departs from the spline by
        ``h^2 kappa / 8`` (``h`` the spacing, ``kappa`` the curvature).
    """

    def __init__(
        self,
        control_points: ArrayLike,
        radius: float = 0.02,
        stiffness: float = 500.0,
        damping: float = 20.0,
        n_samples: int = 2000,
    ) -> None:
        self.control_points = control_points
        self.radius = radius
        self.stiffness = stiffness
        self.damping = damping
        self.n_samples = n_samples
        pts = np.asarray(control_points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
            raise ValueError(f"control_points must have shape (n >= 2, 3), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("control_points must be finite")
        _finite_non_negative("radius", radius)
        _finite_non_negative("stiffness", stiffness)
        _finite_non_negative("damping", damping)
        if int(n_samples) != n_samples or n_samples < 2:
            raise ValueError(f"n_samples must be an integer >= 2, got {n_samples}")
        chords = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        if np.any(chords <= 0.0):
            raise ValueError("consecutive control points must differ")
        u = np.concatenate([[0.0], np.cumsum(chords)])
        u /= u[-1]
        degree = min(3, len(pts) - 1)
        self.spline_ = make_interp_spline(u, pts, k=degree)
        self.degree_ = degree
        self.samples_ = self.spline_(np.linspace(0.0, 1.0, int(n_samples)))
        self._seg = np.diff(self.samples_, axis=0)
        self._seg_len2 = np.einsum("ij,ij->i", self._seg, self._seg)
        self.distance_ = 0.0

    def closest_point(self, p: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """The centre line's point closest to ``p`` and the unit tangent there."""
        p = _vec3(p, "p")
        rel = p - self.samples_[:-1]
        w = np.clip(np.einsum("ij,ij->i", rel, self._seg) / self._seg_len2, 0.0, 1.0)
        diff = rel - w[:, None] * self._seg
        i = int(np.argmin(np.einsum("ij,ij->i", diff, diff)))
        tangent = self._seg[i] / math.sqrt(self._seg_len2[i])
        return self.samples_[i] + w[i] * self._seg[i], tangent

    def force(self, hand_pos: ArrayLike, hand_vel: ArrayLike) -> np.ndarray:
        """The wall force on the hand: 0 inside the radius, toward the centre outside."""
        p, v = _vec3(hand_pos, "hand_pos"), _vec3(hand_vel, "hand_vel")
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            return np.zeros(3)
        c, tangent = self.closest_point(p)
        r = p - c
        r -= (r @ tangent) * tangent  # beyond the ends, only the perpendicular part counts
        dist = math.sqrt(float(r @ r))
        self.distance_ = dist
        if dist <= self.radius:
            return np.zeros(3)
        n = r / dist
        push = self.stiffness * (dist - self.radius) + self.damping * max(float(v @ n), 0.0)
        return -push * n
