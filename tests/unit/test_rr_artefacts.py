"""RR artefact correction (Lipponen & Tarvainen 2019) against NeuroKit2's "Kubios" method."""

from __future__ import annotations

import ast
import dataclasses
from functools import cache
from pathlib import Path

import neurokit2 as nk
import numpy as np
import pytest

from services.acquisition.devices.wfdb import read_annotations_csv, read_record
from services.acquisition.ecg import detect_r_peaks
from services.acquisition.rr_artefacts import (
    ArtefactCorrection,
    ArtefactSettings,
    correct_rr_artefacts,
)
from tests.support import DATA

MODULE = Path(__file__).resolve().parents[2] / "services" / "acquisition" / "rr_artefacts.py"
RESTING = DATA / "nk_bio_resting_5min_100hz.csv"
MITDB = DATA / "mitdb_100"
CLASSES = ("ectopic", "missed", "extra", "longshort")


def _nk(peaks: np.ndarray, rate: float, iterative: bool = True) -> tuple[dict, np.ndarray]:
    info, clean = nk.signal_fixpeaks(
        peaks, sampling_rate=rate, iterative=iterative, method="Kubios"
    )
    return info, np.asarray(clean)


def _assert_matches_neurokit(peaks: np.ndarray, rate: float) -> ArtefactCorrection:
    ours = correct_rr_artefacts(peaks, rate)
    _, ref = _nk(peaks, rate)
    np.testing.assert_array_equal(ours.peaks, ref)
    assert ours.peaks.dtype == np.int64
    # One NeuroKit2 pass classifies the input itself: our classes are the input's.
    first, _ = _nk(peaks, rate, iterative=False)
    for name in CLASSES:
        assert getattr(ours, name).tolist() == [int(k) for k in first[name]], name
    return ours


@cache
def _resting_peaks() -> np.ndarray:
    ecg = np.loadtxt(RESTING, delimiter=",", skiprows=1, usecols=0)
    return detect_r_peaks(ecg, 100.0)


@cache
def _mitdb_peaks() -> tuple[np.ndarray, float]:
    rec = read_record(MITDB / "100.hea")
    return detect_r_peaks(rec.signal("MLII"), rec.rate), rec.rate


def test_resting_recording_matches_neurokit():
    peaks = _resting_peaks()
    ours = _assert_matches_neurokit(peaks, 100.0)
    assert ours.n_artefacts > 0  # otherwise the comparison would be vacuous
    assert ours.n_iterations > 1  # and the iterative loop is exercised


def test_mitdb_100_matches_neurokit_and_flags_every_atrial_premature_beat():
    peaks, rate = _mitdb_peaks()
    assert rate == 360.0
    ours = _assert_matches_neurokit(peaks, rate)
    ann = read_annotations_csv(MITDB / "100_annotations.csv")
    apb = ann.sample[ann.symbol == "A"]
    assert len(apb) == 33
    # Nearest detected peak of each APB; the beat after it closes the short-long pair.
    right = np.clip(np.searchsorted(peaks, apb), 1, len(peaks) - 1)
    nearest = np.where(apb - peaks[right - 1] < peaks[right] - apb, right - 1, right)
    assert np.abs(peaks[nearest] - apb).max() < 0.1 * rate
    assert set((nearest + 1).tolist()) <= set(ours.ectopic.tolist())


@pytest.mark.parametrize("rate", [100.0, 250.0, 1000.0])
def test_random_corrupted_series_match_neurokit(rate: float):
    rng = np.random.default_rng(int(rate))
    for _ in range(25):
        n = int(rng.integers(4, 250))
        rr = rng.normal(0.8, 0.05, n).clip(0.3)
        for _ in range(int(rng.integers(0, 6))):
            k = int(rng.integers(0, n))
            rr[k] *= rng.choice([2.0, 0.45, 0.7, 1.4, 3.0])
        peaks = np.round(np.cumsum(rr) * rate).astype(np.int64)
        np.testing.assert_array_equal(correct_rr_artefacts(peaks, rate).peaks, _nk(peaks, rate)[1])


def test_constant_rr_gives_zero_thresholds_without_flagging():
    peaks = np.arange(50) * 80  # Th1 = Th2 = 0 everywhere: normalised series are NaN
    ours = correct_rr_artefacts(peaks, 100.0)
    np.testing.assert_array_equal(ours.peaks, _nk(peaks, 100.0)[1])
    assert ours.n_artefacts == 0


# Synthetic series: 800 ms beats with a respiratory sinusoid and 4 ms jitter (clean
# for this seed), and one artefact put near beat K.
RATE = 1000.0
K = 100


def _regular_peaks() -> np.ndarray:
    rng = np.random.default_rng(42)
    t = np.arange(300)
    rr = 800 + 25 * np.sin(2 * np.pi * t / 4.5) + rng.normal(0, 4, t.size)
    return np.round(np.cumsum(rr)).astype(np.int64)


def _local_deviation(peaks: np.ndarray) -> float:
    """Largest |RR − local median| / local median around beat K."""
    rr = np.diff(peaks).astype(float)
    med = np.median(rr[K - 20 : K + 20])
    return float(np.abs(rr[K - 5 : K + 5] - med).max() / med)


def test_synthetic_base_is_clean():
    ours = correct_rr_artefacts(_regular_peaks(), RATE)
    assert ours.n_artefacts == 0
    assert _local_deviation(ours.peaks) < 0.06


