"""The virtual walker: one simulated person walking in a gait robot (DESIGN §7).

A pure, seeded model (numpy only), the gait station's counterpart of
:class:`common.sim.subject.VirtualSubject`: the robot's settings (belt speed,
guidance force, body-weight support) set how much the walker is asked to do;
what it is asked relative to what it can do is its *challenge*; challenge drives
arousal and effort; effort and the walking drive its mechanical power, its
oxygen uptake and so its heart rate, breathing and skin; effort builds fatigue.
Used gymnasium-style: ``reset(seed=...)``, then ``step(dt, speed_kmh, guidance,
bws)`` returns a :class:`WalkerOutput`. Deterministic for a seed.

It also holds what every walker shares and the simulated Lokomat
(:mod:`services.gait.lokomat`) renders: the walking model (cadence and step length
from speed) and the normal-gait joint template. Every equation and constant, with
its source or "our choice", is in ``services/gait/README.md``.

Model (``v`` belt speed km/h, ``g`` guidance 0..1, ``b`` body-weight support 0..1,
``I`` impairment, ``F`` fatigue, ``E`` effort)
-----------------------------------------------------------------------------------
=================  ==============================================================
walking model      cadence ``c = sqrt(v_m/min / WR)`` steps/min, step length
                   ``L = sqrt(v_m/min * WR)`` m, walk ratio ``WR = 0.0065`` m per
                   step/min (Sekiya & Nagasaki 1998); stride frequency ``c / 120``
capability         ``v_cap = 4.5 (1 - 0.75 I)(1 - 0.3 F)`` km/h (comfortable speed)
demand             ``full = (v / v_cap)(1 - 0.5 b)``: what walking alone asks of
                   its capacity; the robot leaves it the share ``w = 1 - 0.75 g``;
                   ``need = w full``
challenge          ``x = (need - 0.5) / 0.2 + 3 max(0, v / v_cap - 1)``; the band
                   (flow) is ``|x| <= 1``
effort             first order, tau 8 s, to ``min(1, 0.95 sat(need)) (1 - give_up)``,
                   ``sat(n) = (1 - e^(-n/0.6)) / (1 - e^(-1/0.6))``, ``give_up =
                   sig(2.5 (x - 5.5))`` (as the arm subject: far above capability
                   it stops trying)
active fraction    ``a = min(1, E / full)``: the share of the joint torque the
                   gait needs that the walker produces itself
deviation          ``d = 0.8 I (1 - 0.4 E)`` paretic leg, ``0.3 d`` the other:
                   without guidance its knee and hip ranges shrink by ``d``
power              ``P = a sum_j D_j <w_j^2> + (0.3 + 0.7 a) m g (1 - b) dh 2 f``
                   (positive joint power, ``tau = a D w``; lifting the body
                   ``dh = 0.03 L`` twice a stride)
metabolic          ``M = P / (0.25 (1 - 0.2 F)) + 0.3 m E (1 + 0.5 I)`` W
oxygen uptake      ``VO2* = M / m * 60 / 20.1`` ml/kg/min above rest, through two
                   first-order lags in series, 10 s then ``30 (1 + I)`` s
heart rate         ``HR = rest + (HRmax - rest) tanh(VO2 / (VO2peak - 3.5))
                   + 20 hr_gain (A - 0.2) + 15 F``
arousal            the arm subject's: first order, tau 20 s, to
                   ``squash(0.2 + r (0.08 + sig(0.9 (x - 0.8)) - 0.2))``, OU noise
fatigue            the arm subject's ``dF/dt = f E (1 - F) - 0.1/min (1 - E) F``
=================  ==============================================================

The heart-rate model is deliberately not the estimator's
(``services/state_estimator/hr_model.py``: linear in speed and power through PT1,
DT2 and fatigue PT1 elements): here heart rate follows the oxygen uptake, a
nonlinear function of effort, power, impairment and fatigue through two lags in
series (an S-shaped, delayed rise with no overshoot of its own), mapped onto the
heart-rate reserve (saturating at HRmax), plus an arousal term and a cardiac drift
from the fatigue latent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import msgspec
import numpy as np

from common.messages import SubjectLatent
from common.sim.populations import Population, get_population
from common.sim.subject import (
    ANSWERS,
    AROUSAL_NOISE_SD,
    AROUSAL_REST,
    RECOVERY_PER_MIN,
    TAU_ANSWER_S,
    TAU_AROUSAL_S,
    TAU_EFFORT_S,
    TAU_SKIN_TEMP_S,
    Answer,
    _check_dt,
    _check_finite,
    _clip,
    _relax,
    _sig,
    _squash,
    answer_distribution,
    sample_subject,
)

__all__ = [
    "GAIT_TEMPLATE",
    "WALK_RATIO_M_PER_SPM",
    "GaitTemplate",
    "VirtualWalker",
    "WalkerOutput",
    "WalkerParams",
    "WalkerState",
    "cadence_spm",
    "step_length_m",
    "stride_frequency_hz",
]

Side = Literal["left", "right"]

# --- walking model -----------------------------------------------------------
#: step length over cadence, m per (step/min); about constant across speeds in
#: healthy adults (Sekiya & Nagasaki 1998, Gait Posture 7:225)
WALK_RATIO_M_PER_SPM = 0.0065
G = 9.81

# --- walker constants (see the module docstring and services/gait/README.md) --
V_CAP_HEALTHY_KMH = 4.5  # comfortable overground speed, healthy adults (Bohannon 1997)
CAP_IMPAIRMENT = 0.75
CAP_FATIGUE = 0.3
BWS_DEMAND = 0.5  # BWS b removes b * BWS_DEMAND of walking's demand
GUIDANCE_SHARE = 0.75  # full guidance takes over 75 % of the walker's share
NEED_OPT = 0.5  # the need in the middle of the band
NEED_BAND = 0.2  # need per unit of challenge
OVERSPEED_CHALLENGE = 3.0  # challenge per unit of speed above capability
EFFORT_SCALE = 0.6
DEVIATION_IMPAIRMENT = 0.8
DEVIATION_EFFORT = 0.4
DEVIATION_OTHER_LEG = 0.3
#: damping-like joint torque the reference gait needs, N m s/rad per kg of body mass
D_HIP_PER_KG = 0.04
D_KNEE_PER_KG = 0.01
LIFT_PER_STEP_LENGTH = 0.03  # vertical excursion of the centre of mass over step length
LIFT_BASE_SHARE = 0.3  # share of the lifting a passive walker still does
EFFICIENCY = 0.25  # muscular efficiency (Whipp & Wasserman 1969)
EFFICIENCY_FATIGUE = 0.2
ISO_W_PER_KG = 0.3  # stabilising, co-contraction: not joint work
ISO_IMPAIRMENT = 0.5
J_PER_ML_O2 = 20.1
VO2_REST = 3.5  # ml/kg/min, one MET
TAU_VO2_FAST_S = 10.0
TAU_VO2_S = 30.0  # healthy primary phase; (1 + I) times longer after stroke
HR_AROUSAL_BPM = 20.0
HR_DRIFT_BPM = 15.0  # cardiovascular drift at full fatigue (Coyle & Gonzalez-Alonso 2001)
TAU_SWEAT_S = 300.0


def _speed_m_min(speed_kmh: float) -> float:
    return max(0.0, speed_kmh) * 1000.0 / 60.0


def cadence_spm(speed_kmh: float, walk_ratio: float = WALK_RATIO_M_PER_SPM) -> float:
    """Steps per minute at ``speed_kmh``: ``sqrt(v / WR)`` (0 at rest)."""
    return math.sqrt(_speed_m_min(speed_kmh) / walk_ratio)


def step_length_m(speed_kmh: float, walk_ratio: float = WALK_RATIO_M_PER_SPM) -> float:
    """Step length, m, at ``speed_kmh``: ``sqrt(v WR)``."""
    return math.sqrt(_speed_m_min(speed_kmh) * walk_ratio)


def stride_frequency_hz(speed_kmh: float, walk_ratio: float = WALK_RATIO_M_PER_SPM) -> float:
    """Gait cycles (strides, two steps) per second at ``speed_kmh``."""
    return cadence_spm(speed_kmh, walk_ratio) / 120.0


# --- the normal-gait template ------------------------------------------------
#: knots (phase, degrees) of normal sagittal kinematics, phase 0 = heel strike of
#: that leg, flexion positive; read off the normal adult curves (Winter 2009,
#: Biomechanics and Motor Control of Human Movement; Perry & Burnfield 2010)
HIP_KNOTS: tuple[tuple[float, float], ...] = (
    (0.0, 28.0), (0.1, 26.0), (0.25, 12.0), (0.4, -3.0), (0.52, -10.0),
    (0.62, -2.0), (0.75, 20.0), (0.87, 30.0),
)  # fmt: skip
KNEE_KNOTS: tuple[tuple[float, float], ...] = (
    (0.0, 3.0), (0.06, 10.0), (0.15, 18.0), (0.25, 12.0), (0.38, 5.0), (0.48, 8.0),
    (0.6, 38.0), (0.72, 60.0), (0.82, 45.0), (0.92, 12.0),
)  # fmt: skip
#: the hip's neutral angle the walker's reduced range shrinks toward, degrees
HIP_OFFSET_DEG = 10.0
TEMPLATE_POINTS = 2048


def _periodic_spline(
    knots: tuple[tuple[float, float], ...], n: int
) -> tuple[np.ndarray, np.ndarray]:
    """A periodic cubic spline through ``knots`` sampled at ``n`` phases: values, d/dphase.

    Solved here (a cyclic tridiagonal system, dense: a few knots) so the core needs no scipy.
    """
    x = np.array([k[0] for k in knots] + [1.0])
    y = np.array([k[1] for k in knots] + [knots[0][1]])
    m = len(knots)
    h = np.diff(x)
    a = np.zeros((m, m))
    r = np.zeros(m)
    for i in range(m):  # second derivatives M_i at knots 0..m-1, periodic
        hp, hn = h[i - 1], h[i]
        a[i, (i - 1) % m] += hp / 6.0
        a[i, i] += (hp + hn) / 3.0
        a[i, (i + 1) % m] += hn / 6.0
        r[i] = (y[i + 1] - y[i]) / hn - (y[i] - y[i - 1 if i else m - 1]) / hp
    mm = np.linalg.solve(a, r)
    mm = np.append(mm, mm[0])
    p = np.arange(n) / n
    j = np.clip(np.searchsorted(x, p, side="right") - 1, 0, m - 1)
    t0, t1, hj = p - x[j], x[j + 1] - p, h[j]
    val = (
        mm[j] * t1**3 / (6 * hj)
        + mm[j + 1] * t0**3 / (6 * hj)
        + (y[j] / hj - mm[j] * hj / 6) * t1
        + (y[j + 1] / hj - mm[j + 1] * hj / 6) * t0
    )
    der = (
        -mm[j] * t1**2 / (2 * hj)
        + mm[j + 1] * t0**2 / (2 * hj)
        - (y[j] / hj - mm[j] * hj / 6)
        + (y[j + 1] / hj - mm[j + 1] * hj / 6)
    )
    return val, der


@dataclass(frozen=True, slots=True)
class GaitTemplate:
    """The reference joint angles over one gait cycle, tabulated.

    ``hip``, ``knee``: degrees at phases ``k / n``; ``dhip``, ``dknee``: their
    derivatives, degrees per cycle. ``hip2``, ``knee2``: the cycle means of the
    squared derivatives, rad² per cycle² (the mean joint power of a damping-like
    torque).
    """

    hip: np.ndarray
    knee: np.ndarray
    dhip: np.ndarray
    dknee: np.ndarray
    hip2: float
    knee2: float

    @classmethod
    def build(cls, n: int = TEMPLATE_POINTS) -> GaitTemplate:
        hip, dhip = _periodic_spline(HIP_KNOTS, n)
        knee, dknee = _periodic_spline(KNEE_KNOTS, n)
        return cls(
            hip=hip,
            knee=knee,
            dhip=dhip,
            dknee=dknee,
            hip2=float(np.mean(np.deg2rad(dhip) ** 2)),
            knee2=float(np.mean(np.deg2rad(dknee) ** 2)),
        )

    def at(self, phase: float) -> tuple[float, float, float, float]:
        """``(hip, knee, dhip, dknee)`` at ``phase`` (cycles, any real), linear between points."""
        n = len(self.hip)
        u = (phase % 1.0) * n
        i = int(u)
        fr = u - i
        i %= n
        j = (i + 1) % n
        return (
            self.hip[i] + fr * (self.hip[j] - self.hip[i]),
            self.knee[i] + fr * (self.knee[j] - self.knee[i]),
            self.dhip[i] + fr * (self.dhip[j] - self.dhip[i]),
            self.dknee[i] + fr * (self.dknee[j] - self.dknee[i]),
        )


GAIT_TEMPLATE = GaitTemplate.build()


# --- the individual ----------------------------------------------------------


#: what a walker takes over from an arm subject (:meth:`WalkerParams.from_subject`)
_FROM_SUBJECT = (
    "rest_hr_bpm", "rest_hrv_scale", "rest_lf_hf", "rest_scl_us", "rest_resp_bpm",
    "rest_skin_temp_c", "arousal_reactivity", "fatigue_rate_per_min", "answer_noise",
    "hr_gain", "eda_gain", "resp_gain", "temp_gain",
)  # fmt: skip


class WalkerParams(msgspec.Struct, frozen=True, kw_only=True):
    """One walker: what stays fixed for a simulated person in the gait robot.

    Draw one with :meth:`sample` (from a :mod:`common.sim.populations` preset, so the
    resting physiology follows the arm subject's), derive one from an arm subject with
    :meth:`from_subject`, or build one by hand.

    Parameters
    ----------
    subject, population : str
    seed : int
        Seeds the walker's own generator (arousal fluctuations, answers).
    impairment : float
        Gait impairment in [0, 1] (0 healthy, 1 severe).
    body_mass_kg, age_years : float
    paretic_side : "left" or "right"
        The leg the impairment shows on (the other deviates 0.3 as much).
    rest_hr_bpm, rest_hrv_scale, rest_lf_hf, rest_scl_us, rest_resp_bpm, rest_skin_temp_c
        Resting physiology, as :class:`~common.sim.subject.SubjectParams`.
    hr_max_bpm : float
        Maximal heart rate; NaN (the default): ``208 - 0.7 age`` (Tanaka et al. 2001).
    vo2_peak_ml_kg_min : float
        Peak oxygen uptake; NaN (the default): ``32 (1 - 0.5 impairment)`` (healthy 60-year-olds
        about 30, after stroke 8-22: Billinger et al. 2014, AHA statement).
    arousal_reactivity, fatigue_rate_per_min, answer_noise : float
        As :class:`~common.sim.subject.SubjectParams`.
    hr_gain, eda_gain, resp_gain, temp_gain : float
        How strongly each signal responds to arousal (1 typical, 0 flat).
    walk_ratio : float
        Step length over cadence, m per step/min.
    """

    subject: str
    population: str
    seed: int
    impairment: float
    body_mass_kg: float = 75.0
    age_years: float = 60.0
    paretic_side: Side = "left"
    rest_hr_bpm: float = 70.0
    rest_hrv_scale: float = 1.0
    rest_lf_hf: float = 1.5
    rest_scl_us: float = 6.0
    rest_resp_bpm: float = 15.0
    rest_skin_temp_c: float = 33.0
    hr_max_bpm: float = math.nan
    vo2_peak_ml_kg_min: float = math.nan
    arousal_reactivity: float = 1.0
    fatigue_rate_per_min: float = 0.03
    answer_noise: float = 0.08
    hr_gain: float = 1.0
    eda_gain: float = 1.0
    resp_gain: float = 1.0
    temp_gain: float = 1.0
    walk_ratio: float = WALK_RATIO_M_PER_SPM

    def __post_init__(self) -> None:
        _check_finite("impairment", self.impairment, 0.0, 1.0)
        _check_finite("body_mass_kg", self.body_mass_kg, 20.0, 250.0)
        _check_finite("age_years", self.age_years, 10.0, 110.0)
        if self.paretic_side not in ("left", "right"):
            raise ValueError(f"paretic_side must be 'left' or 'right', got {self.paretic_side!r}")
        _check_finite("rest_hr_bpm", self.rest_hr_bpm, 20.0, 200.0)
        _check_finite("rest_hrv_scale", self.rest_hrv_scale, 1e-3, 10.0)
        _check_finite("rest_lf_hf", self.rest_lf_hf, 1e-3, 100.0)
        _check_finite("rest_scl_us", self.rest_scl_us, 1e-3, 100.0)
        _check_finite("rest_resp_bpm", self.rest_resp_bpm, 2.0, 60.0)
        _check_finite("rest_skin_temp_c", self.rest_skin_temp_c, 15.0, 42.0)
        _check_finite("hr_max", self.hr_max, self.rest_hr_bpm + 10.0, 230.0)
        _check_finite("vo2_peak", self.vo2_peak, VO2_REST + 1.0, 90.0)
        _check_finite("arousal_reactivity", self.arousal_reactivity, 0.0, 10.0)
        _check_finite("fatigue_rate_per_min", self.fatigue_rate_per_min, 0.0, 10.0)
        _check_finite("answer_noise", self.answer_noise, 0.0, 1.0)
        for name in ("hr_gain", "eda_gain", "resp_gain", "temp_gain"):
            _check_finite(name, getattr(self, name), -5.0, 5.0)
        _check_finite("walk_ratio", self.walk_ratio, 0.002, 0.02)

    @property
    def hr_max(self) -> float:
        """Maximal heart rate, bpm: ``hr_max_bpm``, or ``208 - 0.7 age`` when NaN."""
        if math.isnan(self.hr_max_bpm):
            return 208.0 - 0.7 * self.age_years
        return self.hr_max_bpm

    @property
    def vo2_peak(self) -> float:
        """Peak oxygen uptake, ml/kg/min: ``vo2_peak_ml_kg_min``, or ``32 (1 - 0.5 I)``."""
        if math.isnan(self.vo2_peak_ml_kg_min):
            return 32.0 * (1.0 - 0.5 * self.impairment)
        return self.vo2_peak_ml_kg_min

    @classmethod
    def from_subject(
        cls,
        subject: object,
        *,
        body_mass_kg: float = 75.0,
        age_years: float = 60.0,
        paretic_side: Side = "left",
    ) -> WalkerParams:
        """The walker with an arm subject's (:class:`~common.sim.subject.SubjectParams`)
        impairment, resting physiology, reactivity, fatigue rate, answer noise and gains."""
        p = subject
        return cls(
            subject=p.subject,  # type: ignore[attr-defined]
            population=p.population,  # type: ignore[attr-defined]
            seed=p.seed,  # type: ignore[attr-defined]
            impairment=p.impairment,  # type: ignore[attr-defined]
            body_mass_kg=body_mass_kg,
            age_years=age_years,
            paretic_side=paretic_side,
            **{name: getattr(p, name) for name in _FROM_SUBJECT},
        )

    @classmethod
    def sample(cls, population: str | Population, seed: int | None = None) -> WalkerParams:
        """Draw a walker from a population preset: the arm subject's draw (same seed, same
        person), then body mass ``N(75, 12)`` kg in [45, 120] and age (healthy ``N(50, 15)``
        in [20, 85], stroke ``N(63, 10)`` in [30, 90]) and the paretic side."""
        pop = population if isinstance(population, Population) else get_population(population)
        rng = np.random.default_rng(seed)
        sp = sample_subject(pop, rng)
        mass = float(np.clip(75.0 + 12.0 * rng.standard_normal(), 45.0, 120.0))
        if pop.name == "healthy":
            age = float(np.clip(50.0 + 15.0 * rng.standard_normal(), 20.0, 85.0))
        else:
            age = float(np.clip(63.0 + 10.0 * rng.standard_normal(), 30.0, 90.0))
        side: Side = "left" if rng.random() < 0.5 else "right"
        return cls.from_subject(sp, body_mass_kg=mass, age_years=age, paretic_side=side)


@dataclass(slots=True)
class WalkerState:
    """The walker's mutable latent state (one place, as DESIGN §10 asks)."""

    sim_time_s: float = 0.0
    arousal: float = AROUSAL_REST
    effort: float = 0.0
    fatigue: float = 0.0
    vo2_fast: float = 0.0  # ml/kg/min above rest, first lag
    vo2: float = 0.0  # ml/kg/min above rest, second lag: what heart rate follows
    sweat: float = 0.0  # 0..1, slow thermoregulatory sweating
    skin_temp_c: float = 33.0
    challenge_sum: float = 0.0
    challenge_weight: float = 0.0
    walking_s: float = 0.0


