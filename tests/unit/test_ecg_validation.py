"""ECG cores on real recordings: WFDB decoding, R peaks vs cardiologists, HRV vs NeuroKit2."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from services.acquisition.devices.wfdb import read_annotations_csv, read_record
from services.acquisition.ecg import RPeakDetector, detect_r_peaks
from services.acquisition.hrv import hrv_features
from tests.support import DATA

MITDB = DATA / "mitdb_100"


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.fail(f"validation data missing: {path} (expected in tests/data/)")
    return path


def _csv_column(path: Path, name: str) -> np.ndarray:
    with _need(path).open(newline="") as fh:
        return np.array([float(row[name]) for row in csv.DictReader(fh)])


@pytest.fixture(scope="module")
def mitdb() -> tuple[np.ndarray, np.ndarray]:
    rec = read_record(_need(MITDB / "100.hea"))
    beats = read_annotations_csv(_need(MITDB / "100_annotations.csv")).beats()
    return rec.signal("MLII"), beats.sample


@pytest.fixture(scope="module")
def resting() -> np.ndarray:
    return _csv_column(DATA / "nk_bio_resting_5min_100hz.csv", "ECG")


def _match(ref: np.ndarray, found: np.ndarray, tol: int) -> np.ndarray:
    """For each reference index, whether some found index lies within ``tol`` samples."""
    j = np.searchsorted(found, ref)
    near = np.full(len(ref), np.inf)
    for k in (j - 1, j):
        ok = (k >= 0) & (k < len(found))
        d = np.abs(found[np.clip(k, 0, len(found) - 1)] - ref).astype(float)
        near = np.minimum(near, np.where(ok, d, np.inf))
    return near <= tol


def test_wfdb_decodes_mitdb_100():
    """Format 212 decodes to the header's first values (995 ADU = −0.145 mV) and checksums."""
    rec = read_record(_need(MITDB / "100.hea"))
    assert rec.rate == 360.0
    assert rec.signal_names == ("MLII", "V5")
    assert rec.adc.shape == (650000, 2)
    assert rec.adc[0, 0] == 995 and rec.physical[0, 0] == pytest.approx(-0.145)
    for i, spec in enumerate(rec.header.signals):
        assert rec.adc[0, i] == spec.initial_value
        total = int(rec.adc[:, i].astype(np.int64).sum()) & 0xFFFF
        assert (total - 65536 if total > 32767 else total) == spec.checksum


def test_annotations_have_2273_beats():
    """The annotation CSV yields 2273 beats (2239 N, 33 A, 1 V) once the '+' label is dropped."""
    beats = read_annotations_csv(_need(MITDB / "100_annotations.csv")).beats()
    symbols, counts = np.unique(beats.symbol, return_counts=True)
    assert dict(zip(symbols.tolist(), counts.tolist(), strict=True)) == {
        "N": 2239, "A": 33, "V": 1,
    }  # fmt: skip


def test_mitdb_100_sensitivity_and_ppv(mitdb):
    """Detected R peaks match the cardiologists' beats within ±150 ms: Se and PPV ≥ 99.5 %."""
    ecg, ref = mitdb
    found = detect_r_peaks(ecg, 360.0)
    tol = round(0.150 * 360)
    se = _match(ref, found, tol).mean()
    ppv = _match(found, ref, tol).mean()
    assert se >= 0.995, f"sensitivity {se:.4f}"
    assert ppv >= 0.995, f"positive predictivity {ppv:.4f}"


def test_mitdb_100_hrv_of_annotated_beats_matches_reference():
    """SDNN/RMSSD/pNN50 of every annotated RR (NeuroKit arithmetic) match 48.85/63.23/9.99."""
    beats = read_annotations_csv(_need(MITDB / "100_annotations.csv")).beats()
    res = hrv_features(beats.sample, rate=360.0, reject=False)
    assert res["sdnn_ms"] == pytest.approx(48.85, rel=0.005)
    assert res["rmssd_ms"] == pytest.approx(63.23, rel=0.005)
    assert res["pnn50_pct"] == pytest.approx(9.99, rel=0.005)


def test_resting_peak_count_matches_neurokit(resting):
    """bio_resting_5min: our detector finds 432 ± 2 R peaks, as NeuroKit2."""
    peaks = detect_r_peaks(resting, 100.0)
    assert abs(len(peaks) - 432) <= 2, len(peaks)


def test_resting_sdnn_and_hf_match_neurokit(resting):
    """bio_resting_5min, our peaks + NN rejection: SDNN within 3 %, HF within 15 % of NeuroKit2."""
    res = hrv_features(detect_r_peaks(resting, 100.0) / 100.0)
    assert res["sdnn_ms"] == pytest.approx(49.04, rel=0.03)
    assert res["hf_power_ms2"] == pytest.approx(801.6, rel=0.15)


