"""The heart-rate model of the study (its §4.5): heart rate from walking speed and power.

Pure (numpy and scipy, no zenoh, no asyncio). The study models a walker's heart rate as
a rest value plus the outputs of four linear elements driven by the walking speed
``v(t)`` and the mechanical power ``P(t)`` the walker expends, with five scaling factors
(gains) and six parameters (the rest heart rate and five time constants), identified per
subject:

================  ==================================================  ====================
element           transfer function (continuous time)                 input
================  ==================================================  ====================
speed (PT1)       K_v / (T_v s + 1)                                   v
acceleration      K_a (T_a1 + T_a2) s / ((T_a1 s + 1)(T_a2 s + 1))   v (its change: s·v
(DT2)                                                                 is the acceleration)
power (PT1)       K_p / (T_p s + 1)                                   P
fatigue (PT1,     1 / (T_f s + 1)                                     K_fv v + K_fp P
low-pass)
================  ==================================================  ====================

    HR(t) = HR_rest + y_v(t) + y_a(t) + y_p(t) + y_f(t)

Scaling factors ``K_v, K_a, K_p, K_fv, K_fp`` (bpm per unit of speed or power, all ≥ 0:
load raises heart rate); parameters ``HR_rest, T_v, T_a1, T_a2, T_p, T_f`` (bpm, s).
A speed-up ``Δv`` makes the acceleration element rise (over about ``T_a1``) and return
to 0 (over about ``T_a2``): heart rate overshoots its new steady state and comes back;
a slow-down makes it undershoot. The fatigue element is slow (``T_f`` ≥ 10 min): over a
long session it raises the steady-state heart rate by ``K_fv v + K_fp P`` (cardiac
drift); over a short one it looks like a ramp. At steady state
``HR = HR_rest + (K_v + K_fv) v + (K_p + K_fp) P``.

Discrete time (exact, zero-order hold). Sample ``k`` holds the inputs ``u_k`` over the
interval ``(t_{k-1}, t_k]`` just ended (a power meter's average over the last second),
and the model gives the heart rate at ``t_k``. Every element is a sum of unit-gain
first-order lags, each exactly discretised for an input held over the step:

    α_T = exp(−Δt / T)
    x_T[k] = α_T x_T[k−1] + (1 − α_T) u[k]          (unit-gain PT1 of time constant T)

    y_v[k] = K_v  x_{T_v}[k](v)
    y_a[k] = K_a (T_a1 + T_a2) / (T_a2 − T_a1) · (x_{T_a1}[k](v) − x_{T_a2}[k](v))
    y_p[k] = K_p  x_{T_p}[k](P)
    y_f[k] = x_{T_f}[k](K_fv v + K_fp P)

(the DT2 is exactly the scaled difference of two PT1s: ``s/((T1 s+1)(T2 s+1)) =
(1/(T2 s+1) − 1/(T1 s+1)) / (T1 − T2)``). Every state starts at 0 one step before the
first sample: the walker at rest, ``HR = HR_rest``. :func:`simulate` runs the
recursions with ``scipy.signal.lfilter`` (a 60-min recording at 1 Hz in ~0.1 ms);
:class:`HeartRateModel` runs the same recursions one step at a time (online use),
and a test checks that the two agree and that both match ``scipy.signal.lsim`` of the
continuous transfer functions.

Identification (:func:`identify`), per subject, seeded and deterministic:

1. a global search by differential evolution (``scipy.optimize.differential_evolution``,
   ``workers=1``, Latin hypercube start, seeded) over the logarithms of the time
   constants of the elements whose input is given; for each candidate the gains and
   ``HR_rest``, which enter the model linearly, are the least-squares solution with the
   gains ≥ 0 (``scipy.optimize.nnls``; variable projection), so the search is over 2
   dimensions with power only, 5 with speed and power;
2. a gradient-based refinement of all of them together (``scipy.optimize.least_squares``,
   trust-region reflective, within the same bounds), kept if it lowers the error.

Quality is ``R² = 1 − SS_err / SS_tot`` (:func:`r_squared`). The study's protocol:
identify on the first 13 minutes, predict the rest with the parameters fixed;
:class:`HrFit` holds R² on the identified part, on the whole recording and on the
predicted part alone, and the prediction residual's RMS.

Choices that are ours (the study's block diagram is not available): the DT2 is
normalised by ``T_a1 + T_a2`` so that ``K_a`` is in the units of ``K_v`` (a speed step
``Δv`` gives a peak overshoot of about ``K_a Δv`` when ``T_a1 ≪ T_a2``) and its two time
constants are kept apart (``T_a1`` in 2–30 s, ``T_a2`` in 40–600 s) so that they cannot
swap; the fatigue element low-passes the load ``K_fv v + K_fp P`` (its two scaling
factors are the fourth and fifth); every gain is ≥ 0; the bounds in :data:`TIME_BOUNDS`
and :func:`gain_bounds`; the rest state at the start; the zero-order hold.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from common.messages import FeatureVector

__all__ = [
    "FORMAT",
    "GAIN_NAMES",
    "HR_LIMITS",
    "HR_MODEL_INPUTS",
    "HR_MODEL_NAMES",
    "PARAM_NAMES",
    "TIME_BOUNDS",
    "TIME_NAMES",
    "VERSION",
    "HeartRateModel",
    "HrFit",
    "HrParams",
    "SessionHrModel",
    "active_names",
    "check_recording",
    "element_outputs",
    "gain_bounds",
    "identify",
    "model_document",
    "period_prediction",
    "r_squared",
    "read_model_document",
    "simulate",
]

#: the five scaling factors
GAIN_NAMES: tuple[str, ...] = ("k_speed", "k_accel", "k_power", "k_fatigue_speed",
                               "k_fatigue_power")  # fmt: skip
#: the five time constants (with ``hr_rest``, the six parameters)
TIME_NAMES: tuple[str, ...] = ("t_speed", "t_accel_rise", "t_accel_fall", "t_power",
                               "t_fatigue")  # fmt: skip
PARAM_NAMES: tuple[str, ...] = ("hr_rest", *GAIN_NAMES, *TIME_NAMES)

#: the time constants' search bounds, s (ours: see the module docstring)
TIME_BOUNDS: dict[str, tuple[float, float]] = {
    "t_speed": (5.0, 300.0),
    "t_accel_rise": (2.0, 30.0),
    "t_accel_fall": (40.0, 600.0),
    "t_power": (5.0, 300.0),
    "t_fatigue": (600.0, 36000.0),
}
#: a heart rate outside these (bpm) is a sensor's fault, not a heart rate
HR_LIMITS: tuple[float, float] = (25.0, 250.0)
#: ``HR_rest``'s bounds, bpm
HR_REST_BOUNDS: tuple[float, float] = (20.0, 220.0)
#: the most heart rate one element may add at the largest input of the identified part
MAX_ELEMENT_BPM = 200.0
#: the longest sampling step a recording may have, s
MAX_STEP_S = 60.0
#: the identified part must have at least this many samples, and so must a predicted part
MIN_SAMPLES = 60

FORMAT = "mimics.hr_model"
VERSION = 1

_SPEED = ("k_speed", "k_accel", "k_fatigue_speed", "t_speed", "t_accel_rise", "t_accel_fall",
          "t_fatigue")  # fmt: skip
_POWER = ("k_power", "k_fatigue_power", "t_power", "t_fatigue")


@dataclass(frozen=True)
class HrParams:
    """The model's five scaling factors and six parameters (see the module docstring).

    The defaults are a neutral start: no gain, time constants inside their bounds. An
    element whose input is not used keeps a zero gain.
    """

    hr_rest: float = 70.0
    k_speed: float = 0.0
    k_accel: float = 0.0
    k_power: float = 0.0
    k_fatigue_speed: float = 0.0
    k_fatigue_power: float = 0.0
    t_speed: float = 30.0
    t_accel_rise: float = 10.0
    t_accel_fall: float = 120.0
    t_power: float = 30.0
    t_fatigue: float = 3600.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"heart-rate model: {f.name} = {v!r} is not a finite number")
            object.__setattr__(self, f.name, float(v))
        for name in TIME_NAMES:
            if getattr(self, name) <= 0:
                raise ValueError(f"heart-rate model: {name} = {getattr(self, name)} s, not > 0")
        if not self.t_accel_rise < self.t_accel_fall:
            raise ValueError("heart-rate model: t_accel_rise must be shorter than t_accel_fall")

    def as_dict(self) -> dict[str, float]:
        return {n: getattr(self, n) for n in PARAM_NAMES}

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> HrParams:
        unknown = sorted(set(values) - set(PARAM_NAMES))
        if unknown:
            raise ValueError(f"heart-rate model: unknown parameter {unknown[0]!r}")
        return cls(**{n: values[n] for n in PARAM_NAMES if n in values})


def active_names(inputs: Sequence[str]) -> tuple[str, ...]:
    """The parameters identified when ``inputs`` (of ``"speed"``, ``"power"``) are given."""
    names = {"hr_rest"}
    if "speed" in inputs:
        names.update(_SPEED)
    if "power" in inputs:
        names.update(_POWER)
    return tuple(n for n in PARAM_NAMES if n in names)


# ---------------------------------------------------------------------------
# simulation
# ---------------------------------------------------------------------------


def _pt1(u: np.ndarray, dt: float, tau: float) -> np.ndarray:
    """The unit-gain first-order lag of ``u`` (held over each step), from rest."""
    from scipy.signal import lfilter

    a = math.exp(-dt / tau)
    return np.asarray(lfilter([1.0 - a], [1.0, -a], u))


def _accel_scale(p: HrParams) -> float:
    return (p.t_accel_rise + p.t_accel_fall) / (p.t_accel_fall - p.t_accel_rise)


def _inputs(
    n: int | None, speed: np.ndarray | None, power: np.ndarray | None
) -> tuple[np.ndarray | None, np.ndarray | None]:
    if speed is None and power is None:
        raise ValueError("heart-rate model: give speed, power or both")
    out = []
    for name, u in (("speed", speed), ("power", power)):
        if u is None:
            out.append(None)
            continue
        a = np.asarray(u, dtype=np.float64)
        if a.ndim != 1 or (n is not None and len(a) != n):
            raise ValueError(f"heart-rate model: {name} must be 1-D and as long as the others")
        n = len(a)
        out.append(a)
    return out[0], out[1]


def element_outputs(
    params: HrParams,
    dt: float,
    *,
    speed: np.ndarray | Sequence[float] | None = None,
    power: np.ndarray | Sequence[float] | None = None,
) -> dict[str, np.ndarray]:
    """Each element's output (bpm) over the samples: ``speed``, ``accel``, ``power``,
    ``fatigue`` (the elements whose input is absent are 0)."""
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"heart-rate model: step {dt} s, not > 0")
    v, pw = _inputs(None, None if speed is None else np.asarray(speed),
                    None if power is None else np.asarray(power))  # fmt: skip
    n = len(v) if v is not None else len(pw)  # type: ignore[arg-type]
    zero = np.zeros(n)
    p = params
    out = {"speed": zero, "accel": zero, "power": zero, "fatigue": zero}
    load = zero
    if v is not None:
        out["speed"] = p.k_speed * _pt1(v, dt, p.t_speed)
        rise, fall = _pt1(v, dt, p.t_accel_rise), _pt1(v, dt, p.t_accel_fall)
        out["accel"] = p.k_accel * _accel_scale(p) * (rise - fall)
        load = load + p.k_fatigue_speed * v
    if pw is not None:
        out["power"] = p.k_power * _pt1(pw, dt, p.t_power)
        load = load + p.k_fatigue_power * pw
    out["fatigue"] = _pt1(load, dt, p.t_fatigue)
    return out


def simulate(
    params: HrParams,
    dt: float,
    *,
    speed: np.ndarray | Sequence[float] | None = None,
    power: np.ndarray | Sequence[float] | None = None,
    hr_rest: float | None = None,
) -> np.ndarray:
    """The model's heart rate (bpm) at each sample, from rest (see the module docstring).

    ``hr_rest`` replaces the parameter's (a session's own measured rest value).
    """
    parts = element_outputs(params, dt, speed=speed, power=power)
    base = params.hr_rest if hr_rest is None else float(hr_rest)
    return base + parts["speed"] + parts["accel"] + parts["power"] + parts["fatigue"]


class HeartRateModel:
    """The model one step at a time, for a service: ``reset``, then ``step`` per sample.

    ``step(dt, speed, power)`` takes the inputs held over the ``dt`` seconds just ended
    and returns the predicted heart rate now: the recursions of :func:`simulate`, to
    rounding (a test checks it). About 1 µs of Python per step.
    """

    def __init__(self, params: HrParams, *, hr_rest: float | None = None) -> None:
        self.params = params
        self._taus = (params.t_speed, params.t_accel_rise, params.t_accel_fall,
                      params.t_power, params.t_fatigue)  # fmt: skip
        self._accel = params.k_accel * _accel_scale(params)
        self._dt = math.nan
        self._alpha = (0.0,) * 5
        self.reset(hr_rest)

    def reset(self, hr_rest: float | None = None) -> None:
        """Back to rest: every state 0, heart rate ``hr_rest`` (default: the parameter's)."""
        value = self.params.hr_rest if hr_rest is None else float(hr_rest)
        if not math.isfinite(value):
            raise ValueError(f"heart-rate model: hr_rest {hr_rest!r} is not finite")
        self.hr_rest = value
        self._x = [0.0] * 5  # speed, accel rise, accel fall, power, fatigue

    def step(self, dt: float, speed: float = 0.0, power: float = 0.0) -> float:
        """Advance by ``dt`` s with ``speed`` and ``power`` held; the heart rate now, bpm."""
        if dt != self._dt:
            if not (dt > 0 and math.isfinite(dt)):
                raise ValueError(f"heart-rate model: step {dt} s, not > 0")
            self._dt = dt
            self._alpha = tuple(math.exp(-dt / tau) for tau in self._taus)
        if not (math.isfinite(speed) and math.isfinite(power)):
            raise ValueError(f"heart-rate model: input speed={speed}, power={power} not finite")
        p, x, a = self.params, self._x, self._alpha
        load = p.k_fatigue_speed * speed + p.k_fatigue_power * power
        for i, u in enumerate((speed, speed, speed, power, load)):
            x[i] = a[i] * x[i] + (1.0 - a[i]) * u
        return (self.hr_rest + p.k_speed * x[0] + self._accel * (x[1] - x[2])
                + p.k_power * x[3] + x[4])  # fmt: skip


#: the names of a ``features/hr_model`` vector (:meth:`SessionHrModel.window`)
HR_MODEL_NAMES: tuple[str, ...] = ("hr_predicted_bpm", "hr_residual_bpm")
#: the gait variables (:data:`common.features.GAIT_NAMES`) the model's inputs are read from:
#: the model must have been fitted on speed in km/h and power in W
HR_MODEL_INPUTS: dict[str, str] = {"speed": "speed_mean_kmh", "power": "power_pos_mean_w"}


def period_prediction(
    model: HeartRateModel,
    duration_s: float,
    *,
    speed: float = 0.0,
    power: float = 0.0,
    step_s: float = 1.0,
) -> float:
    """Step ``model`` through a window of ``duration_s`` with ``speed`` and ``power`` held
    over it; the mean predicted heart rate over the window, bpm (the service's per period).

    The window is cut into ``n = max(1, round(duration_s / step_s))`` equal steps and the
    prediction is the mean of the heart rate at their ends: exactly :func:`simulate` of the
    held inputs from the model's current state (from rest after ``reset``). The state
    carries over to the next call, so the slow fatigue element accumulates over a session.
    Held means are an approximation of the inputs within the window (the model is exact for
    inputs held over a step; a window's means are what the estimator receives).
    """
    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise ValueError(f"heart-rate model: window of {duration_s} s, not > 0")
    if not (step_s > 0 and math.isfinite(step_s)):
        raise ValueError(f"heart-rate model: step {step_s} s, not > 0")
    n = max(1, round(duration_s / step_s))
    dt = duration_s / n
    total = 0.0
    for _ in range(n):
        total += model.step(dt, speed, power)
    return total / n


class SessionHrModel:
    """The model over one session's rest and task windows, as the estimator runs it online
    (``features/hr_model``) and the offline gait station computes its rows' residual.

    :meth:`reset` at a new session (the person at rest, every state 0); then
    :meth:`window` per rest or task window, in order: the window's mean speed and power
    (``gait``, the names of :data:`HR_MODEL_INPUTS`) are held over its duration and the
    model is stepped through it (:func:`period_prediction`); the state carries over, so the
    fatigue element builds up over the session.

    **The measured resting heart rate.** The session's first rest window sets the model's
    baseline to that window's recorded mean heart rate, in place of the file's ``hr_rest``
    (which was identified on another day: a person's resting rate varies from day to day).
    Its state is not touched; later rests do not move it (after walking the heart rate has
    not settled, and the model's states already carry the recovery). Without a valid
    recorded heart rate the file's value stays (``rest_source`` says which). Because the
    model is linear in ``hr_rest``, a rest-relative residual (a task window's minus the
    rest's) is the same either way; the absolute residual is not: with the measured rate it
    is 0 at a standing rest.
    """

    def __init__(self, params: HrParams, inputs: Sequence[str]) -> None:
        bad = [i for i in inputs if i not in HR_MODEL_INPUTS]
        if bad or not inputs:
            raise ValueError(
                f"heart-rate model: inputs {list(inputs)}, expected speed and/or power"
            )
        self.inputs = tuple(inputs)
        self.model = HeartRateModel(params)
        self.rest_source = "model"
        self.reset()

    def reset(self) -> None:
        """A new session: back to rest, the file's ``hr_rest`` until the session's rest."""
        self.model.reset()
        self.rest_source = "model"
        self._rest_taken = False

    def window(
        self, *, kind: str, hr: float, gait: Mapping[str, float], duration_s: float
    ) -> tuple[tuple[float, float], tuple[str, str]]:
        """``((predicted, residual), (flag, flag))`` of a ``rest`` or task window: the mean
        predicted heart rate over it and ``hr − predicted`` (``hr`` the window's recorded
        mean, bpm); NaN with a flag when an input is invalid (the model is then not
        stepped) or ``hr`` is not finite (the prediction stands)."""
        if kind == "rest" and not self._rest_taken:
            self._rest_taken = True
            if math.isfinite(hr) and HR_LIMITS[0] <= hr <= HR_LIMITS[1]:
                self.model.hr_rest = float(hr)
                self.rest_source = "measured"
        inputs = {k: float(gait.get(HR_MODEL_INPUTS[k], math.nan)) for k in self.inputs}
        bad = [HR_MODEL_INPUTS[k] for k, v in inputs.items() if not math.isfinite(v)]
        predicted, flag = math.nan, ""
        if bad:
            flag = "invalid " + ",".join(bad)
        elif not (duration_s > 0 and math.isfinite(duration_s)):
            flag = "window_too_short"
        else:
            predicted = period_prediction(self.model, duration_s, **inputs)
        residual = hr - predicted if math.isfinite(hr) else math.nan
        flags = (flag, flag or ("" if math.isfinite(residual) else "invalid mean_hr_bpm"))
        return (predicted, residual), flags

    def vector(
        self, physio: FeatureVector, gait: Mapping[str, float], *, window: str, period: int,
        t_start_ns: int, t_end_ns: int,
    ) -> FeatureVector:  # fmt: skip
        """The window's ``features/hr_model`` FeatureVector (:data:`HR_MODEL_NAMES`), from
        its ``physio`` FeatureVector (``mean_hr_bpm``) and ``gait`` means, the duration
        ``t_end_ns − t_start_ns`` (the gait window's): :meth:`window`, as a message."""
        hr = physio.as_dict().get("mean_hr_bpm", math.nan)
        (pred, resid), flags = self.window(
            kind="rest" if window == "rest" else "task", hr=float(hr), gait=gait,
            duration_s=(t_end_ns - t_start_ns) / 1e9,
        )  # fmt: skip
        values = [pred, resid]
        valid = [math.isfinite(v) for v in values]
        return FeatureVector(
            family="hr_model", window=window, t_start_ns=t_start_ns,  # type: ignore[arg-type]
            t_end_ns=t_end_ns, names=list(HR_MODEL_NAMES), values=values, valid=valid,
            flags=list(flags), period=period,
        )  # fmt: skip


# ---------------------------------------------------------------------------
# quality and input checks
# ---------------------------------------------------------------------------


def r_squared(recorded: np.ndarray | Sequence[float], predicted: np.ndarray | Sequence[float]
              ) -> float:  # fmt: skip
    """``1 − SS_err / SS_tot`` (the study's eqs 6–8); NaN when ``recorded`` is constant."""
    y = np.asarray(recorded, dtype=np.float64)
    f = np.asarray(predicted, dtype=np.float64)
    if y.shape != f.shape or y.ndim != 1 or len(y) == 0:
        raise ValueError("r_squared: two 1-D arrays of the same, non-zero length")
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    ss_err = float(np.sum((y - f) ** 2))
    return 1.0 - ss_err / ss_tot if ss_tot > 0 else math.nan


def _where(t: np.ndarray, i: int) -> str:
    return f"row {i + 1} (t = {t[i]:g} s)"


def check_recording(
    t: np.ndarray | Sequence[float],
    hr: np.ndarray | Sequence[float] | None,
    *,
    speed: np.ndarray | Sequence[float] | None = None,
    power: np.ndarray | Sequence[float] | None = None,
) -> float:
    """The sampling step (s) of a recording fit to identify or predict on, or ValueError.

    Time must be finite, strictly increasing and regular (every step within ±25 % of the
    median, itself at most :data:`MAX_STEP_S`: a longer step is a gap); heart rate (when
    given) and the inputs finite, heart rate within :data:`HR_LIMITS`. The first problem
    is named with its row and time.
    """
    tt = np.asarray(t, dtype=np.float64)
    if tt.ndim != 1 or len(tt) < 2:
        raise ValueError("the recording needs at least two rows")
    for name, col in (("heart rate", hr), ("speed", speed), ("power", power)):
        if col is not None and np.shape(col) != tt.shape:
            raise ValueError(f"{name}: {np.shape(col)} values for {len(tt)} times")
    bad = np.flatnonzero(~np.isfinite(tt))
    if len(bad):
        raise ValueError(f"time is not a number at {_where(tt, bad[0])}")
    steps = np.diff(tt)
    back = np.flatnonzero(steps <= 0)
    if len(back):
        i = back[0] + 1
        raise ValueError(f"time is not increasing at {_where(tt, i)} (after {tt[i - 1]:g} s)")
    dt = float(np.median(steps))
    if dt > MAX_STEP_S:
        raise ValueError(f"time: a step of {dt:g} s; the time column must be in seconds, samples "
                         f"at most {MAX_STEP_S:g} s apart (is it in milliseconds?)")  # fmt: skip
    off = np.flatnonzero(np.abs(steps - dt) > 0.25 * dt)
    if len(off):
        i = off[0] + 1
        what = "a gap" if steps[i - 1] > dt else "an irregular step"
        raise ValueError(
            f"time: {what} of {steps[i - 1]:g} s before {_where(tt, i)}; the recording's "
            f"step is {dt:g} s (resample it, or cut it at the gap)"
        )
    for name, col in (("heart rate", hr), ("speed", speed), ("power", power)):
        if col is None:
            continue
        a = np.asarray(col, dtype=np.float64)
        nan = np.flatnonzero(~np.isfinite(a))
        if len(nan):
            raise ValueError(f"{name} is missing (NaN) at {len(nan)} rows, the first at "
                             f"{_where(tt, nan[0])}")  # fmt: skip
    if hr is not None:
        h = np.asarray(hr, dtype=np.float64)
        lo, hi = HR_LIMITS
        out = np.flatnonzero((h < lo) | (h > hi))
        if len(out):
            raise ValueError(
                f"heart rate {h[out[0]]:g} bpm at {_where(tt, out[0])} is outside "
                f"{lo:g}–{hi:g} bpm ({len(out)} such rows): a sensor dropout?"
            )
    return dt


# ---------------------------------------------------------------------------
# identification
# ---------------------------------------------------------------------------


def gain_bounds(scale: float) -> tuple[float, float]:
    """A gain's bounds: ≥ 0, and at most :data:`MAX_ELEMENT_BPM` at the input's ``scale``
    (its largest magnitude on the identified part)."""
    return 0.0, MAX_ELEMENT_BPM / scale


@dataclass(frozen=True)
class HrFit:
    """One identification: the parameters and how well they fit and predict.

    ``r2_identify``/``rms_identify`` on the identified part; ``r2_whole`` over the
    whole recording with the parameters fixed (the study's figure); ``r2_predicted`` and
    ``rms_predicted`` on the predicted part alone (NaN when the whole was identified).
    """

    params: HrParams
    inputs: tuple[str, ...]
    dt: float
    identify_s: float  # the identified span, s (the whole recording's when it was all)
    n_identify: int
    n_samples: int
    r2_identify: float
    r2_whole: float
    r2_predicted: float
    rms_identify: float
    rms_whole: float
    rms_predicted: float
    sse_global: float  # the differential evolution's best (identified part)
    sse_refined: float  # after the gradient refinement (the kept one is the lower)
    evaluations: int  # model simulations, both stages
    generations: int
    seed: int
    at_bounds: tuple[str, ...] = ()  # identified parameters that ended on a search bound

    def summary(self) -> dict[str, Any]:
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "params"}
        out["inputs"] = list(self.inputs)
        out["params"] = self.params.as_dict()
        return out


