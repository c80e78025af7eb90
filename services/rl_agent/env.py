"""The virtual subject playing the ball game, as a difficulty environment for the RL agent.

Gymnasium's API without gymnasium at runtime (the spaces are
:class:`services.rl_agent.spaces.Box` and :class:`~services.rl_agent.spaces.Discrete`).

One step is one *decision interval* (``EnvSettings.interval_s``, 40 s by default):
the difficulty moves by the action (clipped to the levels), the subject plays the
balls of the interval at that level — one ball every ``ball_period_s(level)`` s
(roll from the far edge to the catch line at the level's speed, handling and the
inter-trial interval; the phase carries over between intervals), each caught with
the latent ``p_catch`` and, if caught, placed with ``p_place`` — while its latent
state evolves (:meth:`VirtualSubject.advance`), and the observation is the
compact state of the interval.

Actions (``Discrete(3)``): 0 one level easier, 1 same, 2 one level harder.

Observation (``Box`` of shape ``(5,)``, float32), :data:`OBSERVATION_NAMES`:

=====  ==============  =============================  ===================================
index  name            bounds                         from ``state/compact``
=====  ==============  =============================  ===================================
0      perf            [0, 1]                         ``caught_placed_pct / 100`` (balls
                                                      caught *and* placed / balls played)
1      scl_err_us      [-scl_clip_us, scl_clip_us]    ``d_scl_mean_us - reference(t)``:
                                                      mean SCL of the interval minus the
                                                      rest baseline, minus the reference
                                                      in force now; clipped
2      difficulty      [0, 1]                         ``(difficulty - lo) / (hi - lo)``,
                                                      the level just played
3      time            [0, 1]                         the service's own session clock,
                                                      ``t_session_s / session_s``, clipped
4      answer          {0, 0.5, 1}                    the subject's answer after the
                                                      interval (``PreferenceAnswer`` on
                                                      ``game/events``): 0 "easier", 0.5
                                                      "same" or none, 1 "harder"
=====  ==============  =============================  ===================================

The online service builds the same vector from a ``CompactState`` with
:func:`observation_from_compact` (which the environment uses too): it reads
``caught_placed_pct``, ``d_scl_mean_us`` and ``difficulty`` by name and ignores
the others (``decision``, ``state``, ``caught_pct``, ``d_mean_hr_bpm``). In the
environment the rest baseline is the SCL at reset (the rested subject) plus
measurement noise, and every interval mean carries ``scl_noise_us`` of noise
(what an amplifier and feature extractor leave on a period mean).

After :meth:`reset` nothing has been played: ``perf`` is the target, ``scl_err``
is ``-reference(0)`` (the subject is at rest), the difficulty the start level.

Reward (:func:`reward_from`), for the interval just played, bounded in
``[-(perf_weight + scl_weight) * clip - answer_weight, 0]``::

    r = -perf_weight * min(|perf - target| / band, clip)
        -  scl_weight * min(|scl_rel - ref| / scl_scale_us, clip)
        - answer_weight * [the answer is "harder" or "easier"]

with ``perf`` the measured caught-and-placed fraction of the interval, ``scl_rel``
the measured mean SCL minus the rest baseline (µS) and ``ref`` the reference in
force during the interval (its value at the interval's start). Both terms are
computable online from ``state/compact``.

The reference (``EnvSettings.reference``) is a constant (µS), a schedule of
``(time_s, value)`` steps (the value of the last step with ``time_s <= t``; the
first value before the first step) or a function of the session time.

The preference question (``answer_weight > 0`` or ``calibrate``): after every
interval the subject answers "harder, easier or the same?"
(:meth:`VirtualSubject.answer`, from how challenged it felt over the last minute,
with its lapses). The answer is observed (index 4) and, with ``answer_weight``,
rewarded: "same" is what an optimally challenged subject says, so it is the one
signal of the band that does not depend on the person. With ``calibrate`` it also
calibrates the subject's own performance target
(:class:`~services.rl_agent.calibration.TargetCalibration`, updated with this
interval's answer, then applied): ``perf`` is then the performance rescaled to it,
in the observation and in the reward. Why: performance alone cannot tell an
optimally challenged impaired subject from an under-challenged unimpaired one, and
it saturates on the easy side (a ceiling near 0.9), so a performance-only reward
costs being far too easy less than being a little too hard.

An episode is one session of ``n_decisions`` intervals; ``terminated`` is always
False and ``truncated`` becomes True after the last one. ``info`` carries the
latent truth (``perf_expected``, the mean of ``p_catch * p_place`` over the
interval's balls; ``in_band`` for it; ``scl_rel_true``; the challenge; the latent
message) for evaluation.

The band feedback (``EnvSettings.feedback = "band"``, the ``band`` task): the
agent keeps its own estimate of where this person's optimal-challenge band lies,
from their answers alone (:class:`BandFeedback`, a
:class:`~common.band.BandEstimate` per session: blurred by its drift between
periods, then updated with the period's answer at the level just played), and it
observes and is rewarded on that estimate instead of the compact state. The
subject is asked after every interval. Observation (``Box`` of shape ``(5,)``,
float32, every entry in [0, 1]), :data:`BAND_OBSERVATION_NAMES`:

=====  ==============  ==========  ===================================================
index  name            bounds      what
=====  ==============  ==========  ===================================================
0      band_level      [0, 1]      the level just played relative to the estimate:
                                   ``clip(0.5 + (level - mean) / (hi - lo), 0, 1)``
                                   (0.5: at the band's estimated centre; below: too
                                   easy)
1      band_sd         [0, 1]      the estimate's SD over that of a new person's
                                   (flat) estimate, clipped: 1 knows nothing, ~0.15
                                   after a few consistent answers
2      p_in_band       [0, 1]      ``P(level just played in the band)``
3      time            [0, 1]      as above
4      answer          {0, .5, 1}  as above (0.5: "same" or none)
=====  ==============  ==========  ===================================================

:func:`observation_from_band` builds it (in the environment and online alike); it
reads only ``difficulty`` from the compact state. Reward (:meth:`BandFeedback.reward`),
in [-1, 1], on the posterior *after* the period's answer::

    r = 2 * P(the level just played lies in the band) - 1

so a binary answer (the study's "harder or easier?", no "same") is signal too:
"harder" after a level moves the estimate above it, "easier" below, and answers
that alternate around a level concentrate it there. With ``answer_options``
without "same" the subject answers "harder" with ``p_h / (p_h + p_e)`` of
:meth:`VirtualSubject.answer_probabilities`, one uniform of the environment's
generator (what the simulated game does). An action moves the level in its
direction by one level, or by ``k`` levels (up to ``max_step``) when the estimate's
mean lies at least ``k`` levels that way (:meth:`BandFeedback.next_level`): the agent
chooses the direction, the estimate sizes the step (the bridge moves at most 2
levels a decision; one level a period is too slow from a start three levels off).

Defaults, and why
    ``interval_s`` 40 s: 7–11 balls an interval (a ball every 3.7 s at level 10,
    5.7 s at level 1); at 20 s only 3–5, and the measured performance's sd
    (~0.22) was wider than the band, which even a hand-written threshold rule
    could not hold. ``target`` 0.65 ± ``band`` 0.2: an unimpaired subject at zero
    challenge catches-and-places about 0.64, and with integer levels some level
    lies within half a level of any capability (0.45–0.77 for the unimpaired).
    ``n_decisions`` 20 (a 13-min session), start at the middle level.
    SCL: the difficulty moves a typical subject's SCL (rest 6 µS, reactivity 1)
    from about -0.5 µS above rest (bored) to +4.6 µS (overloaded), 1–1.3 µS per
    level around its band; references inside that range are reachable, to within
    about half a level's step.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from common.ball_game import TaskGeometry, ball_speed
from common.band import (
    PERF_OFFSET_SD,
    VERDICT_CURVE,
    VERDICT_GAIN_MEAN,
    VERDICT_GAIN_SD,
    BandEstimate,
    BandSettings,
    PerformanceCurve,
)
from common.sim.subject import AROUSAL_REST, SubjectParams, VirtualSubject, check_levels
from services.rl_agent.calibration import TargetCalibration
from services.rl_agent.spaces import Box, Discrete

__all__ = [
    "ALL_ANSWERS",
    "ANSWER_CODES",
    "BAND_OBSERVATION_NAMES",
    "OBSERVATION_NAMES",
    "BandFeedback",
    "DifficultyEnv",
    "EnvSettings",
    "ball_period_s",
    "band_settings",
    "forced_choice",
    "observation_from_band",
    "observation_from_compact",
    "reference_at",
    "reward_from",
]

#: The observation vector's entries, in order (see the module docstring).
OBSERVATION_NAMES: tuple[str, ...] = ("perf", "scl_err_us", "difficulty", "time", "answer")

#: The band feedback's observation entries, in order (see the module docstring).
BAND_OBSERVATION_NAMES: tuple[str, ...] = ("band_level", "band_sd", "p_in_band", "time", "answer")

#: The answers a question may offer; all three unless the protocol leaves "same" out.
ALL_ANSWERS: tuple[str, ...] = ("harder", "same", "easier")

#: The observation's encoding of an answer (none: as "same").
ANSWER_CODES: dict[str | None, float] = {"easier": 0.0, "same": 0.5, "harder": 1.0, None: 0.5}

_GEOMETRY = TaskGeometry()

Reference = float | tuple[tuple[float, float], ...] | Callable[[float], float]


def ball_period_s(
    level: float, handling_s: float = 2.0, geometry: TaskGeometry = _GEOMETRY
) -> float:
    """Seconds from one ball's spawn to the next at ``level``.

    The roll from the far edge to the catch line at :func:`ball_speed`, the
    reach, grasp and carry (``handling_s``) and the inter-trial interval.
    """
    roll = (geometry.y_far - geometry.y_catch) / ball_speed(level)
    return roll + handling_s + geometry.iti_s


@dataclass(frozen=True)
class EnvSettings:
    """How a session is played and rewarded (see the module docstring).

    Parameters
    ----------
    levels : (int, int)
        The game's lowest and highest level.
    interval_s : float
        Play per decision, simulated s (at least one ball period).
    n_decisions : int
        Decisions per session (episode).
    dt : float
        Integration step of the subject, s.
    start_level : int, optional
        Level of the first interval; default the middle one, ``(lo + hi) // 2``.
    handling_s : float
        Reach, grasp and carry time per ball, s (see :func:`ball_period_s`).
    target, band : float
        Target caught-and-placed fraction and the half-width of the band around it.
    reference : float, sequence of (time_s, value), or callable
        The SCL reference relative to rest, µS (a schedule is stored as a tuple).
    scl_scale_us : float
        SCL error that costs as much as one band of performance error.
    perf_weight, scl_weight : float
        Weights of the two reward terms (>= 0).
    clip : float
        Each normalised error is clipped at this many bands / scales.
    scl_noise_us : float
        Measurement noise on the rest baseline and on every interval mean, µS.
    scl_clip_us : float
        The observed SCL error is clipped to ``±scl_clip_us``.
    noise : float
        The subject's fluctuation scale (:class:`VirtualSubject`).
    calibrate : bool
        Learn the subject's own performance target from their answers
        (:class:`~services.rl_agent.calibration.TargetCalibration`); the observed
        and rewarded performance is then rescaled to it. Off: the raw performance.
    answer_weight : float
        Cost of an answer other than "same" (>= 0).
    feedback : {"compact", "band"}
        What the agent observes and is rewarded on: the compact state (performance,
        SCL, level, time, answer) or its own band estimate from the answers (the
        ``band`` task; the subject is then always asked).
    answer_options : tuple of str
        The answers the question offers: all three, or without "same" (the study's
        protocol); "harder" and "easier" are always offered.
    max_step : int
        Band feedback only: the most levels one action moves (as far as the band
        estimate's best level lies in its direction, at least one); the compact
        feedback always moves one.
    performance : PerformanceCurve, optional
        Band feedback only: the game's performance curve in its own levels (a lab's,
        from ``mimics fit-performance``); None: the packaged one, scaled to ``levels``.
    verdicts : bool
        Band feedback only: the state estimator's verdict on each period (its soft vote
        per unit weight, ``strength`` in ``state/compact``) is evidence too, read graded
        (:data:`~common.band.VERDICT_CURVE`). The environment simulates it from the
        period's mean challenge with a gain drawn per session from the verdict gains'
        prior and a scatter of :data:`VERDICT_SCATTER` (what the estimator gives on the
        family's training models, ``tests/bench/verdict_curve.py``).
    """

    levels: tuple[int, int] = (1, 10)
    interval_s: float = 40.0
    n_decisions: int = 20
    dt: float = 0.5
    start_level: int | None = None
    handling_s: float = 2.0
    target: float = 0.65
    band: float = 0.2
    reference: Reference = 0.0
    scl_scale_us: float = 1.0
    perf_weight: float = 1.0
    scl_weight: float = 0.0
    clip: float = 5.0
    scl_noise_us: float = 0.1
    scl_clip_us: float = 4.0
    noise: float = 1.0
    calibrate: bool = False
    answer_weight: float = 0.0
    feedback: Literal["compact", "band"] = "compact"
    answer_options: tuple[str, ...] = ALL_ANSWERS
    max_step: int = 1
    performance: PerformanceCurve | None = None
    verdicts: bool = False

    def __post_init__(self) -> None:
        lo, hi = check_levels(self.levels)
        if self.feedback not in ("compact", "band"):
            raise ValueError(f"feedback must be 'compact' or 'band', got {self.feedback!r}")
        options = tuple(self.answer_options)
        if (
            len(set(options)) != len(options)
            or any(o not in ALL_ANSWERS for o in options)
            or not {"harder", "easier"} <= set(options)
        ):
            raise ValueError(
                f"answer_options must hold 'harder' and 'easier' (and maybe 'same'), "
                f"got {self.answer_options!r}"
            )
        object.__setattr__(self, "answer_options", options)
        k = self.max_step
        if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= hi - lo:
            raise ValueError(f"max_step must be an integer in [1, {hi - lo}], got {k!r}")
        object.__setattr__(self, "levels", (lo, hi))
        if not callable(self.reference) and not isinstance(self.reference, int | float):
            steps = tuple((float(t), float(v)) for t, v in self.reference)
            if not steps or any(not (math.isfinite(t) and math.isfinite(v)) for t, v in steps):
                raise ValueError(
                    "reference schedule must be non-empty finite (time_s, value) pairs"
                )
            object.__setattr__(self, "reference", tuple(sorted(steps)))
        for name in ("interval_s", "dt", "band", "scl_scale_us", "clip", "scl_clip_us"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        for name in (
            "perf_weight",
            "scl_weight",
            "scl_noise_us",
            "noise",
            "handling_s",
            "answer_weight",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a number >= 0, got {v!r}")
        if not 0.0 <= self.target <= 1.0:
            raise ValueError(f"target must lie in [0, 1], got {self.target}")
        n = self.n_decisions
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n_decisions must be a positive integer, got {n!r}")
        if self.interval_s < ball_period_s(lo, self.handling_s):
            raise ValueError(f"interval_s {self.interval_s} is shorter than one ball period")
        if round(self.interval_s / self.dt) < 1:
            raise ValueError("interval_s is shorter than one dt")
        if self.start_level is not None and not (
            isinstance(self.start_level, int) and lo <= self.start_level <= hi
        ):
            raise ValueError(f"start_level must be an integer in [{lo}, {hi}]")

    @property
    def session_s(self) -> float:
        """Length of a session, s."""
        return self.n_decisions * self.interval_s

    @property
    def asks(self) -> bool:
        """The subject is asked after every interval (``calibrate``, ``answer_weight`` or
        the band feedback)."""
        return self.calibrate or self.answer_weight > 0 or self.feedback == "band"

    @property
    def reward_range(self) -> tuple[float, float]:
        if self.feedback == "band":
            return (-1.0, 1.0)
        return (-(self.perf_weight + self.scl_weight) * self.clip - self.answer_weight, 0.0)

    @property
    def observation_names(self) -> tuple[str, ...]:
        return BAND_OBSERVATION_NAMES if self.feedback == "band" else OBSERVATION_NAMES

    def observation_space(self) -> Box:
        if self.feedback == "band":
            return Box(low=np.zeros(5, dtype=np.float32), high=np.ones(5, dtype=np.float32))
        c = self.scl_clip_us
        return Box(
            low=np.array([0.0, -c, 0.0, 0.0, 0.0], dtype=np.float32),
            high=np.array([1.0, c, 1.0, 1.0, 1.0], dtype=np.float32),
        )


def reference_at(reference: Reference, t_s: float) -> float:
    """The SCL reference (µS relative to rest) in force at session time ``t_s``."""
    if callable(reference):
        return float(reference(t_s))
    if isinstance(reference, int | float):
        return float(reference)
    value = reference[0][1]
    for t, v in reference:
        if t <= t_s:
            value = v
        else:
            break
    return float(value)


def reward_from(
    perf: float,
    scl_rel_us: float,
    reference_us: float,
    settings: EnvSettings,
    answer: str | None = None,
) -> float:
    """The reward of an interval (see the module docstring); bounded, <= 0.

    ``answer`` is the subject's answer after the interval (None: not asked, no cost).
    """
    s = settings
    e_perf = min(abs(perf - s.target) / s.band, s.clip)
    e_scl = min(abs(scl_rel_us - reference_us) / s.scl_scale_us, s.clip)
    e_answer = 1.0 if answer in ("harder", "easier") else 0.0
    return -(s.perf_weight * e_perf + s.scl_weight * e_scl + s.answer_weight * e_answer)


def observation_from_compact(
    names: Sequence[str],
    values: Sequence[float],
    *,
    reference: float,
    t_session_s: float,
    settings: EnvSettings,
    answer: str | None = None,
) -> np.ndarray | None:
    """The agent's observation from a ``state/compact`` message (names and values aligned).

    Reads ``caught_placed_pct`` (%), ``d_scl_mean_us`` (µS above rest) and
    ``difficulty`` (the level played) by name; ``reference`` is the SCL reference
    in force now (µS above rest), ``t_session_s`` the session clock and ``answer``
    the subject's answer after the period (None: none, encoded as "same").

    Returns
    -------
    numpy.ndarray of shape (5,), float32, or None
        None when a name is missing, a value is not finite, the performance is
        outside [0, 100] % or the difficulty outside the levels, or the answer is
        not one of "harder", "easier", "same". The SCL error is clipped to
        ``±scl_clip_us`` and the time to [0, 1].
    """
    try:
        row = dict(zip(names, values, strict=True))
        perf_pct = float(row["caught_placed_pct"])
        d_scl = float(row["d_scl_mean_us"])
        level = float(row["difficulty"])
        ref = float(reference)
        t = float(t_session_s)
    except (KeyError, TypeError, ValueError):
        return None
    if not all(math.isfinite(v) for v in (perf_pct, d_scl, level, ref, t)):
        return None
    if answer not in ANSWER_CODES:
        return None
    lo, hi = settings.levels
    if not (0.0 <= perf_pct <= 100.0 and lo <= level <= hi and t >= 0.0):
        return None
    c = settings.scl_clip_us
    return np.array(
        [
            perf_pct / 100.0,
            min(c, max(-c, d_scl - ref)),
            (level - lo) / (hi - lo),
            min(1.0, t / settings.session_s),
            ANSWER_CODES[answer],
        ],
        dtype=np.float32,
    )


def band_settings(
    levels: tuple[int, int], performance: PerformanceCurve | None = None, verdicts: bool = False
) -> BandSettings:
    """The answers' model (:class:`~common.band.BandSettings`) for a game of ``levels``.

    Its defaults are the 1..7 game's (a band of one reference level, 2/3 of a level;
    the performance curve of :class:`~common.band.PerformanceCurve`, a personal offset of
    :data:`~common.band.PERF_OFFSET_SD`); every length scales with the span, so a 1..10
    game's band is one level. A ``performance`` curve given (a lab's own, fitted in its
    game's levels) is taken as it is. ``verdicts``: the estimator's verdicts read graded
    (:data:`~common.band.VERDICT_CURVE`, the reading ada uses).
    """
    lo, hi = check_levels(levels)
    scale = VERDICT_CURVE[0] if verdicts else 0.0  # width and noise: the defaults, fitted
    return BandSettings(perf_offset_sd=PERF_OFFSET_SD, verdict_scale=scale).for_levels(
        (lo, hi), performance
    )


class BandFeedback:
    """The agent's own band estimate of one session, from the answers alone (pure).

    The same in training (:class:`DifficultyEnv`), in ``mimics evaluate-loop`` and in
    the service (:class:`~services.rl_agent.decider.Decider`), so that a prior learnt
    on it transfers. A new session (person) needs :meth:`reset`.

    Parameters
    ----------
    settings : EnvSettings
        Its levels and ``max_step``.

    Attributes
    ----------
    estimate : BandEstimate
        Flat over the levels at the start: the agent assumes nothing of the person.
    periods : int
        Periods observed this session.
    """

    def __init__(self, settings: EnvSettings) -> None:
        self.settings = settings
        self.band = band_settings(settings.levels, settings.performance, settings.verdicts)
        # the SD a new person's estimate has: the observation's scale
        self.sd0 = BandEstimate(settings.levels, self.band).sd_
        self.reset()

    def reset(self) -> BandFeedback:
        """Forget the person: a flat estimate."""
        self.estimate = BandEstimate(self.settings.levels, self.band)
        self.periods = 0
        return self

    def observe(
        self,
        level: float,
        answer: str | None,
        options: Sequence[str] = ALL_ANSWERS,
        performance: tuple[int, int, int] | None = None,
        verdict: float | None = None,
    ) -> None:
        """A period at ``level`` is over: the band may have moved since the last one
        (drift), then its answer (None: not answered), its balls ``(balls, caught,
        placed)`` (None: not measured) and, with ``verdicts``, the estimator's verdict
        (its soft vote per unit weight; None or NaN: none) are evidence."""
        if self.periods:
            self.estimate.next_period()
        self.periods += 1
        if answer is not None:
            self.estimate.observe_answer(float(level), answer, tuple(options))
        if performance is not None:
            self.estimate.observe_performance(float(level), *performance)
        if verdict is not None and self.settings.verdicts:
            self.estimate.observe_verdict(float(level), float(verdict))

    def reward(self, level: float) -> float:
        """``2 P(level in band) - 1`` on the estimate as it is now (after the answer)."""
        return 2.0 * self.estimate.p_in_band(float(level)) - 1.0

    def next_level(self, level: int, action: int) -> int:
        """Where ``action`` (0 easier, 1 same, 2 harder) takes the game from ``level``:
        one level in its direction, or ``k`` levels (up to ``max_step``) when the
        estimate's mean lies at least ``k`` levels that way; clipped to the levels.

        Why not further: near the band a binary answer is close to a coin flip, and a
        move to the mean after every answer (two levels at 1.5 away) bounced persons out
        of a band they were in (0.60 of periods 3-6 in band for a hand rule on the
        training models, against 0.62-0.64 with this rule; one level only: 0.57-0.59).
        """
        lo, hi = self.settings.levels
        d = int(action) - 1
        far = (self.estimate.mean_ - int(level)) * d  # levels to the mean that way
        # a hair of slack: a sum over the joint's axes is not exact to the last bit
        step = d * min(self.settings.max_step, max(1, math.floor(far + 1e-9)))
        return min(hi, max(lo, int(level) + step))

    def vector(self, level: float, t_session_s: float, answer: str | None) -> np.ndarray:
        """The observation at ``level`` (see the module docstring), unchecked."""
        s, e = self.settings, self.estimate
        lo, hi = s.levels
        return np.array(
            [
                min(1.0, max(0.0, 0.5 + (float(level) - e.mean_) / (hi - lo))),
                min(1.0, e.sd_ / self.sd0),
                min(1.0, max(0.0, e.p_in_band(float(level)))),
                min(1.0, max(0.0, t_session_s / s.session_s)),
                ANSWER_CODES[answer],
            ],
            dtype=np.float32,
        )


def observation_from_band(
    names: Sequence[str],
    values: Sequence[float],
    *,
    feedback: BandFeedback,
    t_session_s: float,
    answer: str | None = None,
    options: Sequence[str] = ALL_ANSWERS,
) -> np.ndarray | None:
    """The band feedback's observation from a ``state/compact`` message.

    Reads only ``difficulty`` (the level played) by name; ``feedback`` holds the
    estimate *after* this period's answer (:meth:`BandFeedback.observe`).

    Returns
    -------
    numpy.ndarray of shape (5,), float32, or None
        None when ``difficulty`` is missing, not finite or outside the levels, the
        names and values are misaligned, the time is negative or not finite, or the
        answer is not one of ``options``.
    """
    try:
        row = dict(zip(names, values, strict=True))
        level = float(row["difficulty"])
        t = float(t_session_s)
    except (KeyError, TypeError, ValueError):
        return None
    lo, hi = feedback.settings.levels
    if not (math.isfinite(level) and math.isfinite(t) and lo <= level <= hi and t >= 0.0):
        return None
    if answer is not None and (answer not in options or answer not in ANSWER_CODES):
        return None
    return feedback.vector(level, t, answer)


def forced_choice(probs: dict[str, float], rng: np.random.Generator) -> str:
    """The answer to a question without "same": "harder" with ``p_h / (p_h + p_e)``, from
    one uniform of ``rng`` (the simulated game's rule, so the environment's person
    answers as the game's does)."""
    p_h, p_e = float(probs["harder"]), float(probs["easier"])
    u = float(rng.random())
    if not p_h + p_e > 0.0:  # only "same" was possible: no direction to prefer
        return "harder" if u < 0.5 else "easier"
    return "harder" if u * (p_h + p_e) < p_h else "easier"


#: The simulated verdict's scatter about a person's curve (``verdicts``): one person's
#: residual on the training models is 0.06 (``tests/bench/verdict_curve.py``), widened for
#: what the simulation leaves out (the estimator learning during the session).
VERDICT_SCATTER = 0.1

#: Names of the compact values the environment fills (a subset of ``COMPACT_NAMES``).
_ENV_COMPACT = ("difficulty", "caught_placed_pct", "d_scl_mean_us")


class DifficultyEnv:
    """Choose the next interval's difficulty for one virtual subject (see the module docstring).

    Parameters
    ----------
    params : SubjectParams
        The individual (the same person every session; each reset rests it).
    settings : EnvSettings, optional
        How sessions are played and rewarded.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - gymnasium's convention

    def __init__(self, params: SubjectParams, settings: EnvSettings | None = None) -> None:
        if not isinstance(params, SubjectParams):
            raise TypeError(f"params must be SubjectParams, got {type(params).__name__}")
        self.params = params
        self.settings = s = settings if settings is not None else EnvSettings()
        self.levels = s.levels
        self.action_space = Discrete(3)
        self.observation_space = s.observation_space()
        self.observation_names = s.observation_names
        self.reward_range = s.reward_range
        self.steps_per_interval = round(s.interval_s / s.dt)
        self.np_random = np.random.default_rng()
        self.subject: VirtualSubject | None = None
        self.decision = 0
        self.level = s.levels[0]
        self.baseline_us = 0.0
        self._next_ball_s = 0.0
        self.calibration = TargetCalibration(s.target) if s.calibrate else None
        self.feedback = BandFeedback(s) if s.feedback == "band" else None
        self.verdict_gain = 1.0  # this session's person: how their verdicts follow them

    def reference(self, t_s: float) -> float:
        """The SCL reference in force at session time ``t_s``."""
        return reference_at(self.settings.reference, t_s)

    @property
    def t_session_s(self) -> float:
        return self.decision * self.settings.interval_s

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a session with the rested subject.

        ``seed`` reseeds the environment (balls, measurement noise) and the
        subject's fluctuations; None continues the current generator.
        ``options``: ``"start_level"``.
        """
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        options = dict(options or {})
        unknown = set(options) - {"start_level"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}")
        s = self.settings
        lo, hi = s.levels
        start = options.get("start_level", s.start_level)
        start = (lo + hi) // 2 if start is None else int(start)
        if not lo <= start <= hi:
            raise ValueError(f"start_level must lie in [{lo}, {hi}], got {start}")
        rng = self.np_random
        self.subject = VirtualSubject(self.params, levels=s.levels, dt=s.dt, noise=s.noise)
        latent = self.subject.reset(seed=int(rng.integers(0, 2**63 - 1)), difficulty=start)
        self.baseline_us = latent.scl_us + s.scl_noise_us * float(rng.standard_normal())
        self.decision = 0
        self.level = start
        self._next_ball_s = float(rng.uniform(0.0, ball_period_s(start, s.handling_s)))
        if self.calibration is not None:
            self.calibration.reset()
        if self.feedback is not None and s.verdicts:
            g = VERDICT_GAIN_MEAN + VERDICT_GAIN_SD * float(rng.standard_normal())
            self.verdict_gain = min(2.0, max(0.0, g))
        if self.feedback is not None:
            obs = observation_from_band(
                ("difficulty",), (start,), feedback=self.feedback.reset(), t_session_s=0.0
            )
        else:
            obs = observation_from_compact(
                _ENV_COMPACT,
                (start, 100.0 * s.target, 0.0),
                reference=self.reference(0.0),
                t_session_s=0.0,
                settings=s,
            )
        assert obs is not None
        return np.clip(obs, self.observation_space.low, self.observation_space.high), {
            "latent": latent,
            "baseline_us": self.baseline_us,
        }

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action`` (0 easier, 1 same, 2 harder), play one interval, observe."""
        if not self.action_space.contains(action):
            raise ValueError(f"action must be 0 (easier), 1 (same) or 2 (harder), got {action!r}")
        subject = self.subject
        if subject is None:
            raise RuntimeError("call reset() before step()")
        s = self.settings
        if self.decision >= s.n_decisions:
            raise RuntimeError("the session is over; call reset()")
        lo, hi = s.levels
        t0 = self.t_session_s
        if self.feedback is not None:
            level = self.feedback.next_level(self.level, int(action))
        else:
            level = min(hi, max(lo, self.level + int(action) - 1))
        self.level = level
        subject.set_difficulty(level)
        subject.set_resting(False)

        rng = self.np_random
        period = ball_period_s(level, s.handling_s)
        balls = caught = placed = 0
        p_sum = scl_sum = challenge_sum = 0.0
        t = 0.0
        for _ in range(self.steps_per_interval):
            t_end = t + s.dt
            while self._next_ball_s < t_end:
                pc, pp = subject.p_catch, subject.p_place
                balls += 1
                p_sum += pc * pp
                if rng.random() < pc:
                    caught += 1
                    placed += int(rng.random() < pp)
                self._next_ball_s += period
            subject.advance()
            st = subject.state
            scl_sum += self.params.rest_scl_us * math.exp(0.9 * (st.arousal - AROUSAL_REST))
            challenge_sum += subject.challenge
            t = t_end
        self._next_ball_s -= t
        n = self.steps_per_interval
        scl_rel_true = scl_sum / n - self.baseline_us
        scl_rel = scl_rel_true + s.scl_noise_us * float(rng.standard_normal())
        perf = placed / balls if balls else math.nan
        perf_expected = p_sum / balls if balls else math.nan
        ref_played = self.reference(t0)
        seen, answer, target_subject = perf, None, s.target
        if s.asks:
            if "same" in s.answer_options:
                answer = subject.answer(rng)  # as before the options: the same draws
            else:
                answer = forced_choice(subject.answer_probabilities(), rng)
        if self.calibration is not None:
            self.calibration.update(perf, answer)
            seen = self.calibration.normalise(perf)
            target_subject = self.calibration.target_
        self.decision += 1
        t1 = self.t_session_s
        fb = self.feedback
        verdict = None
        if fb is not None and s.verdicts:  # the estimator's soft vote, as it reads this person
            curve = float(fb.band.verdict_curve(-challenge_sum / n))
            noisy = self.verdict_gain * curve + VERDICT_SCATTER * float(rng.standard_normal())
            verdict = min(1.0, max(-1.0, noisy))
        if fb is not None:
            fb.observe(level, answer, s.answer_options, (balls, caught, placed), verdict)
            reward = fb.reward(level)
            obs = observation_from_band(
                ("difficulty",), (level,), feedback=fb, t_session_s=t1, answer=answer,
                options=s.answer_options,
            )  # fmt: skip
        else:
            reward = reward_from(seen, scl_rel, ref_played, s, answer)
            obs = observation_from_compact(
                _ENV_COMPACT,
                (level, 100.0 * seen, scl_rel),
                reference=self.reference(t1),
                t_session_s=t1,
                settings=s,
                answer=answer,
            )
        assert obs is not None  # interval_s >= one ball period: balls >= 1
        info = {
            "decision": self.decision - 1,
            "difficulty": level,
            "balls": balls,
            "caught": caught,
            "placed": placed,
            "perf": perf,
            "perf_seen": seen,  # the observed, rewarded performance (rescaled: calibrate)
            "answer": answer,  # asked only (calibrate or answer_weight)
            "target_subject": target_subject,  # the calibrated target it was rescaled with
            "perf_expected": perf_expected,
            "in_band": abs(perf_expected - s.target) <= s.band,
            "scl_rel": scl_rel,
            "scl_rel_true": scl_rel_true,
            "reference": ref_played,
            "challenge": challenge_sum / n,
            "verdict": verdict,  # the simulated estimator's (verdicts), else None
            "latent": subject.latent(),
        }
        if fb is not None:  # the agent's estimate after this interval's answer
            info.update(
                band_mean=fb.estimate.mean_,
                band_sd=fb.estimate.sd_,
                p_in_band=fb.estimate.p_in_band(level),
            )
        return obs, float(reward), False, self.decision >= s.n_decisions, info
