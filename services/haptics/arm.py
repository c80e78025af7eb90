"""A virtual arm on an admittance robot: the subject's hand driving the HapticMaster.

Pure and seeded (numpy's Generator for the noise; the per-tick math is scalar Python
so a 1 kHz loop stays cheap).

Robot (admittance rendering)
----------------------------
The end-effector is a point mass: ``(M + m_load) a = F_hand + F_assist - B v - m_load g ẑ``
with ``M = 3 kg`` and ``B = 4 N s/m``, the virtual mass and damping a HapticMaster
typically renders for reaching (light enough to move, heavy enough to be stable); the
load is the ball while it is carried (``m_load g`` pulls down; the inertial part
``m_load a`` comes from the left-hand side). Integration: semi-implicit Euler.

Hand (the subject)
------------------
After a reaction time (``0.18 + 0.2 I`` s) the subject plans a minimum-jerk reach
from where the hand is to the new target, over ``T = (0.25 + 1.5 D)(1 + 2.5 I)
(1 + 0.3 F)(1.3 - 0.375 E)`` s (Fitts-like in the distance ``D``, m; ``I`` impairment,
``F`` fatigue, ``E`` effort, all in [0, 1]; ``E = 0.8`` leaves it unchanged):

``r(s) = p0 + Δ φ(s) + d u b(s)``, ``φ = 10s³ - 15s⁴ + 6s⁵``, ``b = 16 s² (1 - s)²``,
``s = (t - t0) / T``: a path bowed sideways by ``d ~ N(0, (0.02 + 0.25 I) D)`` along
the horizontal perpendicular ``u`` (zero velocity and acceleration at both ends).
The muscle force is an inverse model of the robot plus feedback,

``F_cmd = (M + m_load) r̈ + (B + B_arm) ṙ + m_load g ẑ + Kp (r - p) + Kd (ṙ - v)``,

norm-limited to ``F_max = 40 (1 - 0.9 I)(0.4 + 0.6 E)(1 - 0.4 F)`` N, and the hand
exerts ``F_hand = sat(F_cmd) - B_arm v + F_tremor`` with the arm's own viscosity
``B_arm = 2 + 50 I`` N s/m (spasticity, co-contraction). Feedback
``Kp = 300 (1 - 0.6 I)`` N/m, ``Kd = 30 (1 - 0.6 I)`` N s/m. A healthy subject never
saturates and arrives on time; at ``I >= 0.7`` the limit ``F_max / (B + B_arm)``
(~0.3 m/s) makes the hand lag the plan, so an assistance force toward the target
makes it arrive sooner (its plan is also 2.75 times slower). Measured at 1 kHz: a
0.19 m reach takes 0.57 s healthy and 1.5-1.8 s at ``I = 0.8``; at task level 5 a
healthy subject catches every ball, ``I = 0.7`` about half, and with a 15 N
assistance toward the target nearly all. Tremor: ``A_p sin(2π f_p t + φ_i)`` per axis, the
pathological ``f_p ∈ [4, 6]`` Hz drawn per subject, ``A_p = 2 I (1 + 0.5 F)`` N
(~0.5 mm at 3 kg), plus a physiological 8-12 Hz component of 0.05 N.

Grasp
-----
``holding`` closes the hand after ``0.10 + 0.10 I`` s: the grip force rises along a
minimum-jerk profile over ``0.10 + 0.20 I`` s (within 0.1-0.3 s) to
``G = 12 (1 - 0.6 I)(0.5 + 0.5 E)(1 - 0.3 F)`` N, holds with Ornstein-Uhlenbeck noise
(tau 0.1 s, sd ``(0.03 + 0.10 I) G``), and on release falls to 0 over
``0.08 + 0.12 I`` s.

Sensor
------
Position + N(0, 20 µm), velocity + N(0, 1 mm/s), force + N(0, 0.1 N), grasp
+ N(0, 0.05 N) clipped at 0: a HapticMaster-class encoder, tachometer and strain-gauge
force sensor.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from common.messages import SubjectLatent

__all__ = ["ArmSettings", "SubjectState", "VirtualArm", "minimum_jerk"]

G = 9.81
_N_NOISE = 11  # normals per tick: 3 pos, 3 vel, 3 force, 1 grasp sensor, 1 grip OU
_BLOCK = 1024


def _unit(value: float, name: str) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return min(max(v, 0.0), 1.0)


@dataclass(frozen=True, slots=True)
class SubjectState:
    """What of the subject the arm expresses; every field in [0, 1] (clipped)."""

    impairment: float = 0.0
    effort: float = 0.8
    fatigue: float = 0.0
    arousal: float = 0.3

    def __post_init__(self) -> None:
        for name in ("impairment", "effort", "fatigue", "arousal"):
            object.__setattr__(self, name, _unit(getattr(self, name), name))

    @classmethod
    def from_latent(cls, latent: SubjectLatent) -> SubjectState:
        """The arm-relevant part of the virtual subject's latent state (ValueError if not
        finite). ``p_catch``/``p_place`` are not used: catching emerges from the physics."""
        return cls(latent.impairment, latent.effort, latent.fatigue, latent.arousal)


@dataclass(frozen=True, slots=True)
class ArmSettings:
    """The model's constants; see the module docstring for where each enters."""

    robot_mass_kg: float = 3.0
    robot_damping: float = 4.0
    arm_damping: float = 2.0
    arm_damping_impaired: float = 50.0
    f_max_n: float = 40.0
    kp: float = 300.0
    kd: float = 30.0
    mt_base_s: float = 0.25
    mt_per_m_s: float = 1.5
    reaction_s: float = 0.18
    deviation: float = 0.02
    deviation_impaired: float = 0.25
    tremor_hz: tuple[float, float] = (4.0, 6.0)
    tremor_n_impaired: float = 2.0
    physiological_tremor_hz: tuple[float, float] = (8.0, 12.0)
    physiological_tremor_n: float = 0.05
    grip_n: float = 12.0
    grip_rise_s: tuple[float, float] = (0.10, 0.30)  # healthy .. impairment 1
    grip_fall_s: tuple[float, float] = (0.08, 0.20)
    grip_noise: float = 0.03
    grip_noise_impaired: float = 0.10
    grip_noise_tau_s: float = 0.1
    arrive_tol_m: float = 0.02
    arrive_speed_m_s: float = 0.05
    pos_noise_m: float = 2e-5
    vel_noise_m_s: float = 1e-3
    force_noise_n: float = 0.1
    grasp_noise_n: float = 0.05

    def __post_init__(self) -> None:
        for name in (
            "robot_mass_kg", "f_max_n", "mt_per_m_s", "grip_n", "grip_noise_tau_s",
            "arrive_tol_m", "arrive_speed_m_s",
        ):  # fmt: skip
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        for name in ("tremor_hz", "physiological_tremor_hz", "grip_rise_s", "grip_fall_s"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
                raise ValueError(f"{name} must be (lo, hi) with 0 < lo <= hi, got {(lo, hi)}")


def minimum_jerk(s: float) -> tuple[float, float, float]:
    """``φ(s) = 10s³ - 15s⁴ + 6s⁵`` and its first two derivatives in ``s`` (clipped to
    [0, 1]: before the start and after the end the reference is at rest)."""
    if s <= 0.0:
        return 0.0, 0.0, 0.0
    if s >= 1.0:
        return 1.0, 0.0, 0.0
    s2 = s * s
    return (
        s2 * s * (10.0 - 15.0 * s + 6.0 * s2),
        30.0 * s2 * (1.0 - s) ** 2,
        60.0 * s * (1.0 - s) * (1.0 - 2.0 * s),
    )


class VirtualArm:
    """The hand and the robot's end-effector, stepped with :meth:`step`.

    Parameters
    ----------
    settings : ArmSettings
    subject : SubjectState
    rng : numpy.random.Generator
        Draws the subject's tremor, the path deviations and the noise.
    position : 3 floats
        Where the hand starts, at rest.
    """

    def __init__(
        self,
        settings: ArmSettings | None = None,
        subject: SubjectState | None = None,
        *,
        rng: np.random.Generator,
        position: Sequence[float] = (0.0, 0.10, 0.05),
    ) -> None:
        self.settings = settings if settings is not None else ArmSettings()
        self._rng = rng
        self.set_subject(subject if subject is not None else SubjectState())
        self.reset(position)

    # -- configuration --------------------------------------------------------

    def set_subject(self, subject: SubjectState) -> None:
        """Express ``subject`` from now on (the derived constants are computed once here)."""
        st = self.settings
        i, e, f = subject.impairment, subject.effort, subject.fatigue
        self.subject = subject
        self._f_max = st.f_max_n * (1 - 0.9 * i) * (0.4 + 0.6 * e) * (1 - 0.4 * f)
        self._b_arm = st.arm_damping + st.arm_damping_impaired * i
        self._kp = st.kp * (1 - 0.6 * i)
        self._kd = st.kd * (1 - 0.6 * i)
        self._mt_scale = (1 + 2.5 * i) * (1 + 0.3 * f) * (1.3 - 0.375 * e)
        self._reaction = st.reaction_s + 0.2 * i
        self._dev = st.deviation + st.deviation_impaired * i
        self._tremor_a = st.tremor_n_impaired * i * (1 + 0.5 * f)
        self._grip = st.grip_n * (1 - 0.6 * i) * (0.5 + 0.5 * e) * (1 - 0.3 * f)
        lo, hi = st.grip_rise_s
        self._grip_rise = lo + (hi - lo) * i
        lo, hi = st.grip_fall_s
        self._grip_fall = lo + (hi - lo) * i
        self._grip_sd = st.grip_noise + st.grip_noise_impaired * i
        self._grip_rt = 0.10 + 0.10 * i

    def reset(self, position: Sequence[float]) -> None:
        """At rest at ``position``, hand open, no plan; the subject's tremor is redrawn."""
        st = self.settings
        rng = self._rng
        self.x, self.y, self.z = (float(c) for c in position)
        self.vx = self.vy = self.vz = 0.0
        self.fx = self.fy = self.fz = 0.0  # the hand's force on the end-effector, N
        self.grasp = 0.0
        self.t = 0.0
        # the plan: from (p0) by (delta) bowed by (bow) over [t0, t0 + T]
        self._target: tuple[float, float, float] = (self.x, self.y, self.z)
        self._p0 = self._target
        self._delta = (0.0, 0.0, 0.0)
        self._bow = (0.0, 0.0, 0.0)
        self._t0 = 0.0
        self._T = 1.0
        self._pending: float | None = None  # when the pending re-plan starts
        # tremor: frequency per subject, phase per axis, a fixed direction mix
        self._w_p = 2 * math.pi * float(rng.uniform(*st.tremor_hz))
        self._w_h = 2 * math.pi * float(rng.uniform(*st.physiological_tremor_hz))
        self._ph_p = tuple(float(p) for p in rng.uniform(0, 2 * math.pi, 3))
        self._ph_h = tuple(float(p) for p in rng.uniform(0, 2 * math.pi, 3))
        # grip: state machine open -> delay -> rise -> hold -> fall -> open
        self._grip_on = False
        self._grip_t0 = 0.0  # start of the current rise/fall
        self._grip_from = 0.0
        self._grip_to = 0.0
        self._grip_dur = 1.0
        self._grip_ou = 0.0
        self._noise: list[list[float]] = []
        self._noise_i = 0
        self._row: list[float] = [0.0] * _N_NOISE

    # -- state ----------------------------------------------------------------

    @property
    def position(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.z)

    @property
    def velocity(self) -> tuple[float, float, float]:
        return (self.vx, self.vy, self.vz)

    @property
    def hand_force(self) -> tuple[float, float, float]:
        return (self.fx, self.fy, self.fz)

    @property
    def target(self) -> tuple[float, float, float]:
        return self._target

    @property
    def plan(self) -> tuple[float, float]:
        """The current reach's start and end times, s (an end of ``inf``: re-plan pending)."""
        if self._pending is not None:
            return self._pending, math.inf
        return self._t0, self._t0 + self._T

    @property
    def f_max(self) -> float:
        return self._f_max

    @property
    def arrived(self) -> bool:
        """The reach is over and the hand is still, within tolerance of the target."""
        st = self.settings
        if self._pending is not None or self.t < self._t0 + self._T:
            return False
        tx, ty, tz = self._target
        d2 = (self.x - tx) ** 2 + (self.y - ty) ** 2 + (self.z - tz) ** 2
        v2 = self.vx**2 + self.vy**2 + self.vz**2
        return d2 <= st.arrive_tol_m**2 and v2 <= st.arrive_speed_m_s**2

    # -- stepping -------------------------------------------------------------

    def step(
        self,
        dt: float,
        target: Sequence[float],
        assist: Sequence[float] = (0.0, 0.0, 0.0),
        *,
        holding: bool = False,
        load_kg: float = 0.0,
    ) -> None:
        """Advance ``dt`` s toward ``target`` with the robot adding ``assist`` (N).

        ``holding``: the subject keeps the hand closed (the ball is in it);
        ``load_kg``: the mass the robot renders on the end-effector (the carried ball).
        """
        st = self.settings
        t = self.t
        self._next_row()
        tx, ty, tz = float(target[0]), float(target[1]), float(target[2])
        ox, oy, oz = self._target
        if abs(tx - ox) + abs(ty - oy) + abs(tz - oz) > 1e-3:
            # a new target is acted on after the reaction time
            self._target = (tx, ty, tz)
            self._pending = t + self._reaction
        if self._pending is not None and t >= self._pending:
            self._replan(t)
        # reference r, ṙ, r̈ of the planned reach
        T = self._T
        phi, dphi, ddphi = minimum_jerk((t - self._t0) / T)
        s = min(max((t - self._t0) / T, 0.0), 1.0)
        u = s * (1.0 - s)
        b, db, ddb = 16.0 * u * u, 32.0 * u * (1.0 - 2.0 * s), 32.0 * (1.0 - 6.0 * s + 6.0 * s * s)
        if s <= 0.0 or s >= 1.0:
            db = ddb = 0.0
        iT, iT2 = 1.0 / T, 1.0 / (T * T)
        (px0, py0, pz0), (dx, dy, dz), (bx, by, bz) = self._p0, self._delta, self._bow
        m = st.robot_mass_kg + load_kg
        bb = st.robot_damping + self._b_arm
        kp, kd = self._kp, self._kd
        rvx = (dx * dphi + bx * db) * iT
        rvy = (dy * dphi + by * db) * iT
        rvz = (dz * dphi + bz * db) * iT
        cx = m * (dx * ddphi + bx * ddb) * iT2 + bb * rvx
        cy = m * (dy * ddphi + by * ddb) * iT2 + bb * rvy
        cz = m * (dz * ddphi + bz * ddb) * iT2 + bb * rvz + load_kg * G
        cx += kp * (px0 + dx * phi + bx * b - self.x) + kd * (rvx - self.vx)
        cy += kp * (py0 + dy * phi + by * b - self.y) + kd * (rvy - self.vy)
        cz += kp * (pz0 + dz * phi + bz * b - self.z) + kd * (rvz - self.vz)
        norm = math.sqrt(cx * cx + cy * cy + cz * cz)
        if norm > self._f_max:  # the muscles cannot give more
            k = self._f_max / norm
            cx, cy, cz = cx * k, cy * k, cz * k
        ap, ah = self._tremor_a, st.physiological_tremor_n
        wp, wh = self._w_p * t, self._w_h * t
        pp, ph = self._ph_p, self._ph_h
        b_arm = self._b_arm
        fx = cx - b_arm * self.vx + ap * math.sin(wp + pp[0]) + ah * math.sin(wh + ph[0])
        fy = cy - b_arm * self.vy + ap * math.sin(wp + pp[1]) + ah * math.sin(wh + ph[1])
        fz = cz - b_arm * self.vz + ap * math.sin(wp + pp[2]) + ah * math.sin(wh + ph[2])
        self.fx, self.fy, self.fz = fx, fy, fz
        # the robot: semi-implicit Euler (velocity first, then position with the new one)
        rb = st.robot_damping
        im = dt / m
        self.vx += (fx + float(assist[0]) - rb * self.vx) * im
        self.vy += (fy + float(assist[1]) - rb * self.vy) * im
        self.vz += (fz + float(assist[2]) - rb * self.vz - load_kg * G) * im
        self.x += self.vx * dt
        self.y += self.vy * dt
        self.z += self.vz * dt
        self._step_grip(t, dt, holding)
        self.t = t + dt

    def _replan(self, t: float) -> None:
        tx, ty, tz = self._target
        dx, dy, dz = tx - self.x, ty - self.y, tz - self.z
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        st = self.settings
        self._T = (st.mt_base_s + st.mt_per_m_s * dist) * self._mt_scale
        self._p0 = (self.x, self.y, self.z)
        self._delta = (dx, dy, dz)
        h = math.hypot(dx, dy)
        ux, uy = (-dy / h, dx / h) if h > 1e-6 else (1.0, 0.0)
        d = float(self._rng.normal(0.0, self._dev * dist))
        self._bow = (d * ux, d * uy, 0.0)
        self._t0 = t
        self._pending = None

    def _step_grip(self, t: float, dt: float, holding: bool) -> None:
        if holding and not self._grip_on:
            self._grip_on = True
            self._grip_t0, self._grip_from = t + self._grip_rt, self.grasp
            self._grip_to, self._grip_dur = self._grip, self._grip_rise
        elif not holding and self._grip_on:
            self._grip_on = False
            self._grip_t0, self._grip_from = t, self.grasp
            self._grip_to, self._grip_dur = 0.0, self._grip_fall
        phi = minimum_jerk((t - self._grip_t0) / self._grip_dur)[0]
        level = self._grip_from + (self._grip_to - self._grip_from) * phi
        # hold noise, Ornstein-Uhlenbeck, scaled by the level so an open hand is quiet
        a = math.exp(-dt / self.settings.grip_noise_tau_s)
        self._grip_ou = a * self._grip_ou + math.sqrt(1 - a * a) * self._row[10]
        self.grasp = max(level * (1.0 + self._grip_sd * self._grip_ou), 0.0)

    # -- noise and the sensor -------------------------------------------------

    def _next_row(self) -> list[float]:
        # one row of pre-drawn normals per step: a Generator call per number costs µs
        i = self._noise_i + 1
        if i >= len(self._noise):
            self._noise = self._rng.standard_normal((_BLOCK, _N_NOISE)).tolist()
            i = 0
        self._noise_i = i
        self._row = self._noise[i]
        return self._row

    def measure(self, out: np.ndarray | list[float]) -> None:
        """Write what the robot's sensors read (the 10 ``raw/haptic`` channels) into ``out``."""
        st = self.settings
        n = self._row
        sp, sv, sf = st.pos_noise_m, st.vel_noise_m_s, st.force_noise_n
        out[0] = self.x + sp * n[0]
        out[1] = self.y + sp * n[1]
        out[2] = self.z + sp * n[2]
        out[3] = self.vx + sv * n[3]
        out[4] = self.vy + sv * n[4]
        out[5] = self.vz + sv * n[5]
        out[6] = self.fx + sf * n[6]
        out[7] = self.fy + sf * n[7]
        out[8] = self.fz + sf * n[8]
        out[9] = max(self.grasp + st.grasp_noise_n * n[9], 0.0)
