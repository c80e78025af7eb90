"""The physio feature extractor (features.py) and `mimics features` (offline.py) on real data."""

from __future__ import annotations

import ast
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from common.features import PHYSIO_NAMES, to_feature_vector
from common.messages import FeatureVector, decode, encode
from services.acquisition.devices.csvfile import read_csv_columns
from services.acquisition.ecg import detect_r_peaks
from services.acquisition.features import PhysioFeatureExtractor, physio_offline, physio_windows
from services.acquisition.hrv import hrv_features
from services.acquisition.offline import main, parse_columns
from services.acquisition.resp import resp_features
from tests.support import DATA

ACQ = Path(__file__).resolve().parents[2] / "services" / "acquisition"
RESTING = DATA / "nk_bio_resting_5min_100hz.csv"
EVENT = DATA / "nk_bio_eventrelated_100hz.csv"


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.fail(f"test data missing: {path} (expected in tests/data/)")
    return path


def _event_with_temp() -> np.ndarray:
    """ECG, EDA, RSP of bio_eventrelated plus a synthetic skin temperature column."""
    _, d = read_csv_columns(_need(EVENT), ["ECG", "EDA", "RSP"])
    t = np.arange(len(d)) / 100.0
    temp = 33.0 - 0.002 * t + 0.01 * np.sin(2 * np.pi * 0.05 * t)
    return np.column_stack([d, temp])


CH4 = {"ECG": 0, "EDA": 1, "RSP": 2, "TEMP": 3}


def _same(a, b) -> None:
    assert a.names == b.names
    assert (a.t_start_s, a.t_end_s) == (b.t_start_s, b.t_end_s)
    assert a.valid == b.valid
    assert a.flags == b.flags
    np.testing.assert_allclose(a.values, b.values, rtol=1e-12, atol=0, equal_nan=True)
    assert (a.n_beats, a.n_scr, a.n_breaths) == (b.n_beats, b.n_scr, b.n_breaths)


def test_modules_import_no_zenoh_or_asyncio():
    """features.py and offline.py import neither zenoh nor asyncio (cores are pure)."""
    for name in ("features.py", "offline.py"):
        tree = ast.parse((ACQ / name).read_text())
        mods = {
            a.name.split(".")[0]
            for n in ast.walk(tree)
            if isinstance(n, ast.Import)
            for a in n.names
        }
        mods |= {
            (n.module or "").split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
        }
        assert not mods & {"zenoh", "asyncio"}, (name, mods)


def test_streaming_windows_equal_offline_windows():
    """Random chunks cut at the window ends give exactly the offline sliding windows."""
    data = _event_with_temp()
    offline = physio_windows(data, 100.0, CH4, window_s=60.0, step_s=30.0)
    assert len(offline) == 4
    rng = np.random.default_rng(7)
    ext = PhysioFeatureExtractor(rate=100.0, channels=CH4)
    ends = [round(w.t_end_s * 100) for w in offline]
    live = []
    i = 0
    for k, w in enumerate(offline):
        while i < ends[k]:
            j = min(ends[k], i + int(rng.integers(1, 400)))
            ext(data[i:j], i)
            i = j
        if ends[k] == len(data):
            ext.finish()
        live.append(ext.window(w.t_start_s, w.t_end_s))
    for a, b in zip(live, offline, strict=True):
        _same(a, b)
    assert sum(v for w in offline for v in w.valid) > 60  # most variables are valid here


def test_whole_file_window_independent_of_chunking():
    """The whole-file window after finish() is the same however the stream was chunked."""
    data = _event_with_temp()
    (ref,) = physio_windows(data, 100.0, CH4)
    ext = PhysioFeatureExtractor(rate=100.0, channels=CH4, horizon_s=200.0)
    for i in range(0, len(data), 37):
        ext(data[i : i + 37])
    ext.finish()
    _same(ext.window(0.0, len(data) / 100.0), ref)


