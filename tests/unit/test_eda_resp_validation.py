"""EDA, respiration and skin-temperature cores against real recordings and NeuroKit2."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from services.acquisition.eda import EDAProcessor, eda_features
from services.acquisition.resp import RespProcessor, resp_features
from services.acquisition.temperature import TemperatureProcessor, temperature_features
from tests.support import DATA

FS = 100.0
NEGATIVE_ONSETS = (1024, 12984)  # image onsets (samples) of the two Negative images


def _column(name: str, col: str) -> np.ndarray:
    path = DATA / name
    if not path.exists():
        pytest.fail(f"reference recording missing: {path} (expected in tests/data/)")
    with path.open() as f:
        return np.array([float(row[col]) for row in csv.DictReader(f)])


def _nk():
    import warnings

    warnings.filterwarnings("ignore")
    import neurokit2 as nk

    return nk


def test_resting_breathing_rate_matches_neurokit_reference():
    """Mean breathing rate on bio_resting_5min is within 0.5 /min of NeuroKit2's 15.86."""
    feats, _ = resp_features(_column("nk_bio_resting_5min_100hz.csv", "RSP"), FS)
    assert feats.valid, feats.flags
    assert abs(feats.rate_mean - 15.86) <= 0.5, feats.rate_mean


def test_scr_found_after_negative_images():
    """An SCR starts 1-5 s after each Negative image of bio_eventrelated."""
    _, scrs = eda_features(_column("nk_bio_eventrelated_100hz.csv", "EDA"), FS)
    for onset in NEGATIVE_ONSETS:
        t = onset / FS
        assert any(t + 1.0 <= s.onset_t <= t + 5.0 for s in scrs), (onset, scrs)


def test_scr_counts_and_amplitudes_agree_with_neurokit():
    """SCR count (NK's 10 %-of-max rule on ours) is NK's ±1; 80 % of amplitudes within 20 %."""
    eda = _column("nk_bio_eventrelated_100hz.csv", "EDA")
    _, scrs = eda_features(eda, FS)
    _, info = _nk().eda_peaks(_nk().eda_phasic(_nk().eda_clean(eda, FS), FS)["EDA_Phasic"], FS)
    nk_peaks = np.asarray(info["SCR_Peaks"]) / FS
    nk_amps = np.asarray(info["SCR_Amplitude"])
    amps = np.array([s.amplitude for s in scrs])
    large = [s for s in scrs if s.amplitude >= 0.1 * amps.max()]
    assert abs(len(large) - nk_peaks.size) <= 1, (len(large), nk_peaks.size)
    ratios = []
    for t, a in zip(nk_peaks, nk_amps, strict=True):
        near = [s for s in scrs if abs(s.peak_t - t) <= 1.0]
        if near and np.isfinite(a):
            ratios.append(near[0].amplitude / a)
    ratios = np.array(ratios)
    assert ratios.size >= nk_peaks.size - 1, ratios
    assert np.mean(np.abs(ratios - 1.0) <= 0.2) >= 0.8, np.round(ratios, 3)


def test_eda_streaming_equals_offline_for_random_chunks():
    """Feeding EDA in random chunk sizes gives the same SCRs and features as offline."""
    eda = _column("nk_bio_eventrelated_100hz.csv", "EDA")
    off_feats, off_scrs = eda_features(eda, FS, history_s=200.0)
    rng = np.random.default_rng(3)
    proc = EDAProcessor(fs=FS, history_s=200.0)
    i = 0
    while i < eda.size:
        k = int(rng.integers(1, 700))
        proc(eda[i : i + k])
        i += k
    assert proc.scrs_ == off_scrs
    assert proc.features() == off_feats


def test_resp_streaming_equals_offline_for_random_chunks():
    """Feeding respiration in random chunk sizes gives the same breaths and features."""
    rsp = _column("nk_bio_resting_5min_100hz.csv", "RSP")
    off_feats, off_breaths = resp_features(rsp, FS, history_s=400.0)
    rng = np.random.default_rng(4)
    proc = RespProcessor(fs=FS, history_s=400.0)
    i = 0
    while i < rsp.size:
        k = int(rng.integers(1, 900))
        proc(rsp[i : i + k])
        i += k
    assert proc.breaths_ == off_breaths
    assert proc.features() == off_feats


