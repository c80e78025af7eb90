"""Haptic parameters of one ball-catching trial, and their aggregation over a period.

Pure numpy. A trial (catch a rolling ball, carry it, place it in the basket) is a
:class:`TrialRecord`: the ``raw/haptic`` samples of the trial (channel order of
:mod:`.channels`) and the times of its phases. :func:`trial_parameters` returns a
frozen :class:`TrialResult` holding, for each of :data:`PARAMETER_NAMES`, a value,
a validity bit and the flags explaining an invalid value (which is then NaN).
:func:`period_parameters` aggregates the trials of a game period.

Samples of a window
-------------------
A window ``[a, b]`` holds the samples with ``a ≤ t ≤ b`` (both ends included).
A window with fewer than ``min_samples`` samples (default 3) is ``too_few_samples``.

Phases
------
*Reaching*: ``t_centre`` (the ball reaches the table centre) → ``t_catch``.
*Transport*: the hand carries the ball while grasping it, ``t_grasp`` →
``t_release`` (default, ``transport="grasp"``); ``transport="catch"`` uses
``t_catch`` → ``t_place`` instead. The deviation error and both work integrals use
the transport window. The grasp-force profile uses ``t_grasp`` → ``t_release``
widened by ``edge_margin_s`` (0.2 s) on both sides, so that a rise that starts a
little before the detected grasp (or a fall that ends after the detected release)
is seen whole.

Parameters (:data:`PARAMETER_NAMES`, in this order)
---------------------------------------------------
``reach_force_n`` (N)
    Mean of ``s · fx`` over the reaching window, with
    ``s = sign(ball_x − x(t_centre))`` (``x(t_centre)`` linearly interpolated):
    the left-right hand force, positive toward the ball. Needs a caught ball.
    ``|ball_x − x(t_centre)| < 1 mm`` has no direction (``no_direction``).
``deviation_error`` (–)
    ``DE = max_i d_i / L``: the largest perpendicular distance ``d_i`` of a hand
    position (3-D, transport window) from the *infinite* straight line through
    ``line_start`` and ``line_end``, divided by the line's length ``L``.
    ``L < 1 mm`` is ``degenerate_line``.
``work_toward_j`` (J), ``work_away_j`` (J)
    With ``u_i`` the unit vector from the hand to ``target`` at sample ``i``,
    ``F_t,i = F_i · u_i`` (3-D hand force along the direction to the target) and
    ``r_i = |target − p_i|``, each interval between consecutive samples has a
    progress ``ds = r_i − r_{i+1}`` (positive toward the target) and a force
    ``(|F_t,i| + |F_t,i+1|) / 2`` (trapezoid). Then
    ``A_tt = Σ_{ds>0} |F_t| ds ≥ 0`` and ``A_at = Σ_{ds<0} |F_t| ds ≤ 0``, i.e.
    ``A_at = −∫|F_t| |ds|`` over the motion away from the target: *negative* by
    construction (the sign says "away"; the magnitude is the work). A hand closer
    than 1 mm to the target has no direction: those intervals are skipped.
``grasp_rise_s`` (s), ``grasp_fall_s`` (s)
    ``G`` = the peak grasp force in ``t_grasp … t_release``; levels ``0.1 G`` and
    ``0.9 G`` (absolute: the open gripper reads 0 N). Crossing times are linearly
    interpolated between the two samples that straddle the level.
    *Rise*: ``t90r`` = first upward crossing of ``0.9 G`` in the profile window;
    ``t10r`` = the last upward crossing of ``0.1 G`` before ``t90r``; rise time
    ``t90r − t10r``. *Fall*: ``t10f`` = first downward crossing of ``0.1 G`` after
    the peak; ``t90f`` = the last downward crossing of ``0.9 G`` before ``t10f``;
    fall time ``t10f − t90f``. No sample below ``0.1 G`` before ``t90r`` is
    ``no_rise``; never below ``0.1 G`` after the peak is ``no_fall``; ``G ≤ 0.1 N``
    is ``no_grasp_force``.
``corr_grasping``, ``corr_transport``, ``corr_release`` (–)
    Pearson correlation between the grasp force and the load force ``fz`` over a
    window of ``± corr_half_window_s`` (0.25 s) centred on a characteristic point:
    the end of the rise ``t90r`` (grasping), the midpoint
    ``(t_grasp + t_release) / 2`` (transport), the end of the fall ``t10f``
    (release). A window where either signal is constant is ``constant_signal``.
    The grasping/release values need the rise/fall points (their flags propagate).

Flags
-----
``missing_phase`` (a phase time the parameter needs is NaN or the window is empty
or reversed), ``not_caught`` (reaching, transport and grasp parameters need a
caught ball), ``too_few_samples``, ``non_finite_data`` (NaN/Inf in a channel the
parameter uses, inside its window), ``no_direction``, ``degenerate_line``,
``no_grasp_force``, ``no_rise``, ``no_fall``, ``constant_signal``,
``not_computable`` (anything else that gave a non-finite value).

Period aggregation (:data:`PERIOD_NAMES`)
-----------------------------------------
``catching_efficiency`` ``CE = n_caught / n_balls`` (``no_balls`` when 0);
``placing_efficiency`` ``PE = n_placed / n_caught`` (``nothing_caught`` when 0);
then ``mean_<parameter>``: the mean over the trials where the parameter is valid
(``no_valid_trials`` when there is none).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from common.features import PARAMETER_NAMES, PERIOD_NAMES, Flags, NamedValues
from common.messages import TrialParameters
from services.haptics.channels import GRASP, IDX, N_CHANNELS, POS

__all__ = [
    "ParameterSettings",
    "PeriodResult",
    "TrialRecord",
    "TrialResult",
    "period_parameters",
    "to_trial_parameters",
    "trial_parameters",
]

_NAN = float("nan")


def _vec3(name: str, value: object) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (3,):
        raise ValueError(f"{name} must be a 3-vector, got shape {v.shape}")
    return v


@dataclass(frozen=True, slots=True)
class TrialRecord:
    """One trial: samples, phase times (s, NaN when absent) and the task geometry.

    ``t`` (shape ``(n,)``, strictly increasing, finite) and ``data`` (``(n, 10)``,
    channels ``x y z vx vy vz fx fy fz grasp``) share the same clock as the phase
    times. ``ball_x`` is the ball's lateral position at the catch (m);
    ``line_start``/``line_end`` the reference (tunnel centre) line of the
    transport; ``target`` the basket. Arrays are copied to read-only float64.

    Raises
    ------
    ValueError
        Malformed shapes, non-finite or non-increasing ``t``, non-3-vector geometry.
    """

    t: np.ndarray
    data: np.ndarray
    t_spawn: float = _NAN
    t_centre: float = _NAN
    t_catch: float = _NAN
    t_grasp: float = _NAN
    t_release: float = _NAN
    t_place: float = _NAN
    caught: bool = False
    placed: bool = False
    ball_x: float = _NAN
    line_start: np.ndarray = field(default_factory=lambda: np.full(3, _NAN))
    line_end: np.ndarray = field(default_factory=lambda: np.full(3, _NAN))
    target: np.ndarray = field(default_factory=lambda: np.full(3, _NAN))

    def __post_init__(self) -> None:
        t = np.array(self.t, dtype=np.float64)
        d = np.array(self.data, dtype=np.float64)
        if t.ndim != 1:
            raise ValueError(f"t must be 1-D (n,), got shape {t.shape}")
        if d.ndim != 2 or d.shape[1] != N_CHANNELS:
            raise ValueError(f"data must be (n, {N_CHANNELS}), got shape {d.shape}")
        if d.shape[0] != t.shape[0]:
            raise ValueError(f"t has {t.shape[0]} samples, data has {d.shape[0]}")
        if not np.all(np.isfinite(t)):
            raise ValueError("t must be finite")
        if t.size > 1 and np.any(np.diff(t) <= 0):
            raise ValueError("t must be strictly increasing")
        t.setflags(write=False)
        d.setflags(write=False)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "data", d)
        for name in ("line_start", "line_end", "target"):
            v = _vec3(name, getattr(self, name))
            v.setflags(write=False)
            object.__setattr__(self, name, v)
        for name in ("t_spawn", "t_centre", "t_catch", "t_grasp", "t_release", "t_place", "ball_x"):
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "caught", bool(self.caught))
        object.__setattr__(self, "placed", bool(self.placed))


@dataclass(frozen=True, slots=True)
class ParameterSettings:
    """Choices of the definitions (see the module docstring)."""

    transport: Literal["grasp", "catch"] = "grasp"
    min_samples: int = 3
    edge_margin_s: float = 0.2
    corr_half_window_s: float = 0.25
    min_grasp_force_n: float = 0.1
    min_distance_m: float = 1e-3

    def __post_init__(self) -> None:
        if self.transport not in ("grasp", "catch"):
            raise ValueError(f"transport must be 'grasp' or 'catch', got {self.transport!r}")
        if self.min_samples < 2:
            raise ValueError("min_samples must be at least 2")


@dataclass(frozen=True, slots=True)
class TrialResult(NamedValues):
    """Parameters of one trial: ``names``, ``values`` (NaN if invalid), ``valid``, ``flags``.

    ``flags[i]`` is a tuple of flag names explaining why ``values[i]`` is invalid
    (empty when valid).
    """

    names: tuple[str, ...]
    values: tuple[float, ...]
    valid: tuple[bool, ...]
    flags: tuple[Flags, ...]
    caught: bool = False
    placed: bool = False
    #: the characteristic points (s): end of the rise, grasp–release midpoint, end of the fall
    points: tuple[float, float, float] = (_NAN, _NAN, _NAN)


@dataclass(frozen=True, slots=True)
class PeriodResult(NamedValues):
    """Period aggregates (:data:`PERIOD_NAMES`); ``n_valid[i]`` trials entered mean ``i``.

    ``values[i]`` is NaN whenever ``valid[i]`` is False, and ``flags[i]`` says why.
    ``n_valid`` is ``n_balls`` / ``n_caught`` for the two efficiencies (their
    denominators).
    """

    names: tuple[str, ...]
    values: tuple[float, ...]
    valid: tuple[bool, ...]
    flags: tuple[Flags, ...]
    n_valid: tuple[int, ...] = ()
    n_balls: int = 0
    n_caught: int = 0
    n_placed: int = 0


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------


class _Invalid(Exception):
    """Raised inside a parameter's computation to give its flags."""

    def __init__(self, *flags: str) -> None:
        super().__init__(",".join(flags))
        self.flags: Flags = tuple(flags)