def test_extra_beat_is_classed_extra_and_removed():
    base = _regular_peaks()
    peaks = np.sort(np.append(base, base[K] + 300))  # a T wave taken for a beat
    ours = _assert_matches_neurokit(peaks, RATE)
    assert ours.extra.tolist() == [K + 1]
    assert len(ours.peaks) == len(base)
    assert _local_deviation(peaks) > 0.5
    assert _local_deviation(ours.peaks) < 0.06


def test_missed_beat_is_classed_missed_and_inserted():
    base = _regular_peaks()
    peaks = np.delete(base, K)
    ours = _assert_matches_neurokit(peaks, RATE)
    assert ours.missed.tolist() == [K]
    assert ours.extra.size == ours.ectopic.size == ours.longshort.size == 0
    assert len(ours.peaks) == len(base)
    assert _local_deviation(peaks) > 0.9
    assert _local_deviation(ours.peaks) < 0.06


def test_premature_beat_is_classed_ectopic_and_smoothed():
    base = _regular_peaks()
    peaks = base.copy()
    peaks[K] = peaks[K - 1] + int(0.7 * (peaks[K] - peaks[K - 1]))  # short-long pair
    ours = _assert_matches_neurokit(peaks, RATE)
    # The long interval closing the pair is the ectopic one; the short one is long/short.
    assert ours.ectopic.tolist() == [K + 1]
    assert ours.longshort.tolist() == [K]
    assert len(ours.peaks) == len(base)
    # NeuroKit2 moves both peaks to their neighbours' midpoints (not an RR interpolation),
    # which leaves about 15 % around the pair instead of 33 %.
    before, after = _local_deviation(peaks), _local_deviation(ours.peaks)
    assert before > 0.3
    assert after < 0.5 * before
    assert after < 0.17


def test_non_iterative_and_max_iterations_one_agree():
    peaks = _resting_peaks()
    once = correct_rr_artefacts(peaks, 100.0, iterative=False)
    capped = correct_rr_artefacts(peaks, 100.0, settings=ArtefactSettings(max_iterations=1))
    np.testing.assert_array_equal(once.peaks, _nk(peaks, 100.0, iterative=False)[1])
    np.testing.assert_array_equal(once.peaks, capped.peaks)
    assert once.n_iterations == capped.n_iterations == 1


def test_custom_settings_are_honoured():
    peaks, rate = _mitdb_peaks()
    s = ArtefactSettings(alpha=3.0, window_width=51, medfilt_order=7, c1=0.2, c2=0.1)
    ours = correct_rr_artefacts(peaks, rate, settings=s)
    _, ref = nk.signal_fixpeaks(
        peaks,
        sampling_rate=rate,
        method="Kubios",
        alpha=3.0,
        window_width=51,
        medfilt_order=7,
        c1=0.2,
        c2=0.1,
    )
    np.testing.assert_array_equal(ours.peaks, np.asarray(ref))
    assert ours.n_artefacts > correct_rr_artefacts(peaks, rate).n_artefacts


@pytest.mark.parametrize("n", [0, 1, 2, 3])
def test_fewer_than_four_peaks_are_returned_unchanged(n: int):
    peaks = np.arange(n) * 800 + 100
    ours = correct_rr_artefacts(peaks, 1000.0)
    np.testing.assert_array_equal(ours.peaks, peaks)
    assert ours.n_artefacts == 0
    assert ours.n_iterations == 0


def test_float_input_with_whole_values_is_accepted():
    peaks = _regular_peaks()
    ours = correct_rr_artefacts(peaks.astype(float), RATE)
    np.testing.assert_array_equal(ours.peaks, correct_rr_artefacts(peaks, RATE).peaks)


@pytest.mark.parametrize(
    ("peaks", "rate", "match"),
    [
        ([0, 800, 800, 2400, 3200], 1000.0, "strictly increasing"),
        ([0, 1600, 800, 2400, 3200], 1000.0, "strictly increasing"),
        ([0, 800, np.nan, 2400, 3200], 1000.0, "finite"),
        ([0, 800, np.inf, 2400, 3200], 1000.0, "finite"),
        ([0, 800.5, 1600, 2400, 3200], 1000.0, "whole"),
        ([[0, 800], [1600, 2400]], 1000.0, "one-dimensional"),
        ([0, 800, 1600, 2400], 0.0, "rate"),
        ([0, 800, 1600, 2400], -250.0, "rate"),
        ([0, 800, 1600, 2400], float("nan"), "rate"),
    ],
)
def test_bad_input_raises(peaks: list, rate: float, match: str):
    with pytest.raises(ValueError, match=match):
        correct_rr_artefacts(np.asarray(peaks), rate)


@pytest.mark.parametrize(
    "kwargs",
    [{"alpha": 0.0}, {"window_width": 0}, {"medfilt_order": 0}, {"max_iterations": 0}],
)
def test_bad_settings_raise(kwargs: dict):
    with pytest.raises(ValueError):
        ArtefactSettings(**kwargs)


def test_results_are_frozen():
    ours = correct_rr_artefacts(_regular_peaks(), RATE)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ours.n_iterations = 3  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        ArtefactSettings().alpha = 1.0  # type: ignore[misc]


def test_module_imports_only_numpy():
    tree = ast.parse(MODULE.read_text())
    names = {
        a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names
    }
    names |= {
        (n.module or "").split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
    }
    assert names <= {"__future__", "dataclasses", "numpy"}
