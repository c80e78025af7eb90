"""A lab's own performance curve, fitted from sessions in which nobody knows the band.

The band estimate (:mod:`common.band`) reads a period's balls on a
:class:`~common.band.PerformanceCurve`: how the share of balls caught and placed falls
with the challenge ``Δ = level - L``. The packaged curve is the simulated game's. A
real game differs, and a curve that is off by 0.7 levels for everyone costs the
band estimate dearly (on the family's training models, ada's share of periods 3-6 in
band fell from 90.6 % to 43.9 % and 75.0 %; ``docs/validation/performance_curve.md``).
:meth:`PerformanceCurve.fit` needs the challenge of every period, which only a
simulation knows.

:func:`fit_curve` needs only what a lab records: per session, each task period's level,
balls, caught and placed, and the person's answer. The person's band centre ``L`` is
unknown and marginalised: each session is run through the band estimate's forward
filter (answers and balls, the band drifting between periods, a flat prior over the
levels) and the curve maximises the product of the sessions' marginal likelihoods
(the filters' normalisers, :attr:`~common.band.BandEstimate.log_evidence_`). The
answers anchor where each person's band lies; the balls, read against it, give the
curve. Nothing is learnt about a curve from a session without answers.

Assumptions (say them when you publish the curve): the answers are unbiased on
average over the lab's people (a lean common to all of them moves the curve), the
answer model is the band estimate's (:class:`~common.band.BandSettings`), and each
person's own offset averages out (the fit is the lab's population curve, as the
packaged one is the simulation's).

Pure: numpy and scipy.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from common.band import BandEstimate, BandSettings, PerformanceCurve, _blur, _sig
from common.checks import check_counts

__all__ = ["CurveFit", "PeriodReading", "fit_curve", "sessions_log_evidence"]

ANSWERS = ("harder", "same", "easier")


@dataclass(frozen=True, slots=True)
class PeriodReading:
    """One task period of a session, as a lab records it."""

    level: float
    balls: int
    caught: int
    placed: int
    answer: str | None = None  # None: not answered
    options: tuple[str, ...] = ANSWERS  # what the question offered

    def __post_init__(self) -> None:
        if not math.isfinite(self.level):
            raise ValueError(f"level must be a number, got {self.level!r}")
        check_counts(self.balls, self.caught, self.placed)
        if self.answer is not None and self.answer not in self.options:
            raise ValueError(f"answer {self.answer!r} is not one of {self.options}")
        if not set(self.options) <= set(ANSWERS) or not self.options:
            raise ValueError(f"options must be some of {ANSWERS}, got {self.options!r}")


@dataclass(frozen=True, slots=True)
class CurveFit:
    """The fitted curve and what it rests on."""

    curve: PerformanceCurve
    log_likelihood: float  # of every session under ``curve``
    start_log_likelihood: float  # ... under the curve the fit started from
    sessions: int  # sessions with at least one answered period with balls
    periods: int  # periods with balls
    answered: int  # of them answered
    iterations: int
    start: PerformanceCurve = field(default_factory=PerformanceCurve)

    def shift(self, which: str = "catch") -> float:
        """How many levels later (> 0) than the start curve this curve's ``which``
        probability falls to half its ceiling: ``m - m_start``."""
        return float(getattr(self.curve, which)[1] - getattr(self.start, which)[1])

    def as_dict(self) -> dict[str, object]:
        return {
            "catch": list(self.curve.catch),
            "place": list(self.curve.place),
            "log_likelihood": self.log_likelihood,
            "start_log_likelihood": self.start_log_likelihood,
            "catch_shift_levels": self.shift("catch"),
            "place_shift_levels": self.shift("place"),
            "sessions": self.sessions,
            "periods": self.periods,
            "answered": self.answered,
            "iterations": self.iterations,
        }


class _Sessions:
    """The sessions as arrays (session × period × grid), what does not depend on the
    curve computed once: the answers' likelihood and the counts."""

    def __init__(
        self, sessions: Sequence[Sequence[PeriodReading]], levels: tuple[int, int],
        settings: BandSettings,
    ) -> None:
        probe = BandEstimate(levels, settings)
        self.grid = probe.grid
        self.drift_sd = settings.drift / settings.resolution
        kept = [list(s) for s in sessions if any(r.answer is not None for r in s)]
        if not kept:
            raise ValueError("no session has an answered period: nothing anchors the band")
        n_s, n_t, n_g = len(kept), max(len(s) for s in kept), self.grid.size
        self.answer_like = np.ones((n_s, n_t, n_g))
        self.delta = np.zeros((n_s, n_t, n_g))
        self.counts = np.zeros((3, n_s, n_t))  # balls, caught, placed (0: no evidence)
        self.present = np.zeros((n_s, n_t), bool)
        for i, s in enumerate(kept):
            for t, r in enumerate(s):
                self.present[i, t] = True
                if r.answer is not None:
                    like = probe._answer_likelihood(float(r.level), r.answer, r.options)
                    self.answer_like[i, t] = like.reshape(-1)
                self.delta[i, t] = float(r.level) - self.grid
                self.counts[:, i, t] = (r.balls, r.caught, r.placed)
        self.n_sessions = n_s
        self.n_periods = int((self.counts[0] > 0).sum())
        self.n_answered = sum(r.answer is not None and r.balls > 0 for s in kept for r in s)

    def log_evidence(self, curve: PerformanceCurve) -> float:
        """Σ over sessions of log P(answers, balls | curve), ``L`` marginalised."""
        n, c, p = self.counts
        pc = curve.probability(curve.catch, self.delta)
        pp = curve.probability(curve.place, self.delta)
        ll = (
            c[..., None] * np.log(pc) + (n - c)[..., None] * np.log1p(-pc)
            + p[..., None] * np.log(pp) + (c - p)[..., None] * np.log1p(-pp)
        )  # fmt: skip
        top = ll.max(axis=2, keepdims=True)
        like = self.answer_like * np.exp(ll - top)
        alpha = np.full((self.n_sessions, self.grid.size), 1.0 / self.grid.size)
        total = 0.0
        for t in range(like.shape[1]):
            if t and self.drift_sd > 0:
                alpha = _blur(alpha, self.drift_sd)
                alpha /= alpha.sum(axis=1, keepdims=True)  # a transition keeps the mass
            on = self.present[:, t]
            post = alpha[on] * like[on, t]
            norm = post.sum(axis=1)
            total += float(np.sum(np.log(norm) + top[on, t, 0]))
            alpha[on] = post / norm[:, None]
        return total