def _finite(*times: float) -> bool:
    return all(math.isfinite(x) for x in times)


def _window(
    rec: TrialRecord, a: float, b: float, cols: slice | int | list[int], s: ParameterSettings
) -> tuple[np.ndarray, np.ndarray]:
    """Sample times and columns in ``[a, b]``; raises the flags of a bad window."""
    if not _finite(a, b) or b <= a:
        raise _Invalid("missing_phase")
    i0, i1 = np.searchsorted(rec.t, a, "left"), np.searchsorted(rec.t, b, "right")
    if i1 - i0 < s.min_samples:
        raise _Invalid("too_few_samples")
    block = rec.data[i0:i1, cols]
    if not np.all(np.isfinite(block)):
        raise _Invalid("non_finite_data")
    return rec.t[i0:i1], block


def _transport(rec: TrialRecord, s: ParameterSettings) -> tuple[float, float]:
    return (rec.t_grasp, rec.t_release) if s.transport == "grasp" else (rec.t_catch, rec.t_place)


def _crossings(t: np.ndarray, g: np.ndarray, level: float, up: bool) -> np.ndarray:
    """Interpolated times where ``g`` crosses ``level`` upward (or downward)."""
    below = g < level
    idx = np.flatnonzero(below[:-1] & ~below[1:]) if up else np.flatnonzero(~below[:-1] & below[1:])
    g0, g1 = g[idx], g[idx + 1]
    return t[idx] + (level - g0) / (g1 - g0) * (t[idx + 1] - t[idx])