class WalkerOutput(msgspec.Struct, frozen=True, kw_only=True):
    """What :meth:`VirtualWalker.step` returns: the walker after the step.

    ``speed_kmh``, ``guidance``, ``bws``: the conditions of the step.
    ``capability_kmh``: its comfortable speed now; ``need``: the share of its capacity it
    is asked for; ``challenge``: in band units (``|x| <= 1`` the band, + too hard);
    ``active_fraction``: the share of the needed joint torque it produces;
    ``deviation_paretic`` / ``deviation_other``: how far its own joint ranges shrink
    without guidance (0..1); ``power_w``: its mean mechanical power (joints + lifting),
    ``metabolic_w`` its net metabolic power; ``vo2_ml_kg_min``: oxygen uptake above
    rest; the rest is the physiology the simulated amplifier should express (the arm
    subject's names and units).
    """

    sim_time_s: float
    speed_kmh: float
    guidance: float
    bws: float
    capability_kmh: float
    need: float
    challenge: float
    arousal: float
    effort: float
    fatigue: float
    active_fraction: float
    deviation_paretic: float
    deviation_other: float
    power_w: float
    metabolic_w: float
    vo2_ml_kg_min: float
    heart_rate_bpm: float
    hrv_scale: float
    lf_hf_ratio: float
    scl_us: float
    scr_rate_per_min: float
    scr_amplitude_us: float
    resp_rate_bpm: float
    resp_depth: float
    skin_temp_c: float


