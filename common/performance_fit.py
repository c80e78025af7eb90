"""A lab's own performance curve, fitted from sessions in which nobody knows the band.

The band estimate (:mod:`common.band`) reads a period's balls on a
:class:`~common.band.PerformanceCurve`: how the share of balls caught and placed falls
with the challenge ``Δ = level - L``. The packaged curve is the simulated game's. A
real game differs: with everyone playing one reference level better or worse than the
simulation makes it, ada's share of periods 3-6 in band fell from 91.7 % to 57.2 % and
86.1 % on the family's training models (``docs/validation/performance_curve.md``).
:meth:`PerformanceCurve.fit` needs the challenge of every period, which only a
simulation knows.

:func:`fit_curve` needs only what a lab records: per session, each task period's level,
balls, caught and placed, and the person's answer. The person's band centre ``L`` is
unknown and marginalised: each session is run through the band estimate's forward
filter (answers and balls, the band drifting between periods), starting from the lab's
spread of band centres, which is fitted with the curve (empirical Bayes: the
nonparametric maximum-likelihood mixing distribution, by EM); the curve maximises the
product of the sessions' marginal likelihoods. The answers anchor where each person's
band lies; the balls, read against it, give the curve. A session without answers
teaches nothing about the curve and is left out.

By default one number is fitted: how many levels later (or earlier) both packaged
probabilities fall (a game easier or harder than the simulated one), with its standard
error from the profile's curvature and a likelihood-ratio test of the packaged curve;
``free="all"`` fits the six parameters.

Assumptions (say them when you publish the curve): the answers are unbiased on
average over the lab's people (a lean common to all of them moves the curve); they
follow :class:`~common.band.BandSettings`' answer model (lapses 0.15, the RL band
task's; ada reads answers with lapses of 0.3), no personal lean or offset; each
person's own offset averages out (the fit is the lab's population curve, as the
packaged one is the simulation's).

Pure: numpy and scipy.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from common.band import BandEstimate, BandSettings, PerformanceCurve, blur_rows, logistic
from common.checks import check_counts

__all__ = ["ANSWERS", "CurveFit", "PeriodReading", "fit_curve", "sessions_log_evidence"]

ANSWERS = ("harder", "same", "easier")
BINARY = ("harder", "easier")
Free = Literal["shift", "all"]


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
        if not isinstance(self.level, int | float) or not math.isfinite(self.level):
            raise ValueError(f"level must be a number, got {self.level!r}")
        check_counts(self.balls, self.caught, self.placed)
        if set(self.options) not in (set(ANSWERS), set(BINARY)) or len(self.options) > 3:
            raise ValueError(
                f"options must be harder, same, easier or harder, easier, got {self.options!r}"
            )
        if self.answer is not None and self.answer not in self.options:
            raise ValueError(f"answer {self.answer!r} is not one of {self.options}")


@dataclass(frozen=True, slots=True)
class CurveFit:
    """The fitted curve and what it rests on."""

    curve: PerformanceCurve
    log_likelihood: float  # of every session under ``curve``
    start_log_likelihood: float  # ... under the curve the fit started from
    sessions: int  # sessions with at least one answered period (the others are left out)
    periods: int  # periods with balls
    answered: int  # of them answered
    iterations: int  # the optimiser's: evaluations for a shift, iterations for all six
    start: PerformanceCurve = field(default_factory=PerformanceCurve)
    free: Free = "shift"  # what was fitted: one shift of both curves, or all six parameters
    shift_se: float = math.nan  # the shift's standard error, levels (from the curvature)
    # False: the search stopped at a bound or at its budget; the fit and its test are then
    # not to be trusted
    converged: bool = True

    @property
    def parameters(self) -> int:
        return 1 if self.free == "shift" else 6

    @property
    def p_value(self) -> float:
        """The likelihood-ratio test of the start curve against the fit: P(χ² with
        :attr:`parameters` degrees of freedom ≥ 2 Δ log likelihood). Small: the sessions
        reject the start (packaged) curve; large: it fits them as well, keep it."""
        from scipy.stats import chi2

        stat = max(0.0, 2.0 * (self.log_likelihood - self.start_log_likelihood))
        return float(chi2.sf(stat, self.parameters))

    def shift(self, which: str = "catch") -> float:
        """How many levels later (> 0) than the start curve this curve's ``which``
        probability falls to half its ceiling: ``m - m_start``."""
        return float(getattr(self.curve, which)[1] - getattr(self.start, which)[1])

    def as_dict(self) -> dict[str, object]:
        return {
            "catch": list(self.curve.catch),
            "place": list(self.curve.place),
            "free": self.free,
            "log_likelihood": self.log_likelihood,
            "start_log_likelihood": self.start_log_likelihood,
            "p_value": self.p_value,
            "catch_shift_levels": self.shift("catch"),
            "shift_se_levels": self.shift_se if math.isfinite(self.shift_se) else None,
            "place_shift_levels": self.shift("place"),
            "sessions": self.sessions,
            "periods": self.periods,
            "answered": self.answered,
            "iterations": self.iterations,
            "converged": self.converged,
        }


class _Sessions:
    """The sessions as arrays (session × period × grid), what does not depend on the
    curve computed once: the answers' likelihood and the counts."""

    def __init__(
        self, sessions: Sequence[Sequence[PeriodReading]], levels: tuple[int, int],
        settings: BandSettings,
    ) -> None:
        probe = BandEstimate(levels, settings)
        lo, hi = probe.levels
        self.grid = probe.grid
        self.drift_sd = settings.drift / settings.resolution
        for i, session in enumerate(sessions):
            for t, r in enumerate(session):
                if not lo <= r.level <= hi:
                    raise ValueError(
                        f"session {i + 1}, period {t + 1}: level {r.level:g} outside the "
                        f"game's {lo}..{hi} (--levels)"
                    )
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
                    like = probe.answer_likelihood(float(r.level), r.answer, r.options)
                    self.answer_like[i, t] = like.reshape(-1)
                self.delta[i, t] = float(r.level) - self.grid
                self.counts[:, i, t] = (r.balls, r.caught, r.placed)
        self.log_answer_like = np.log(self.answer_like)  # > 0 everywhere: lapses
        self.n_sessions = n_s
        self.n_periods = int((self.counts[0] > 0).sum())
        self.n_answered = sum(r.answer is not None and r.balls > 0 for s in kept for r in s)

    def log_balls(self, curve: PerformanceCurve) -> np.ndarray:
        """Each period's log likelihood of its balls over the grid (session, period, grid)."""
        n, c, p = (x[..., None] for x in self.counts)
        return curve.log_likelihood(self.delta, n, c, p)

    def band_prior(self, log_balls: np.ndarray, iterations: int = 30) -> np.ndarray:
        """The lab's distribution of band centres given the balls' log likelihoods
        (:meth:`log_balls` of a curve): the nonparametric maximum-likelihood mixing
        distribution over the grid (EM), each session's band taken as fixed over its
        periods for this step (the drift is small beside the spread between people); 1 %
        of it kept flat so that no band is ruled out."""
        logs = (log_balls + self.log_answer_like).sum(axis=1)  # absent periods add 0
        whole = np.exp(logs - logs.max(axis=1, keepdims=True))  # (sessions, grid)
        flat = np.full(self.grid.size, 1.0 / self.grid.size)
        prior = flat.copy()
        for _ in range(iterations):
            post = whole * prior
            post /= post.sum(axis=1, keepdims=True)
            prior = 0.99 * post.mean(axis=0) + 0.01 * flat
        return prior

    def log_evidence(self, log_balls: np.ndarray, prior: np.ndarray | None = None) -> float:
        """Σ over sessions of log P(answers, balls | curve) given the balls' log likelihoods
        under the curve (:meth:`log_balls`), ``L`` marginalised over ``prior`` (default:
        flat over the grid)."""
        top = log_balls.max(axis=2, keepdims=True)
        like = self.answer_like * np.exp(log_balls - top)
        if prior is None:
            alpha = np.full((self.n_sessions, self.grid.size), 1.0 / self.grid.size)
        else:
            alpha = np.tile(prior / prior.sum(), (self.n_sessions, 1))
        total = 0.0
        for t in range(like.shape[1]):
            if t and self.drift_sd > 0:
                alpha = blur_rows(alpha, self.drift_sd)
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
    """The sessions' log marginal likelihood under ``curve`` with a *flat* prior over the
    band centre (each session as a fresh :class:`~common.band.BandEstimate` would see it,
    its ``log_evidence_``); :func:`fit_curve` uses the lab's fitted prior instead."""
    data = _Sessions(sessions, levels, _fit_settings(settings, levels))
    return data.log_evidence(data.log_balls(curve))