# ---------------------------------------------------------------------------
# the parameters
# ---------------------------------------------------------------------------


def _reach_force(rec: TrialRecord, s: ParameterSettings) -> float:
    if not rec.caught:
        raise _Invalid("not_caught")
    if not _finite(rec.t_centre, rec.t_catch, rec.ball_x):
        raise _Invalid("missing_phase")
    _, block = _window(rec, rec.t_centre, rec.t_catch, [IDX["x"], IDX["fx"]], s)
    x_centre = float(np.interp(rec.t_centre, rec.t, rec.data[:, IDX["x"]]))
    offset = rec.ball_x - x_centre
    if not math.isfinite(offset):
        raise _Invalid("non_finite_data")
    if abs(offset) < s.min_distance_m:
        raise _Invalid("no_direction")
    return math.copysign(1.0, offset) * float(block[:, 1].mean())


def _deviation_error(rec: TrialRecord, s: ParameterSettings) -> float:
    if not rec.caught:
        raise _Invalid("not_caught")
    line = rec.line_end - rec.line_start
    length = float(np.linalg.norm(line))
    if not math.isfinite(length) or length < s.min_distance_m:
        raise _Invalid("degenerate_line")
    _, p = _window(rec, *_transport(rec, s), POS, s)
    rel = p - rec.line_start
    perp = rel - np.outer(rel @ line / length**2, line)
    return float(np.sqrt(np.einsum("ij,ij->i", perp, perp)).max() / length)