def test_whole_file_matches_hrv_and_resp_cores_on_bio_resting():
    """Whole-file mean HR, SDNN, RMSSD and breathing rate equal hrv.py / resp.py on that data."""
    _, d = read_csv_columns(_need(RESTING), ["ECG", "RSP"])
    res = physio_offline(d, 100.0, {"ECG": 0, "RSP": 1})
    (w,) = res.windows
    peaks = detect_r_peaks(d[:, 0], 100.0)
    np.testing.assert_array_equal(res.peaks, peaks)
    hrv = hrv_features(peaks / 100.0)
    resp, _ = resp_features(d[:, 1], 100.0)
    assert w["mean_hr_bpm"] == pytest.approx(hrv["hr_mean_bpm"], rel=1e-12)
    assert w["sdnn_ms"] == pytest.approx(hrv["sdnn_ms"], rel=1e-12)
    assert w["rmssd_ms"] == pytest.approx(hrv["rmssd_ms"], rel=1e-12)
    assert w["resp_rate_mean_bpm"] == pytest.approx(resp.rate_mean, rel=1e-12)
    assert all(w.is_valid(n) for n in (*PHYSIO_NAMES[:10], "resp_rate_mean_bpm"))
    assert w.n_beats == len(peaks)


def test_sliding_window_count_and_bounds():
    """60 s windows every 30 s over the 300 s resting record: 9 windows, LF flagged too short."""
    _, d = read_csv_columns(_need(RESTING), ["ECG", "RSP"])
    ws = physio_windows(d, 100.0, {"ECG": 0, "RSP": 1}, window_s=60.0, step_s=30.0)
    assert len(ws) == 9
    assert [(w.t_start_s, w.t_end_s) for w in ws[:2]] == [(0.0, 60.0), (30.0, 90.0)]
    assert ws[-1].t_end_s == 300.0
    assert all("window_too_short" in w.flags_of("lf_ms2") for w in ws)
    assert all(w.is_valid("hf_ms2") and w.is_valid("sdnn_ms") for w in ws)


def test_missing_modality_is_no_channel_and_nan():
    """Modalities without a channel give NaN, valid False and the flag no_channel."""
    _, d = read_csv_columns(_need(RESTING), ["ECG", "RSP"])
    (w,) = physio_windows(d, 100.0, {"ECG": 0})
    for n in PHYSIO_NAMES[10:]:
        assert math.isnan(w[n]) and not w.is_valid(n) and w.flags_of(n) == ("no_channel",), n
    assert w.is_valid("mean_hr_bpm")


def test_feature_vector_round_trip_and_invalid_nan():
    """to_feature_vector survives encode/decode; invalid values are NaN with valid False."""
    _, d = read_csv_columns(_need(RESTING), ["ECG", "RSP"])
    ws = physio_windows(d, 100.0, {"ECG": 0, "RSP": 1}, window_s=60.0, step_s=30.0)
    t_start, t_end = ws[1].bounds_ns(1_700_000_000_000_000_000)
    fv = to_feature_vector(ws[1], family="physio", window="sliding", t_start_ns=t_start,
                           t_end_ns=t_end)
    back = decode(encode(fv), FeatureVector)
    assert back.family == "physio" and back.window == "sliding" and back.period == -1
    assert back.t_end_ns - back.t_start_ns == 60_000_000_000
    assert back.names == list(PHYSIO_NAMES) and back.valid == list(ws[1].valid)
    i = PHYSIO_NAMES.index("lf_ms2")
    assert math.isnan(back.values[i]) and not back.valid[i] and "window_too_short" in back.flags[i]
    j = PHYSIO_NAMES.index("temp_mean_c")
    assert back.flags[j] == "no_channel" and math.isnan(back.values[j])
    np.testing.assert_array_equal(back.values, fv.values)
    with pytest.raises(ValueError, match="flagged valid"):
        FeatureVector(family="physio", window="rest", t_start_ns=0, t_end_ns=1,
                      names=["x"], values=[math.nan], valid=[True])  # fmt: skip
    rest = to_feature_vector(ws[0], family="physio", window="rest", t_start_ns=0,
                             t_end_ns=1, period=3)
    assert decode(encode(rest)).period == 3


def test_gap_backwards_and_bounded_memory():
    """A seq gap flags the windows over it `nan`; old samples are dropped; history is bounded."""
    rate = 100.0
    beat = np.exp(-0.5 * ((np.arange(80) / rate - 0.4) / 0.012) ** 2)  # one beat every 0.8 s
    x = np.tile(beat, 1500)[:, None]  # 20 min
    ext = PhysioFeatureExtractor(rate=rate, channels={"ECG": 0}, horizon_s=60.0)
    for i in range(0, len(x), 500):
        ext(x[i : i + 500], i)
    assert len(ext.peaks_) <= 60 / 0.8 + 2
    w = ext.window(ext.now_s - 60, ext.now_s)
    assert w["mean_hr_bpm"] == pytest.approx(75.0, abs=0.5)
    n = ext.n_samples_
    ext(x[:200], n - 100)  # half already seen
    assert ext.n_dropped_ == 100 and ext.n_samples_ == n + 100
    ext(x[:1000], ext.n_samples_ + 300)  # 3 s gap
    assert ext.n_gap_ == 300
    w = ext.window(ext.now_s - 30, ext.now_s)
    assert not w.is_valid("mean_hr_bpm") and "nan" in w.flags_of("mean_hr_bpm")
    with pytest.raises(ValueError, match="columns"):
        ext(np.zeros((10, 0)))


