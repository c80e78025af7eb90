"""Movement intention: where the patient means to go, from the robot's position and force.

Pure (the standard library only; the per-tick math is scalar Python so the 1 kHz
control loop stays cheap). :class:`IntentionFilter` is a processing unit with plain
inputs and outputs: :meth:`~IntentionFilter.set_targets` gives the candidate targets
(the baskets of the ball game while a ball is carried), :meth:`~IntentionFilter.update`
takes one robot sample and returns an :class:`Intention` (the predicted direction, the
most probable target, its probability, and whether it is decided).

Kalman filter (per axis ``j`` of the robot frame, :mod:`services.haptics.channels`)
-----------------------------------------------------------------------------
State ``s = (p, v, a)``: the end-effector's position, velocity and acceleration along
``j``. Transition over ``Δ = t_k − t_(k−1)``: constant acceleration driven by white
jerk of spectral density ``q`` (m²/s⁵)::

    s_k = A s_(k−1) + w,   A = [[1, Δ, Δ²/2], [0, 1, Δ], [0, 0, 1]],
    w ~ N(0, Q),           Q = q [[Δ⁵/20, Δ⁴/8, Δ³/6], [Δ⁴/8, Δ³/3, Δ²/2], [Δ³/6, Δ²/2, Δ]]

Measurements: the encoder's position, and the force sensor read through the robot's
admittance model. The robot renders a point mass (:mod:`services.haptics.arm`)::

    (M + m) a = F_hand + F_assist − B v − m g ẑ

(``M`` the rendered mass, ``B`` its damping, ``m`` the carried load, ``F_assist`` the
force the robot commanded over the tick). The sensor reads ``F_hand``, so the known
forces are moved to the measurement side::

    z_p = p + e_p,                               e_p ~ N(0, σ_p²)
    z_F = F_meas + F_assist − m g ẑ_j = B v + (M + m) a + e_F,   e_F ~ N(0, σ_F²)
    H = [[1, 0, 0], [0, B, M + m]],   R = diag(σ_p², σ_F²)

The force is a measurement of acceleration (and velocity): it shows the patient's push
the moment it starts, before the position has moved. (On the simulated robot the force
read with a sample is the one that accelerated the end-effector over the tick before
it: its semi-implicit Euler computes the hand's force from the state at the tick's
start. The model takes it as simultaneous; 1 ms of lag, harmless next to the 100 ms
look-ahead below.) ``σ_F`` covers the sensor noise
(0.1 N on the simulated robot) plus what the model leaves out on a real device (the
arm's own inertia between the sensor and the end-effector, the sensor's dynamics);
``σ_p`` is the encoder noise (20 µm). Predict and update are the standard equations
(the two measurements applied one after the other, which with a diagonal ``R`` is the
joint update exactly)::

    s⁻ = A s,  P⁻ = A P Aᵀ + Q
    for each row h of H with variance r:  S = h P⁻ hᵀ + r,  K = P⁻ hᵀ / S,
                                          s = s⁻ + K (z − h s⁻),  P = P⁻ − K S Kᵀ

Every axis has the same ``A``, ``Q``, ``H`` and ``R``, so they share one 3 × 3
covariance and one gain; the three axes differ only in their states. Once a full
cycle (predict, both updates) leaves ``P`` unchanged to 1e-13 relative, the next
samples with the same step and load reuse its gains without recomputing ``P`` (the
steady-state filter, identical to that precision) until a step, a load or a missing
measurement differs. A non-finite
position or force skips that measurement (the prediction goes on); once more than
``max_gap_s`` has passed since the last sample with a valid measurement (samples that
never came, or came with neither a position nor a force), the filter starts again, state
and evidence, from the next valid position.

``M`` and ``B`` must be the robot's: on the simulated robot ``ArmSettings.robot_mass_kg``
and ``robot_damping`` (:mod:`services.haptics.arm`); the haptics service builds the
filter's settings from the device's (:meth:`IntentionSettings.for_robot`).

Target posterior
----------------
The evidence is scored on what the *patient* drives, not on the net motion. The robot's
own push (``F_assist``, known) is taken out of the acceleration,
``a_p = a − F_assist/(M + m)``, and the predicted displacement over a short horizon
``h`` is ``d = v h + a_p h²/2``: where the hand would go over ``h`` if the assistance
stopped now (the force's lead enters through ``a_p``); its speed is ``|d|/h``. Scored
on the net motion, an assistance that has turned to one candidate confirms its own aim
with its push, and a patient who pushes against it stalls the hand and shows nothing.
With ``a_p`` the push shows at once: pushing with ``F`` against a hand carried at ``v``
wins once ``F/(M + m) > 2 v/h`` (6.4 N at 0.1 m/s). Without assistance ``a_p = a``.
(The velocity still holds what the assistance did before; taking out its whole past
contribution through the robot's admittance alone would credit the arm's own
viscosity to the patient, and turn any carried hand's direction around.)

For candidate target ``g_k`` with unit direction ``u_k = (g_k − p)/|g_k − p|`` the
direction of ``d`` is scored as a von Mises–Fisher observation of concentration ``κ``
around ``u_k``, ``log L_k = κ cos θ_k`` with ``cos θ_k = d·u_k/|d|``. Successive
samples at 1 kHz are far from independent, so the evidence is accumulated as a rate,
one independent look every ``τ_c`` (``ρ = κ/τ_c`` per second), weighted by how much
the hand moves, ``w = s²/(s² + s_0²)`` (a still hand's direction is noise)::

    ℓ_k ← e^(−λΔ) ℓ_k + ρ w cos θ_k Δ,      k = 0 .. K−1
    ℓ_∅ ← e^(−λΔ) ℓ_∅ + ρ w cos θ_∅ Δ        "none of them": a movement ``θ_∅`` off
    ℓ_i ← max(ℓ_i, max_j ℓ_j − C)             every hypothesis, the span
    P(k) = exp ℓ_k / (exp ℓ_∅ + Σ_i exp ℓ_i)  (uniform prior over the K + 1)

The "none of them" hypothesis wins while the hand heads more than ``θ_∅`` away from
every candidate, so a movement elsewhere decides nothing. ``λ`` lets old evidence
fade, and the span ``C`` bounds how far behind the best any hypothesis can fall, so a
change of mind has at most ``C`` to make up however long the first choice lasted
(without it, every second spent heading for one basket puts the other ~160 and ``∅``
~40 behind, and making that up takes about as long again, the assistance pushing
toward the abandoned basket all the while). ``C = 8`` caps the top probability at
``1/(1 + K e^−8)`` (0.9993 with two baskets), far above the threshold, and leaves the
first decision of a movement as it was (the losers are then within a few units of the
best). A sample on which no measurement was applied (no valid position nor force: the
state is only extrapolated) adds no evidence; the evidence only fades. The intended
target is ``argmax_k P(k)``; it is *decided* once its probability reaches
``threshold``. Candidates closer than ``min_distance_m`` to the hand get
``cos θ = 1`` (the hand is there).

Settings and the figures they give on the virtual arm are in
``services/haptics/README.md`` (``tests/bench/intention.py``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import NamedTuple

__all__ = ["NO_INTENTION", "Intention", "IntentionFilter", "IntentionSettings"]

G = 9.81


@dataclass(frozen=True, slots=True)
class IntentionSettings:
    """Constants of :class:`IntentionFilter` (SI units; see the module docstring)."""

    #: ``M``, kg: the mass the robot renders. The default is the simulated robot's
    #: (``ArmSettings.robot_mass_kg``); build from the robot with :meth:`for_robot`
    mass_kg: float = 3.0
    #: ``B``, N s/m: the robot's rendered damping (``ArmSettings.robot_damping``)
    damping: float = 4.0
    #: ``q``, m²/s⁵: spectral density of the white jerk
    jerk_psd: float = 1000.0
    #: ``σ_p``, m: position measurement noise
    position_sd_m: float = 2e-5
    #: ``σ_F``, N: force measurement noise (sensor + model error)
    force_sd_n: float = 0.5
    #: initial standard deviations of velocity (m/s) and acceleration (m/s²)
    velocity_sd0: float = 0.1
    acceleration_sd0: float = 2.0
    #: a gap between samples longer than this restarts the filter, s
    max_gap_s: float = 0.5
    #: ``h``, s: look-ahead of the predicted displacement
    horizon_s: float = 0.1
    #: ``s_0``, m/s: speed at which the evidence has half its weight
    speed_half_m_s: float = 0.05
    #: ``ρ = κ/τ_c``, 1/s: evidence per second of movement, per unit of cos θ
    evidence_rate: float = 80.0
    #: ``θ_∅``, degrees: heading further than this from every candidate is "none"
    null_angle_deg: float = 60.0
    #: ``λ``, 1/s: forgetting of old evidence
    forgetting: float = 0.5
    #: ``C``: no hypothesis's log-evidence falls more than this below the best one's
    #: (inf: unbounded, as before the span)
    evidence_span: float = 8.0
    #: ``P(k)`` at which the target is decided
    threshold: float = 0.9
    #: candidates nearer than this to the hand count as straight ahead, m
    min_distance_m: float = 0.01

    def __post_init__(self) -> None:
        positive = (
            "mass_kg", "jerk_psd", "position_sd_m", "force_sd_n", "velocity_sd0",
            "acceleration_sd0", "max_gap_s", "horizon_s", "speed_half_m_s",
        )  # fmt: skip
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        for name in ("damping", "evidence_rate", "forgetting", "min_distance_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a number >= 0, got {v!r}")
        if not self.evidence_span > 0:
            raise ValueError(f"evidence_span must be > 0 (inf: none), got {self.evidence_span!r}")
        if not 0 <= self.null_angle_deg <= 180:
            raise ValueError(f"null_angle_deg must lie in [0, 180], got {self.null_angle_deg}")
        if not 0 < self.threshold <= 1:
            raise ValueError(f"threshold must lie in (0, 1], got {self.threshold}")

    def for_robot(self, mass_kg: float, damping: float) -> IntentionSettings:
        """These settings with the robot's rendered mass (kg) and damping (N s/m)."""
        return replace(self, mass_kg=float(mass_kg), damping=float(damping))