def _work(rec: TrialRecord, s: ParameterSettings) -> tuple[float, float]:
    if not rec.caught:
        raise _Invalid("not_caught")
    if not np.all(np.isfinite(rec.target)):
        raise _Invalid("missing_phase")
    _, block = _window(rec, *_transport(rec, s), [0, 1, 2, 6, 7, 8], s)
    to_target = rec.target - block[:, :3]
    r = np.sqrt(np.einsum("ij,ij->i", to_target, to_target))
    far = r >= s.min_distance_m
    with np.errstate(invalid="ignore", divide="ignore"):
        ft = np.abs(np.einsum("ij,ij->i", block[:, 3:], to_target) / r)
    ds = r[:-1] - r[1:]
    f_mid = 0.5 * (ft[:-1] + ft[1:])
    ok = far[:-1] & far[1:]
    toward = float(np.sum((f_mid * ds)[ok & (ds > 0)]))
    away = float(np.sum((f_mid * ds)[ok & (ds < 0)]))
    return toward, away


@dataclass(frozen=True, slots=True)
class _GraspProfile:
    t10r: float
    t90r: float
    t90f: float
    t10f: float
    rise_flags: Flags
    fall_flags: Flags


def _grasp_profile(rec: TrialRecord, s: ParameterSettings) -> _GraspProfile:
    nan = _NAN
    if not rec.caught:
        raise _Invalid("not_caught")
    if not _finite(rec.t_grasp, rec.t_release) or rec.t_release <= rec.t_grasp:
        raise _Invalid("missing_phase")
    _window(rec, rec.t_grasp, rec.t_release, GRASP, s)  # the hold itself must be clean
    m = s.edge_margin_s
    t, g = _window(rec, rec.t_grasp - m, rec.t_release + m, GRASP, s)
    hold = (t >= rec.t_grasp) & (t <= rec.t_release)
    i_peak = int(np.flatnonzero(hold)[np.argmax(g[hold])])
    peak = float(g[i_peak])
    if peak <= s.min_grasp_force_n:
        raise _Invalid("no_grasp_force")
    lo, hi = 0.1 * peak, 0.9 * peak
    t10r = t90r = t90f = t10f = nan
    rise_flags: Flags = ()
    fall_flags: Flags = ()
    up90 = _crossings(t[: i_peak + 1], g[: i_peak + 1], hi, up=True)
    if len(up90) == 0:
        rise_flags = ("no_rise",)
    else:
        t90r = float(up90[0])
        up10 = _crossings(t, g, lo, up=True)
        up10 = up10[up10 <= t90r]
        if len(up10) == 0:
            rise_flags = ("no_rise",)
        else:
            t10r = float(up10[-1])
    down10 = _crossings(t[i_peak:], g[i_peak:], lo, up=False)
    if len(down10) == 0:
        fall_flags = ("no_fall",)
    else:
        t10f = float(down10[0])
        down90 = _crossings(t[i_peak:], g[i_peak:], hi, up=False)
        down90 = down90[down90 <= t10f]
        # a fall with no 0.9 G crossing before 0.1 G cannot happen: the peak is above 0.9 G
        t90f = float(down90[-1]) if len(down90) else nan
    return _GraspProfile(t10r, t90r, t90f, t10f, rise_flags, fall_flags)


