"""The ``ada`` controller's period: verdict, the person's answer, learning, the next level (pure).

One :class:`AdaController` per session (per person). After each task period it takes
the estimator's verdict on the period's variables (:func:`~.verdict.verdict`) and the
person's answer, and

1. **fuses** them and the period's balls (played, caught, placed: the game's
   counts) into the person's band estimate (:class:`~common.band.BandEstimate`):
   the answer, the verdict and the performance are readings of where this person's
   optimal challenge lies; how strongly this person's verdicts follow their challenge
   is learnt as a gain (a graded reading: the vote's size says how far the level lies
   from the band), how far their performance differs from the population's as an
   offset, and how far their answers lean as a lean;
2. **learns** from the answer when the model is adaptive: each voter of a weighted
   vote from its own variable when that variable was valid (a period without the
   haptic family still teaches the physiological and performance voters), a
   multivariate model from a complete row only;
3. **chooses** the next level: the one within ``max_step`` most likely to lie in the
   band (a move sized by the estimate's confidence), between levels about as likely
   the one the person asked for. (The rule before the performance reading, a trusted
   verdict's own one-level step, measured worse with it and was removed.)

The estimator service (:mod:`.service`) and ``mimics evaluate-loop`` both run it, so
the loop is evaluated with the service's controller.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from common.band import (
    PERF_OFFSET_SD,
    VERDICT_CURVE,
    BandEstimate,
    BandSettings,
    PerformanceCurve,
)
from services.state_estimator.verdict import (
    Verdict,
    check_answer_classes,
    is_three_state,
    is_vote,
    verdict,
)

__all__ = ["ADA_BAND", "AdaController", "AdaMove", "ada_band", "signed_strength"]

ALL_ANSWERS: tuple[str, ...] = ("harder", "same", "easier")

#: ada's fusion: binary answers given a lapse of 0.3 and a possible lean (SD 0.5 levels),
#: the performance read on the population's curve with a personal offset (SD 0.4 levels),
#: chosen on the family's training models only (binary answers, no robot, 45 sessions,
#: seed 5): 91.7 % of periods 3-6 in band (worst decile 75 %) with the performance and
#: the verdicts read as comparators, against 77.8 % (25 %) without the performance.
#:
#: The verdicts are read graded (``verdict_scale`` > 0): how far a verdict says "too easy"
#: or "too hard" says how far the level lies from the band, so the verdicts locate the
#: band rather than only say on which side it lies, and can tell a person whose answers
#: lean from one whose balls are offset (answers and balls alone cannot). The curve
#: (``a`` 0.51, ``c`` 1.26 levels) is a least-squares fit of the soft vote per unit weight
#: against the challenge over 540 periods of the training models (seed 101, all three
#: populations, binary answers, no robot; residual SD 0.14, 0.06 within a person,
#: ``tests/bench/verdict_curve.py``); the noise 0.3 was chosen on the training models
#: (seed 5: 89.4 / 91.1 / 94.4 / 94.4 / 93.3 % for 0.1 / 0.15 / 0.25 / 0.35 / 0.5, against
#: 91.7 % for the comparator; seed 7, healthy and chronic, 60 sessions: 89.6 against
#: 86.2 %): wider than a person's own scatter, because the model learns from the answers
#: during the session and a person's physiology is not the simulation's. The comparator
#: settings (``verdict_edge``, ``hold``) are then unused; ``verdict_prior`` still sets the
#: reported agreement's prior.
ADA_BAND = BandSettings(
    lapse=0.3,
    verdict_prior=0.9,
    verdict_prior_n=6.0,
    answer_bias_sd=0.5,
    perf_offset_sd=PERF_OFFSET_SD,
    verdict_scale=VERDICT_CURVE[0],  # graded (width and noise: the defaults, fitted)
)


def ada_band(performance_curve: str = "", levels: tuple[int, int] = (1, 7)) -> BandSettings:
    """:data:`ADA_BAND` reading the balls on a lab's curve (a ``mimics fit-performance``
    file, fitted in a game of ``levels``); "" = the packaged curve. ValueError naming the
    file when it cannot be read or was fitted for other levels."""
    if not performance_curve:
        return ADA_BAND
    return replace(ADA_BAND, performance=PerformanceCurve.load(performance_curve, levels))


def signed_strength(v: Verdict) -> float:
    """The verdict per unit of voting weight, in [-1, 1] (> 0: too easy): a vote's soft
    vote over the weights that voted; a multivariate model's decision, clipped."""
    if not math.isfinite(v.decision):
        return math.nan
    if math.isfinite(v.confidence):
        return math.copysign(v.confidence, v.soft) if v.soft != 0 else 0.0
    return max(-1.0, min(1.0, v.decision))


@dataclass(frozen=True, slots=True)
class AdaMove:
    """One period's outcome: the next level and what it was made from."""

    level: int  # the level proposed for the next period
    strength: float  # the verdict per unit weight (NaN: no verdict)
    learned: bool  # the model learnt from this period's answer
    band_mean: float  # the band estimate after the period, levels
    band_sd: float
    p_in_band: float  # P(the proposed level lies in the band)
    reliability: float  # the share of this person's verdicts that agreed with their answers
    verdict_gain: float  # how strongly this person's verdicts follow their challenge (0: not)


