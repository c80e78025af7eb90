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
- **Between periods** the band drifts (the person learns, tires): the posterior
  is blurred by a Gaussian of ``drift`` levels, a Kalman filter's process noise.
- **A lean** (``answer_bias_sd`` > 0): the posterior is joint over ``L`` and a lean
  ``b`` of this person's answers (read at ``L - b``; verdicts at ``L``), so answers
  that disagree with trusted verdicts the same way every period become a lean.

The next level is the one, within ``max_step`` of the current, most likely to be
in the band: ``argmax_ℓ P(|ℓ - L| ≤ w)``; levels within ``tie`` of the best are ties,
broken towards where the person asked to go, else the nearer one. A confident
estimate moves the level far; an uncertain one little or not at all: the move is
sized by the confidence.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["BandEstimate", "BandSettings"]


def _sig(z: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * z))  # the logistic, without overflow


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
    # a person's answers may lean to one side whatever the level (some always want it
    # harder): with a prior SD > 0 the estimate is joint over the band centre L and that
    # lean b in levels, answers read at L - b and verdicts at L, so verdicts that
    # disagree with the answers *the same way* every period are read as a lean rather
    # than as unreliable verdicts; 0: no lean (answers are taken at their word)
    answer_bias_sd: float = 0.0
    margin: float = 1.0  # the grid extends this far beyond the levels
    resolution: float = 0.05  # grid step, levels

    def __post_init__(self) -> None:
        for name in ("half_width", "edge", "verdict_edge", "resolution", "verdict_prior_n"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        if not (math.isfinite(self.answer_bias_sd) and 0 <= self.answer_bias_sd <= 3):
            raise ValueError(f"answer_bias_sd must lie in [0, 3], got {self.answer_bias_sd!r}")
        for name in ("lapse", "hold"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v < 1):
                raise ValueError(f"{name} must lie in [0, 1), got {v!r}")
        if not (0.5 <= self.verdict_prior < 1):
            raise ValueError(f"verdict_prior must lie in [0.5, 1), got {self.verdict_prior!r}")
        if not (math.isfinite(self.drift) and self.drift >= 0):
            raise ValueError(f"drift must be >= 0, got {self.drift!r}")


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
        if s.answer_bias_sd > 0:
            self.bias = np.linspace(-2.5, 2.5, 21) * s.answer_bias_sd
            lean = np.exp(-0.5 * (self.bias / s.answer_bias_sd) ** 2)
        else:
            self.bias, lean = np.zeros(1), np.ones(1)
        joint = lean[:, None] * prior[None, :]
        self.joint = joint / joint.sum()  # over (lean b, centre L)
        self.answers_ = self.verdicts_ = 0
        self.agreements_ = 0
        self.compared_ = 0

    # -- readings -----------------------------------------------------------------------

    def _answer_likelihood(self, level: float, answer: str, options: Sequence[str]) -> np.ndarray:
        s = self.settings
        felt = self.grid[None, :] - self.bias[:, None]  # the centre the answers show
        harder = s.lapse / 2 + (1 - s.lapse) * _sig((felt - level - s.half_width) / s.edge)
        easier = s.lapse / 2 + (1 - s.lapse) * _sig((level - felt - s.half_width) / s.edge)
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
        self._update(self._answer_likelihood(float(level), answer, options))
        self.answers_ += 1

    @property
    def reliability_(self) -> float:
        """The verdicts' reliability for this person: the posterior mean agreement."""
        s = self.settings
        a = s.verdict_prior * s.verdict_prior_n + self.agreements_
        return a / (s.verdict_prior_n + self.compared_)

    def observe_verdict(self, level: float, soft: float) -> bool:
        """The estimator's soft vote (> 0: too easy) on a period at ``level``, per unit of
        voting weight (in [-1, 1]); False when too close to call (``|soft| < hold``: a
        vote is weak inside the band, but also when this person's signals do not respond
        at all, so a weak vote is no evidence) or not a number."""
        if not math.isfinite(soft) or abs(soft) < self.settings.hold:
            return False
        r = min(0.99, max(0.5, self.reliability_))
        easy = _sig((self.grid - float(level)) / self.settings.verdict_edge)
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

    def next_period(self) -> None:
        """The band may have moved since the last period: blur the posterior by ``drift``."""
        sd = self.settings.drift / self.settings.resolution
        if sd <= 0:
            return
        half = min(math.ceil(4 * sd), self.grid.size - 1)
        k = np.exp(-0.5 * (np.arange(-half, half + 1) / sd) ** 2)
        k /= k.sum()
        # reflected at the grid's ends, so that no probability leaks out of it; the lean
        # is the person's and does not drift
        padded = np.pad(self.joint, ((0, 0), (half, half)), mode="reflect")
        blurred = np.stack([np.convolve(row, k, mode="valid") for row in padded])
        self.joint = blurred / blurred.sum()

    def _update(self, likelihood: np.ndarray) -> None:
        joint = self.joint * likelihood  # (L,) or (b, L): broadcast over the lean
        total = float(joint.sum())
        if not (math.isfinite(total) and total > 0):
            return  # evidence that contradicts everything: keep what we had
        self.joint = joint / total

    @property
    def post(self) -> np.ndarray:
        """The posterior over the band centre ``L`` (the lean summed out)."""
        return self.joint.sum(axis=0)

    @post.setter
    def post(self, post: np.ndarray) -> None:
        if self.bias.size != 1:
            raise ValueError("the posterior over L alone cannot be set with a lean")
        self.joint = np.asarray(post, dtype=float)[None, :]

    @property
    def bias_(self) -> float:
        """The posterior mean of the answers' lean, levels (> 0: they ask for easier)."""
        return float(self.bias @ self.joint.sum(axis=1))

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