@pytest.mark.xfail(
    strict=True,
    reason="known gap: RMSSD 40.08 ms (+3.2 %) and LF 975 ms² (+18 %) vs 38.84 / 825.4. "
    "Not the cleaning: with NeuroKit's own correction (test below) it stays 40.1 / 964. "
    "Our peaks differ from NeuroKit's: 15 are > 30 ms away in the noisy stretches "
    "(~210-235 s, ~295 s), and one extra beat 1.2 s before the end",
)
def test_resting_rmssd_and_lf_match_neurokit(resting):
    """bio_resting_5min, our peaks + NN rejection: RMSSD within 3 %, LF within 15 % of NeuroKit."""
    res = hrv_features(detect_r_peaks(resting, 100.0) / 100.0)
    assert res["rmssd_ms"] == pytest.approx(38.84, rel=0.03)
    assert res["lf_power_ms2"] == pytest.approx(825.4, rel=0.15)


def test_resting_hrv_of_neurokit_peaks_equals_neurokit(resting):
    """Given NeuroKit2's own (corrected) peaks, our HRV definitions give its figures: the
    RMSSD/LF gap above lies in where the peaks are, not in how HRV is computed."""
    import warnings

    import neurokit2 as nk

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        clean = nk.ecg_clean(resting, sampling_rate=100)
        _, info = nk.ecg_peaks(clean, sampling_rate=100, correct_artifacts=True)
    res = hrv_features(np.asarray(info["ECG_R_Peaks"]) / 100.0, reject=False)
    assert res["sdnn_ms"] == pytest.approx(49.04, rel=0.002)
    assert res["rmssd_ms"] == pytest.approx(38.84, rel=0.002)
    assert res["lf_power_ms2"] == pytest.approx(825.4, rel=0.01)  # ours: cubic spline
    assert res["hf_power_ms2"] == pytest.approx(801.6, rel=0.01)  # NK: quadratic, N/2 odd


def test_resting_with_kubios_correction_does_not_close_the_gap(resting):
    """Correcting our beats as NeuroKit2 does (same corrected peaks, see test_rr_artefacts)
    leaves RMSSD and LF where rejection put them: the gap lies in the peaks themselves."""
    from services.acquisition.features import physio_offline

    data = resting[:, None]
    rej = physio_offline(data, 100.0, {"ECG": 0}).windows[0]
    cor = physio_offline(data, 100.0, {"ECG": 0}, rr_artefacts="correct").windows[0]
    assert cor["rmssd_ms"] == pytest.approx(40.12, abs=0.05)
    assert cor["lf_ms2"] == pytest.approx(963.9, rel=0.005)
    assert cor["rmssd_ms"] == pytest.approx(rej["rmssd_ms"], rel=0.01)
    assert cor["sdnn_ms"] == pytest.approx(49.04, rel=0.03)  # within tolerance, as rejection


def test_ecg_1000hz_plausible_rhythm():
    """At 1000 Hz every detected RR interval is physiological (no doubles, no misses)."""
    ecg = _csv_column(DATA / "nk_ecg_1000hz.csv", "ECG")
    peaks = detect_r_peaks(ecg, 1000.0)
    rr = np.diff(peaks)
    assert len(peaks) >= 45
    assert rr.min() > 0.6 * np.median(rr) and rr.max() < 1.4 * np.median(rr)


def test_streaming_equals_offline_on_mitdb(mitdb):
    """Feeding 2 min of MIT-BIH in random chunk sizes gives exactly the offline peaks."""
    ecg = mitdb[0][: 120 * 360]
    offline = detect_r_peaks(ecg, 360.0)
    rng = np.random.default_rng(3)
    det = RPeakDetector(rate=360.0)
    got, i = [], 0
    while i < len(ecg):
        k = int(rng.integers(1, 700))
        got.append(det(ecg[i : i + k]))
        i += k
    got.append(det.flush())
    np.testing.assert_array_equal(np.concatenate(got), offline)
    np.testing.assert_array_equal(np.asarray(det.peaks_), offline)


@pytest.mark.parametrize("which", ["mitdb", "resting"])
def test_spectrum_at_20_hz_equals_100_hz(which, mitdb, resting):  # type: ignore[no-untyped-def]
    """The default 20 Hz resampling gives the band powers of 100 Hz (NeuroKit2's) to 0.1 %."""
    from services.acquisition.hrv import HrvSettings

    x, rate = (mitdb[0], 360.0) if which == "mitdb" else (resting, 100.0)
    peaks = detect_r_peaks(x, rate) / rate
    ref = hrv_features(peaks, settings=HrvSettings(fs_interp=100.0))
    ours = hrv_features(peaks)
    for name in ("lf_power_ms2", "hf_power_ms2", "lf_hf_ratio"):
        assert ours[name] == pytest.approx(ref[name], rel=1e-3)