class AdaController:
    """The ``ada`` controller of one session (see the module docstring).

    Parameters
    ----------
    model : estimator
        The fitted model (a copy is kept: learning changes it for this person only).
    levels : (int, int)
        The game's levels.
    adapt : bool
        Learn from the answers (when the model can).
    start : float, optional
        The session's start level, the band estimate's first guess.
    max_step : int
        The most levels one decision may move (the bridge's rule).
    band : BandSettings, optional
        The fusion's model (default :data:`ADA_BAND`).
    tie : float
        Levels whose P(in band) is within ``tie`` of the best are ties, broken towards
        where the person asked to go (:meth:`~common.band.BandEstimate.best_level`).
    """

    def __init__(
        self,
        model: Any,
        levels: tuple[int, int],
        *,
        adapt: bool = True,
        start: float | None = None,
        max_step: int = 2,
        band: BandSettings | None = None,
        tie: float = 0.05,
    ) -> None:
        check_answer_classes(model)  # ValueError: a model the verdict would misread
        self.model = copy.deepcopy(model)
        self.tie = float(tie)
        self.levels = (int(levels[0]), int(levels[1]))
        self.vote = is_vote(self.model)
        # a three-state model learns "same" too (a binary one: "same" teaches nothing)
        self.labels: tuple[str, ...] = ("harder", "easier") + (
            ("same",) if is_three_state(self.model) else ()
        )
        self.adapt = bool(adapt) and hasattr(self.model, "partial_fit")
        self.max_step = int(max_step)
        self.band = BandEstimate(self.levels, ADA_BAND if band is None else band, start=start)
        self.periods = 0
        self.updates = 0  # answers the model learnt from
        self.voter_updates = 0  # voter-samples learnt (a vote: one per valid variable)

    # -- the period ---------------------------------------------------------------------

    def classify(self, x: np.ndarray, valid: np.ndarray | None = None) -> Verdict | None:
        """The verdict on one row of the model's variables (None: the model cannot say).

        A vote classifies with the variables that are valid; a multivariate model
        needs them all.
        """
        x = np.asarray(x, dtype=float)
        ok = np.isfinite(x) if valid is None else (np.asarray(valid, bool) & np.isfinite(x))
        if not (ok.all() or (self.vote and ok.any())):
            return None
        try:
            v = verdict(self.model, np.where(ok, x, 0.0), None if ok.all() else ok)
        except ValueError:
            return None
        return v if math.isfinite(v.decision) else None

    def period(
        self,
        level: int,
        v: Verdict | None,
        answer: str | None,
        x: np.ndarray | None = None,
        options: Sequence[str] = ALL_ANSWERS,
        performance: tuple[int, int, int] | None = None,
    ) -> AdaMove:
        """The period at ``level`` is over: fuse its verdict, answer and performance
        (``(balls, caught, placed)``, the game's counts), learn, choose."""
        b = self.band
        if self.periods:
            b.next_period()  # the band may have moved since the last period
        self.periods += 1
        strength = signed_strength(v) if v is not None else math.nan
        if answer is not None:
            b.observe_answer(level, answer, options)
            b.agree(strength, answer)
        if math.isfinite(strength):
            b.observe_verdict(level, strength)
        if performance is not None:
            b.observe_performance(level, *performance)
        learned = self.learn(x, answer) if x is not None else False
        prefer = {"harder": 1, "easier": -1}.get(answer or "", 0)
        nxt = b.best_level(int(level), self.max_step, prefer=prefer, tie=self.tie)
        return AdaMove(
            level=nxt,
            strength=strength,
            learned=learned,
            band_mean=b.mean_,
            band_sd=b.sd_,
            p_in_band=b.p_in_band(nxt),
            reliability=b.reliability_,
            verdict_gain=b.verdict_gain_,
        )

    def learn(self, x: np.ndarray, answer: str | None) -> bool:
        """Learn the period's row from the answer ("harder": it was too easy); False when
        there is nothing to learn (no answer, "same" for a binary model, not adaptive,
        nothing valid). A three-state model learns "same" too."""
        if not self.adapt or answer not in self.labels:
            return False
        row = np.asarray(x, dtype=float)[None, :]
        finite = np.isfinite(row)
        if not finite.any() or (not self.vote and not finite.all()):
            return False  # a multivariate model learns from complete rows only
        try:
            self.model.partial_fit(row, np.array([answer]))
        except ValueError:
            return False
        self.updates += 1
        self.voter_updates += int(finite.sum()) if self.vote else 1
        return True

    # -- what it says ------------------------------------------------------------------

    @property
    def agreement(self) -> float:
        """Share of the answered, decisive periods whose verdict agreed with the answer."""
        b = self.band
        return b.agreements_ / b.compared_ if b.compared_ else math.nan
