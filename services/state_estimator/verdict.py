"""One period's verdict from a loaded model: the decision, the votes and the step (pure).

The online estimator (:mod:`.service`) and ``mimics evaluate-loop`` both take their
``ada`` step from :func:`verdict`, so the loop is evaluated with the service's rule.

Three states
------------
A model trained on the three answers (``classes_`` ``easier``, ``harder``, ``same``:
a :class:`~.multiclass.Pairwise` or :class:`~.multiclass.OneVsRest` of binary
classifiers) gives a three-state verdict (:func:`is_three_state`): ``label`` is the
predicted answer, its state :data:`THREE_STATES` (``harder`` → ``too_easy``, step +1;
``same`` → ``suitable``, step 0, the level holds; ``easier`` → ``too_hard``, −1).
So that the binary readers keep working (ada's band estimate, ``state/compact``):

- ``decision`` D = score(``harder``) − score(``easier``), the wrapper's
  ``decision_function`` columns (> 0: rather too easy), whatever the label;
- the soft vote (``soft``, per unit weight: what :func:`~.ada.signed_strength` and
  the band estimate read) is 0 for ``suitable`` (the level is in the band) and
  ``±THREE_STATE_STRENGTH`` for the other two, ``confidence`` its size. A three-state
  verdict says on which side of the band the level lies, not how far: it is read as
  a level one verdict-curve width (``VERDICT_CURVE[1]`` ≈ 1.3 levels) from the band,
  ``a·tanh(1)`` ≈ 0.39. (Not measured in the loop yet.)

A binary model's verdict is unchanged (``label`` "" and ``scores`` empty).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.band import VERDICT_CURVE
from services.state_estimator.fusion import weighted_decision

__all__ = [
    "HOLD_FRACTION",
    "THREE_CLASSES",
    "THREE_STATES",
    "THREE_STATE_STRENGTH",
    "Verdict",
    "check_answer_classes",
    "hold_or_step",
    "is_three_state",
    "is_vote",
    "state_of",
    "verdict",
]

#: a weighted vote whose *soft* vote (:class:`~.fusion.Vote`) is below this fraction of the
#: summed weights is too close to call: the controller holds the level instead of stepping
HOLD_FRACTION = 0.2

#: a three-state model's answer labels → (the UserState label, difficulty_delta)
THREE_STATES: dict[str, tuple[str, int]] = {
    "harder": ("too_easy", 1),
    "same": ("suitable", 0),
    "easier": ("too_hard", -1),
}
#: a three-state UserState's ``classes``, from too hard to too easy
THREE_CLASSES: tuple[str, str, str] = ("too_hard", "suitable", "too_easy")
#: the soft vote per unit weight of a too-easy / too-hard three-state verdict (see above)
THREE_STATE_STRENGTH = VERDICT_CURVE[0] * math.tanh(1.0)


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


def is_three_state(model: Any) -> bool:
    """A model whose classes are the three answers (easier, harder, same)."""
    classes = getattr(model, "classes_", None)
    if classes is None:
        return False
    labels = [str(c) for c in np.asarray(classes).tolist()]
    return len(labels) == 3 and set(labels) == set(THREE_STATES)


def check_answer_classes(model: Any) -> None:
    """Refuse a model the online verdict would misread: its classes must be the two
    answers (easier, harder) or the three (and same). A model of ``harder`` and ``same``
    (a three-label dataset missing an answer) would read D > 0 as "too easy" where it
    means "same"; one of a table's levels has no answer to step by."""
    classes = getattr(model, "classes_", None)
    labels = sorted(str(c) for c in np.asarray(classes).tolist()) if classes is not None else []
    if labels not in (["easier", "harder"], ["easier", "harder", "same"]):
        raise ValueError(
            f"its classes {labels} are not the answers easier/harder (and same): a model "
            "the online verdict can read is trained on a dataset's answers"
        )


def is_vote(model: Any) -> bool:
    """A weighted-vote model (votes with its valid variables), else multivariate."""
    return hasattr(model, "votes") and hasattr(model, "weights_")


@dataclass(frozen=True)
class Verdict:
    """``decision`` D (> 0: too easy), ``votes`` kᵢCᵢ (empty for a multivariate model),
    the soft vote and ``confidence = min(1, |soft|/Σkᵢ)`` over the voters that can vote
    (NaN multivariate), the step. A three-state verdict also has ``label`` (the
    predicted answer) and ``scores`` (the wrapper's decisions, one per class)."""

    decision: float
    votes: np.ndarray
    soft: float
    confidence: float
    delta: int
    label: str = ""  # a three-state model's predicted answer; "" for a binary model
    scores: tuple[float, ...] = ()

    @property
    def decided(self) -> bool:
        """False for a NaN or exactly tied decision: no verdict (a three-state
        ``suitable`` is a verdict whatever D)."""
        if self.label:
            return math.isfinite(self.decision)
        return math.isfinite(self.decision) and self.decision != 0.0


def state_of(v: Verdict) -> str:
    """The UserState label of a decided verdict: ``too_easy`` / ``too_hard`` (binary, by
    the sign of D), or a three-state verdict's (:data:`THREE_STATES`)."""
    if v.label:
        return THREE_STATES[v.label][0]
    return "too_easy" if v.decision > 0 else "too_hard"


def verdict(model: Any, x: np.ndarray, valid: np.ndarray | None = None) -> Verdict:
    """The verdict on the model's variables ``x`` (``valid``: a vote's voting variables).

    Raises ValueError when the model refuses the row.
    """
    if is_three_state(model):
        return _three_state(model, x)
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


def _three_state(model: Any, x: np.ndarray) -> Verdict:
    """A three-state model's verdict (see the module docstring); NaN D: no verdict."""
    scores = np.asarray(model.decision_function(x[None, :]), dtype=float).reshape(-1)
    classes = [str(c) for c in np.asarray(model.classes_).tolist()]
    if scores.shape != (3,) or not np.isfinite(scores).all():
        return Verdict(math.nan, np.zeros(0), math.nan, math.nan, 0)
    label = classes[int(np.argmax(scores))]
    d = float(scores[classes.index("harder")] - scores[classes.index("easier")])
    delta = THREE_STATES[label][1]
    soft = delta * THREE_STATE_STRENGTH
    return Verdict(d, np.zeros(0), soft, abs(soft), delta, label, tuple(map(float, scores)))
