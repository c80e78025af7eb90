"""Heart-rate variability: NN intervals with artefact rejection and ten ECG variables.

Pure numpy/scipy. Input is the time of each R peak (seconds, e.g. ``peaks / rate``);
output is a frozen :class:`HrvResult` with one value, one validity bit and the flags
explaining an invalid value for each of the ten variables. Invalid values are NaN.

Definitions
-----------
RR interval
    Difference between successive R-peak times, in ms (rounded to 1 ns so that
    an interval of a whole number of samples is exact); it is attributed to the
    time of the beat that closes it.
NN intervals (``nn_intervals``)
    RR intervals kept after two rejection rules, applied in this order:

    1. *range*: RR outside [300, 2000] ms (200–30 bpm) is dropped;
    2. *local median*: RR deviating by more than 20 % from the median of the
       surrounding in-range RR intervals (centred window of 11, shorter at the
       ends, the interval itself included) is dropped (ectopic beats, missed or
       extra detections).

    ``reject=False`` keeps every RR interval (used for annotated beats).
Successive differences
    ΔNN between two NN intervals that were *adjacent* RR intervals (no rejected
    interval between them); a rejected interval breaks the chain.
Mean heart rate
    ``60000 / mean(NN)`` in bpm.
Shortest, longest, range of NN
    ``min(NN)``, ``max(NN)``, ``max − min``, ms.
SDNN
    Sample standard deviation of NN (``ddof=1``), ms.
RMSSD
    ``sqrt(mean(ΔNN²))``, ms.
pNN50
    ``100 × #(|ΔNN| > 50 ms) / #NN``: divided by the number of NN intervals, as
    NeuroKit2 does (the Task Force text divides by the number of differences; the
    two differ by one part in the number of beats).
LF and HF power
    The NN series (values at the closing-beat times) is interpolated with a cubic
    spline (scipy ``CubicSpline``, not-a-knot ends) onto a uniform grid at
    ``fs_interp`` Hz (20 Hz by default) from the first to the last NN time
    inclusive; its mean is removed (constant detrend, no linear detrend)
    and Welch's PSD is taken with a Hann window of ``nperseg`` = N/2 samples
    rounded down to even (N = grid length; so 3 segments with 50 % overlap),
    ``nfft = 2 × nperseg``, density scaling (ms²/Hz), mean of the segments. Band
    power is the trapezoidal integral of the PSD over the bins with
    ``lo ≤ f < hi``: LF 0.04–0.15 Hz, HF 0.15–0.4 Hz, in ms². LF/HF is their
    ratio. (NeuroKit2 0.3.0 does the same with a quadratic spline and an unrounded
    N/2, which makes its estimate jump when N changes parity.) The segments and
    the bins are the same in seconds and hertz at any ``fs_interp``; 20 Hz (50×
    the HF band's upper edge) gives the band powers of NeuroKit2's 100 Hz to
    0.05 % on the validation recordings (a test holds it to 0.1 %) at a third of
    the cost on a 30-minute record.

Validity flags
--------------
``too_few_beats``
    fewer NN intervals (or successive differences) than the variable needs:
    mean HR, min, max, range ≥ 2 NN; SDNN ≥ 3 NN; RMSSD, pNN50 ≥ 2 ΔNN;
    LF, HF ≥ 10 NN.
``window_too_short``
    the analysis window (``duration_s``, default: first to last beat) is shorter
    than 60 s for HF or 120 s for LF and LF/HF (Task Force 1996 minima).
``too_many_artefacts``
    more than 20 % of the RR intervals were rejected: every value is invalid.
``zero_hf``
    LF/HF with no HF power.
``non_finite_input``
    the peak times contained NaN/Inf (they are dropped before anything else).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import fft, interpolate, signal

from common.features import NamedValues

__all__ = [
    "HRV_NAMES",
    "HrvResult",
    "HrvSettings",
    "NNIntervals",
    "hrv_features",
    "nn_intervals",
    "welch_density",
]

HRV_NAMES: tuple[str, ...] = (
    "hr_mean_bpm",
    "nn_min_ms",
    "nn_max_ms",
    "nn_range_ms",
    "sdnn_ms",
    "rmssd_ms",
    "pnn50_pct",
    "hf_power_ms2",
    "lf_power_ms2",
    "lf_hf_ratio",
)


@dataclass(frozen=True, slots=True)
class HrvSettings:
    """Parameters of the NN rejection and of the spectral estimate."""

    min_rr_ms: float = 300.0
    max_rr_ms: float = 2000.0
    max_deviation: float = 0.20
    median_window: int = 11
    fs_interp: float = 20.0
    lf_band: tuple[float, float] = (0.04, 0.15)
    hf_band: tuple[float, float] = (0.15, 0.40)
    min_window_lf_s: float = 120.0
    min_window_hf_s: float = 60.0
    min_nn_spectral: int = 10
    max_rejected_fraction: float = 0.20


@dataclass(frozen=True, slots=True)
class NNIntervals:
    """NN intervals: ``t`` (s, closing beat), ``nn`` (ms), ``adjacent`` (bool), counts.

    ``adjacent[i]`` is True when interval ``i`` directly follows interval ``i-1``
    in the RR series (no rejected interval between them).
    """

    t: np.ndarray
    nn: np.ndarray
    adjacent: np.ndarray
    n_rr: int
    n_rejected: int

    @property
    def diffs(self) -> np.ndarray:
        """Successive differences ΔNN (ms) between adjacent NN intervals."""
        return np.diff(self.nn)[self.adjacent[1:]]


@dataclass(frozen=True, slots=True)
class HrvResult(NamedValues):
    """Ten HRV values with validity: ``names``, ``values`` (NaN if invalid), ``valid``, ``flags``.

    ``flags[i]`` is a tuple of flag names explaining why ``values[i]`` is invalid
    (empty when valid).
    """

    names: tuple[str, ...]
    values: tuple[float, ...]
    valid: tuple[bool, ...]
    flags: tuple[tuple[str, ...], ...]
    n_nn: int = 0
    n_rejected: int = 0


def _running_median(x: np.ndarray, window: int) -> np.ndarray:
    n = len(x)
    half = window // 2
    if n == 0:
        return x.copy()
    if n <= window:
        return np.array([np.median(x[max(0, i - half) : i + half + 1]) for i in range(n)])
    from numpy.lib.stride_tricks import sliding_window_view

    out = np.empty(n)
    out[half : n - half] = np.median(sliding_window_view(x, 2 * half + 1), axis=1)
    for i in [*range(half), *range(n - half, n)]:
        out[i] = np.median(x[max(0, i - half) : i + half + 1])
    return out


def nn_intervals(
    peak_times_s: np.ndarray,
    *,
    reject: bool = True,
    rate: float | None = None,
    settings: HrvSettings | None = None,
) -> NNIntervals:
    """NN intervals from R-peak times (see the module docstring for the rules).

    Parameters
    ----------
    peak_times_s : ndarray, shape (n_peaks,)
        Increasing R-peak times in seconds; non-finite entries are dropped.
    reject : bool
        Apply the range and local-median rejection (default) or keep every RR.
    rate : float, optional
        When given, ``peak_times_s`` holds sample indices and RR is computed as
        ``diff(peaks) / rate * 1000`` without rounding, which is NeuroKit2's
        arithmetic (its pNN50 then counts some ΔNN of exactly 50 ms as > 50 through
        floating-point error).

    Raises
    ------
    ValueError
        If the finite peak times are not strictly increasing.
    """
    s = settings or HrvSettings()
    t = np.asarray(peak_times_s, dtype=np.float64).reshape(-1)
    t = t[np.isfinite(t)]
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        raise ValueError("peak times must be strictly increasing")
    if rate is not None:
        if not rate > 0:
            raise ValueError(f"rate must be positive, got {rate!r}")
        rr = np.diff(t) / rate * 1000.0
        t = t / rate
    else:
        # rounded to 1 ns so that intervals of whole samples compare exactly (pNN50's > 50 ms)
        rr = np.round(np.diff(t) * 1000.0, 6)
    t_rr = t[1:]
    keep = np.ones(len(rr), dtype=bool)
    if reject and len(rr):
        keep = (rr >= s.min_rr_ms) & (rr <= s.max_rr_ms)
        if keep.any():
            med = _running_median(rr[keep], s.median_window)
            ok = np.abs(rr[keep] - med) <= s.max_deviation * med
            idx = np.flatnonzero(keep)
            keep[idx[~ok]] = False
    idx = np.flatnonzero(keep)
    adjacent = np.zeros(len(idx), dtype=bool)
    if len(idx) > 1:
        adjacent[1:] = np.diff(idx) == 1
    return NNIntervals(
        t=t_rr[idx], nn=rr[idx], adjacent=adjacent, n_rr=len(rr), n_rejected=int((~keep).sum())
    )


def welch_density(x: np.ndarray, fs: float, nperseg: int) -> tuple[np.ndarray, np.ndarray]:
    """Welch PSD (ms²/Hz): Hann, 50 % overlap, ``nfft = 2 nperseg``, no detrend, mean.

    Equal to ``scipy.signal.welch(x, fs, "hann", nperseg, nperseg // 2, 2 * nperseg,
    detrend=False, scaling="density")`` to rounding, in about half its time on a
    30-minute record: scipy's general path spends the other half on copies and
    detrend bookkeeping this fixed case does not need.
    """
    if nperseg < 2 or len(x) < nperseg:
        raise ValueError(f"need 2 <= nperseg <= len(x), got {nperseg} for {len(x)} samples")
    x = np.ascontiguousarray(x, dtype=np.float64)
    step = nperseg - nperseg // 2
    nseg = (len(x) - nperseg // 2) // step
    segs = np.lib.stride_tricks.as_strided(
        x, shape=(nseg, nperseg), strides=(x.strides[0] * step, x.strides[0]), writeable=False
    )
    win = signal.get_window("hann", nperseg)
    spec = fft.rfft(segs * win, n=2 * nperseg, axis=-1)
    pxx = (spec.real**2 + spec.imag**2).mean(axis=0) / (fs * float(win @ win))
    pxx[1:-1] *= 2.0  # one-sided; nfft is even, so the last bin is Nyquist and stays single
    return fft.rfftfreq(2 * nperseg, 1.0 / fs), pxx


def _band_powers(nn: NNIntervals, s: HrvSettings) -> tuple[float, float]:
    fs = s.fs_interp
    grid = np.arange(nn.t[0], nn.t[-1] + 0.5 / fs, 1.0 / fs)
    if len(grid) < 16 or len(nn.t) < 4:
        return float("nan"), float("nan")
    series = interpolate.CubicSpline(nn.t, nn.nn)(grid)
    series = series - series.mean()
    nperseg = (len(series) // 2) & ~1  # even, so that 50 % overlap always gives 3 segments
    f, pxx = welch_density(series, fs, nperseg)

    def band(lo: float, hi: float) -> float:
        m = (f >= lo) & (f < hi)
        return float(np.trapezoid(pxx[m], f[m])) if m.sum() > 1 else float("nan")

    return band(*s.lf_band), band(*s.hf_band)


def hrv_features(
    peak_times_s: np.ndarray,
    *,
    duration_s: float | None = None,
    reject: bool = True,
    rate: float | None = None,
    settings: HrvSettings | None = None,
) -> HrvResult:
    """The ten ECG variables of a window, with validity flags.

    Parameters
    ----------
    peak_times_s : ndarray, shape (n_peaks,)
        R-peak times in seconds, strictly increasing (NaN/Inf are dropped and flagged).
    duration_s : float, optional
        Length of the analysis window; default: time from the first to the last peak.
    reject : bool
        Reject ectopic/artefactual intervals (default) or use every RR interval.
    rate : float, optional
        Input is sample indices at this rate (see :func:`nn_intervals`).

    Returns
    -------
    HrvResult
        Values in the order of :data:`HRV_NAMES`; NaN wherever ``valid`` is False.
    """
    s = settings or HrvSettings()
    raw = np.asarray(peak_times_s, dtype=np.float64).reshape(-1)
    nonfinite = bool((~np.isfinite(raw)).any())
    nn = nn_intervals(raw, reject=reject, rate=rate, settings=s)
    if rate is not None:
        raw = raw / rate
    x = nn.nn
    d = nn.diffs
    n, nd = len(x), len(d)
    finite = raw[np.isfinite(raw)]
    span = float(finite[-1] - finite[0]) if len(finite) > 1 else 0.0
    window = span if duration_s is None else float(duration_s)

    common: list[str] = []
    if nonfinite:
        common.append("non_finite_input")
    if nn.n_rr and nn.n_rejected > s.max_rejected_fraction * nn.n_rr:
        common.append("too_many_artefacts")

    def need(k: int, have: int) -> list[str]:
        return ["too_few_beats"] if have < k else []

    flags: dict[str, list[str]] = {
        "hr_mean_bpm": need(2, n),
        "nn_min_ms": need(2, n),
        "nn_max_ms": need(2, n),
        "nn_range_ms": need(2, n),
        "sdnn_ms": need(3, n),
        "rmssd_ms": need(2, nd),
        "pnn50_pct": need(2, nd),
        "hf_power_ms2": need(s.min_nn_spectral, n),
        "lf_power_ms2": need(s.min_nn_spectral, n),
    }
    if window < s.min_window_hf_s:
        flags["hf_power_ms2"].append("window_too_short")
    if window < s.min_window_lf_s:
        flags["lf_power_ms2"].append("window_too_short")

    vals: dict[str, float] = dict.fromkeys(HRV_NAMES, float("nan"))
    if n >= 2:
        vals["hr_mean_bpm"] = 60000.0 / float(x.mean())
        vals["nn_min_ms"] = float(x.min())
        vals["nn_max_ms"] = float(x.max())
        vals["nn_range_ms"] = float(x.max() - x.min())
    if n >= 3:
        vals["sdnn_ms"] = float(np.std(x, ddof=1))
    if nd >= 2:
        vals["rmssd_ms"] = float(np.sqrt(np.mean(d * d)))
        vals["pnn50_pct"] = 100.0 * float(np.sum(np.abs(d) > 50.0)) / n
    if not flags["hf_power_ms2"] or not flags["lf_power_ms2"]:
        lf, hf = _band_powers(nn, s) if n >= 2 else (float("nan"), float("nan"))
        vals["lf_power_ms2"], vals["hf_power_ms2"] = lf, hf
    lf_flags = sorted(set(flags["lf_power_ms2"] + flags["hf_power_ms2"]))
    hf_ok = np.isfinite(vals["hf_power_ms2"]) and vals["hf_power_ms2"] > 0
    if not lf_flags and not hf_ok:
        lf_flags.append("zero_hf")
    flags["lf_hf_ratio"] = lf_flags
    if not lf_flags and np.isfinite(vals["lf_power_ms2"]):
        vals["lf_hf_ratio"] = vals["lf_power_ms2"] / vals["hf_power_ms2"]

    out_vals, out_valid, out_flags = [], [], []
    for name in HRV_NAMES:
        fl = tuple(common + flags[name])
        v = vals[name]
        ok = not fl and bool(np.isfinite(v))
        if not fl and not ok:
            fl = ("not_computable",)
        out_vals.append(v if ok else float("nan"))
        out_valid.append(ok)
        out_flags.append(fl)
    return HrvResult(
        names=HRV_NAMES,
        values=tuple(out_vals),
        valid=tuple(out_valid),
        flags=tuple(out_flags),
        n_nn=n,
        n_rejected=nn.n_rejected,
    )
