"""The 33 variables of one arm period, the 30 of a gait period, and their input groups.

Pure (numpy only). A period row is built from the three feature families the
services publish for it, and from the game's counts:

=====================  ====  ==================================================
group                  size  variables (in this order)
=====================  ====  ==================================================
performance              5   :data:`PERFORMANCE_NAMES`: the difficulty level
                             played, the period number, % of the balls caught,
                             % of the caught balls placed, % of the balls caught
                             *and* placed
psychophysiology        20   :data:`PHYSIO_REL_NAMES`: each of
                             :data:`~services.acquisition.features.PHYSIO_NAMES`
                             relative to the rest baseline, ``d_<name> = period
                             value - rest value`` (the same unit as the variable)
haptics                  8   :data:`HAPTIC_NAMES` of
                             :mod:`services.haptics.variables`, over the period
=====================  ====  ==================================================

:data:`ALL_NAMES` is performance + psychophysiology + haptics (33);
:data:`GROUPS` holds the five input sets of the study: ``performance``,
``haptics``, ``psychophysiology``, ``performance+haptics`` and ``all``.

The gait station's rows (:func:`gait_period_variables`, :data:`GAIT_VARIABLES`, 30):
``level`` (the level played), the 20 ``d_*`` variables, :data:`HR_RESIDUAL` (the
heart-rate residual, rest-relative: the period's recorded-minus-predicted heart rate
minus the rest's, from ``features/hr_model``) and the 8 gait variables; its groups are
:data:`GAIT_GROUPS` (``physio_residual`` and ``all_residual``: the residual in place of
``d_mean_hr_bpm``).

Validity: nothing is fabricated. A variable is invalid (NaN, ``valid`` False,
with a flag saying why) when any input it needs is missing, not finite or
flagged invalid: a relative physiological variable needs both the period and the
rest value; a percentage needs a non-zero denominator.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from common.checks import check_counts
from common.features import GAIT_NAMES, HAPTIC_NAMES, PHYSIO_NAMES, NamedValues
from common.messages import FeatureVector

__all__ = [
    "ALL_NAMES",
    "GAIT_GROUPS",
    "GAIT_VARIABLES",
    "GROUPS",
    "HAPTIC_NAMES",
    "HR_RESIDUAL",
    "PERFORMANCE_NAMES",
    "PHYSIO_REL_NAMES",
    "PHYSIO_RESIDUAL_NAMES",
    "Performance",
    "PeriodRow",
    "gait_period_variables",
    "group_names",
    "groups_for",
    "is_gait",
    "period_variables",
]

PERFORMANCE_NAMES: tuple[str, ...] = (
    "difficulty",
    "period",
    "caught_pct",
    "placed_of_caught_pct",
    "caught_placed_pct",
)
PHYSIO_REL_NAMES: tuple[str, ...] = tuple(f"d_{n}" for n in PHYSIO_NAMES)
ALL_NAMES: tuple[str, ...] = PERFORMANCE_NAMES + PHYSIO_REL_NAMES + HAPTIC_NAMES

GROUPS: Mapping[str, tuple[str, ...]] = {
    "performance": PERFORMANCE_NAMES,
    "haptics": HAPTIC_NAMES,
    "psychophysiology": PHYSIO_REL_NAMES,
    "performance+haptics": PERFORMANCE_NAMES + HAPTIC_NAMES,
    "all": ALL_NAMES,
}


#: the rest-relative heart-rate residual of a gait period: its ``hr_residual_bpm``
#: (recorded minus the heart-rate model's prediction, ``features/hr_model``) minus the
#: rest's
HR_RESIDUAL = "d_hr_residual_bpm"
#: the 20 physiological variables with the residual in place of ``d_mean_hr_bpm``
PHYSIO_RESIDUAL_NAMES: tuple[str, ...] = tuple(
    HR_RESIDUAL if n == "d_mean_hr_bpm" else n for n in PHYSIO_REL_NAMES
)
#: the gait station's rows (``mimics simulate-dataset --station-type gait``,
#: :mod:`services.offline.gait_station`; online with a gait model): the level played (the
#: performance-like variable), the 20 rest-relative physiological variables, the
#: heart-rate residual, the 8 gait variables of :mod:`services.gait.variables` over the
#: period (30)
GAIT_VARIABLES: tuple[str, ...] = ("level", *PHYSIO_REL_NAMES, HR_RESIDUAL, *GAIT_NAMES)
_GAIT_ONLY = frozenset(GAIT_VARIABLES) - frozenset(ALL_NAMES)
#: ``all`` is the level, the 20 ``d_*`` and the gait variables (29, without the residual);
#: ``physio_residual`` and ``all_residual`` put the residual in place of ``d_mean_hr_bpm``
GAIT_GROUPS: Mapping[str, tuple[str, ...]] = {
    "level": ("level",),
    "gait": GAIT_NAMES,
    "psychophysiology": PHYSIO_REL_NAMES,
    "physio_residual": PHYSIO_RESIDUAL_NAMES,
    "level+gait": ("level", *GAIT_NAMES),
    "all": ("level", *PHYSIO_REL_NAMES, *GAIT_NAMES),
    "all_residual": ("level", *PHYSIO_RESIDUAL_NAMES, *GAIT_NAMES),
}


def is_gait(names: object) -> bool:
    """Whether variable ``names`` are (some of) a gait station's: any of them that only a
    gait row has (``level``, the residual, a gait variable)."""
    if names is None:
        return False
    have = {str(n) for n in names}  # type: ignore[attr-defined]
    return bool(have & _GAIT_ONLY)


def groups_for(names: object = None) -> Mapping[str, tuple[str, ...]]:
    """The input groups of a dataset with these variable ``names``: :data:`GAIT_GROUPS`
    for a gait station's rows, :data:`GROUPS` otherwise (and without names)."""
    return GAIT_GROUPS if is_gait(names) else GROUPS