def sessions_log_evidence(
    sessions: Sequence[Sequence[PeriodReading]], curve: PerformanceCurve,
    levels: tuple[int, int] = (1, 7), settings: BandSettings | None = None,
) -> float:
    """The sessions' log marginal likelihood under ``curve`` (see :func:`fit_curve`)."""
    s = _fit_settings(settings)
    return _Sessions(sessions, levels, s).log_evidence(curve)


def _fit_settings(settings: BandSettings | None) -> BandSettings:
    # the population's curve: no personal offset, no lean (both average out over people)
    return replace(settings or BandSettings(), perf_offset_sd=0.0, answer_bias_sd=0.0)


def _pack(curve: PerformanceCurve) -> np.ndarray:
    def one(a: float, m: float, s: float) -> list[float]:
        a = min(max(a, 1e-4), 1 - 1e-4)
        return [math.log(a / (1 - a)), m, math.log(s)]

    return np.array(one(*curve.catch) + one(*curve.place))


def _unpack(th: np.ndarray) -> PerformanceCurve:
    def one(x: np.ndarray) -> tuple[float, float, float]:
        return (float(_sig(x[0])), float(x[1]), float(math.exp(min(5.0, x[2]))))

    return PerformanceCurve(catch=one(th[:3]), place=one(th[3:]))


def fit_curve(
    sessions: Sequence[Sequence[PeriodReading]],
    levels: tuple[int, int] = (1, 7),
    settings: BandSettings | None = None,
    *,
    start: PerformanceCurve | None = None,
    max_iterations: int = 3000,
    progress: Callable[[int, float], None] | None = None,
) -> CurveFit:
    """The performance curve that makes a lab's sessions most likely (module docstring).

    Parameters
    ----------
    sessions
        One list of :class:`PeriodReading` per session (one person), in period order.
    levels
        The game's ``(lowest, highest)`` level.
    settings
        The band estimate's model of the answers and the drift (its curve, offset and
        lean are not used); default :class:`~common.band.BandSettings`.
    start
        Where the search starts (default: the packaged curve).
    progress
        Called every 100 evaluations with ``(evaluations, best log likelihood)``.
    """
    from scipy.optimize import minimize

    start = start or PerformanceCurve()
    data = _Sessions(sessions, levels, _fit_settings(settings))
    if data.n_periods == 0:
        raise ValueError("no period has balls: nothing to fit a curve to")
    calls = [0]
    best = [-math.inf]

    def nll(th: np.ndarray) -> float:
        if np.any(np.abs(th) > 50):
            return math.inf
        value = data.log_evidence(_unpack(th))
        calls[0] += 1
        best[0] = max(best[0], value)
        if progress is not None and calls[0] % 100 == 0:
            progress(calls[0], best[0])
        return -value if math.isfinite(value) else math.inf

    x0 = _pack(start)
    res = minimize(
        nll, x0, method="Nelder-Mead",
        options={"maxiter": max_iterations, "maxfev": max_iterations, "xatol": 1e-3,
                 "fatol": 1e-3, "adaptive": True},
    )  # fmt: skip
    curve = _unpack(res.x)
    return CurveFit(
        curve=curve,
        log_likelihood=data.log_evidence(curve),
        start_log_likelihood=data.log_evidence(start),
        sessions=data.n_sessions,
        periods=data.n_periods,
        answered=data.n_answered,
        iterations=int(res.nit),
        start=start,
    )
