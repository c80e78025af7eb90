"""The subject's own performance target, calibrated from their answers (pure).

Why: the reward asks for a caught-and-placed fraction near ``target`` (0.65 by
default), which is what an *unimpaired* player reaches when optimally challenged.
Impairment lowers performance at every difficulty (``p_catch`` and ``p_place``
carry the factors ``1 − 0.15·impairment`` and ``1 − 0.3·impairment``), so for a
stroke survivor 0.65 lies on the too-easy side of their optimal band, or above
anything they reach: an agent holding 0.65 keeps easing them below their band.
The subject says which side they are on whenever the preference question is asked,
so their own target can be learnt from the answers, and the performance rescaled
to it (``perf · target / target_``): the agent then sees, and is rewarded on, a
performance whose ``target`` means "this person's optimal challenge", which is the
same for every subject, so one policy serves them all.

Update after a period with measured performance ``p`` (fraction) and answer ``a``:

=========  ==============================================================
``same``   the subject is in band: ``target_ += gain · (p − target_)``
``harder`` too easy, their target lies below ``p``: when
           ``target_ > p − margin``, ``target_ += gain · (p − margin − target_)``
``easier`` too hard, their target lies above ``p``: when
           ``target_ < p + margin``, ``target_ += gain · (p + margin − target_)``
=========  ==============================================================

``target_`` is kept in ``[lo, hi]``; a non-finite ``p`` or another answer changes
nothing. With no answers it stays at ``target`` and the rescaling is the identity.
"""

from __future__ import annotations

import math

__all__ = ["TargetCalibration"]


class TargetCalibration:
    """Learns ``target_``, the subject's own performance target (module docstring).

    Parameters
    ----------
    target : float
        The nominal target (fraction), the reward's; also the starting ``target_``.
    gain : float
        Share of the gap closed per answer, (0, 1].
    margin : float
        How far beyond the measured performance a "harder"/"easier" puts the target.
    lo, hi : float
        Bounds of ``target_``, ``0 < lo < hi <= 1``.
    """

    def __init__(
        self,
        target: float = 0.65,
        gain: float = 0.5,
        margin: float = 0.1,
        lo: float = 0.1,
        hi: float = 0.95,
    ) -> None:
        for name, v in (("target", target), ("gain", gain), ("margin", margin)):
            if not (isinstance(v, int | float) and math.isfinite(v)):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
        if not 0.0 < lo < hi <= 1.0:
            raise ValueError(f"need 0 < lo < hi <= 1, got lo={lo!r}, hi={hi!r}")
        if not 0.0 < gain <= 1.0:
            raise ValueError(f"gain must lie in (0, 1], got {gain!r}")
        if not 0.0 <= margin < 1.0:
            raise ValueError(f"margin must lie in [0, 1), got {margin!r}")
        if not 0.0 < target <= 1.0:
            raise ValueError(f"target must lie in (0, 1], got {target!r}")
        self.target = float(target)
        self.gain = float(gain)
        self.margin = float(margin)
        self.lo = float(lo)
        self.hi = float(hi)
        self.reset()

    def reset(self) -> TargetCalibration:
        """Forget the subject: ``target_ = target``."""
        self.target_ = min(self.hi, max(self.lo, self.target))
        self.n_updates_ = 0
        return self

    def update(self, perf: float, answer: str | None) -> float:
        """Learn from one period's performance (fraction) and answer; the new ``target_``."""
        if answer not in ("same", "harder", "easier") or not math.isfinite(perf):
            return self.target_
        t, g, mg = self.target_, self.gain, self.margin
        if answer == "same":
            t += g * (perf - t)
        elif answer == "harder" and t > perf - mg:
            t += g * (perf - mg - t)
        elif answer == "easier" and t < perf + mg:
            t += g * (perf + mg - t)
        self.target_ = min(self.hi, max(self.lo, t))
        self.n_updates_ += 1
        return self.target_

    def normalise(self, perf: float) -> float:
        """``perf`` rescaled so that this subject's ``target_`` reads as ``target``, in [0, 1]."""
        if not math.isfinite(perf):
            return perf
        return min(1.0, max(0.0, perf * self.target / self.target_))