def _fit_settings(settings: BandSettings | None, levels: tuple[int, int]) -> BandSettings:
    # the population's curve: no personal offset, no lean (both average out over people)
    s = settings if settings is not None else BandSettings().for_levels(levels)
    return replace(s, perf_offset_sd=0.0, answer_bias_sd=0.0)


def _pack(curve: PerformanceCurve) -> np.ndarray:
    def one(a: float, m: float, s: float) -> list[float]:
        a = min(max(a, 1e-4), 1 - 1e-4)
        return [math.log(a / (1 - a)), m, math.log(s)]

    return np.array(one(*curve.catch) + one(*curve.place))


def _unpack(th: np.ndarray) -> PerformanceCurve:
    def one(x: np.ndarray) -> tuple[float, float, float]:
        # a ceiling of exactly 0 is no curve: the logistic underflows below -37
        a = min(1.0, max(1e-4, float(logistic(x[0]))))
        return (a, float(x[1]), float(math.exp(min(5.0, x[2]))))

    return PerformanceCurve(catch=one(th[:3]), place=one(th[3:]))


def fit_curve(
    sessions: Sequence[Sequence[PeriodReading]],
    levels: tuple[int, int] = (1, 7),
    settings: BandSettings | None = None,
    *,
    start: PerformanceCurve | None = None,
    free: Free = "shift",
    max_iterations: int = 3000,
    progress: Callable[[int, float], None] | None = None,
) -> CurveFit:
    """The performance curve that makes a lab's sessions most likely (module docstring).

    Parameters
    ----------
    sessions
        One list of :class:`PeriodReading` per session (one person), in period order.
    levels
        The game's ``(lowest, highest)`` level; every reading's level must lie in it.
    settings
        The model of the answers and the drift, in the game's levels (its curve, offset
        and lean are not used); default :class:`~common.band.BandSettings` for ``levels``.
    start
        Where the search starts and what the test compares with (default: the packaged
        curve for ``levels``).
    free
        ``"shift"`` (default): one number, how many levels later (or earlier) both of the
        start curve's probabilities fall, the rest kept; a game harder or easier than the
        simulated one. ``"all"``: the six parameters (ceilings and slopes too), which needs
        many more sessions: with 15 it did no better than the shift
        (``docs/validation/performance_curve.md``).
    max_iterations
        ``"all"`` only: the Nelder-Mead budget (iterations and evaluations).
    progress
        Called every 100 evaluations (10 for a shift) with ``(evaluations, best log
        likelihood)``.
    """
    from scipy.optimize import minimize

    start = start or PerformanceCurve.packaged(levels)
    if free not in ("shift", "all"):
        raise ValueError(f"free must be 'shift' or 'all', got {free!r}")
    data = _Sessions(sessions, levels, _fit_settings(settings, levels))
    if data.n_periods == 0:
        raise ValueError("no period has balls: nothing to fit a curve to")
    seen: dict[PerformanceCurve, float] = {}  # the start and the optimum are asked for again

    def evidence(curve: PerformanceCurve) -> float:
        if curve in seen:
            return seen[curve]
        # the lab's spread of bands is fitted for every curve tried (empirical Bayes): a
        # flat prior over the grid, wider than the people are, biased the shift by 0.1-0.2
        log_balls = data.log_balls(curve)
        value = seen[curve] = data.log_evidence(log_balls, data.band_prior(log_balls))
        if progress is not None and len(seen) % (10 if free == "shift" else 100) == 0:
            progress(len(seen), max(seen.values()))
        return value

    if free == "shift":
        from scipy.optimize import minimize_scalar

        bound = float(levels[1] - levels[0]) / 2
        res = minimize_scalar(
            lambda shift: -evidence(start.shifted(shift)),
            bounds=(-bound, bound), method="bounded", options={"xatol": 1e-3},
        )  # fmt: skip
        x = float(res.x)
        curve, iterations = start.shifted(x), int(res.nfev)
        converged = bool(res.success) and abs(x) < bound - 0.01
        h = 0.05  # the profile's curvature at the optimum: the shift's standard error
        ends = [evidence(start.shifted(x + e)) for e in (-h, h)]
        bend = (ends[0] + ends[1] - 2.0 * evidence(curve)) / h**2
        shift_se = 1.0 / math.sqrt(-bend) if bend < 0 else math.inf
    else:
        shift_se = math.nan

        def nll(th: np.ndarray) -> float:
            if np.any(np.abs(th) > 50):
                return math.inf
            value = evidence(_unpack(th))
            return -value if math.isfinite(value) else math.inf

        res = minimize(
            nll, _pack(start), method="Nelder-Mead",
            options={"maxiter": max_iterations, "maxfev": max_iterations, "xatol": 1e-3,
                     "fatol": 1e-3, "adaptive": True},
        )  # fmt: skip
        curve, iterations, converged = _unpack(res.x), int(res.nit), bool(res.success)
    return CurveFit(
        curve=curve,
        log_likelihood=evidence(curve),
        start_log_likelihood=evidence(start),
        sessions=data.n_sessions,
        periods=data.n_periods,
        answered=data.n_answered,
        iterations=iterations,
        start=start,
        free=free,
        shift_se=shift_se,
        converged=converged,
    )