class _Problem:
    """The identified part, the free parameters and the model as a function of them."""

    def __init__(self, dt: float, hr: np.ndarray, speed: np.ndarray | None,
                 power: np.ndarray | None) -> None:  # fmt: skip
        self.dt, self.hr, self.speed, self.power = dt, hr, speed, power
        self.inputs = tuple(n for n, u in (("speed", speed), ("power", power)) if u is not None)
        active = active_names(self.inputs)
        self.gains = tuple(n for n in GAIN_NAMES if n in active)
        self.times = tuple(n for n in TIME_NAMES if n in active)
        scales = {}
        for name, u in (("speed", speed), ("power", power)):
            if u is None:
                continue
            scale = float(np.max(np.abs(u)))
            if scale == 0 or float(np.ptp(u)) == 0:
                raise ValueError(f"{name} does not vary over the identified part: its effect "
                                 "cannot be told from the rest heart rate")  # fmt: skip
            scales[name] = scale
        self.gain_hi = np.array([
            gain_bounds(scales["power" if g.endswith("power") else "speed"])[1]
            for g in self.gains
        ])  # fmt: skip
        self.log_lo = np.log([TIME_BOUNDS[n][0] for n in self.times])
        self.log_hi = np.log([TIME_BOUNDS[n][1] for n in self.times])
        self.evaluations = 0

    def columns(self, taus: Mapping[str, float]) -> np.ndarray:
        """The unit-gain element outputs, one column per gain (the model is linear in them)."""
        dt, v, pw = self.dt, self.speed, self.power
        cols = []
        for g in self.gains:
            if g == "k_speed":
                cols.append(_pt1(v, dt, taus["t_speed"]))  # type: ignore[arg-type]
            elif g == "k_accel":
                r, f = taus["t_accel_rise"], taus["t_accel_fall"]
                cols.append((r + f) / (f - r) * (_pt1(v, dt, r) - _pt1(v, dt, f)))  # type: ignore[arg-type]
            elif g == "k_power":
                cols.append(_pt1(pw, dt, taus["t_power"]))  # type: ignore[arg-type]
            elif g == "k_fatigue_speed":
                cols.append(_pt1(v, dt, taus["t_fatigue"]))  # type: ignore[arg-type]
            else:
                cols.append(_pt1(pw, dt, taus["t_fatigue"]))  # type: ignore[arg-type]
        self.evaluations += 1
        return np.column_stack(cols)

    def profile(self, log_taus: np.ndarray) -> tuple[float, np.ndarray, float]:
        """For these time constants: the least-squares gains (≥ 0), ``HR_rest``, SSE."""
        from scipy.optimize import nnls

        taus = dict(zip(self.times, np.exp(log_taus), strict=True))
        if "t_accel_rise" in taus and not taus["t_accel_rise"] < taus["t_accel_fall"]:
            return math.inf, np.zeros(len(self.gains)), float(np.mean(self.hr))
        X = self.columns(taus)
        mx, my = X.mean(axis=0), float(self.hr.mean())
        Xc, yc = X - mx, self.hr - my
        q, r = np.linalg.qr(Xc)
        k, _ = nnls(r, q.T @ yc)
        k = np.minimum(k, self.gain_hi)
        hr_rest = float(np.clip(my - mx @ k, *HR_REST_BOUNDS))
        e = self.hr - hr_rest - X @ k
        return float(e @ e), k, hr_rest

    def sse(self, log_taus: np.ndarray) -> float:
        return self.profile(log_taus)[0]

    def params(self, z: np.ndarray) -> HrParams:
        """``z`` = (``HR_rest``, gains…, log time constants…) as parameters."""
        ng = len(self.gains)
        values = {"hr_rest": float(z[0])}
        values.update(zip(self.gains, map(float, z[1 : 1 + ng]), strict=True))
        values.update(zip(self.times, map(float, np.exp(z[1 + ng :])), strict=True))
        return HrParams(**values)

    def residual(self, z: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        try:
            p = self.params(z)
        except ValueError:
            return np.full(len(self.hr), 1e6)
        return simulate(p, self.dt, speed=self.speed, power=self.power) - self.hr

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo = np.r_[HR_REST_BOUNDS[0], np.zeros(len(self.gains)), self.log_lo]
        hi = np.r_[HR_REST_BOUNDS[1], self.gain_hi, self.log_hi]
        return lo, hi


def identify(
    t: np.ndarray | Sequence[float],
    hr: np.ndarray | Sequence[float],
    *,
    speed: np.ndarray | Sequence[float] | None = None,
    power: np.ndarray | Sequence[float] | None = None,
    identify_s: float | None = None,
    seed: int = 0,
    maxiter: int = 200,
    popsize: int = 15,
    tol: float = 1e-3,
    progress: Callable[[int, float], None] | None = None,
) -> HrFit:
    """Identify the model on the first ``identify_s`` seconds (default: all), predict the rest.

    Differential evolution over the time constants (gains and ``HR_rest`` solved exactly
    for each), then ``least_squares`` over everything (see the module docstring); seeded,
    so the same data and ``seed`` give the same parameters. ``progress(generation,
    best_sse)`` is called after each generation of the global search. Raises ValueError
    for a recording :func:`check_recording` refuses, an input that does not vary, or an
    identified or predicted part shorter than :data:`MIN_SAMPLES` samples.
    """
    from scipy.optimize import differential_evolution, least_squares

    tt = np.asarray(t, dtype=np.float64)
    y = np.asarray(hr, dtype=np.float64)
    v = None if speed is None else np.asarray(speed, dtype=np.float64)
    pw = None if power is None else np.asarray(power, dtype=np.float64)
    if v is None and pw is None:
        raise ValueError("give the power, the speed or both: the model needs an input")
    dt = check_recording(tt, y, speed=v, power=pw)
    n = len(tt)
    if identify_s is None or identify_s <= 0:
        n_id = n
    else:
        n_id = int(np.searchsorted(tt - tt[0], identify_s, side="left"))
        span = tt[-1] - tt[0] + dt
        if n - n_id < MIN_SAMPLES:
            raise ValueError(
                f"the recording ({span:g} s, {n} samples) is too short to identify on "
                f"{identify_s:g} s and predict at least {MIN_SAMPLES} samples after"
            )
    if n_id < MIN_SAMPLES:
        raise ValueError(f"{n_id} samples to identify on: at least {MIN_SAMPLES} are needed")
    problem = _Problem(dt, y[:n_id], None if v is None else v[:n_id],
                       None if pw is None else pw[:n_id])  # fmt: skip

    generations = 0

    def callback(intermediate_result: Any) -> None:
        nonlocal generations
        generations += 1
        if progress is not None:
            progress(generations, float(intermediate_result.fun))

    de = differential_evolution(
        problem.sse,
        list(zip(problem.log_lo, problem.log_hi, strict=True)),
        maxiter=maxiter, popsize=popsize, tol=tol, rng=seed, init="latinhypercube",
        polish=False, workers=1, updating="immediate", callback=callback,
    )  # fmt: skip
    sse_global, gains, hr_rest = problem.profile(de.x)
    z0 = np.r_[hr_rest, gains, de.x]
    lo, hi = problem.bounds()
    z0 = np.clip(z0, lo, hi)
    ls = least_squares(problem.residual, z0, bounds=(lo, hi), method="trf", x_scale="jac",
                       max_nfev=100 * len(z0))  # fmt: skip
    sse_refined = float(ls.fun @ ls.fun)
    z = ls.x if sse_refined <= sse_global else z0
    params = problem.params(z)
    # a time constant or HR_rest on its bound, or a gain at its ceiling, was not found but
    # stopped (a gain of 0 is an element the data do not need: no alarm)
    names = ("hr_rest", *problem.gains, *problem.times)
    near = 1e-6 * (hi - lo)
    low = (z - lo <= near) & np.array([n not in problem.gains for n in names])
    at_bounds = tuple(n for n, flag in zip(names, low | (hi - z <= near), strict=True) if flag)

    pred = simulate(params, dt, speed=v, power=pw)
    e = y - pred
    ident, rest = slice(0, n_id), slice(n_id, n)
    has_rest = n_id < n

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(x**2))) if len(x) else math.nan

    return HrFit(
        params=params,
        inputs=problem.inputs,
        dt=dt,
        identify_s=float(n_id * dt),
        n_identify=n_id,
        n_samples=n,
        r2_identify=r_squared(y[ident], pred[ident]),
        r2_whole=r_squared(y, pred),
        r2_predicted=r_squared(y[rest], pred[rest]) if has_rest else math.nan,
        rms_identify=rms(e[ident]),
        rms_whole=rms(e),
        rms_predicted=rms(e[rest]) if has_rest else math.nan,
        sse_global=sse_global,
        sse_refined=sse_refined,
        evaluations=problem.evaluations,
        generations=generations,
        seed=seed,
        at_bounds=at_bounds,
    )