def group_names(group: str, names: object = None) -> tuple[str, ...]:
    """The variables of ``group`` (one of :func:`groups_for` ``(names)``); ValueError otherwise."""
    groups = groups_for(names)
    try:
        return groups[group]
    except (KeyError, TypeError):
        raise ValueError(f"unknown group {group!r}; known: {', '.join(groups)}") from None


def _finite(x: object) -> bool:
    try:
        return math.isfinite(float(x))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False


@dataclass(frozen=True, slots=True)
class Performance:
    """The performance numbers of one period (percentages NaN when undefined).

    Build it from the game's counts with :meth:`from_counts` or from the period
    aggregate of ``haptics/trial`` with :meth:`from_efficiencies`.
    """

    difficulty: float
    period: float
    caught_pct: float = math.nan
    placed_of_caught_pct: float = math.nan
    caught_placed_pct: float = math.nan

    @classmethod
    def from_counts(
        cls, *, difficulty: float, period: int, balls: int, caught: int, placed: int
    ) -> Performance:
        """From the counts of balls spawned, caught and placed (ValueError if inconsistent)."""
        balls, caught, placed = check_counts(balls, caught, placed)
        return cls(
            difficulty=float(difficulty),
            period=float(period),
            caught_pct=100.0 * caught / balls if balls else math.nan,
            placed_of_caught_pct=100.0 * placed / caught if caught else math.nan,
            caught_placed_pct=100.0 * placed / balls if balls else math.nan,
        )

    @classmethod
    def from_efficiencies(
        cls,
        *,
        difficulty: float,
        period: int,
        catching_efficiency: float,
        placing_efficiency: float,
    ) -> Performance:
        """From ``CE = caught / balls`` and ``PE = placed / caught`` (fractions, NaN if undefined).

        ``caught_placed_pct = 100 CE PE``, except that a period with balls but
        nothing caught (``CE = 0``, PE undefined) placed 0 %.
        """
        ce = float(catching_efficiency) if _finite(catching_efficiency) else math.nan
        pe = float(placing_efficiency) if _finite(placing_efficiency) else math.nan
        both = ce * pe if math.isfinite(pe) else (0.0 if ce == 0.0 else math.nan)
        return cls(
            difficulty=float(difficulty),
            period=float(period),
            caught_pct=100.0 * ce,
            placed_of_caught_pct=100.0 * pe,
            caught_placed_pct=100.0 * both,
        )

    def values(self) -> tuple[float, ...]:
        """In the order of :data:`PERFORMANCE_NAMES`."""
        return (
            float(self.difficulty),
            float(self.period),
            float(self.caught_pct),
            float(self.placed_of_caught_pct),
            float(self.caught_placed_pct),
        )


@dataclass(frozen=True, slots=True)
class PeriodRow(NamedValues):
    """The 33 variables of a period: ``values`` (NaN where invalid), ``valid``, ``flags``.

    ``flags[i]`` is ``""`` for a valid variable, otherwise why it is not
    (comma-separated: ``missing``, ``rest:<flags>``, ``period:<flags>``, …).
    """

    names: tuple[str, ...]
    values: np.ndarray  # float64 (33,)
    valid: np.ndarray  # bool (33,)
    flags: tuple[str, ...]


def _lookup(fv: FeatureVector | None, family: str) -> dict[str, tuple[float, str]]:
    """name -> (value or NaN, flag): flag "" when the value is valid."""
    if fv is None:
        return {}
    if fv.family != family:
        raise ValueError(f"expected a {family!r} FeatureVector, got family {fv.family!r}")
    flags = fv.flags if fv.flags else [""] * len(fv.names)
    out: dict[str, tuple[float, str]] = {}
    for n, v, ok, fl in zip(fv.names, fv.values, fv.valid, flags, strict=True):
        if ok and _finite(v):
            out[n] = (float(v), "")
        else:
            out[n] = (math.nan, fl or ("invalid" if not ok else "not_finite"))
    return out