class VirtualWalker:
    """A simulated person walking in the gait robot, stepped in simulated time.

    Parameters
    ----------
    params : WalkerParams
    noise : float
        Scales the arousal fluctuations (0: a deterministic ODE; answers stay random).

    Examples
    --------
    >>> w = VirtualWalker(WalkerParams.sample("chronic_stroke", seed=1))
    >>> out = w.reset(seed=1)
    >>> for _ in range(600):
    ...     out = w.step(0.1, speed_kmh=1.8, guidance=0.6, bws=0.3)
    >>> out.heart_rate_bpm > w.params.rest_hr_bpm
    True
    """

    def __init__(self, params: WalkerParams, *, noise: float = 1.0) -> None:
        if not isinstance(params, WalkerParams):
            raise TypeError(f"params must be WalkerParams, got {type(params).__name__}")
        self.params = params
        _check_finite("noise", noise, 0.0, math.inf)
        self.noise = float(noise)
        self.rng = np.random.default_rng(params.seed)
        self.state = WalkerState()
        self._last: WalkerOutput
        self.reset()

    # --- control ---------------------------------------------------------------

    def reset(self, *, seed: int | None = None) -> WalkerOutput:
        """Back to the rested start, standing still (speed 0, full guidance, no support).

        ``seed`` reseeds the walker's generator; None keeps it running (as gymnasium does).
        """
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.state = WalkerState(skin_temp_c=self.params.rest_skin_temp_c)
        self._last = self._output(0.0, 1.0, 0.0)
        return self._last

    @property
    def output(self) -> WalkerOutput:
        """The output of the last step (or of the reset)."""
        return self._last

    # --- derived quantities ----------------------------------------------------

    def capability_kmh(self) -> float:
        """The speed (km/h) the walker could walk at comfortably on its own, now."""
        p = self.params
        return (
            V_CAP_HEALTHY_KMH
            * (1.0 - CAP_IMPAIRMENT * p.impairment)
            * (1.0 - CAP_FATIGUE * self.state.fatigue)
        )

    def demand(self, speed_kmh: float, guidance: float, bws: float) -> tuple[float, float, float]:
        """``(full, need, challenge)`` at these settings (see the module docstring)."""
        ratio = speed_kmh / self.capability_kmh()
        full = ratio * (1.0 - BWS_DEMAND * bws)
        need = full * (1.0 - GUIDANCE_SHARE * guidance)
        x = (need - NEED_OPT) / NEED_BAND + OVERSPEED_CHALLENGE * max(0.0, ratio - 1.0)
        return full, need, x

    @property
    def recent_challenge(self) -> float:
        """Challenge averaged over recent walking (tau 60 s); the current one if none yet."""
        s = self.state
        if s.challenge_weight <= 0.0:
            return self._last.challenge
        return s.challenge_sum / s.challenge_weight

    def answer_probabilities(self) -> dict[Answer, float]:
        """Probabilities of "harder" / "easier" / "same", from the recent challenge.

        The arm subject's ordered logit (band 1, temperature ``0.25 + answer_noise``,
        a uniform lapse of probability ``answer_noise``).
        """
        return answer_distribution(self.recent_challenge, 1.0, self.params.answer_noise)

    def answer(self, rng: np.random.Generator | None = None) -> Answer:
        """Answer "should it be harder or easier?" (the walker's own generator by default)."""
        probs = self.answer_probabilities()
        u = float((self.rng if rng is None else rng).random())
        acc = 0.0
        for a in ANSWERS:
            acc += probs[a]
            if u < acc:
                return a
        return ANSWERS[-1]

    # --- dynamics --------------------------------------------------------------

    def step(self, dt: float, speed_kmh: float, guidance: float, bws: float) -> WalkerOutput:
        """Walk ``dt`` seconds at belt speed ``speed_kmh`` (>= 0), ``guidance`` and ``bws``
        (fractions in [0, 1]); returns the walker after the step.

        Raises
        ------
        ValueError
            For a non-positive ``dt`` or an input that is not finite or out of range.
        """
        _check_dt(dt)
        _check_finite("speed_kmh", speed_kmh, 0.0, 10.0)
        _check_finite("guidance", guidance, 0.0, 1.0)
        _check_finite("bws", bws, 0.0, 1.0)
        dt, v, g, b = float(dt), float(speed_kmh), float(guidance), float(bws)
        s, p = self.state, self.params

        _, need, x = self.demand(v, g, b)
        walking = v > 0.0
        if walking:
            h = 0.08 + _sig(0.9 * (x - 0.8))
            a_target = _squash(AROUSAL_REST + p.arousal_reactivity * (h - AROUSAL_REST))
            sat = (1.0 - math.exp(-need / EFFORT_SCALE)) / (1.0 - math.exp(-1.0 / EFFORT_SCALE))
            e_target = min(1.0, 0.95 * sat) * (1.0 - _sig(2.5 * (x - 5.5)))
            k = 1.0 - math.exp(-dt / TAU_ANSWER_S)
            s.challenge_sum += (x - s.challenge_sum) * k
            s.challenge_weight += (1.0 - s.challenge_weight) * k
            s.walking_s += dt
        else:
            a_target, e_target = AROUSAL_REST, 0.0

        s.arousal = _clip(
            _relax(s.arousal, a_target, dt, TAU_AROUSAL_S) + self._fluctuation(dt), 0.0, 1.0
        )
        s.effort = _clip(_relax(s.effort, e_target, dt, TAU_EFFORT_S), 0.0, 1.0)

        gain = p.fatigue_rate_per_min / 60.0 * s.effort
        loss = RECOVERY_PER_MIN / 60.0 * (1.0 - s.effort)
        rate = gain + loss
        if rate > 0.0:
            f_inf = gain / rate
            s.fatigue = _clip(f_inf + (s.fatigue - f_inf) * math.exp(-rate * dt), 0.0, 1.0)

        # oxygen uptake: the metabolic power of this step through two lags in series
        metabolic = self._power(v, g, b)[1]
        vo2_target = metabolic / p.body_mass_kg * 60.0 / J_PER_ML_O2
        s.vo2_fast = _relax(s.vo2_fast, vo2_target, dt, TAU_VO2_FAST_S)
        s.vo2 = _relax(s.vo2, s.vo2_fast, dt, TAU_VO2_S * (1.0 + p.impairment))
        frac = s.vo2 / (p.vo2_peak - VO2_REST)
        s.sweat = _relax(s.sweat, min(1.0, frac), dt, TAU_SWEAT_S)
        a = s.arousal - AROUSAL_REST
        target_temp = p.rest_skin_temp_c - p.temp_gain * (1.5 * a) - 0.8 * min(1.0, frac)
        s.skin_temp_c = _relax(s.skin_temp_c, target_temp, dt, TAU_SKIN_TEMP_S)
        s.sim_time_s += dt
        self._last = self._output(v, g, b)
        return self._last

    def _fluctuation(self, dt: float) -> float:
        if self.noise == 0.0:
            return 0.0
        return (
            self.noise
            * AROUSAL_NOISE_SD
            * math.sqrt(1.0 - math.exp(-2.0 * dt / TAU_AROUSAL_S))
            * float(self.rng.standard_normal())
        )

    def active_fraction(self, speed_kmh: float, guidance: float, bws: float) -> float:
        """The share of the needed joint torque the walker produces now (0..1)."""
        full = self.demand(speed_kmh, guidance, bws)[0]
        if full <= 0.0:
            return 0.0
        return min(1.0, self.state.effort / full)

    def deviations(self) -> tuple[float, float]:
        """``(paretic, other)``: how much its own joint ranges shrink without guidance."""
        d = (
            DEVIATION_IMPAIRMENT
            * self.params.impairment
            * (1.0 - DEVIATION_EFFORT * self.state.effort)
        )
        return d, DEVIATION_OTHER_LEG * d

    def joint_damping(self) -> tuple[float, float]:
        """``(hip, knee)`` damping-like torque the reference gait needs, N m s/rad."""
        m = self.params.body_mass_kg
        return D_HIP_PER_KG * m, D_KNEE_PER_KG * m

    def lift_amplitude_m(self, speed_kmh: float) -> float:
        """Vertical excursion of the centre of mass per step, m."""
        return LIFT_PER_STEP_LENGTH * step_length_m(speed_kmh, self.params.walk_ratio)

    def lift_share(self, active: float) -> float:
        """The share of lifting the unsupported body the walker does itself."""
        return LIFT_BASE_SHARE + (1.0 - LIFT_BASE_SHARE) * active

    def _power(self, v: float, g: float, b: float) -> tuple[float, float, float]:
        """``(mechanical, metabolic, active)``: cycle means, W."""
        p, s = self.params, self.state
        f = stride_frequency_hz(v, p.walk_ratio)
        active = self.active_fraction(v, g, b)
        d_par, d_oth = self.deviations()
        dh, dk = self.joint_damping()
        joints = GAIT_TEMPLATE.hip2 * dh + GAIT_TEMPLATE.knee2 * dk
        scale = (1.0 - (1.0 - g) * d_par) ** 2 + (1.0 - (1.0 - g) * d_oth) ** 2
        joint_power = active * joints * scale * f * f
        lift = (
            self.lift_share(active)
            * p.body_mass_kg
            * G
            * (1.0 - b)
            * self.lift_amplitude_m(v)
            * 2.0
            * f
        )
        mech = joint_power + lift
        eff = EFFICIENCY * (1.0 - EFFICIENCY_FATIGUE * s.fatigue)
        iso = ISO_W_PER_KG * p.body_mass_kg * s.effort * (1.0 + ISO_IMPAIRMENT * p.impairment)
        return mech, mech / eff + iso, active

    # --- output ----------------------------------------------------------------

    def _output(self, v: float, g: float, b: float) -> WalkerOutput:
        s, p = self.state, self.params
        _, need, x = self.demand(v, g, b)
        mech, metabolic, active = self._power(v, g, b)
        d_par, d_oth = self.deviations()
        a = s.arousal - AROUSAL_REST
        a_pos = max(a, 0.0)
        frac = s.vo2 / (p.vo2_peak - VO2_REST)
        reserve = p.hr_max - p.rest_hr_bpm
        hr = (
            p.rest_hr_bpm
            + reserve * math.tanh(frac)
            + p.hr_gain * HR_AROUSAL_BPM * a
            + HR_DRIFT_BPM * s.fatigue
        )
        g_eda, g_resp = p.eda_gain, p.resp_gain
        return WalkerOutput(
            sim_time_s=s.sim_time_s,
            speed_kmh=v,
            guidance=g,
            bws=b,
            capability_kmh=self.capability_kmh(),
            need=need,
            challenge=x,
            arousal=s.arousal,
            effort=s.effort,
            fatigue=s.fatigue,
            active_fraction=active,
            deviation_paretic=d_par,
            deviation_other=d_oth,
            power_w=mech,
            metabolic_w=metabolic,
            vo2_ml_kg_min=s.vo2,
            heart_rate_bpm=min(hr, p.hr_max),
            hrv_scale=p.rest_hrv_scale * math.exp(-1.2 * a_pos - 2.0 * frac),
            lf_hf_ratio=p.rest_lf_hf * math.exp(1.2 * a + 0.8 * frac),
            scl_us=p.rest_scl_us * math.exp(g_eda * (0.9 * a)) * (1.0 + 0.5 * s.sweat),
            scr_rate_per_min=2.0 * math.exp(g_eda * (2.6 * a)),
            scr_amplitude_us=0.15 * math.sqrt(p.rest_scl_us / 6.0) * (1.0 + g_eda * (2.0 * a_pos)),
            resp_rate_bpm=p.rest_resp_bpm + g_resp * (6.0 * a) + g_resp * (14.0 * frac),
            resp_depth=1.0 + g_resp * (1.5 * frac) + g_resp * (0.2 * a),
            skin_temp_c=s.skin_temp_c,
        )

    def latent(self, seq: int = 0, t_ns: int = 0) -> SubjectLatent:
        """The last output as a :class:`~common.messages.SubjectLatent`, for the simulated
        amplifier: ``difficulty`` is the belt speed (km/h), ``skill`` the capability (km/h),
        ``challenge`` in band units, ``p_catch`` / ``p_place`` NaN (no balls);
        ``recent_challenge`` and ``answer_noise`` are what its answers follow (the gait
        game draws them from these: :meth:`answer_probabilities`)."""
        o, p = self._last, self.params
        return SubjectLatent(
            seq=seq,
            t_ns=t_ns,
            subject=p.subject,
            population=p.population,
            difficulty=o.speed_kmh,
            skill=o.capability_kmh,
            challenge=o.challenge,
            arousal=o.arousal,
            valence=0.0,
            effort=o.effort,
            fatigue=o.fatigue,
            p_catch=math.nan,
            p_place=math.nan,
            heart_rate_bpm=o.heart_rate_bpm,
            hrv_scale=o.hrv_scale,
            lf_hf_ratio=o.lf_hf_ratio,
            scl_us=o.scl_us,
            scr_rate_per_min=o.scr_rate_per_min,
            scr_amplitude_us=o.scr_amplitude_us,
            resp_rate_bpm=o.resp_rate_bpm,
            resp_depth=o.resp_depth,
            skin_temp_c=o.skin_temp_c,
            impairment=p.impairment,
            sim_time_s=o.sim_time_s,
            band=1.0,
            model="walker",
            recent_challenge=self.recent_challenge,
            answer_noise=p.answer_noise,
        )

    def snapshot(self) -> WalkerState:
        """A copy of the latent state (the live one is :attr:`state`)."""
        return replace(self.state)
