"""Where this person's optimal-challenge band lies, in levels: one estimate from all the
evidence (pure numpy).

Shared by the state estimator's ``ada`` controller (which fuses the person's answers with
its verdicts) and the RL agent (whose observation and reward it can give): what two
services share lives in ``common/``.

The person's answer after a period ("harder" / "easier", or "same") and the
estimator's verdict on that period ("too easy" / "too hard" from the physiology,
the performance and the movements) are two noisy readings of one thing: where the
level that challenges this person optimally lies. :class:`BandEstimate` keeps a
posterior over that level ``L`` on a fine grid (a per-person Bayesian filter) and
updates it with each reading, so neither overrides the other:

- **An answer** at level ``ℓ`` follows a psychometric model of the band:
  ``P(harder) ∝ ε/2 + (1-ε) σ((L - ℓ - w)/s)``,
  ``P(easier) ∝ ε/2 + (1-ε) σ((ℓ - L - w)/s)``, ``P(same)`` the rest. ``w`` is the
  half-width of the band, ``s`` how sharp its edges are, ``ε`` the share of
  random answers. When the protocol offers no "same" (the study's), the answer
  is ``harder`` with ``P(harder) / (P(harder) + P(easier))``, which is what a
  person forced to choose does: inside the band the two are about equally
  likely, so a binary answer near the band says little and far from it a lot.
- **A verdict** at level ``ℓ`` with soft vote ``v`` (> 0: too easy) is right
  with the verdicts' reliability ``r`` for this person: ``P(too easy) =
  r σ((L - ℓ)/s_v) + (1 - r)(1 - σ((L - ℓ)/s_v))`` (``s_v``: ``verdict_edge``,
  softer than the answers'). ``r`` is learnt from how often this person's
  decisive verdicts agreed with their own answers (a Beta posterior from a
  prior of ``verdict_prior`` agreements in ``verdict_prior_n`` periods): a
  physiology that does not follow this person's challenge stops pulling the
  estimate. A verdict too close to call (``|v| < hold``) is no evidence: a vote
  is weak inside the band, but also when a person's signals do not respond.
- **A graded verdict** (``verdict_scale`` > 0, ada's reading): the soft vote ``v`` is
  ``N(g a tanh((L - ℓ)/c), σ²)``, so its size says how far ``ℓ`` lies from the band,
  not only on which side; ``g`` is this person's verdict gain (how strongly their
  verdicts follow their challenge), a further axis of the joint learnt with everything
  else, in place of the comparator's reliability. ``g = 0`` is the verdicts saying
  nothing of this person: any vote equally likely (uniform on [-1, 1]), so a person
  whose verdicts contradict their answers period after period ends there and is
  followed, as the comparator's reliability ends at a coin's.
  Why: when a person's answers and balls disagree the same way every period, an answer
  lean and a performance offset explain them equally well; verdicts that locate the
  band tell the two apart.
- **Between periods** the band drifts (the person learns, tires): the posterior
  is blurred by a Gaussian of ``drift`` levels, a Kalman filter's process noise.
- **A lean** (``answer_bias_sd`` > 0): the posterior is joint over ``L`` and a lean
  ``b`` of this person's answers (read at ``L - b``; verdicts at ``L``), so answers
  that disagree with trusted verdicts the same way every period become a lean.
- **The performance** of a period at level ``ℓ`` (``balls`` played, ``caught``,
  ``placed``) is graded evidence of how far ``ℓ`` lies from ``L``, where answers and
  verdicts only say on which side: each ball is caught with ``P(catch | Δ)`` and a
  caught ball placed with ``P(place | Δ)``, both ``a σ(-(Δ - m)/s)`` in the challenge
  ``Δ = ℓ - L + d`` (:class:`PerformanceCurve`, a population's curve), a binomial
  likelihood per period. ``d`` is this person's own offset (their performance at a
  level is not the population's): with ``perf_offset_sd`` > 0 the posterior is also
  joint over ``d``, so performance that disagrees with the answers the same way
  every period becomes an offset rather than a wrong band. Why it matters: answers
  and verdicts at whole levels are comparators, which cannot tell a centre of 4.2
  from one of 4.8 (both "harder" at 4, "easier" at 5) although only one of 4 and 5
  is in the band; the share of balls caught and placed can.

The next level is the one, within ``max_step`` of the current, most likely to be
in the band: ``argmax_ℓ P(|ℓ - L| ≤ w)``; levels within ``tie`` of the best are ties,
broken towards where the person asked to go, else the nearer one. A confident
estimate moves the level far; an uncertain one little or not at all: the move is
sized by the confidence.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.ndimage import convolve1d

from common.checks import check_counts

__all__ = [
    "PERF_OFFSET_SD",
    "VERDICT_CURVE",
    "VERDICT_GAIN_MEAN",
    "VERDICT_GAIN_SD",
    "VERDICT_NOISE",
    "BandEstimate",
    "BandSettings",
    "PerformanceCurve",
    "blur_rows",
    "counts_of",
    "logistic",
    "performance_counts",
]

#: the levels the packaged settings and curve are in: the ball game's 1..7
PACKAGED_LEVELS = (1, 7)


def logistic(z: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * z))  # the logistic, without overflow


def _axis(sd: float) -> tuple[np.ndarray, np.ndarray]:
    """A nuisance axis of the joint (values, Gaussian prior weights); one point at 0."""
    if sd <= 0:
        return np.zeros(1), np.ones(1)
    values = np.linspace(-2.5, 2.5, 21) * sd
    return values, np.exp(-0.5 * (values / sd) ** 2)


def _span_ratio(levels: tuple[int, int]) -> float:
    lo, hi = int(levels[0]), int(levels[1])
    if not lo < hi:
        raise ValueError(f"levels must be (low, high) with low < high, got {levels!r}")
    return (hi - lo) / (PACKAGED_LEVELS[1] - PACKAGED_LEVELS[0])


def blur_rows(rows: np.ndarray, sd: float) -> np.ndarray:
    """Each row blurred by a Gaussian of ``sd`` grid steps (4 SD wide), reflected at the
    ends (``d c b | a b c d``) rather than cut, so that the mass near an end stays there
    instead of leaking off the grid (the callers renormalise).

    One pass of scipy's single-threaded 1-D convolution over all rows, about 4 times
    faster than a numpy sum of shifted copies (``tests/bench/band.py``); no BLAS, whose
    threads fight a busy machine's other processes.
    """
    n = rows.shape[-1]
    half = min(math.ceil(4 * sd), n - 1)
    k = np.exp(-0.5 * (np.arange(-half, half + 1) / sd) ** 2)
    return convolve1d(np.asarray(rows, dtype=float), k / k.sum(), axis=-1, mode="mirror")


#: the prior SD (levels of the 1..7 game) of a person's performance offset that ada and the
#: RL band task assume: 0.4 levels, chosen with ada's settings on the training models
PERF_OFFSET_SD = 0.4


@dataclass(frozen=True, slots=True)
class PerformanceCurve:
    """How a population's performance falls with the challenge ``Δ = level - L`` (levels):
    ``P(catch) = a σ(-(Δ - m)/s)`` and ``P(place | caught)`` the same, ``(a, m, s)`` each.

    The defaults are a maximum-likelihood fit (binomial, per ball) to 1260 periods of
    the family's *training* models (``common.sim.family.TRAINING_MODELS``, subacute,
    seed 101, levels drawn at random) played in the simulated ball game; their
    dispersion about the fit is binomial (variance of the z-scores 1.00 and 1.12).
    A lab fits its own from its recorded sessions, where nobody knows the band, with
    ``mimics fit-performance`` (:func:`common.performance_fit.fit_curve`), and loads it
    with :meth:`load`; :meth:`fit` needs each period's challenge (a simulation's)."""

    catch: tuple[float, float, float] = (0.88, 0.975, 0.532)
    place: tuple[float, float, float] = (0.782, 0.642, 0.557)

    def __post_init__(self) -> None:
        for name in ("catch", "place"):
            a, m, s = (float(v) for v in getattr(self, name))
            if not (0 < a <= 1 and math.isfinite(m) and math.isfinite(s) and s > 0):
                got = getattr(self, name)
                raise ValueError(f"{name} must be (a in (0, 1], m, s > 0), got {got!r}")

    @staticmethod
    def probability(params: tuple[float, float, float], delta: np.ndarray) -> np.ndarray:
        a, m, s = params
        return np.clip(a * logistic(-(delta - m) / s), 1e-4, 1 - 1e-4)

    def log_likelihood(
        self, delta: np.ndarray, balls: np.ndarray | int, caught: np.ndarray | int,
        placed: np.ndarray | int,
    ) -> np.ndarray:
        """log P(``caught`` of ``balls``, ``placed`` of those | ``delta``), binomial per ball,
        without the binomial coefficients (the same for every challenge and curve); the
        counts broadcast against ``delta``."""
        pc = self.probability(self.catch, delta)
        pp = self.probability(self.place, delta)
        return (
            caught * np.log(pc) + (balls - caught) * np.log1p(-pc)
            + placed * np.log(pp) + (caught - placed) * np.log1p(-pp)
        )  # fmt: skip

    def scaled(self, k: float) -> PerformanceCurve:
        """This curve for a game whose levels are ``k`` times as long (midpoints and slopes
        times ``k``; the ceilings are shares, not lengths)."""
        (a, m, s), (b, n, t) = self.catch, self.place
        return PerformanceCurve(catch=(a, m * k, s * k), place=(b, n * k, t * k))

    @classmethod
    def packaged(cls, levels: tuple[int, int] = PACKAGED_LEVELS) -> PerformanceCurve:
        """The packaged curve for a game of ``levels``: the 1..7 game's, its lengths scaled
        with the span (a 1..10 game's curve falls over 1.5 times as many levels)."""
        return BandSettings().for_levels(levels).performance

    def shifted(self, levels: float) -> PerformanceCurve:
        """This curve falling ``levels`` later (> 0: a game easier by that much)."""
        (a, m, s), (b, n, t) = self.catch, self.place
        return PerformanceCurve(catch=(a, m + levels, s), place=(b, n + levels, t))

    def save(self, path: str | os.PathLike[str], **meta: object) -> None:
        """Write the curve as JSON: ``catch``, ``place`` and ``meta`` (what it rests on;
        ``levels``, the game's, is checked by :meth:`load`). ValueError naming the file
        when it cannot be written."""
        body = {**meta, "catch": list(self.catch), "place": list(self.place)}
        try:
            Path(path).write_text(json.dumps(body, indent=2, allow_nan=False) + "\n")
        except OSError as exc:
            raise ValueError(f"performance curve {str(path)!r}: {exc.strerror or exc}") from None

    @classmethod
    def load(
        cls, path: str | os.PathLike[str], levels: tuple[int, int] | None = None
    ) -> PerformanceCurve:
        """A curve written by :meth:`save` (``mimics fit-performance``); ValueError naming
        the file for a missing file, bad JSON, bad parameters, or (with ``levels``) a curve
        fitted in a game of other levels."""
        name = repr(str(path))
        try:
            body = json.loads(Path(path).read_text())
            if not isinstance(body, dict):
                raise ValueError("expected a JSON object with catch and place")
            catch, place = body["catch"], body["place"]
            if not (len(catch) == 3 and len(place) == 3):
                raise ValueError("catch and place must each be [a, m, s]")
            if not all(isinstance(v, int | float) and not isinstance(v, bool)
                       for v in (*catch, *place)):  # fmt: skip
                raise ValueError("catch and place must be numbers")
            (a, m, s), (b, n, t) = catch, place
            curve = cls(catch=(float(a), float(m), float(s)), place=(float(b), float(n), float(t)))
        except FileNotFoundError:
            raise ValueError(f"performance curve {name}: no such file") from None
        except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            why = f"missing {exc}" if isinstance(exc, KeyError) else str(exc)
            raise ValueError(f"performance curve {name}: {why}") from None
        fitted = body.get("levels")
        if levels is not None and fitted is not None and list(fitted) != list(levels):
            raise ValueError(
                f"performance curve {name}: fitted in a game of levels {fitted[0]}..{fitted[1]}, "
                f"not {levels[0]}..{levels[1]}"
            )
        return curve

    @classmethod
    def fit(
        cls, challenge: Sequence[float], balls: Sequence[int], caught: Sequence[int],
        placed: Sequence[int],
    ) -> PerformanceCurve:
        """The maximum-likelihood curve from periods of known challenge (levels)."""
        from scipy.optimize import minimize

        d = np.asarray(challenge, float)
        n, c, p = (np.asarray(v, float) for v in (balls, caught, placed))
        if not (d.size == n.size == c.size == p.size) or d.size < 3:
            raise ValueError("need at least 3 periods, every array of the same length")
        if not (np.all(np.isfinite(d)) and np.all((p >= 0) & (p <= c) & (c <= n))):
            raise ValueError("need finite challenges and 0 <= placed <= caught <= balls")

        def one(k: np.ndarray, of: np.ndarray, x0: list[float]) -> tuple[float, float, float]:
            def nll(th: np.ndarray) -> float:
                q = cls.probability((float(logistic(th[0])), th[1], math.exp(th[2])), d)
                return -float(np.sum(k * np.log(q) + (of - k) * np.log(1 - q)))

            th = minimize(nll, x0, method="Nelder-Mead", options={"maxiter": 4000}).x
            return (float(logistic(th[0])), float(th[1]), float(math.exp(th[2])))

        return cls(catch=one(c, n, [2.0, 1.0, -0.5]), place=one(p, c, [1.0, 0.5, -0.5]))


#: the prior of a person's verdict gain (graded reading), over 0..2 in steps of 0.25: the
#: spread of per-person gains on the family's training models (median 1.03, 10-90 %
#: 0.41-1.46; seed 101, 90 sessions, binary answers, no robot)
VERDICT_GAIN_MEAN, VERDICT_GAIN_SD = 1.0, 0.45


#: the graded verdict's curve ``(a, c)``, ``c`` in the 1..7 game's levels: a least-squares
#: fit of the estimator's soft vote per unit weight against the challenge over 540
#: periods of the family's training models (``tests/bench/verdict_curve.py``); and the
#: reading's noise ``sigma``, wider than one person's scatter about it (0.06) because the
#: estimator learns from the answers during a session and a person's physiology is not
#: the simulation's (chosen with ada on the training models; rl reads the same)
VERDICT_CURVE: tuple[float, float] = (0.51, 1.26)
VERDICT_NOISE = 0.3


def _gain_axis(scale: float) -> tuple[np.ndarray, np.ndarray]:
    if scale <= 0:
        return np.ones(1), np.ones(1)
    values = np.linspace(0.0, 2.0, 9)
    return values, np.exp(-0.5 * ((values - VERDICT_GAIN_MEAN) / VERDICT_GAIN_SD) ** 2)


@dataclass(frozen=True, slots=True)
class BandSettings:
    """The model of the evidence (see the module docstring); levels are the game's."""

    # w, s, ε: the reference person's answers (common.sim.subject: a band of one reference
    # level, 0.67 of the 1..7 game's; edges of temperature 0.25 + noise ~ 0.37 reference
    # levels, 0.25 game levels; lapses ~ 0.12, a third of them "same")
    half_width: float = 0.67
    edge: float = 0.25
    lapse: float = 0.15
    drift: float = 0.15  # levels the band moves between two periods (SD)
    verdict_edge: float = 0.8  # the verdicts' psychometric slope is softer than answers'
    verdict_prior: float = 0.7  # prior reliability of a verdict for a new person
    verdict_prior_n: float = 4.0  # ... worth this many periods of agreement
    hold: float = 0.1  # a verdict with |soft vote| below this (per unit weight) says nothing
    # the graded reading of a verdict (verdict_scale > 0; 0: the comparator above): the
    # soft vote per unit weight v ~ N(g a tanh((L - level)/c), sigma^2), a = verdict_scale,
    # c = verdict_width (levels), sigma = verdict_noise, g this person's own gain (how
    # strongly their verdicts follow their challenge: 0 for signals that do not respond),
    # a fourth axis of the joint with a Gaussian prior (VERDICT_GAIN_MEAN, _SD) on [0, 2]
    verdict_scale: float = 0.0  # VERDICT_CURVE[0] reads graded on the fitted curve
    verdict_width: float = VERDICT_CURVE[1]
    verdict_noise: float = VERDICT_NOISE
    # a person's answers may lean to one side whatever the level (some always want it
    # harder): with a prior SD > 0 the estimate is joint over the band centre L and that
    # lean b in levels, answers read at L - b and verdicts at L, so verdicts that
    # disagree with the answers *the same way* every period are read as a lean rather
    # than as unreliable verdicts; 0: no lean (answers are taken at their word)
    answer_bias_sd: float = 0.0
    performance: PerformanceCurve = PerformanceCurve()
    # this person's performance offset d (levels, prior SD): their balls may be caught as
    # if the level were d harder than the population's curve says; 0: taken at its word
    perf_offset_sd: float = 0.0
    margin: float = 1.0  # the grid extends this far beyond the levels
    resolution: float = 0.05  # grid step, levels

    def __post_init__(self) -> None:
        for name in (
            "half_width", "edge", "verdict_edge", "resolution", "verdict_prior_n",
            "verdict_width", "verdict_noise",
        ):  # fmt: skip
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        for name in ("answer_bias_sd", "perf_offset_sd"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v <= 3):
                raise ValueError(f"{name} must lie in [0, 3], got {v!r}")
        for name in ("lapse", "hold"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v < 1):
                raise ValueError(f"{name} must lie in [0, 1), got {v!r}")
        if not (0.5 <= self.verdict_prior < 1):
            raise ValueError(f"verdict_prior must lie in [0.5, 1), got {self.verdict_prior!r}")
        if not (math.isfinite(self.drift) and self.drift >= 0):
            raise ValueError(f"drift must be >= 0, got {self.drift!r}")
        if not (math.isfinite(self.verdict_scale) and 0 <= self.verdict_scale <= 1):
            raise ValueError(f"verdict_scale must lie in [0, 1], got {self.verdict_scale!r}")

    def verdict_curve(self, band_above_level: np.ndarray | float) -> np.ndarray:
        """The graded verdict of a person of gain 1 whose band centre lies
        ``band_above_level`` levels above the level played: ``a tanh(x / c)``."""
        return self.verdict_scale * np.tanh(np.asarray(band_above_level) / self.verdict_width)

    def for_levels(
        self, levels: tuple[int, int], performance: PerformanceCurve | None = None
    ) -> BandSettings:
        """These settings (in the 1..7 game's levels) for a game of ``levels``: every length
        scaled with the span, so a 1..10 game's band is one level; ``performance``, a
        curve already in that game's levels (a lab's own), replaces the scaled one."""
        k = _span_ratio(levels)
        return replace(
            self,
            half_width=self.half_width * k, edge=self.edge * k, drift=self.drift * k,
            verdict_edge=self.verdict_edge * k, verdict_width=self.verdict_width * k,
            margin=self.margin * k,
            resolution=self.resolution * k, answer_bias_sd=self.answer_bias_sd * k,
            perf_offset_sd=self.perf_offset_sd * k,
            performance=performance or self.performance.scaled(k),
        )  # fmt: skip


class BandEstimate:
    """The posterior over this person's band centre ``L`` (see the module docstring).

    Parameters
    ----------
    levels : (int, int)
        The game's lowest and highest level.
    settings : BandSettings, optional
    start : float, optional
        A first guess of ``L`` (e.g. the start level): a broad prior around it
        (SD half the level range); None: flat over the levels.

    Attributes
    ----------
    answers_, verdicts_ : int
        Readings taken so far; ``agreements_`` verdicts that agreed with the answer of
        the same period (``agree``).
    log_evidence_ : float
        The log marginal likelihood of every reading taken so far under this model and
        its prior (the sum of the filter's log normalisers; the quantity
        :func:`common.performance_fit.fit_curve` maximises, there under the lab's
        fitted prior of band centres).
    """

    def __init__(
        self,
        levels: tuple[int, int],
        settings: BandSettings | None = None,
        *,
        start: float | None = None,
    ) -> None:
        lo, hi = int(levels[0]), int(levels[1])
        if not lo < hi:
            raise ValueError(f"levels must be (low, high) with low < high, got {levels!r}")
        self.levels = (lo, hi)
        self.settings = s = settings if settings is not None else BandSettings()
        self.grid = np.arange(lo - s.margin, hi + s.margin + 1e-9, s.resolution)
        if start is None:
            prior = np.ones_like(self.grid)
        else:
            sd = (hi - lo) / 2.0
            prior = np.exp(-0.5 * ((self.grid - float(start)) / sd) ** 2)
        self.bias, lean = _axis(s.answer_bias_sd)
        self.offset, off = _axis(s.perf_offset_sd)
        self.gain, gain = _gain_axis(s.verdict_scale)
        joint = (
            gain[:, None, None, None] * lean[None, :, None, None]
            * off[None, None, :, None] * prior[None, None, None, :]
        )  # fmt: skip
        # over (verdict gain g, lean b, performance offset d, centre L); a reading's
        # likelihood of shape (L,), (b, 1, L), (1, d, L) or (g, 1, 1, L) broadcasts
        self.joint = joint / joint.sum()
        self.answers_ = self.verdicts_ = self.performances_ = 0
        self.agreements_ = 0
        self.compared_ = 0
        self.log_evidence_ = 0.0

    # -- readings -----------------------------------------------------------------------

    def answer_likelihood(self, level: float, answer: str, options: Sequence[str]) -> np.ndarray:
        """P(``answer`` at ``level`` | lean, centre) over the joint's grid, shape (lean, 1,
        centre): the answers' model of the module docstring."""
        s = self.settings
        felt = self.grid[None, None, :] - self.bias[:, None, None]  # the centre they show
        harder = s.lapse / 2 + (1 - s.lapse) * logistic((felt - level - s.half_width) / s.edge)
        easier = s.lapse / 2 + (1 - s.lapse) * logistic((level - felt - s.half_width) / s.edge)
        if "same" not in options:
            total = harder + easier
            return harder / total if answer == "harder" else easier / total
        if answer == "harder":
            return harder
        if answer == "easier":
            return easier
        return np.clip(1.0 - harder - easier, 1e-6, None)

    def observe_answer(
        self,
        level: float,
        answer: str,
        options: Sequence[str] = ("harder", "same", "easier"),
    ) -> None:
        """The person's answer after a period at ``level`` (one of ``options``)."""
        if answer not in options or answer not in ("harder", "same", "easier"):
            raise ValueError(f"answer must be one of {tuple(options)}, got {answer!r}")
        self._update(self.answer_likelihood(float(level), answer, options))
        self.answers_ += 1

    @property
    def reliability_(self) -> float:
        """The verdicts' reliability for this person: the posterior mean agreement."""
        s = self.settings
        a = s.verdict_prior * s.verdict_prior_n + self.agreements_
        return a / (s.verdict_prior_n + self.compared_)

    def observe_verdict(self, level: float, soft: float) -> bool:
        """The estimator's soft vote (> 0: too easy) on a period at ``level``, per unit of
        voting weight (in [-1, 1]); False when it is no evidence.

        Graded (``verdict_scale`` > 0): every vote is evidence, its size too; False for
        NaN or outside [-1, 1] (no vote per unit weight is). As a comparator: False for
        NaN or too close to call (``|soft| < hold``: a vote is weak inside the band, but
        also when this person's signals do not respond at all)."""
        s = self.settings
        if not math.isfinite(soft):
            return False
        if s.verdict_scale > 0:  # graded: every vote is evidence, its size too
            if abs(soft) > 1.0:
                return False  # not a vote per unit weight (bad input): no evidence
            g = self.gain[:, None, None, None]
            mean = g * s.verdict_curve(self.grid - float(level))
            z = (float(soft) - mean) / s.verdict_noise
            dens = np.exp(-0.5 * z**2) / (s.verdict_noise * math.sqrt(2 * math.pi))
            # gain 0: verdicts that say nothing of this person, any vote as likely (uniform
            # on [-1, 1]); so verdicts that contradict the answers every period end there,
            # as a comparator's reliability ends at a coin's, instead of overruling them
            self._update(np.where(g == 0.0, 0.5, dens))
            self.verdicts_ += 1
            return True
        if abs(soft) < s.hold:
            return False
        r = min(0.99, max(0.5, self.reliability_))
        easy = logistic((self.grid - float(level)) / self.settings.verdict_edge)
        like = r * easy + (1 - r) * (1 - easy) if soft > 0 else r * (1 - easy) + (1 - r) * easy
        self._update(like)
        self.verdicts_ += 1
        return True

    def agree(self, soft: float, answer: str) -> None:
        """Count whether a verdict (soft vote) agreed with the person's answer to the same
        period ("harder": it was too easy); "same" and a verdict too close to call are
        not compared."""
        if answer not in ("harder", "easier") or not math.isfinite(soft):
            return
        if abs(soft) < self.settings.hold:
            return
        self.compared_ += 1
        self.agreements_ += int((soft > 0) == (answer == "harder"))

    def observe_performance(self, level: float, balls: int, caught: int, placed: int) -> bool:
        """The period's balls at ``level``: ``balls`` played, ``caught``, ``placed`` (of the
        caught). False when there were no balls (no evidence); ValueError on counts that
        are not ``0 <= placed <= caught <= balls``."""
        balls, caught, placed = check_counts(balls, caught, placed)
        if balls == 0 or not math.isfinite(level):
            return False
        delta = float(level) - self.grid[None, None, :] + self.offset[None, :, None]
        ll = self.settings.performance.log_likelihood(delta, balls, caught, placed)
        top = float(ll.max())
        self._update(np.exp(ll - top), log_scale=top)
        self.performances_ += 1
        return True

    def next_period(self) -> None:
        """The band may have moved since the last period: blur the posterior by ``drift``
        (along ``L`` only: the lean and the offset are the person's and do not drift)."""
        sd = self.settings.drift / self.settings.resolution
        if sd <= 0:
            return
        blurred = blur_rows(self.joint.reshape(-1, self.grid.size), sd)
        self.joint = (blurred / blurred.sum()).reshape(self.joint.shape)

    def _update(self, likelihood: np.ndarray, log_scale: float = 0.0) -> None:
        joint = self.joint * likelihood  # (L,), (b, 1, L) or (1, d, L): broadcast
        total = float(joint.sum())
        if not (math.isfinite(total) and total > 0):
            return  # evidence that contradicts everything: keep what we had
        self.joint = joint / total
        # the normalisers of a forward filter multiply to the readings' marginal likelihood
        self.log_evidence_ += math.log(total) + log_scale

    @property
    def post(self) -> np.ndarray:
        """The posterior over the band centre ``L`` (the gain, lean and offset summed out)."""
        return self.joint.sum(axis=(0, 1, 2))

    @post.setter
    def post(self, post: np.ndarray) -> None:
        if self.bias.size != 1 or self.offset.size != 1 or self.gain.size != 1:
            raise ValueError(
                "the posterior over L alone cannot be set with a lean, offset or verdict gain"
            )
        self.joint = np.asarray(post, dtype=float)[None, None, None, :]

    @property
    def bias_(self) -> float:
        """The posterior mean of the answers' lean, levels (> 0: they ask for easier)."""
        return float(self.bias @ self.joint.sum(axis=(0, 2, 3)))

    @property
    def offset_(self) -> float:
        """The posterior mean of the performance offset, levels (> 0: this person plays
        as if the level were harder than the population's curve says)."""
        return float(self.offset @ self.joint.sum(axis=(0, 1, 3)))

    @property
    def verdict_gain_(self) -> float:
        """The posterior mean of this person's verdict gain (graded reading; 1 with the
        comparator): near 0 when their verdicts do not follow their challenge."""
        return float(self.gain @ self.joint.sum(axis=(1, 2, 3)))

    # -- what it says -------------------------------------------------------------------

    @property
    def mean_(self) -> float:
        """The posterior mean of the band centre, levels."""
        return float(self.grid @ self.post)

    @property
    def sd_(self) -> float:
        """The posterior SD of the band centre, levels."""
        return float(math.sqrt(max(0.0, (self.grid**2) @ self.post - self.mean_**2)))

    def p_in_band(self, level: float) -> float:
        """P(|level - L| <= w): how likely ``level`` is in this person's band."""
        inside = np.abs(self.grid - float(level)) <= self.settings.half_width
        return float(self.post[inside].sum())

    def best_level(
        self, current: int, max_step: int = 2, prefer: int = 0, tie: float = 0.01
    ) -> int:
        """The level within ``max_step`` of ``current`` (and the game's) most likely in
        band. Levels within ``tie`` of the best are ties: the one nearest ``current`` in
        the direction ``prefer`` (+1 harder, -1 easier: where the person asked to go), or
        nearest ``current`` when ``prefer`` is 0. Staying where the person asked to
        leave tells nothing new: their next answer there is the same."""
        lo, hi = self.levels
        candidates = range(max(lo, current - max_step), min(hi, current + max_step) + 1)
        scored = [(self.p_in_band(k), k) for k in candidates]
        top = max(p for p, _ in scored)
        tied = [k for p, k in scored if p >= top - tie]
        if prefer:
            ahead = [k for k in tied if (k - current) * prefer > 0]
            if ahead:
                return min(ahead, key=lambda k: abs(k - current))
        return min(tied, key=lambda k: (abs(k - current), -k * prefer))


def performance_counts(
    balls: float, caught_pct: float, caught_placed_pct: float
) -> tuple[int, int, int] | None:
    """``(balls, caught, placed)`` from a period's ball count and percentages (the
    bridge's ``features/performance``, the estimator's compact state); None when they
    are missing, not numbers or inconsistent (no evidence rather than wrong evidence)."""
    vals = (balls, caught_pct, caught_placed_pct)
    if not all(isinstance(v, int | float | np.number) and math.isfinite(v) for v in vals):
        return None
    n = round(float(balls))
    if n < 1 or abs(n - float(balls)) > 1e-6:
        return None
    caught, placed = round(n * caught_pct / 100.0), round(n * caught_placed_pct / 100.0)
    if not 0 <= placed <= caught <= n:
        return None
    return n, caught, placed


def counts_of(values: Mapping[str, float]) -> tuple[int, int, int] | None:
    """:func:`performance_counts` of a period's named values (``balls``, ``caught_pct``,
    ``caught_placed_pct``: the game's ``features/performance``, a compact state's)."""
    nan = math.nan
    return performance_counts(
        values.get("balls", nan), values.get("caught_pct", nan),
        values.get("caught_placed_pct", nan),
    )  # fmt: skip
