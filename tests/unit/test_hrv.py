"""HRV core (and R-peak core edge cases) on synthetic input: exact values, flags, bad input."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from services.acquisition.ecg import RPeakDetector, detect_r_peaks
from services.acquisition.hrv import HRV_NAMES, hrv_features, nn_intervals, welch_density

ACQ = Path(__file__).resolve().parents[2] / "services" / "acquisition"


def _spike_ecg(rate: float, seconds: float, bpm: float = 60.0) -> tuple[np.ndarray, np.ndarray]:
    """A train of narrow Gaussian 'QRS' spikes on a wandering baseline, and their indices."""
    n = int(seconds * rate)
    t = np.arange(n) / rate
    beats = np.arange(0.5, seconds - 0.5, 60.0 / bpm)
    x = 0.3 * np.sin(2 * np.pi * 0.2 * t)  # baseline wander
    for b in beats:
        x += np.exp(-0.5 * ((t - b) / 0.012) ** 2)
    return x, np.round(beats * rate).astype(int)


def test_core_modules_import_no_zenoh_or_asyncio():
    """ecg, hrv and devices/wfdb import neither zenoh nor asyncio (cores are pure)."""
    for path in (ACQ / "ecg.py", ACQ / "hrv.py", ACQ / "devices" / "wfdb.py"):
        tree = ast.parse(path.read_text())
        names = {
            a.name.split(".")[0]
            for n in ast.walk(tree)
            if isinstance(n, ast.Import)
            for a in n.names
        }
        names |= {
            (n.module or "").split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
        }
        assert not names & {"zenoh", "asyncio"}, (path, names)


def test_regular_60_bpm_gives_hr_60_and_zero_variability():
    """A perfectly regular 60 bpm train gives HR 60, SDNN 0, RMSSD 0, pNN50 0, range 0."""
    res = hrv_features(np.arange(0.0, 300.0, 1.0))
    assert res["hr_mean_bpm"] == pytest.approx(60.0)
    assert res["nn_min_ms"] == pytest.approx(1000.0)
    assert res["nn_max_ms"] == pytest.approx(1000.0)
    for name in ("nn_range_ms", "sdnn_ms", "rmssd_ms", "pnn50_pct"):
        assert res[name] == pytest.approx(0.0, abs=1e-9), name
    assert all(res.valid[:7])


@pytest.mark.parametrize("rate", [100.0, 360.0, 1000.0])
def test_detector_finds_every_spike_at_each_rate(rate):
    """At 100, 360 and 1000 Hz every synthetic beat is found within 2 samples, nothing else."""
    x, truth = _spike_ecg(rate, 30.0, bpm=72.0)
    found = detect_r_peaks(x, rate)
    assert len(found) == len(truth)
    assert np.abs(found - truth).max() <= 2


def test_detector_on_spike_train_gives_hr_60():
    """Detector + HRV on a 60 bpm synthetic ECG gives HR 60 and SDNN 0 (to one sample)."""
    x, _ = _spike_ecg(250.0, 60.0)
    res = hrv_features(detect_r_peaks(x, 250.0) / 250.0)
    assert res["hr_mean_bpm"] == pytest.approx(60.0, rel=1e-3)
    assert res["sdnn_ms"] < 4.0


def test_streaming_in_random_chunks_equals_offline_and_rate_change_resets():
    """Random chunk sizes give the offline peaks; a new rate restarts indices at zero."""
    x, _ = _spike_ecg(360.0, 40.0, bpm=80.0)
    x = x + 0.05 * np.random.default_rng(1).standard_normal(len(x))
    offline = detect_r_peaks(x, 360.0)
    det = RPeakDetector(rate=360.0)
    rng = np.random.default_rng(7)
    out, i = [], 0
    while i < len(x):
        k = int(rng.integers(1, 1200))
        out.append(det(x[i : i + k]))
        i += k
    out.append(det.flush())
    np.testing.assert_array_equal(np.concatenate(out), offline)
    y, _ = _spike_ecg(100.0, 10.0)
    det(y, rate=100.0)
    assert det.n_samples_ == len(y) and det.rate == 100.0
    np.testing.assert_array_equal(
        np.asarray(det.peaks_), detect_r_peaks(y, 100.0)[: len(det.peaks_)]
    )


def test_confirmation_latency_is_bounded():
    """Each beat is confirmed by the chunk ending at most 0.45 s after it (after the 2 s start)."""
    rate = 360.0
    x, truth = _spike_ecg(rate, 20.0)
    det = RPeakDetector(rate=rate)
    step = 9  # 25 ms chunks
    for end in range(step, len(x) + 1, step):
        for p in det(x[end - step : end]):
            if p > 2.0 * rate:
                assert end - p <= 0.45 * rate, (p, end)
    assert len(det.peaks_) >= len(truth) - 1


def test_too_few_beats_flags_everything_and_gives_nan():
    """Two beats: every value is NaN, invalid and flagged too_few_beats."""
    res = hrv_features(np.array([0.0, 0.8]))
    assert not any(res.valid)
    assert all(math.isnan(v) for v in res.values)
    assert all("too_few_beats" in f for f in res.flags)
    assert res.names == HRV_NAMES


def test_short_window_invalidates_lf_then_hf():
    """90 s of beats: time domain and HF valid, LF and LF/HF flagged window_too_short."""
    t = np.cumsum(0.8 + 0.05 * np.sin(2 * np.pi * 0.25 * np.arange(112) * 0.8))
    res = hrv_features(t)
    assert res.is_valid("sdnn_ms") and res.is_valid("hf_power_ms2")
    assert "window_too_short" in res.flags_of("lf_power_ms2")
    assert "window_too_short" in res.flags_of("lf_hf_ratio")
    assert math.isnan(res["lf_power_ms2"])
    short = hrv_features(t[:50])
    assert "window_too_short" in short.flags_of("hf_power_ms2")


def test_respiratory_sinus_arrhythmia_lands_in_hf():
    """A 0.25 Hz RR modulation puts most power in HF; a 0.1 Hz one in LF."""
    n = 400
    for f, high in ((0.25, True), (0.10, False)):
        rr = np.empty(n)
        t = 0.0
        for i in range(n):
            rr[i] = 0.8 + 0.04 * np.sin(2 * np.pi * f * t)
            t += rr[i]
        res = hrv_features(np.concatenate(([0.0], np.cumsum(rr))))
        assert res.is_valid("lf_hf_ratio")
        assert (res["lf_hf_ratio"] < 0.2) if high else (res["lf_hf_ratio"] > 5.0)


def test_ectopic_beats_are_rejected():
    """A premature beat (short RR then compensatory long RR) and an out-of-range RR are dropped."""
    t = list(np.arange(0.0, 20.0, 0.8))
    t.insert(10, t[9] + 0.45)  # premature beat
    t.append(t[-1] + 2.5)  # 2500 ms: out of range
    nn = nn_intervals(np.array(t))
    assert nn.n_rejected == 3
    assert np.allclose(nn.nn, 800.0)
    assert not nn.adjacent[9]  # chain broken where the ectopic was removed
    res = hrv_features(np.array(t))
    assert res["rmssd_ms"] == pytest.approx(0.0, abs=1e-9)


def test_nan_peak_times_are_flagged_not_raised():
    """NaN peak times are dropped and every value is flagged non_finite_input."""
    t = np.arange(0.0, 200.0, 0.9)
    t[5] = np.nan
    res = hrv_features(t)
    assert not any(res.valid)
    assert all("non_finite_input" in f for f in res.flags)


def test_unsorted_peak_times_raise_value_error():
    """Peak times going backwards are a caller error: ValueError."""
    with pytest.raises(ValueError, match="increasing"):
        hrv_features(np.array([0.0, 2.0, 1.0]))


@pytest.mark.parametrize("bad", ["flat", "nan", "inf", "empty"])
def test_detector_survives_flat_and_non_finite_ecg(bad):
    """Flat, NaN, Inf or empty ECG gives no peaks and all-invalid HRV, never an exception."""
    x = {"flat": np.full(3000, 0.7), "nan": np.full(3000, np.nan),
         "inf": np.full(3000, np.inf), "empty": np.zeros(0)}[bad]  # fmt: skip
    peaks = detect_r_peaks(x, 100.0)
    assert len(peaks) == 0
    assert not any(hrv_features(peaks / 100.0).valid)


def test_nan_gap_inside_ecg_does_not_poison_the_stream():
    """A 2 s NaN dropout inside a synthetic ECG leaves beats detected after it."""
    x, truth = _spike_ecg(360.0, 30.0)
    x[3600:4320] = np.nan
    found = detect_r_peaks(x, 360.0)
    after = truth[truth > 5000]
    assert all(np.abs(found - a).min() <= 2 for a in after)


def test_bad_rate_and_shape_raise_value_error():
    """A non-positive rate or a 2-D chunk is rejected with ValueError."""
    with pytest.raises(ValueError):
        RPeakDetector(rate=0.0)(np.zeros(10))
    with pytest.raises(ValueError):
        RPeakDetector(rate=100.0)(np.zeros((10, 2)))


@pytest.mark.parametrize("n", [40, 12345, 30001, 180000])
def test_welch_density_equals_scipy_welch(n):
    """The fixed-case Welch (Hann, 50 %, nfft = 2·nperseg) equals scipy's to rounding."""
    from scipy import signal

    x = np.random.default_rng(n).standard_normal(n)
    nperseg = (n // 2) & ~1
    f_ref, p_ref = signal.welch(
        x, fs=100.0, window="hann", nperseg=nperseg, noverlap=nperseg // 2,
        nfft=2 * nperseg, detrend=False, scaling="density", average="mean",
    )  # fmt: skip
    f, p = welch_density(x, 100.0, nperseg)
    np.testing.assert_array_equal(f, f_ref)
    np.testing.assert_allclose(p, p_ref, rtol=1e-10, atol=1e-14 * p_ref.max())
    with pytest.raises(ValueError, match="nperseg"):
        welch_density(x[:3], 100.0, 4)