# ---------------------------------------------------------------------------
# the model file
# ---------------------------------------------------------------------------


def model_document(params: HrParams, inputs: Sequence[str], **extra: Any) -> dict[str, Any]:
    """The model as a JSON-ready dict: format, version, inputs, parameters, and ``extra``
    (the fit's figures, the columns it was fitted on…)."""
    bad = [i for i in inputs if i not in ("speed", "power")]
    if bad or not inputs:
        raise ValueError(f"heart-rate model: inputs {list(inputs)}, expected speed and/or power")
    return {"format": FORMAT, "version": VERSION, "inputs": list(inputs),
            "params": params.as_dict(), **extra}  # fmt: skip


def read_model_document(doc: Mapping[str, Any]) -> tuple[HrParams, tuple[str, ...]]:
    """The parameters and inputs of a :func:`model_document`, or ValueError."""
    if not isinstance(doc, Mapping) or doc.get("format") != FORMAT:
        raise ValueError(f'not a heart-rate model (no "format": "{FORMAT}")')
    if doc.get("version") != VERSION:
        raise ValueError(f"heart-rate model version {doc.get('version')!r}; this reads "
                         f"version {VERSION}")  # fmt: skip
    inputs = doc.get("inputs")
    if (
        not isinstance(inputs, list)
        or not inputs
        or any(i not in ("speed", "power") for i in inputs)
    ):
        raise ValueError(f"heart-rate model: inputs {inputs!r}, expected speed and/or power")
    params = doc.get("params")
    if not isinstance(params, Mapping):
        raise ValueError('heart-rate model: no "params" object')
    return HrParams.from_mapping(params), tuple(inputs)