def test_offline_main_table_and_peaks_csv(tmp_path):
    """offline.main prints an aligned table and writes one peaks row per detected R peak."""
    peaks_csv = tmp_path / "peaks.csv"
    out = io.StringIO()
    rc = main(RESTING if RESTING.exists() else _need(RESTING), rate=100,
              columns=parse_columns("ECG=ECG,RSP=RSP"), window_s=60, step_s=30,
              peaks_out=peaks_csv, out=out)  # fmt: skip
    assert rc == 0
    lines = out.getvalue().splitlines()
    assert lines[0].split()[:3] == ["t_start_s", "t_end_s", "mean_hr_bpm"]
    assert len(lines[0]) == len(lines[1]) == len(lines[9])  # aligned
    assert len([ln for ln in lines if ln.strip()[:1].isdigit()]) == 9
    _, d = read_csv_columns(RESTING, ["ECG"])
    n_peaks = len(detect_r_peaks(d[:, 0], 100.0))
    rows = peaks_csv.read_text().splitlines()
    assert rows[0] == "time_s,sample" and len(rows) - 1 == n_peaks
    t, s = rows[1].split(",")
    assert float(t) == pytest.approx(int(s) / 100.0)
    assert f"{n_peaks} R peaks" in lines[-1]


def test_offline_main_json_and_wfdb():
    """--json gives one JSON object per window (null if invalid); a .hea record takes its rate."""
    out = io.StringIO()
    main(_need(EVENT), rate=100, columns="ECG=ECG,EDA=EDA", as_json=True, out=out)
    (obj,) = [json.loads(ln) for ln in out.getvalue().splitlines()]
    assert obj["names"] == list(PHYSIO_NAMES) and obj["values"][-1] is None
    assert obj["flags"][-1] == ["no_channel"] and obj["valid"][PHYSIO_NAMES.index("scl_mean_us")]
    hea = _need(DATA / "mitdb_100" / "100.hea")
    out = io.StringIO()
    main(hea, columns="ECG=MLII", window_s=600, out=out)
    assert len([ln for ln in out.getvalue().splitlines() if ln.strip()[:1].isdigit()]) == 3


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"path": "/nonexistent/x.csv"}, "file not found"),
        ({"path": "/nonexistent/x.hea"}, "file not found"),
        ({"columns": "ECG=NOPE"}, "no column 'NOPE'"),
        ({"columns": "FOO=ECG"}, "unknown role 'FOO'"),
        ({"columns": "ECG"}, "expected ROLE=column"),
        ({"rate": 0}, "rate must be a positive number"),
        ({"rate": -5}, "rate must be a positive number"),
        ({"rate": None}, "needs --rate"),
        ({"window_s": 0}, "--window must be a positive number"),
        ({"window_s": 60, "step_s": -1}, "--step must be a positive number"),
        ({"step_s": 10}, "--step needs --window"),
        ({"window_s": 1000}, "less than --window"),
    ],
)
def test_bad_arguments_raise_value_error(kwargs, message):
    """Bad arguments raise ValueError with a clear one-line message."""
    args = {"path": _need(RESTING), "rate": 100, "columns": "ECG=ECG"} | kwargs
    path = args.pop("path")
    with pytest.raises(ValueError, match=message) as err:
        main(path, out=io.StringIO(), **args)
    assert "\n" not in str(err.value)


def test_wfdb_unknown_signal_and_rate_mismatch():
    """A WFDB record rejects an unknown signal name and a --rate that contradicts its header."""
    hea = _need(DATA / "mitdb_100" / "100.hea")
    with pytest.raises(ValueError, match="no signal 'ECG'"):
        main(hea, columns="ECG=ECG", out=io.StringIO())
    with pytest.raises(ValueError, match="disagrees"):
        main(hea, rate=250, columns="ECG=MLII", out=io.StringIO())