class Intention(NamedTuple):
    """What the filter says after a sample (a tuple: cheap to make 1000 times a second)."""

    t: float
    #: unit vector of the patient's predicted movement (without the assistance's push,
    #: as the evidence is scored), robot frame; (0, 0, 0) while still
    direction: tuple[float, float, float]
    #: the most probable candidate (index into the targets), -1 without candidates
    target: int
    #: its posterior probability, NaN without candidates
    probability: float
    #: ``probability >= threshold``
    decided: bool
    #: the posterior of every candidate (the rest, ``1 - sum``, is "none of them")
    probabilities: tuple[float, ...] = ()


#: what the filter says before its first sample
NO_INTENTION = Intention(0.0, (0.0, 0.0, 0.0), -1, math.nan, False)


class IntentionFilter:
    """Kalman filter on position and force + a posterior over candidate targets.

    Parameters
    ----------
    settings : IntentionSettings, optional

    Attributes
    ----------
    position_, velocity_, acceleration_ : tuple of 3 floats
        The filtered state (NaN before the first valid sample).
    covariance_ : tuple of 3 tuples of 3 floats
        ``P`` of one axis (all axes share it), order ``(p, v, a)``.
    targets_ : tuple of 3-tuples
        The candidates.
    log_evidence_ : tuple of float
        ``ℓ_k`` per candidate, then ``ℓ_∅``.
    """

    def __init__(self, settings: IntentionSettings | None = None) -> None:
        self.settings = settings
        s = self._s = settings if settings is not None else IntentionSettings()
        self._q = s.jerk_psd
        self._rp = s.position_sd_m**2
        self._rf = s.force_sd_n**2
        self._cos_null = math.cos(math.radians(s.null_angle_deg))
        self._s0sq = s.speed_half_m_s**2
        self._still = 1e-3 * s.horizon_s
        self._threshold = s.threshold
        self._span = s.evidence_span
        self.targets_: tuple[tuple[float, float, float], ...] = ()
        self._ell: list[float] = [0.0]
        self.reset()

    # -- state ------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the movement: the filter restarts at the next valid sample and the
        posterior over the current candidates is uniform again."""
        self._started = False
        self._t = -math.inf
        self._t_meas = -math.inf  # the last sample with a valid measurement
        self._ua = (0.0, 0.0, 0.0)  # F_assist / (M + m) of the last sample, m/s²
        nan = math.nan
        self._x = [nan] * 9  # (p, v, a) of x, then of y, then of z
        self._p = (0.0,) * 6
        self._steady: tuple[float, float, tuple, tuple] | None = None  # dt, m, gains
        self._gain_p = self._gain_f = (0.0, 0.0, 0.0)
        self.reset_evidence()
        self.last_ = NO_INTENTION

    def reset_evidence(self) -> None:
        """Back to the uniform prior over the candidates (the Kalman state is kept)."""
        self._ell = [0.0] * (len(self.targets_) + 1)

    def set_targets(self, targets: Sequence[Sequence[float]]) -> None:
        """The candidate targets (m, robot frame); the posterior starts uniform."""
        out = []
        for i, g in enumerate(targets):
            if len(g) != 3 or not all(math.isfinite(float(c)) for c in g):
                raise ValueError(f"targets[{i}] must be 3 finite numbers, got {g!r}")
            out.append((float(g[0]), float(g[1]), float(g[2])))
        self.targets_ = tuple(out)
        self.reset_evidence()

    @property
    def position_(self) -> tuple[float, float, float]:
        x = self._x
        return (x[0], x[3], x[6])

    @property
    def velocity_(self) -> tuple[float, float, float]:
        x = self._x
        return (x[1], x[4], x[7])

    @property
    def acceleration_(self) -> tuple[float, float, float]:
        x = self._x
        return (x[2], x[5], x[8])

    @property
    def covariance_(self) -> tuple[tuple[float, float, float], ...]:
        p00, p01, p02, p11, p12, p22 = self._p
        return ((p00, p01, p02), (p01, p11, p12), (p02, p12, p22))

    @property
    def log_evidence_(self) -> tuple[float, ...]:
        return tuple(self._ell)

    # -- one sample -------------------------------------------------------------

    def update(
        self,
        t: float,
        position: Sequence[float],
        force: Sequence[float],
        *,
        assist: Sequence[float] = (0.0, 0.0, 0.0),
        load_kg: float = 0.0,
    ) -> Intention:
        """One robot sample at ``t`` (s): ``position`` (m) and the measured hand
        ``force`` (N); ``assist`` is the force the robot commanded over the tick that
        led to this sample, ``load_kg`` the load it renders. Returns the intention."""
        s = self._s
        px, py, pz = position[0], position[1], position[2]
        pos_ok = math.isfinite(px + py + pz)
        if not self._started or t - self._t_meas > s.max_gap_s:
            if not pos_ok:
                return self.last_
            if self._started:  # a gap without measurements: its evidence is stale too
                self.reset_evidence()
            self._start(float(t), float(px), float(py), float(pz))
            self.last_ = self._intention(t)
            return self.last_
        dt = t - self._t
        ax, ay, az = assist[0], assist[1], assist[2]
        zx = force[0] + ax
        zy = force[1] + ay
        zz = force[2] + az - load_kg * G
        force_ok = math.isfinite(zx + zy + zz)
        m = s.mass_kg + load_kg
        if math.isfinite(ax + ay + az):
            self._ua = (ax / m, ay / m, az / m)
        full = pos_ok and force_ok and dt > 0
        st = self._steady
        if full and st is not None and abs(dt - st[0]) <= 1e-9 * st[0] and m == st[1]:
            # the covariance has converged for this step and load: the same gains again
            self._steady_step(dt, m, st[2], st[3], px, py, pz, zx, zy, zz)
            self._t = t
        else:
            before = self._p
            if dt > 0:
                self._predict(dt)
                self._t = t
            if pos_ok:
                self._measure_position(float(px), float(py), float(pz))
            if force_ok:
                self._measure_force(m, float(zx), float(zy), float(zz))
            self._steady = None
            if full and all(
                abs(a - b) <= 1e-13 * abs(b) for a, b in zip(self._p, before, strict=True)
            ):
                self._steady = (dt, m, self._gain_p, self._gain_f)
        measured = pos_ok or force_ok
        if measured:
            self._t_meas = t
        if dt > 0 and self.targets_:
            self._evidence(dt, measured)
        self.last_ = self._intention(t)
        return self.last_

    def _steady_step(
        self, d: float, m: float, gp: tuple[float, float, float], gf: tuple[float, float, float],
        px: float, py: float, pz: float, zx: float, zy: float, zz: float,
    ) -> None:  # fmt: skip
        """Predict and both updates of the state with fixed gains (``P`` unchanged)."""
        h = 0.5 * d * d
        b = self._s.damping
        g0, g1, g2 = gp
        f0, f1, f2 = gf
        x = self._x
        for j, zp, zf in ((0, px, zx), (3, py, zy), (6, pz, zz)):
            x0, x1, x2 = x[j], x[j + 1], x[j + 2]
            x0 += d * x1 + h * x2
            x1 += d * x2
            e = zp - x0
            x0, x1, x2 = x0 + g0 * e, x1 + g1 * e, x2 + g2 * e
            e = zf - b * x1 - m * x2
            x[j], x[j + 1], x[j + 2] = x0 + f0 * e, x1 + f1 * e, x2 + f2 * e

    def _start(self, t: float, px: float, py: float, pz: float) -> None:
        s = self._s
        self._x = [px, 0.0, 0.0, py, 0.0, 0.0, pz, 0.0, 0.0]
        self._p = (self._rp, 0.0, 0.0, s.velocity_sd0**2, 0.0, s.acceleration_sd0**2)
        self._t = self._t_meas = t
        self._started = True
        self._steady = None
        self._ua = (0.0, 0.0, 0.0)

    def _predict(self, d: float) -> None:
        """``s⁻ = A s``, ``P⁻ = A P Aᵀ + Q`` (``P`` symmetric, kept as its 6 entries)."""
        h = 0.5 * d * d
        p00, p01, p02, p11, p12, p22 = self._p
        # the first two rows of A P (the third is P's own)
        a00 = p00 + d * p01 + h * p02
        a01 = p01 + d * p11 + h * p12
        a02 = p02 + d * p12 + h * p22
        a11 = p11 + d * p12
        a12 = p12 + d * p22
        q = self._q
        d2 = d * d
        d3 = d2 * d
        self._p = (
            a00 + d * a01 + h * a02 + q * d3 * d2 / 20.0,
            a01 + d * a02 + q * d2 * d2 / 8.0,
            a02 + q * d3 / 6.0,
            a11 + d * a12 + q * d3 / 3.0,
            a12 + q * d2 / 2.0,
            p22 + q * d,
        )
        x = self._x
        for j in (0, 3, 6):
            x1, x2 = x[j + 1], x[j + 2]
            x[j] += d * x1 + h * x2
            x[j + 1] = x1 + d * x2

    def _measure_position(self, px: float, py: float, pz: float) -> None:
        """The scalar update with ``h = (1, 0, 0)``, the same gain on every axis."""
        p00, p01, p02, p11, p12, p22 = self._p
        S = p00 + self._rp
        k0, k1, k2 = p00 / S, p01 / S, p02 / S
        self._gain_p = (k0, k1, k2)
        self._p = (
            p00 - k0 * p00, p01 - k0 * p01, p02 - k0 * p02,
            p11 - k1 * p01, p12 - k1 * p02, p22 - k2 * p02,
        )  # fmt: skip
        x = self._x
        for j, z in ((0, px), (3, py), (6, pz)):
            e = z - x[j]
            x[j] += k0 * e
            x[j + 1] += k1 * e
            x[j + 2] += k2 * e

    def _measure_force(self, m: float, zx: float, zy: float, zz: float) -> None:
        """The scalar update with ``h = (0, B, M + m)``."""
        b = self._s.damping
        p00, p01, p02, p11, p12, p22 = self._p
        b0 = b * p01 + m * p02  # P hᵀ
        b1 = b * p11 + m * p12
        b2 = b * p12 + m * p22
        S = b * b1 + m * b2 + self._rf
        k0, k1, k2 = b0 / S, b1 / S, b2 / S
        self._gain_f = (k0, k1, k2)
        self._p = (
            p00 - k0 * b0, p01 - k0 * b1, p02 - k0 * b2,
            p11 - k1 * b1, p12 - k1 * b2, p22 - k2 * b2,
        )  # fmt: skip
        x = self._x
        for j, z in ((0, zx), (3, zy), (6, zz)):
            e = z - b * x[j + 1] - m * x[j + 2]
            x[j] += k0 * e
            x[j + 1] += k1 * e
            x[j + 2] += k2 * e

    def _displacement(self) -> tuple[float, float, float]:
        """``d = v h + a_p h²/2``: the patient's, without the assistance's acceleration."""
        hz = self._s.horizon_s
        hh = 0.5 * hz * hz
        x = self._x
        ux, uy, uz = self._ua
        return (
            x[1] * hz + (x[2] - ux) * hh,
            x[4] * hz + (x[5] - uy) * hh,
            x[7] * hz + (x[8] - uz) * hh,
        )

    def _evidence(self, dt: float, measured: bool) -> None:
        s = self._s
        dx, dy, dz = self._displacement()
        n = math.sqrt(dx * dx + dy * dy + dz * dz)
        decay = math.exp(-s.forgetting * dt) if s.forgetting else 1.0
        ell = self._ell
        if not (measured and n > 0.0 and math.isfinite(n)):
            for i in range(len(ell)):
                ell[i] *= decay
            return
        speed = n / s.horizon_s
        s2 = speed * speed
        gain = s.evidence_rate * dt * s2 / (s2 + self._s0sq) / n
        x = self._x
        px, py, pz = x[0], x[3], x[6]
        dmin = s.min_distance_m
        for i, (gx, gy, gz) in enumerate(self.targets_):
            ux, uy, uz = gx - px, gy - py, gz - pz
            r = math.sqrt(ux * ux + uy * uy + uz * uz)
            c = n if r < dmin else (dx * ux + dy * uy + dz * uz) / r
            ell[i] = ell[i] * decay + gain * c
        ell[-1] = ell[-1] * decay + gain * n * self._cos_null
        floor = max(ell) - self._span
        for i, v in enumerate(ell):
            if v < floor:
                ell[i] = floor

    def _intention(self, t: float) -> Intention:
        dx, dy, dz = self._displacement()
        n = math.sqrt(dx * dx + dy * dy + dz * dz)
        moving = n > self._still  # faster than 1 mm/s
        direction = (dx / n, dy / n, dz / n) if moving else (0.0, 0.0, 0.0)
        if not self.targets_:
            return Intention(t, direction, -1, math.nan, False)
        ell = self._ell
        top = max(ell)
        exp = math.exp
        w = [exp(v - top) for v in ell]
        total = sum(w)
        probs = tuple([v / total for v in w[:-1]])
        p = max(probs)
        return Intention(t, direction, probs.index(p), p, p >= self._threshold, probs)