def _eda_like(n: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    return 5.0 + 0.01 * np.cumsum(rng.standard_normal(n)) / 10


@pytest.mark.parametrize(
    ("case", "flag"),
    [
        ("nan", "nan"),
        ("flat", "flat"),
        ("saturated", "saturated"),
        ("short", "window_too_short"),
        ("lead_off", "lead_off"),
    ],
)
def test_eda_bad_input_is_flagged_not_raised(case, flag):
    """NaN, flat, saturated, lead-off and too-short EDA yield a flag and NaN values."""
    x = _eda_like(6000)
    if case == "nan":
        x[100:120] = np.nan
    elif case == "flat":
        x[:] = 5.0
    elif case == "saturated":
        x[2000:2500] = x.max() + 1.0
    elif case == "short":
        x = x[:300]
    elif case == "lead_off":
        x = x * 0.0 + 0.01 + 1e-3 * np.sin(np.arange(x.size))
    feats, _ = eda_features(x, FS)
    assert flag in feats.flags and not feats.valid
    assert np.isnan(feats.scl_mean) and np.isnan(feats.scr_rate)


@pytest.mark.parametrize("case", ["nan", "flat", "saturated", "short", "allnan"])
def test_resp_bad_input_is_flagged_not_raised(case):
    """NaN, flat, saturated and too-short respiration yield a flag and NaN rate."""
    t = np.arange(6000) / FS
    x = np.sin(2 * np.pi * 0.25 * t)
    flag = {
        "nan": "nan",
        "flat": "flat",
        "saturated": "saturated",
        "short": "window_too_short",
        "allnan": "nan",
    }[case]
    if case == "nan":
        x[500] = np.inf
    elif case == "flat":
        x[:] = 0.3
    elif case == "saturated":
        x = np.clip(x, -0.5, 0.5)
    elif case == "short":
        x = x[:500]
    elif case == "allnan":
        x[:] = np.nan
    feats, _ = resp_features(x, FS)
    assert flag in feats.flags and not feats.valid
    assert np.isnan(feats.rate_mean)


def test_resp_rate_on_synthetic_sine():
    """A clean 0.25 Hz sine gives 15 breaths/min with near-zero SD."""
    t = np.arange(12000) / FS
    feats, _ = resp_features(np.sin(2 * np.pi * 0.25 * t) + 3.0, FS)
    assert feats.valid and abs(feats.rate_mean - 15.0) < 0.1 and feats.rate_sd < 0.2


def test_temperature_falling_ramp():
    """A 34 -> 33 °C ramp over 60 s gives mean 33.5 °C and end ~33.0 °C, valid."""
    fs = 10.0
    x = np.linspace(34.0, 33.0, 600, endpoint=False)
    feats = temperature_features(x, fs)
    assert feats.valid
    assert abs(feats.temp_mean - 33.5) < 0.01
    assert abs(feats.temp_end - 33.01) < 0.02
    proc = TemperatureProcessor(fs=fs, history_s=120.0)
    for c in np.array_split(x, 7):
        proc(c)
    assert proc.features() == temperature_features(x, fs, history_s=120.0)
    assert proc.features(start=30.0).temp_mean == pytest.approx(33.25, abs=0.01)


@pytest.mark.parametrize(
    ("x", "flag"),
    [
        (np.full(600, 33.0), "flat"),
        (np.full(600, 15.0) + np.arange(600) * 1e-3, "out_of_range"),
        (np.r_[np.full(10, np.nan), np.full(590, 33.0) + np.arange(590) * 1e-4], "nan"),
        (np.full(5, 33.0), "window_too_short"),
    ],
)
def test_temperature_bad_input_is_flagged(x, flag):
    """Flat, out-of-range, NaN and too-short temperature yield a flag and NaN values."""
    feats = temperature_features(x, 10.0)
    assert flag in feats.flags and not feats.valid and np.isnan(feats.temp_mean)
