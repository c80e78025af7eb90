"""Haptic variables of a window of robot samples, for the classifiers.

Pure numpy/scipy. Same window semantics as the physiological features: the input
is the ``(n, 10)`` block of ``raw/haptic`` samples of the window (channel order of
:mod:`.channels`) at a nominal ``rate`` (sample ``i`` at ``i / rate`` s).
:func:`haptic_features` returns a frozen :class:`HapticResult` with a value, a
validity bit and the flags of an invalid value (then NaN) for each of
:data:`HAPTIC_NAMES`.

Variables (:data:`HAPTIC_NAMES`, in this order)
-----------------------------------------------
``force_mean_n`` (N)
    Mean over the samples of the force magnitude ``|F| = sqrt(fx² + fy² + fz²)``.
``velocity_mean_ms`` (m/s)
    Mean of the speed ``|v|`` from the robot's velocity channels.
``accel_mean_ms2`` (m/s²)
    Mean of ``|a|``, ``a`` the derivative of the velocity channels by a
    Savitzky–Golay filter (cubic fit over ``accel_window_s`` = 51 ms rounded to an
    odd number of samples, at least 5; scipy ``savgol_filter``, ``deriv=1``,
    ``mode="interp"``): plain finite differences of a 1 kHz velocity amplify its
    quantisation noise by ``rate``; at 1 kHz the fit's gain is ≥ 0.99 up to 10 Hz
    (voluntary movement) and 0.85 at 20 Hz, falling to ~0.06 at 40 Hz.
``work_total_j`` (J)
    ``∫ |F · v| dt`` (trapezoid over the sample times): the mechanical work the
    hand exchanges with the robot, counting pushing and braking alike (the signed
    ``∫ F · v dt`` cancels out in back-and-forth movement, an effort still spent).
``pos_mean_freq_hz``, ``vel_mean_freq_hz``, ``acc_mean_freq_hz``, ``force_mean_freq_hz`` (Hz)
    Mean frequency ``Σ f P(f) / Σ P(f)`` of the power spectrum ``P`` = the sum
    over the three axes of each axis' Welch PSD (Hann window, ``nperseg`` =
    ``welch_segment_s`` = 2 s of samples or the whole window if shorter, 50 %
    overlap, constant detrend per segment, density scaling), summed over all
    bins including 0 Hz. Per axis, not of the magnitude: a magnitude rectifies the
    signal and doubles its frequency. A spectrum with no power is ``no_power``.

Validity flags
--------------
``window_too_short``
    fewer than ``min_duration_s`` (1 s) of samples, or fewer than 8 samples.
``nan``
    non-finite samples in a used channel beyond what is repaired: at most
    ``max_nan_fraction`` (5 %) of the samples and no run longer than
    ``max_gap_s`` (50 ms) are linearly interpolated (held at the window ends)
    and the values stay valid; more makes every variable using that channel invalid.
``no_power``
    a mean frequency of a spectrum with zero total power (a motionless axis set).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

from common.checks import check_rate
from common.features import HAPTIC_NAMES, Flags, NamedValues
from services.haptics.channels import FORCE, N_CHANNELS, POS, VEL

__all__ = [
    "HapticResult",
    "HapticSettings",
    "haptic_features",
    "mean_frequency",
]

_NAN = float("nan")


@dataclass(frozen=True, slots=True)
class HapticSettings:
    """Parameters of the repairs and of the estimates (see the module docstring)."""

    min_duration_s: float = 1.0
    min_samples: int = 8
    max_nan_fraction: float = 0.05
    max_gap_s: float = 0.05
    accel_window_s: float = 0.051
    welch_segment_s: float = 2.0


@dataclass(frozen=True, slots=True)
class HapticResult(NamedValues):
    """Haptic variables of a window: ``names``, ``values`` (NaN if invalid), ``valid``, ``flags``.

    ``n_samples`` is the window's length, ``n_repaired`` the samples that were
    interpolated (counted once per sample, whatever the channel).
    """

    names: tuple[str, ...]
    values: tuple[float, ...]
    valid: tuple[bool, ...]
    flags: tuple[Flags, ...]
    n_samples: int = 0
    n_repaired: int = 0


def _repair(
    block: np.ndarray, rate: float, s: HapticSettings
) -> tuple[np.ndarray, bool, np.ndarray]:
    """Interpolate few, short NaN runs; returns (block, ok, repaired-sample mask)."""
    bad = ~np.isfinite(block)
    rows = bad.any(axis=1)
    if not rows.any():
        return block, True, rows
    n = len(block)
    # longest run of bad rows: one pass over the run boundaries
    edges = np.diff(np.concatenate(([0], rows.astype(np.int8), [0])))
    longest = int((np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)).max())
    if rows.sum() > s.max_nan_fraction * n or longest > s.max_gap_s * rate or rows.all():
        return block, False, rows
    out = block.copy()
    idx = np.arange(n)
    for j in range(block.shape[1]):
        b = bad[:, j]
        if b.any():
            out[b, j] = np.interp(idx[b], idx[~b], block[~b, j])
    return out, True, rows


def mean_frequency(x: np.ndarray, rate: float, segment_s: float = 2.0) -> float:
    """Mean frequency ``Σ f P / Σ P`` of the per-column Welch PSDs summed (NaN if no power).

    ``x`` is ``(n,)`` or ``(n, k)``; see the module docstring for the estimate.
    """
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise ValueError(f"x must be (n,) or (n, k), got shape {a.shape}")
    nperseg = max(2, min(len(a), round(segment_s * rate)))
    f, p = signal.welch(
        a, fs=rate, window="hann", nperseg=nperseg, noverlap=nperseg // 2,
        detrend="constant", scaling="density", axis=0,
    )  # fmt: skip
    total = p.sum(axis=1)
    power = float(total.sum())
    # relative to the signal's own scale: a constant signal leaves rounding noise only
    scale = float(np.mean(a * a)) + 1e-300
    if not power > 1e-20 * scale * rate:
        return _NAN
    return float(f @ total / power)


def haptic_features(
    data: np.ndarray, rate: float, settings: HapticSettings | None = None
) -> HapticResult:
    """The haptic variables of one window (definitions in the module docstring).

    Parameters
    ----------
    data : ndarray, shape (n, 10)
        ``raw/haptic`` samples of the window, channel order of :mod:`.channels`.
    rate : float
        Sample rate, Hz.

    Raises
    ------
    ValueError
        ``data`` not two-dimensional with 10 columns, or a rate that is not a
        positive number. Bad *content* (too short, NaN) gives flags, not errors.
    """
    s = settings or HapticSettings()
    fs = check_rate(rate)
    d = np.asarray(data, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != N_CHANNELS:
        raise ValueError(f"data must be (n, {N_CHANNELS}), got shape {d.shape}")
    n = len(d)
    flags: dict[str, Flags] = dict.fromkeys(HAPTIC_NAMES, ())
    vals: dict[str, float] = dict.fromkeys(HAPTIC_NAMES, _NAN)
    n_repaired = 0
    if n < max(s.min_samples, s.min_duration_s * fs - 1e-9):
        flags = dict.fromkeys(HAPTIC_NAMES, ("window_too_short",))
    else:
        pos, ok_p, rp = _repair(d[:, POS], fs, s)
        vel, ok_v, rv = _repair(d[:, VEL], fs, s)
        frc, ok_f, rf = _repair(d[:, FORCE], fs, s)
        n_repaired = int((rp | rv | rf).sum())
        uses = {
            "force_mean_n": (ok_f,),
            "velocity_mean_ms": (ok_v,),
            "accel_mean_ms2": (ok_v,),
            "work_total_j": (ok_f, ok_v),
            "pos_mean_freq_hz": (ok_p,),
            "vel_mean_freq_hz": (ok_v,),
            "acc_mean_freq_hz": (ok_v,),
            "force_mean_freq_hz": (ok_f,),
        }
        for name, oks in uses.items():
            if not all(oks):
                flags[name] = ("nan",)
        if ok_f:
            vals["force_mean_n"] = float(np.linalg.norm(frc, axis=1).mean())
            vals["force_mean_freq_hz"] = mean_frequency(frc, fs, s.welch_segment_s)
        if ok_p:
            vals["pos_mean_freq_hz"] = mean_frequency(pos, fs, s.welch_segment_s)
        if ok_v:
            vals["velocity_mean_ms"] = float(np.linalg.norm(vel, axis=1).mean())
            win = max(5, 2 * round(s.accel_window_s * fs / 2) + 1)
            win = min(win, n if n % 2 else n - 1)
            acc = signal.savgol_filter(
                vel, win, polyorder=3, deriv=1, delta=1.0 / fs, axis=0, mode="interp"
            )
            vals["accel_mean_ms2"] = float(np.linalg.norm(acc, axis=1).mean())
            vals["vel_mean_freq_hz"] = mean_frequency(vel, fs, s.welch_segment_s)
            vals["acc_mean_freq_hz"] = mean_frequency(acc, fs, s.welch_segment_s)
        if ok_f and ok_v:
            power = np.abs(np.einsum("ij,ij->i", frc, vel))
            vals["work_total_j"] = float(np.trapezoid(power, dx=1.0 / fs))
        for name in HAPTIC_NAMES:
            if name.endswith("_freq_hz") and not flags[name] and not math.isfinite(vals[name]):
                flags[name] = ("no_power",)

    out_v, out_ok, out_f = [], [], []
    for name in HAPTIC_NAMES:
        fl, value = flags[name], vals[name]
        ok = not fl and math.isfinite(value)
        if not fl and not ok:
            fl = ("not_computable",)
        out_v.append(value if ok else _NAN)
        out_ok.append(ok)
        out_f.append(fl)
    return HapticResult(
        names=HAPTIC_NAMES,
        values=tuple(out_v),
        valid=tuple(out_ok),
        flags=tuple(out_f),
        n_samples=n,
        n_repaired=n_repaired,
    )
