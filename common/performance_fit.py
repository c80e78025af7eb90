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
    free: str = "shift"  # what was fitted: one shift of both curves, or all six parameters
    shift_se: float = math.nan  # the shift's standard error, levels (from the curvature)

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

    def _likelihoods(self, curve: PerformanceCurve) -> tuple[np.ndarray, np.ndarray]:
        """Each period's likelihood over the grid, scaled by ``exp(-top)`` per period."""
        n, c, p = self.counts
        pc = curve.probability(curve.catch, self.delta)
        pp = curve.probability(curve.place, self.delta)
        ll = (
            c[..., None] * np.log(pc) + (n - c)[..., None] * np.log1p(-pc)
            + p[..., None] * np.log(pp) + (c - p)[..., None] * np.log1p(-pp)
        )  # fmt: skip
        top = ll.max(axis=2, keepdims=True)
        return self.answer_like * np.exp(ll - top), top

    def band_prior(self, curve: PerformanceCurve, iterations: int = 30) -> np.ndarray:
        """The lab's distribution of band centres under ``curve``: the nonparametric
        maximum-likelihood mixing distribution over the grid (EM), each session's band
        taken as fixed over its periods for this step (the drift is small beside the
        spread between people); 1 % of it kept flat so that no band is ruled out."""
        like, _ = self._likelihoods(curve)
        logs = np.log(np.where(self.present[..., None], like, 1.0)).sum(axis=1)
        whole = np.exp(logs - logs.max(axis=1, keepdims=True))  # (sessions, grid)
        flat = np.full(self.grid.size, 1.0 / self.grid.size)
        prior = flat.copy()
        for _ in range(iterations):
            post = whole * prior
            post /= post.sum(axis=1, keepdims=True)
            prior = 0.99 * post.mean(axis=0) + 0.01 * flat
        return prior

    def log_evidence(self, curve: PerformanceCurve, prior: np.ndarray | None = None) -> float:
        """Σ over sessions of log P(answers, balls | curve), ``L`` marginalised over
        ``prior`` (default: flat over the grid)."""
        like, top = self._likelihoods(curve)
        if prior is None:
            alpha = np.full((self.n_sessions, self.grid.size), 1.0 / self.grid.size)
        else:
            alpha = np.tile(prior / prior.sum(), (self.n_sessions, 1))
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


def _shifted(curve: PerformanceCurve, shift: float) -> PerformanceCurve:
    (a, m, s), (b, n, t) = curve.catch, curve.place
    return PerformanceCurve(catch=(a, m + shift, s), place=(b, n + shift, t))


def fit_curve(
    sessions: Sequence[Sequence[PeriodReading]],
    levels: tuple[int, int] = (1, 7),
    settings: BandSettings | None = None,
    *,
    start: PerformanceCurve | None = None,
    free: str = "shift",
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
    free
        ``"shift"`` (default): one number, how many levels later (or earlier) both of the
        start curve's probabilities fall, the rest kept; a game harder or easier than the
        simulated one. ``"all"``: the six parameters (ceilings and slopes too), which needs
        many more sessions: with 15, the fit's own noise cost more than a right packaged
        curve gave (``docs/validation/performance_curve.md``).
    progress
        Called every 100 evaluations (10 for a shift) with ``(evaluations, best log
        likelihood)``.
    """
    from scipy.optimize import minimize

    start = start or PerformanceCurve()
    if free not in ("shift", "all"):
        raise ValueError(f"free must be 'shift' or 'all', got {free!r}")
    data = _Sessions(sessions, levels, _fit_settings(settings))
    if data.n_periods == 0:
        raise ValueError("no period has balls: nothing to fit a curve to")
    calls = [0]
    best = [-math.inf]

    def evidence(curve: PerformanceCurve) -> float:
        # the lab's spread of bands is fitted for every curve tried (empirical Bayes): a
        # flat prior over the grid, wider than the people are, biased the shift by 0.1-0.2
        value = data.log_evidence(curve, data.band_prior(curve))
        calls[0] += 1
        best[0] = max(best[0], value)
        if progress is not None and calls[0] % (10 if free == "shift" else 100) == 0:
            progress(calls[0], best[0])
        return value

    if free == "shift":
        from scipy.optimize import minimize_scalar

        span = float(levels[1] - levels[0])
        res = minimize_scalar(
            lambda shift: -evidence(_shifted(start, shift)),
            bounds=(-span / 2, span / 2), method="bounded", options={"xatol": 1e-3},
        )  # fmt: skip
        curve, iterations = _shifted(start, float(res.x)), int(res.nfev)
        h = 0.05  # the profile's curvature at the optimum: the shift's standard error
        ends = [evidence(_shifted(start, float(res.x) + e)) for e in (-h, h)]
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
        curve, iterations = _unpack(res.x), int(res.nit)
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
    )