def _corr(rec: TrialRecord, centre: float, s: ParameterSettings) -> float:
    h = s.corr_half_window_s
    _, block = _window(rec, centre - h, centre + h, [GRASP, IDX["fz"]], s)
    # relative tolerance: a held force read back through float32 is not exactly constant
    for col in (block[:, 0], block[:, 1]):
        if np.ptp(col) <= 1e-9 * (1.0 + float(np.abs(col).max())):
            raise _Invalid("constant_signal")
    a, b = block[:, 0] - block[:, 0].mean(), block[:, 1] - block[:, 1].mean()
    saa, sbb = float(a @ a), float(b @ b)
    return float(np.clip((a @ b) / math.sqrt(saa * sbb), -1.0, 1.0))


def trial_parameters(rec: TrialRecord, settings: ParameterSettings | None = None) -> TrialResult:
    """The parameters of one trial (definitions in the module docstring).

    Never raises on bad data: a missing phase, a NaN sample or a window too short
    make the affected parameters NaN with flags. Values follow :data:`PARAMETER_NAMES`.
    """
    s = settings or ParameterSettings()
    vals: dict[str, float] = dict.fromkeys(PARAMETER_NAMES, _NAN)
    flags: dict[str, Flags] = dict.fromkeys(PARAMETER_NAMES, ())

    def attempt(names: Sequence[str], fn: Callable[..., Any], *args: object) -> Any:
        try:
            out = fn(*args)
        except _Invalid as e:
            for n in names:
                flags[n] = e.flags
            return None
        return out

    v = attempt(["reach_force_n"], _reach_force, rec, s)
    if v is not None:
        vals["reach_force_n"] = v
    v = attempt(["deviation_error"], _deviation_error, rec, s)
    if v is not None:
        vals["deviation_error"] = v
    w = attempt(["work_toward_j", "work_away_j"], _work, rec, s)
    if w is not None:
        vals["work_toward_j"], vals["work_away_j"] = w
    grasp_names = ["grasp_rise_s", "grasp_fall_s", "corr_grasping", "corr_release"]
    prof = attempt(grasp_names, _grasp_profile, rec, s)
    if prof is not None:
        flags["grasp_rise_s"] = flags["corr_grasping"] = prof.rise_flags
        flags["grasp_fall_s"] = flags["corr_release"] = prof.fall_flags
        vals["grasp_rise_s"] = prof.t90r - prof.t10r
        vals["grasp_fall_s"] = prof.t10f - prof.t90f
        if not prof.rise_flags:
            c = attempt(["corr_grasping"], _corr, rec, prof.t90r, s)
            if c is not None:
                vals["corr_grasping"] = c
        if not prof.fall_flags:
            c = attempt(["corr_release"], _corr, rec, prof.t10f, s)
            if c is not None:
                vals["corr_release"] = c
    if not rec.caught:
        flags["corr_transport"] = ("not_caught",)
    elif not _finite(rec.t_grasp, rec.t_release) or rec.t_release <= rec.t_grasp:
        flags["corr_transport"] = ("missing_phase",)
    else:
        c = attempt(["corr_transport"], _corr, rec, 0.5 * (rec.t_grasp + rec.t_release), s)
        if c is not None:
            vals["corr_transport"] = c

    t_mid = 0.5 * (rec.t_grasp + rec.t_release)
    points = (prof.t90r, t_mid, prof.t10f) if prof is not None else (_NAN, t_mid, _NAN)
    out_v, out_ok, out_f = [], [], []
    for name in PARAMETER_NAMES:
        fl, value = flags[name], vals[name]
        ok = not fl and math.isfinite(value)
        if not fl and not ok:
            fl = ("not_computable",)
        out_v.append(value if ok else _NAN)
        out_ok.append(ok)
        out_f.append(fl)
    return TrialResult(
        names=PARAMETER_NAMES,
        values=tuple(out_v),
        valid=tuple(out_ok),
        flags=tuple(out_f),
        caught=rec.caught,
        placed=rec.placed,
        points=points,
    )


