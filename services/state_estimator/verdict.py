"""One period's verdict from a loaded model: the decision, the votes and the step (pure).

The online estimator (:mod:`.service`) and ``mimics evaluate-loop`` both take their
``ada`` step from :func:`verdict`, so the loop is evaluated with the service's rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.state_estimator.fusion import weighted_decision

__all__ = ["HOLD_FRACTION", "Verdict", "hold_or_step", "is_vote", "verdict"]

#: a weighted vote whose *soft* vote (:class:`~.fusion.Vote`) is below this fraction of the
#: summed weights is too close to call: the controller holds the level instead of stepping
HOLD_FRACTION = 0.2


def hold_or_step(
    decision: float, total_weight: float, hold: float = HOLD_FRACTION, soft: float | None = None
) -> int:
    """+1 (too easy), −1 (too hard) or 0: hold when a vote is too close to call.

    Always stepping makes the level bounce between the two neighbours of the subject's
    best level (the optimal-challenge band is about one level wide). Inside the band the
    subject is nearly as likely to want harder as easier, so the votes are weak: the
    soft vote ``soft`` (each variable's clipped decision, weighted) is small. A vote
    model holds when ``|soft| < hold · total_weight`` (``|decision|`` when ``soft`` is
    None), or when the soft and hard votes point different ways. A multivariate model
    (no weights, ``total_weight`` NaN) always steps.
    """
    if math.isfinite(total_weight):
        strength = decision if soft is None else soft
        if abs(strength) < hold * total_weight or (soft is not None and soft * decision <= 0):
            return 0
    return 1 if decision > 0 else -1


def is_vote(model: Any) -> bool:
    """A weighted-vote model (votes with its valid variables), else multivariate."""
    return hasattr(model, "votes") and hasattr(model, "weights_")


@dataclass(frozen=True)
class Verdict:
    """``decision`` D (> 0: too easy), ``votes`` kᵢCᵢ (empty for a multivariate model),
    the soft vote and ``confidence = min(1, |soft|/Σkᵢ)`` over the voters that can vote
    (NaN multivariate), the step."""

    decision: float
    votes: np.ndarray
    soft: float
    confidence: float
    delta: int

    @property
    def decided(self) -> bool:
        """False for a NaN or exactly tied decision: no verdict."""
        return math.isfinite(self.decision) and self.decision != 0.0


def verdict(model: Any, x: np.ndarray, valid: np.ndarray | None = None) -> Verdict:
    """The verdict on the model's variables ``x`` (``valid``: a vote's voting variables).

    Raises ValueError when the model refuses the row.
    """
    if not is_vote(model):
        d = float(np.ravel(model.decision_function(x[None, :]))[0])
        delta = hold_or_step(d, math.nan) if math.isfinite(d) and d != 0.0 else 0
        return Verdict(d, np.zeros(0), math.nan, math.nan, delta)
    # the weights of the voters that can vote: a missing family neither votes nor
    # counts towards "too close to call"
    k = np.abs(model.weights_)
    total = float(np.sum(k if valid is None else k[np.asarray(valid, dtype=bool)]))
    vote = weighted_decision(model, x, valid)
    d = vote.decision
    delta = hold_or_step(d, total, soft=vote.soft) if math.isfinite(d) and d != 0.0 else 0
    confidence = min(1.0, abs(vote.soft) / max(total, 1e-12))
    return Verdict(d, vote.votes, vote.soft, confidence, delta)