def period_variables(
    physio_period: FeatureVector | None,
    physio_rest: FeatureVector | None,
    haptic_period: FeatureVector | None,
    performance: Performance | None,
) -> PeriodRow:
    """The 33 variables of one period (pure; see the module docstring).

    Parameters
    ----------
    physio_period, physio_rest : FeatureVector or None
        ``physio`` features of the period and of the rest baseline (None: missing).
    haptic_period : FeatureVector or None
        ``haptic`` features of the period.
    performance : Performance or None
        The period's performance numbers.

    Returns
    -------
    PeriodRow

    Raises
    ------
    ValueError
        A FeatureVector of the wrong family.
    """
    values = np.full(len(ALL_NAMES), np.nan)
    flags: list[str] = []

    perf = performance.values() if performance is not None else (math.nan,) * 5
    for i, v in enumerate(perf):
        if performance is None:
            flags.append("missing")
        elif _finite(v):
            values[i] = v
            flags.append("")
        else:
            flags.append("undefined")

    per = _lookup(physio_period, "physio")
    rest = _lookup(physio_rest, "physio")
    off = len(PERFORMANCE_NAMES)
    for j, name in enumerate(PHYSIO_NAMES):
        why: list[str] = []
        vp, fp = per.get(name, (math.nan, "missing"))
        vr, fr = rest.get(name, (math.nan, "missing"))
        if fp:
            why.append(f"period:{fp}")
        if fr:
            why.append(f"rest:{fr}")
        if not why:
            values[off + j] = vp - vr
        flags.append(",".join(why))

    hap = _lookup(haptic_period, "haptic")
    off += len(PHYSIO_NAMES)
    for j, name in enumerate(HAPTIC_NAMES):
        v, fl = hap.get(name, (math.nan, "missing"))
        if not fl:
            values[off + j] = v
        flags.append(fl)

    return _row(ALL_NAMES, values, flags)


def _row(names: tuple[str, ...], values: np.ndarray, flags: list[str]) -> PeriodRow:
    valid = np.isfinite(values)
    # a flagless NaN cannot happen, but never let one pass as valid
    flags = [
        f if not ok and f else ("" if ok else "not_finite")
        for f, ok in zip(flags, valid, strict=True)
    ]
    return PeriodRow(names=names, values=values, valid=valid, flags=tuple(flags))


def gait_period_variables(
    physio_period: FeatureVector | None,
    physio_rest: FeatureVector | None,
    gait: NamedValues | None,
    level: float | None,
    hr_period: FeatureVector | None = None,
    hr_rest: FeatureVector | None = None,
) -> PeriodRow:
    """The :data:`GAIT_VARIABLES` of one gait period: the level, the rest-relative
    physiological variables (exactly as :func:`period_variables` makes them), the
    heart-rate residual and the gait variables (``gait`` a
    :class:`~services.gait.variables.GaitResult` or any named values with
    :data:`~common.features.GAIT_NAMES`; None: missing).

    ``hr_period`` and ``hr_rest`` are the ``hr_model`` FeatureVectors of the period and
    of the rest baseline (:meth:`~services.state_estimator.hr_model.SessionHrModel.vector`);
    :data:`HR_RESIDUAL` is the period's ``hr_residual_bpm`` minus the rest's, invalid
    (``period:…``/``rest:…``) when either is missing or invalid."""
    arm = period_variables(physio_period, physio_rest, None, None)
    idx = {n: i for i, n in enumerate(arm.names)}
    values = np.full(len(GAIT_VARIABLES), np.nan)
    flags: list[str] = []
    if level is None:
        flags.append("missing")
    elif _finite(level):
        values[0] = float(level)
        flags.append("")
    else:
        flags.append("undefined")
    for j, name in enumerate(PHYSIO_REL_NAMES, 1):
        values[j] = arm.values[idx[name]]
        flags.append(arm.flags[idx[name]])
    off = 1 + len(PHYSIO_REL_NAMES)
    vp, fp = _lookup(hr_period, "hr_model").get("hr_residual_bpm", (math.nan, "missing"))
    vr, fr = _lookup(hr_rest, "hr_model").get("hr_residual_bpm", (math.nan, "missing"))
    why = [f"{w}:{f}" for w, f in (("period", fp), ("rest", fr)) if f]
    if not why:
        values[off] = vp - vr
    flags.append(",".join(why))
    got: dict[str, tuple[float, str]] = {}
    if gait is not None:
        gflags = getattr(gait, "flags", None) or [()] * len(gait.names)
        for n, v, ok, fl in zip(gait.names, gait.values, gait.valid, gflags, strict=True):
            why_g = ",".join(fl) if isinstance(fl, tuple | list) else str(fl or "")
            got[n] = (float(v), "") if ok and _finite(v) else (math.nan, why_g or "invalid")
    off += 1
    for j, name in enumerate(GAIT_NAMES):
        v, fl = got.get(name, (math.nan, "missing"))
        if not fl:
            values[off + j] = v
        flags.append(fl)
    return _row(GAIT_VARIABLES, values, flags)