def _count(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    return int(value)


def period_parameters(
    results: Sequence[TrialResult], n_balls: int, n_caught: int, n_placed: int
) -> PeriodResult:
    """Catching and placing efficiency, and the mean of each parameter over its valid trials.

    ``n_balls`` counts every ball spawned in the period (caught or missed); the
    counts come from the game, not from ``results`` (a trial may lack samples).

    Raises
    ------
    ValueError
        Counts that are not non-negative integers, or ``n_placed > n_caught > n_balls``.
    """
    nb = _count("n_balls", n_balls)
    nc = _count("n_caught", n_caught)
    npl = _count("n_placed", n_placed)
    if nc > nb:
        raise ValueError(f"n_caught ({nc}) exceeds n_balls ({nb})")
    if npl > nc:
        raise ValueError(f"n_placed ({npl}) exceeds n_caught ({nc})")
    values: list[float] = []
    valid: list[bool] = []
    flags: list[Flags] = []
    n_valid: list[int] = []

    def put(value: float, fl: Flags, n: int) -> None:
        values.append(value if not fl else _NAN)
        valid.append(not fl)
        flags.append(fl)
        n_valid.append(n)

    put(nc / nb if nb else _NAN, () if nb else ("no_balls",), nb)
    put(npl / nc if nc else _NAN, () if nc else ("nothing_caught",), nc)
    for name in PARAMETER_NAMES:
        xs = [r[name] for r in results if r.is_valid(name)]
        put(float(np.mean(xs)) if xs else _NAN, () if xs else ("no_valid_trials",), len(xs))
    return PeriodResult(
        names=PERIOD_NAMES,
        values=tuple(values),
        valid=tuple(valid),
        flags=tuple(flags),
        n_valid=tuple(n_valid),
        n_balls=nb,
        n_caught=nc,
        n_placed=npl,
    )


def to_trial_parameters(
    result: TrialResult, *, trial: int, period: int, t_start_ns: int, t_end_ns: int
) -> TrialParameters:
    """The :class:`~common.messages.TrialParameters` message of a trial (invalid → NaN)."""
    return TrialParameters(
        trial=int(trial),
        period=int(period),
        t_start_ns=int(t_start_ns),
        t_end_ns=int(t_end_ns),
        success=bool(result.placed),
        names=list(result.names),
        values=[v if ok else _NAN for v, ok in zip(result.values, result.valid, strict=True)],
    )
