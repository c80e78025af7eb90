"""The virtual subject: one simulated person whose latent state follows the game.

A pure, seeded model (numpy only) shared by every simulated device (DESIGN §7):
the difficulty of the game sets how challenged the subject is; challenge drives
arousal, effort, valence, fatigue and slow learning; those drive the physiology
the simulated amplifier expresses, the catch/place probabilities the simulated
player uses, and the answers to "should it be harder or easier?".

Model
-----
All level-valued constants are given for a reference game with levels 1..10 and
scale with the span of the actual levels (``unit = (hi - lo) / 9`` levels), so a
game with twice as many levels has steps half as large.

``capability = skill - 2.5 unit * impairment - 2 unit * fatigue``
``challenge = difficulty - capability`` (levels; x = challenge / unit below)

=============  ================================================================
band           ``|x| <= 1``: the optimal-challenge band (flow)
arousal        first order, tau 20 s, towards ``a_rest + r (h(x) - a_rest)``
               softly bounded to (0, 1), ``h`` a logistic from 0.1 (bored)
               through 0.4 (band) to 1 (overload), ``r`` the individual
               reactivity; ``a_rest`` = 0.2, the target at rest
effort         first order, tau 8 s: low when bored, 0.7-0.8 in the band, rising
               to about 0.9 above it, collapsing beyond ``x ~ 5.5`` (giving up,
               as in motivational intensity theory); scaled down by fatigue;
               0 at rest
valence        first order, tau 20 s, towards ``0.7 flow - 0.9 frustration -
               0.9 boredom - 0.3 fatigue``; boredom accumulates with tau 90 s
               while below the band, so valence drifts down over minutes
fatigue        ``dF/dt = f E (1 - F) - 0.1/min (1 - E) F``: builds with effort
               at the individual rate ``f``, recovers in minutes when resting
skill          grows at the individual learning rate with effort near the band,
               saturating one level above the top
p_catch        ``0.98 (1 - 0.15 impairment)(1 - 0.2 F) / (1 + exp((x - 1.5)/0.8))``
p_place        ``0.97 (1 - 0.3 impairment)(1 - 0.25 F) / (1 + exp((x - 1)/0.8))``,
               for a caught ball
answers        ordered logit of the challenge averaged over the last minute of
               play around the band edges (temperature ``0.25 + noise``), mixed
               with a uniform lapse of probability ``answer_noise``
=============  ================================================================

Every physiological target below rises (HRV falls) strictly with the
difficulty over ``-4 <= x <= 3``; far above, effort collapses and the
effort-driven part of heart rate and breathing falls back.

Physiology (targets for the simulated amplifier), with ``a = arousal - 0.2``:
heart rate ``rest + 28 a + 6 E + 5 F`` bpm (up to about +30 bpm);
HRV scale ``rest * exp(-1.2 a+ - 0.3 E)``; LF/HF ``rest * exp(1.2 a + 0.3 E)``
(about 1.5 at rest, 3-6 under stress); SCL ``rest * exp(0.9 a)``; SCR rate
``2 exp(2.6 a)`` per min (about 2 at rest, 10-16 aroused); SCR amplitude
``0.15 (SCL_rest / 6)^0.5 (1 + 2 a+)`` µS; respiration ``rest + 6 a + 5 E``
per min and depth ``1 + 0.5 E + 0.2 a``; skin temperature first order, tau 240
s, towards ``rest - 1.5 a`` °C (vasoconstriction: tenths of a degree over
minutes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import msgspec
import numpy as np

from common.messages import SubjectLatent
from common.sim.populations import PARAMETER_NAMES, Population, get_population

__all__ = [
    "Answer",
    "SubjectParams",
    "SubjectState",
    "VirtualSubject",
    "check_levels",
    "sample_subject",
]

Answer = Literal["harder", "easier", "same"]
ANSWERS: tuple[Answer, Answer, Answer] = ("easier", "same", "harder")

# --- model constants (see the module docstring) ------------------------------
REFERENCE_SPAN = 9.0  # levels of the reference game 1..10
BAND = 1.0  # half-width of the optimal-challenge band, reference levels
AROUSAL_REST = 0.2
IMPAIRMENT_LEVELS = 2.5
FATIGUE_LEVELS = 2.0
TAU_AROUSAL_S = 20.0
TAU_EFFORT_S = 8.0
TAU_VALENCE_S = 20.0
TAU_BOREDOM_S = 90.0
TAU_SKIN_TEMP_S = 240.0
TAU_ANSWER_S = 60.0  # how far back "recently" reaches when answering
RECOVERY_PER_MIN = 0.10
VALENCE_REST = 0.1
# Stationary sd of the slow fluctuations; small, so that tendencies dominate.
AROUSAL_NOISE_SD = 0.03
VALENCE_NOISE_SD = 0.05


def _sig(z: float) -> float:
    # Written for both signs so that exp never overflows, whatever the challenge.
    if z >= 0:
        return 1.0 / (1.0 + math.exp(-z))
    e = math.exp(z)
    return e / (1.0 + e)


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _squash(a: float) -> float:
    # Bounds arousal in (0, 1) yet keeps it strictly increasing, so that a more
    # reactive subject still shows "harder" in physiology near saturation.
    if a >= AROUSAL_REST:
        return AROUSAL_REST + (1.0 - AROUSAL_REST) * math.tanh(
            (a - AROUSAL_REST) / (1.0 - AROUSAL_REST)
        )
    return AROUSAL_REST - AROUSAL_REST * math.tanh((AROUSAL_REST - a) / AROUSAL_REST)


def _relax(x: float, target: float, dt: float, tau: float) -> float:
    # Exact for a constant target over the step, so any dt is stable.
    return target + (x - target) * math.exp(-dt / tau)


def check_levels(levels: tuple[int, int]) -> tuple[int, int]:
    """Validate a ``(lowest, highest)`` pair of integer difficulty levels.

    Raises
    ------
    ValueError
        If ``levels`` is not two integers with ``lowest < highest``.
    """
    try:
        lo, hi = levels
    except (TypeError, ValueError):
        raise ValueError(f"levels must be a (lowest, highest) pair, got {levels!r}") from None
    for v in (lo, hi):
        if isinstance(v, bool) or not isinstance(v, int | np.integer):
            raise ValueError(f"levels must be integers, got {levels!r}")
    if not lo < hi:
        raise ValueError(f"levels out of order: lowest {lo} must be below highest {hi}")
    return int(lo), int(hi)


def _check_finite(name: str, value: float, lo: float = -math.inf, hi: float = math.inf) -> None:
    if not (isinstance(value, int | float | np.number) and math.isfinite(value)):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"{name} must lie in [{lo}, {hi}], got {value}")


class SubjectParams(msgspec.Struct, frozen=True, kw_only=True):
    """One individual: the parameters that stay fixed for a simulated person.

    Draw one with :func:`sample_subject` or :meth:`sample`; build one by hand for
    a chosen person.

    Parameters
    ----------
    subject : str
        Identifier, carried in :class:`~common.messages.SubjectLatent`.
    population : str
        The preset it was drawn from (free text when built by hand).
    seed : int
        Seeds the subject's own generator (its fluctuations and answers).
    levels : tuple of int
        ``(lowest, highest)`` difficulty level ``skill`` refers to.
    skill : float
        Difficulty (levels) the unimpaired, rested subject is optimally challenged at.
    impairment : float
        Motor impairment in [0, 1].
    rest_hr_bpm, rest_hrv_scale, rest_lf_hf, rest_scl_us, rest_resp_bpm, rest_skin_temp_c
        Resting physiology: heart rate (bpm), HRV multiplier, LF/HF ratio, skin
        conductance level (µS), breathing rate (1/min), finger skin temperature (°C).
    arousal_reactivity : float
        Multiplies how far arousal moves with challenge (1 = typical).
    fatigue_rate_per_min : float
        Fatigue gained per minute of full effort (when fresh).
    learning_rate_per_min : float
        Skill gained (levels) per minute of full effort in the band.
    answer_noise : float
        Probability in [0, 1] that a preference answer is random; also softens
        the others.
    band : float
        Half-width of this person's optimal-challenge band, reference levels (1).
    hr_gain, hrv_gain, eda_gain, resp_gain, temp_gain : float
        How strongly each signal responds to arousal and effort: 1 a typical
        responder, 0 a non-responder (flat), negative an inverted response.
    eda_habituation_per_min : float
        The skin-conductance response fades as ``exp(-rate * task minutes)``.
    answer_bias : float
        Reference levels the person's answers are shifted by: > 0 says "easier"
        before the band's upper edge (and "harder" only well below it).
    perf_shift : float
        Reference levels the performance curves are shifted by: > 0 catches and
        places as if the task were that much harder than it feels.
    model : str
        The member of the family of models it was drawn from (:mod:`common.sim.family`).
    """

    subject: str
    population: str
    seed: int
    levels: tuple[int, int]
    skill: float
    impairment: float
    rest_hr_bpm: float
    rest_hrv_scale: float
    rest_lf_hf: float
    rest_scl_us: float
    rest_resp_bpm: float
    rest_skin_temp_c: float
    arousal_reactivity: float
    fatigue_rate_per_min: float
    learning_rate_per_min: float
    answer_noise: float
    # -- structure: how this person's band, signals and answers work (common.sim.family);
    # the defaults are the reference model, bit for bit
    band: float = BAND
    hr_gain: float = 1.0
    hrv_gain: float = 1.0
    eda_gain: float = 1.0
    eda_habituation_per_min: float = 0.0
    resp_gain: float = 1.0
    temp_gain: float = 1.0
    answer_bias: float = 0.0
    perf_shift: float = 0.0
    model: str = "reference"

    def __post_init__(self) -> None:
        check_levels(self.levels)
        _check_finite("skill", self.skill)
        _check_finite("impairment", self.impairment, 0.0, 1.0)
        _check_finite("rest_hr_bpm", self.rest_hr_bpm, 20.0, 200.0)
        _check_finite("rest_hrv_scale", self.rest_hrv_scale, 1e-3, 10.0)
        _check_finite("rest_lf_hf", self.rest_lf_hf, 1e-3, 100.0)
        _check_finite("rest_scl_us", self.rest_scl_us, 1e-3, 100.0)
        _check_finite("rest_resp_bpm", self.rest_resp_bpm, 2.0, 60.0)
        _check_finite("rest_skin_temp_c", self.rest_skin_temp_c, 15.0, 42.0)
        _check_finite("arousal_reactivity", self.arousal_reactivity, 0.0, 10.0)
        _check_finite("fatigue_rate_per_min", self.fatigue_rate_per_min, 0.0, 10.0)
        _check_finite("learning_rate_per_min", self.learning_rate_per_min, 0.0, 10.0)
        _check_finite("answer_noise", self.answer_noise, 0.0, 1.0)
        _check_finite("band", self.band, 0.1, 5.0)
        for name in ("hr_gain", "hrv_gain", "eda_gain", "resp_gain", "temp_gain"):
            _check_finite(name, getattr(self, name), -5.0, 5.0)
        _check_finite("eda_habituation_per_min", self.eda_habituation_per_min, 0.0, 5.0)
        _check_finite("answer_bias", self.answer_bias, -5.0, 5.0)
        _check_finite("perf_shift", self.perf_shift, -5.0, 5.0)

    @classmethod
    def sample(
        cls,
        population: str | Population,
        seed: int | None = None,
        *,
        levels: tuple[int, int] = (1, 10),
        subject: str | None = None,
    ) -> SubjectParams:
        """Draw an individual from ``population`` with a generator seeded by ``seed``.

        See :func:`sample_subject`.
        """
        return sample_subject(
            population, np.random.default_rng(seed), levels=levels, subject=subject
        )


def sample_subject(
    population: str | Population,
    rng: np.random.Generator | int | None = None,
    *,
    levels: tuple[int, int] = (1, 10),
    subject: str | None = None,
) -> SubjectParams:
    """Draw one individual from a population preset.

    Parameters
    ----------
    population : str or Population
        ``"healthy"``, ``"subacute_stroke"``, ``"chronic_stroke"`` or a custom preset.
    rng : numpy.random.Generator or int or None
        The only source of randomness (an int seeds a new generator; None takes
        fresh entropy, so the draw is not reproducible).
    levels : tuple of int
        ``(lowest, highest)`` game level; the preset's skill fraction maps onto it.
    subject : str, optional
        Identifier; by default the population and a hex digest of the drawn seed.

    Returns
    -------
    SubjectParams

    Raises
    ------
    ValueError
        For an unknown population or bad levels.
    """
    pop = population if isinstance(population, Population) else get_population(population)
    lo, hi = check_levels(levels)
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    # One draw per parameter, in a fixed order, so a seed always gives the same person.
    values: dict[str, float] = {}
    for name in PARAMETER_NAMES:
        d = pop.dists[name]
        values[name] = float(np.clip(d.mean + d.sd * rng.standard_normal(), d.lo, d.hi))
    seed = int(rng.integers(0, 2**63 - 1))
    frac = values.pop("skill_fraction")
    return SubjectParams(
        subject=subject if subject is not None else f"{pop.name}-{seed & 0xFFFFFFFF:08x}",
        population=pop.name,
        seed=seed,
        levels=(lo, hi),
        skill=lo + frac * (hi - lo),
        **values,
    )


@dataclass(slots=True)
class SubjectState:
    """The subject's mutable latent state (one place, as DESIGN §10 asks).

    ``challenge_sum``/``challenge_weight`` form a bias-corrected exponential
    average of the challenge felt during task time (tau 60 s), which the
    preference answers are based on.
    """

    sim_time_s: float = 0.0
    difficulty: float = 1.0
    resting: bool = False
    skill: float = 5.0
    arousal: float = AROUSAL_REST
    effort: float = 0.0
    valence: float = VALENCE_REST
    fatigue: float = 0.0
    boredom: float = 0.0
    skin_temp_c: float = 33.0
    challenge_sum: float = 0.0
    challenge_weight: float = 0.0
    task_s: float = 0.0  # time spent playing (not resting), for habituation


def answer_distribution(x: float, band: float, noise: float) -> dict[str, float]:
    """P(easier), P(same), P(harder) for a challenge ``x`` (band units): "easier" beyond
    ``+band``, "harder" below ``-band`` (logistic, temperature ``0.25 + noise``), "same"
    the rest, then a uniform lapse of probability ``noise``. The arm's and the walker's
    subjects answer by it."""
    temp = 0.25 + noise
    p_easier = _sig((x - band) / temp)
    p_harder = _sig((-x - band) / temp)
    p_same = max(0.0, 1.0 - p_easier - p_harder)
    total = p_easier + p_harder + p_same
    lapse = noise / 3.0
    return {
        "easier": (1.0 - noise) * p_easier / total + lapse,
        "same": (1.0 - noise) * p_same / total + lapse,
        "harder": (1.0 - noise) * p_harder / total + lapse,
    }


class VirtualSubject:
    """A simulated person playing the game, stepped in simulated time.

    Parameters
    ----------
    params : SubjectParams
        The individual.
    levels : tuple of int, optional
        The game's ``(lowest, highest)`` level; default ``params.levels``. When it
        differs, skill is mapped linearly from ``params.levels`` onto it.
    dt : float
        Default integration step, s (> 0).
    noise : float
        Scales the slow random fluctuations of arousal and valence (0 = none,
        the dynamics are then a deterministic ODE; answers stay random).

    Examples
    --------
    >>> s = VirtualSubject(SubjectParams.sample("healthy", seed=1))
    >>> s.set_difficulty(7)
    >>> for _ in range(600):
    ...     latent = s.step()
    >>> s.answer() in ("harder", "easier", "same")
    True
    """

    def __init__(
        self,
        params: SubjectParams,
        *,
        levels: tuple[int, int] | None = None,
        dt: float = 0.1,
        noise: float = 1.0,
    ) -> None:
        if not isinstance(params, SubjectParams):
            raise TypeError(f"params must be SubjectParams, got {type(params).__name__}")
        self.params = params
        self.levels = check_levels(params.levels if levels is None else levels)
        _check_dt(dt)
        self.dt = float(dt)
        _check_finite("noise", noise, 0.0, math.inf)
        self.noise = float(noise)
        lo, hi = self.levels
        plo, phi = params.levels
        self.unit = (hi - lo) / REFERENCE_SPAN
        self.skill0 = lo + (params.skill - plo) * (hi - lo) / (phi - plo)
        self.rng = np.random.default_rng(params.seed)
        self.state = SubjectState()
        self.reset()

    # --- control ---------------------------------------------------------------

    def reset(self, *, seed: int | None = None, difficulty: float | None = None) -> SubjectLatent:
        """Back to the rested start: untired, at rest arousal, at ``difficulty``.

        Parameters
        ----------
        seed : int, optional
            Reseeds the subject's generator; None keeps the current one running
            (as gymnasium does).
        difficulty : float, optional
            Starting level, default the lowest.

        Returns
        -------
        SubjectLatent
            The state after the reset.
        """
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        p = self.params
        self.state = SubjectState(
            difficulty=float(self.levels[0]),
            skill=self.skill0,
            skin_temp_c=p.rest_skin_temp_c,
        )
        if difficulty is not None:
            self.set_difficulty(difficulty)
        return self.latent()

    def set_difficulty(self, level: float) -> None:
        """Set the game's difficulty (a level within ``levels``, ValueError otherwise)."""
        lo, hi = self.levels
        _check_finite("difficulty", level, lo, hi)
        self.state.difficulty = float(level)

    def set_resting(self, resting: bool) -> None:
        """Enter (True) or leave (False) a rest period: no play, recovery, no learning."""
        self.state.resting = bool(resting)

    # --- derived quantities ----------------------------------------------------

    @property
    def difficulty(self) -> float:
        return self.state.difficulty

    @property
    def resting(self) -> bool:
        return self.state.resting

    @property
    def sim_time_s(self) -> float:
        return self.state.sim_time_s

    @property
    def capability(self) -> float:
        """The level the subject can play at now: skill less impairment and fatigue."""
        s = self.state
        return s.skill - self.unit * (
            IMPAIRMENT_LEVELS * self.params.impairment + FATIGUE_LEVELS * s.fatigue
        )

    @property
    def challenge(self) -> float:
        """Difficulty minus capability, in levels (+ = too hard)."""
        return self.state.difficulty - self.capability

    @property
    def band_levels(self) -> float:
        """This person's optimal-challenge half-band, in the game's levels."""
        return self.params.band * self.unit

    def in_band(self, challenge: float) -> bool:
        """Whether a challenge (levels) lies in this person's optimal-challenge band."""
        return bool(abs(challenge) <= self.band_levels)

    @property
    def recent_challenge(self) -> float:
        """Challenge averaged over recent task time (tau 60 s); the current one if none yet."""
        s = self.state
        if s.challenge_weight <= 0.0:
            return self.challenge
        return s.challenge_sum / s.challenge_weight

    @property
    def p_catch(self) -> float:
        """Probability of catching a ball now, in [0, 1]."""
        x = self.challenge / self.unit + self.params.perf_shift
        f = (1.0 - 0.15 * self.params.impairment) * (1.0 - 0.2 * self.state.fatigue)
        return 0.98 * f * _sig(-(x - 1.5) / 0.8)

    @property
    def p_place(self) -> float:
        """Probability of placing a caught ball on target now, in [0, 1]."""
        x = self.challenge / self.unit + self.params.perf_shift
        f = (1.0 - 0.3 * self.params.impairment) * (1.0 - 0.25 * self.state.fatigue)
        return 0.97 * f * _sig(-(x - 1.0) / 0.8)

    def answer_probabilities(self) -> dict[Answer, float]:
        """Probabilities of each answer to "harder or easier?", from the recent challenge.

        An ordered logit around the band (temperature ``0.25 + answer_noise``),
        mixed with a uniform lapse of probability ``answer_noise``.
        """
        x = self.recent_challenge / self.unit + self.params.answer_bias
        return answer_distribution(x, self.params.band, self.params.answer_noise)

    def answer(self, rng: np.random.Generator | None = None) -> Answer:
        """Answer "should it be harder or easier?": ``"harder"``, ``"easier"`` or ``"same"``.

        Parameters
        ----------
        rng : numpy.random.Generator, optional
            Generator to draw from; default the subject's own.
        """
        probs = self.answer_probabilities()
        u = float((self.rng if rng is None else rng).random())
        acc = 0.0
        for a in ANSWERS:
            acc += probs[a]
            if u < acc:
                return a
        return ANSWERS[-1]

    # --- dynamics --------------------------------------------------------------

    def step(self, dt: float | None = None) -> SubjectLatent:
        """Advance the latent state by ``dt`` seconds (default ``self.dt``).

        Returns
        -------
        SubjectLatent
            The state after the step (``seq`` and ``t_ns`` zero; see :meth:`latent`).

        Raises
        ------
        ValueError
            If ``dt`` is not positive.
        """
        self.advance(dt)
        return self.latent()

    def advance(self, dt: float | None = None) -> None:
        """Like :meth:`step` without building the message (for tight loops)."""
        if dt is None:
            dt = self.dt
        else:
            _check_dt(dt)
        self._advance(float(dt))

    def _advance(self, dt: float) -> None:
        s, p, u = self.state, self.params, self.unit
        x = self.challenge / u
        if s.resting:
            a_target, e_target, v_target, b_target = AROUSAL_REST, 0.0, VALENCE_REST, 0.0
            learn = 0.0
        else:
            h = 0.08 + _sig(0.9 * (x - 0.8))
            a_target = _squash(AROUSAL_REST + p.arousal_reactivity * (h - AROUSAL_REST))
            engage = 0.05 + 0.75 * _sig(1.2 * (x + 1.5)) + 0.15 * _sig(x - 1.5)
            give_up = _sig(2.5 * (x - 5.5))
            e_target = engage * (1.0 - give_up) * (1.0 - 0.5 * s.fatigue)
            b_target = _sig(2.0 * (-x - 1.5))
            flow = math.exp(-0.5 * (x / 1.2) ** 2)
            frustration = _sig(2.0 * (x - 1.5))
            v_target = 0.7 * flow - 0.9 * frustration - 0.9 * s.boredom - 0.3 * s.fatigue
            learn = math.exp(-0.5 * (x / 1.5) ** 2)
            # Exponential average of felt challenge, for the answers.
            k = 1.0 - math.exp(-dt / TAU_ANSWER_S)
            s.challenge_sum += (x * u - s.challenge_sum) * k
            s.challenge_weight += (1.0 - s.challenge_weight) * k

        s.arousal = _clip(
            _relax(s.arousal, a_target, dt, TAU_AROUSAL_S)
            + self._fluctuation(AROUSAL_NOISE_SD, dt, TAU_AROUSAL_S),
            0.0,
            1.0,
        )
        s.effort = _clip(_relax(s.effort, e_target, dt, TAU_EFFORT_S), 0.0, 1.0)
        s.boredom = _clip(_relax(s.boredom, b_target, dt, TAU_BOREDOM_S), 0.0, 1.0)
        s.valence = _clip(
            _relax(s.valence, _clip(v_target, -1.0, 1.0), dt, TAU_VALENCE_S)
            + self._fluctuation(VALENCE_NOISE_SD, dt, TAU_VALENCE_S),
            -1.0,
            1.0,
        )

        # Fatigue is linear in F over the step: integrate it exactly.
        gain = p.fatigue_rate_per_min / 60.0 * s.effort
        loss = RECOVERY_PER_MIN / 60.0 * (1.0 - s.effort)
        rate = gain + loss
        if rate > 0.0:
            f_inf = gain / rate
            s.fatigue = _clip(f_inf + (s.fatigue - f_inf) * math.exp(-rate * dt), 0.0, 1.0)

        if learn > 0.0:
            ceiling = self.levels[1] + u
            room = 1.0 - math.exp(-max(0.0, ceiling - s.skill) / u)
            s.skill += p.learning_rate_per_min / 60.0 * u * learn * s.effort * room * dt

        a = s.arousal - AROUSAL_REST
        target_temp = p.rest_skin_temp_c - p.temp_gain * (1.5 * a)
        s.skin_temp_c = _relax(s.skin_temp_c, target_temp, dt, TAU_SKIN_TEMP_S)
        s.sim_time_s += dt
        if not s.resting:
            s.task_s += dt

    def _fluctuation(self, sd: float, dt: float, tau: float) -> float:
        # Ornstein-Uhlenbeck increment with stationary sd `sd` around the target.
        if self.noise == 0.0:
            return 0.0
        return (
            self.noise
            * sd
            * math.sqrt(1.0 - math.exp(-2.0 * dt / tau))
            * float(self.rng.standard_normal())
        )

    # --- output ----------------------------------------------------------------

    def latent(self, seq: int = 0, t_ns: int = 0) -> SubjectLatent:
        """The state now, as the message published on ``sim/subject``."""
        s, p = self.state, self.params
        a = s.arousal - AROUSAL_REST
        a_pos = max(a, 0.0)
        e, f = s.effort, s.fatigue
        g_hr, g_hrv, g_resp = p.hr_gain, p.hrv_gain, p.resp_gain
        g_eda = p.eda_gain
        if p.eda_habituation_per_min:
            g_eda *= math.exp(-p.eda_habituation_per_min * s.task_s / 60.0)
        return SubjectLatent(
            seq=seq,
            t_ns=t_ns,
            subject=p.subject,
            population=p.population,
            difficulty=s.difficulty,
            skill=s.skill,
            challenge=self.challenge,
            arousal=s.arousal,
            valence=s.valence,
            effort=e,
            fatigue=f,
            p_catch=self.p_catch,
            p_place=self.p_place,
            # each product `g * (...)` is the reference value exactly when g == 1
            heart_rate_bpm=p.rest_hr_bpm + g_hr * (28.0 * a) + g_hr * (6.0 * e) + 5.0 * f,
            hrv_scale=p.rest_hrv_scale * math.exp(g_hrv * (-1.2 * a_pos - 0.3 * e)),
            lf_hf_ratio=p.rest_lf_hf * math.exp(g_hrv * (1.2 * a + 0.3 * e)),
            scl_us=p.rest_scl_us * math.exp(g_eda * (0.9 * a)),
            scr_rate_per_min=2.0 * math.exp(g_eda * (2.6 * a)),
            scr_amplitude_us=0.15
            * math.sqrt(p.rest_scl_us / 6.0)
            * (1.0 + g_eda * (2.0 * a_pos)),
            resp_rate_bpm=p.rest_resp_bpm + g_resp * (6.0 * a) + g_resp * (5.0 * e),
            resp_depth=1.0 + g_resp * (0.5 * e) + g_resp * (0.2 * a),
            skin_temp_c=s.skin_temp_c,
            impairment=p.impairment,
            sim_time_s=s.sim_time_s,
            band=self.band_levels,
            model=p.model,
            recent_challenge=self.recent_challenge,  # levels, as challenge
            answer_noise=p.answer_noise,
        )

    def snapshot(self) -> SubjectState:
        """A copy of the latent state (the live one is :attr:`state`)."""
        return replace(self.state)


def _check_dt(dt: float) -> None:
    if not (isinstance(dt, int | float | np.number) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
