"""The simulated amplifier: target-clock timing, physiology tendencies, determinism, artefacts."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest
from scipy.signal import butter, filtfilt, find_peaks, welch

from common.devices.base import to_sample_chunk, to_stream_info
from common.messages import SampleChunk, StreamInfo, SubjectLatent, decode, encode
from services.acquisition.devices.simulated import (
    Artefacts,
    LeadOff,
    Saturation,
    SimulatedAmplifier,
    scripted_latent,
)

S = 1_000_000_000  # ns per s
T0 = 1_700_000_000 * S  # an arbitrary wall-clock start
REST = scripted_latent(0.0)  # arousal 0.2: a subject at rest


def latent(**changes: float) -> SubjectLatent:
    return msgspec.structs.replace(REST, **changes)


def record(amp: SimulatedAmplifier, seconds: float, lat: SubjectLatent | None = None) -> np.ndarray:
    """Start ``amp`` at T0 with ``lat`` and return ``seconds`` of samples, (n, channels)."""
    amp.set_latent(lat)
    amp.start(T0)
    data = np.concatenate([c.data for c in amp.read(T0 + int(seconds * S))])
    amp.stop()
    return data


def column(amp: SimulatedAmplifier, data: np.ndarray, name: str) -> np.ndarray:
    return data[:, amp.info.channels.index(name)].astype(np.float64)


# ---------------------------------------------------------------------------
# Timing against the target clock
# ---------------------------------------------------------------------------


def _irregular_reads(amp: SimulatedAmplifier, seconds: float, seed: int) -> list:
    rng = np.random.default_rng(seed)
    now, end, chunks = T0, T0 + int(seconds * S), []
    amp.start(T0)
    while now < end:
        step = rng.choice([0, 1, 3_000_000, 7_777_777, 20_000_000, 123_456_789, 900_000_000])
        now = min(now + int(step) + int(rng.integers(0, 5_000_000)), end)
        chunks += amp.read(now)
        if rng.random() < 0.05:
            assert amp.read(now - 50_000_000) == []  # a clock going back yields nothing new
    return chunks


def test_irregular_reads_give_contiguous_chunks_on_the_target_clock() -> None:
    """Reads at irregular times give contiguous first_sample, exact t0 and full 20 ms chunks."""
    amp = SimulatedAmplifier(rate=256.0, seed=1)
    chunks = _irregular_reads(amp, 30.0, seed=2)
    assert amp.chunk_n == 5  # round(0.02 s * 256 Hz)
    starts = [c.first_sample for c in chunks]
    assert starts == list(range(0, 5 * len(chunks), 5))
    assert all(c.data.shape == (5, 4) and c.data.dtype == np.float32 for c in chunks)
    assert all(c.t0_ns == T0 + round(c.first_sample * S / 256.0) for c in chunks)


def test_no_drift_after_ten_simulated_minutes() -> None:
    """After 10 min of irregular reads at an odd rate, exactly the due samples are out."""
    rate = 250.3
    amp = SimulatedAmplifier(rate=rate, channels=("ECG",), seed=3, chunk_s=0.5)
    chunks = _irregular_reads(amp, 600.0, seed=4)
    now = T0 + 600 * S + 1
    chunks += amp.read(now)
    n = amp.chunk_n
    assert n == 125
    assert [c.first_sample for c in chunks] == list(range(0, n * len(chunks), n))
    due = int(np.floor(600 * rate)) + 1  # samples 0 .. floor(600 rate) are due at T0 + 600 s
    assert amp.samples_read == due - due % n
    last = chunks[-1]
    assert (
        last.t0_ns + round((n - 1) * S / rate)
        <= now
        < T0 + round((last.first_sample + 2 * n - 1) * S / rate)
    )
    t_end = last.t0_ns + round((n - 1) * S / rate)
    assert abs(t_end - (T0 + (last.first_sample + n - 1) / rate * S)) <= 1  # ns


def test_catch_up_after_a_long_pause_in_several_chunks() -> None:
    """A 5 s pause is caught up with 250 chunks of 20 ms, nothing skipped."""
    amp = SimulatedAmplifier(rate=1000.0, channels=("ECG", "EDA"), seed=5).start(T0)
    first = amp.read(T0 + 100_000_000)
    later = amp.read(T0 + 5_100_000_000)
    assert len(first) == 5 and len(later) == 250
    assert [c.first_sample for c in first + later] == list(range(0, 5100, 20))


def test_max_chunks_bounds_one_read_and_skips_nothing() -> None:
    """read(max_chunks=100) after a 5 s pause gives 100 chunks; later reads give the rest."""
    amp = SimulatedAmplifier(rate=1000.0, channels=("TEMP",), seed=26).start(T0)
    now = T0 + 5 * S
    parts = [amp.read(now, max_chunks=100) for _ in range(4)]
    assert [len(p) for p in parts] == [100, 100, 50, 0]
    starts = [c.first_sample for p in parts for c in p]
    assert starts == list(range(0, 5000, 20))
    with pytest.raises(ValueError, match="max_chunks"):
        amp.read(now, max_chunks=0)


def test_chunk_converts_to_messages_that_survive_the_wire() -> None:
    """DeviceChunk and DeviceInfo become SampleChunk and StreamInfo that round-trip."""
    amp = SimulatedAmplifier(rate=512.0, channels=("EDA", "ECG"), seed=6).start(T0)
    chunk = amp.read(T0 + S)[3]
    msg = decode(encode(to_sample_chunk(chunk, amp.info)), SampleChunk)
    assert (msg.first_sample, msg.t0_ns, msg.rate) == (chunk.first_sample, chunk.t0_ns, 512.0)
    np.testing.assert_array_equal(msg.data.to_numpy(), chunk.data)
    info = decode(encode(to_stream_info(amp.info)), StreamInfo)
    assert (info.channels, info.units, info.source) == (["EDA", "ECG"], ["uS", "mV"], "sim")


# ---------------------------------------------------------------------------
# Physiology, measured on the produced signals
# ---------------------------------------------------------------------------


def _count_qrs(ecg: np.ndarray, rate: float) -> int:
    """Independent beat count: band-pass 5-20 Hz, square, peaks above 30 % of the 99th pct."""
    b, a = butter(2, [5.0, 20.0], btype="band", fs=rate)
    energy = filtfilt(b, a, ecg) ** 2
    peaks, _ = find_peaks(
        energy, height=0.3 * np.percentile(energy, 99.5), distance=int(0.25 * rate)
    )
    return len(peaks)


def test_higher_heart_rate_gives_more_beats() -> None:
    """HR 60 vs 95 bpm: R peaks per minute follow, and a band-pass detector agrees."""
    rate, minutes = 256.0, 2.0
    counts = {}
    for hr in (60.0, 95.0):
        amp = SimulatedAmplifier(rate=rate, seed=7, chunk_s=0.5)
        data = record(amp, minutes * 60, latent(heart_rate_bpm=hr))
        true = len(amp.true_r_peaks)
        assert abs(true / minutes - hr) <= 0.04 * hr
        found = _count_qrs(column(amp, data, "ECG"), rate)
        assert abs(found - true) <= 2
        counts[hr] = found
    assert counts[95.0] > 1.4 * counts[60.0]


def test_r_peaks_are_where_the_ecg_peaks() -> None:
    """Every true R-peak index is within 8 ms of a local ECG maximum above 0.7 mV."""
    rate = 500.0
    amp = SimulatedAmplifier(rate=rate, seed=8, chunk_s=0.5)
    ecg = column(amp, record(amp, 30.0), "ECG")
    peaks, _ = find_peaks(ecg, height=0.7, distance=int(0.25 * rate))
    r = amp.true_r_peaks
    assert len(r) > 25 and abs(len(peaks) - len(r)) <= 1
    assert np.max(np.min(np.abs(r[:, None] - peaks[None, :]), axis=1)) <= 0.008 * rate


def _count_scrs(eda: np.ndarray, rate: float) -> int:
    """Independent SCR count: peaks of the 1 Hz low-passed slope above 0.03 uS/s."""
    b, a = butter(2, 1.0, fs=rate)
    slope = np.gradient(filtfilt(b, a, eda)) * rate
    peaks, _ = find_peaks(slope, height=0.03, distance=int(1.0 * rate))
    return len(peaks)


def test_higher_scr_rate_gives_more_scrs() -> None:
    """SCR rate 2 vs 12 per min: many more SCRs are generated and found in the EDA."""
    rate, minutes = 64.0, 5.0
    found, true = {}, {}
    for r in (2.0, 12.0):
        amp = SimulatedAmplifier(rate=rate, channels=("EDA",), seed=9, chunk_s=1.0)
        eda = column(amp, record(amp, minutes * 60, latent(scr_rate_per_min=r)), "EDA")
        true[r] = len(amp.true_scr_onsets)
        found[r] = _count_scrs(eda, rate)
        assert abs(true[r] / minutes - r) <= 0.5 * r + 1  # Poisson spread over 5 min
    assert true[12.0] > 3 * true[2.0]
    assert found[12.0] > 3 * found[2.0]
    assert found[2.0] == pytest.approx(true[2.0], abs=2)  # isolated SCRs are each found


def test_scr_shape_rises_in_one_to_two_seconds_and_recovers_in_seconds() -> None:
    """A lone SCR peaks 1-2 s after onset and has lost half its amplitude 3-10 s later."""
    rate = 100.0
    amp = SimulatedAmplifier(rate=rate, channels=("EDA",), seed=10, chunk_s=1.0)
    eda = column(amp, record(amp, 600.0, latent(scr_rate_per_min=1.0, scr_amplitude_us=0.5)), "EDA")
    onsets = amp.true_scr_onsets
    gaps = np.diff(np.r_[onsets, len(eda)])
    lone = [
        o
        for o, g, p in zip(onsets, gaps, np.r_[10**9, np.diff(onsets)], strict=True)
        if g > 30 * rate and p > 30 * rate
    ]
    assert lone
    for o in lone:
        seg = eda[o : o + int(30 * rate)] - eda[o]
        peak = int(np.argmax(seg))
        assert 1.0 <= peak / rate <= 2.0
        half = peak + int(np.argmax(seg[peak:] < seg[peak] / 2))
        assert 3.0 <= (half - peak) / rate <= 10.0


def _dominant_hz(x: np.ndarray, rate: float) -> float:
    spec = np.abs(np.fft.rfft((x - x.mean()) * np.hanning(len(x))))
    return float(np.fft.rfftfreq(len(x), 1.0 / rate)[np.argmax(spec)])


def test_higher_resp_rate_gives_higher_breathing_frequency() -> None:
    """Breathing 12 vs 20 per min: the RSP spectrum peaks at 0.2 vs 0.33 Hz."""
    rate = 32.0
    peaks = {}
    for bpm in (12.0, 20.0):
        amp = SimulatedAmplifier(rate=rate, channels=("RSP",), seed=11, chunk_s=1.0)
        rsp = column(amp, record(amp, 180.0, latent(resp_rate_bpm=bpm)), "RSP")
        peaks[bpm] = _dominant_hz(rsp, rate)
        assert peaks[bpm] == pytest.approx(bpm / 60.0, abs=0.02)
    assert peaks[20.0] > peaks[12.0]


def test_deeper_breathing_gives_larger_rsp_amplitude() -> None:
    """resp_depth 1.5 vs 1.0: the RSP standard deviation grows about 1.5-fold."""
    sd = {}
    for depth in (1.0, 1.5):
        amp = SimulatedAmplifier(rate=32.0, channels=("RSP",), seed=12, chunk_s=1.0)
        sd[depth] = np.std(column(amp, record(amp, 120.0, latent(resp_depth=depth)), "RSP"))
    assert sd[1.5] / sd[1.0] == pytest.approx(1.5, rel=0.15)


def test_lower_skin_temperature_makes_temp_trend_down_slowly() -> None:
    """After skin_temp_c drops 33 -> 31 °C, TEMP falls over minutes, not at once."""
    rate = 8.0
    amp = SimulatedAmplifier(rate=rate, channels=("TEMP",), seed=13, chunk_s=1.0)
    amp.set_latent(latent(skin_temp_c=33.0))
    amp.start(T0)
    before = np.concatenate([c.data for c in amp.read(T0 + 10 * S)])[:, 0]
    amp.set_latent(latent(skin_temp_c=31.0))
    after = np.concatenate([c.data for c in amp.read(T0 + 310 * S)])[:, 0].astype(np.float64)
    t = np.arange(len(after)) / rate
    assert np.polyfit(t, after, 1)[0] < -0.003  # °C/s
    assert after[: int(10 * rate)].mean() > 32.7  # a time constant of minutes, not seconds
    assert after[-int(10 * rate) :].mean() < 31.4
    assert abs(before.mean() - 33.0) < 0.02


def _lf_hf(r_peaks: np.ndarray, rate: float) -> float:
    """LF/HF of the RR series: cubic... linear interpolation at 4 Hz, Welch 256 s segments."""
    t = r_peaks[1:] / rate
    rr = np.diff(r_peaks) / rate
    grid = np.arange(t[0], t[-1], 0.25)
    f, p = welch(np.interp(grid, t, rr) - rr.mean(), fs=4.0, nperseg=256)
    lf = p[(f >= 0.04) & (f < 0.15)].sum()
    hf = p[(f >= 0.15) & (f < 0.4)].sum()
    return float(lf / hf)


def test_lf_hf_of_the_rr_series_rises_with_lf_hf_ratio() -> None:
    """lf_hf_ratio 0.5 -> 1.5 -> 4: Welch LF/HF of the generated RR series rises with it."""
    rate = 128.0
    measured = []
    for ratio in (0.5, 1.5, 4.0):
        amp = SimulatedAmplifier(rate=rate, channels=("ECG",), seed=14, chunk_s=1.0)
        record(amp, 300.0, latent(lf_hf_ratio=ratio, heart_rate_bpm=70.0, hrv_scale=1.0))
        measured.append(_lf_hf(amp.true_r_peaks, rate))
    assert measured[0] < measured[1] < measured[2]
    assert measured[0] < 1.0 < measured[2]


def test_hrv_scale_scales_rr_variability() -> None:
    """hrv_scale 1.0 vs 0.4: SDNN of the generated beats shrinks about in proportion."""
    sdnn = {}
    for scale in (1.0, 0.4):
        amp = SimulatedAmplifier(rate=128.0, channels=("ECG",), seed=15, chunk_s=1.0)
        record(amp, 240.0, latent(hrv_scale=scale, heart_rate_bpm=70.0))
        sdnn[scale] = np.std(np.diff(amp.true_r_peaks) / 128.0)
    assert 0.03 < sdnn[1.0] < 0.07
    assert sdnn[0.4] / sdnn[1.0] == pytest.approx(0.4, abs=0.12)


def test_scripted_latent_without_subject_raises_heart_rate() -> None:
    """Without set_latent the scripted arousal ramp raises HR over its first 5 minutes."""
    amp = SimulatedAmplifier(rate=128.0, channels=("ECG",), seed=16, chunk_s=1.0)
    record(amp, 300.0, None)
    r = amp.true_r_peaks / 128.0
    assert np.sum(r > 240) > 1.15 * np.sum(r < 60)


# ---------------------------------------------------------------------------
# Determinism and artefacts
# ---------------------------------------------------------------------------


def test_same_seed_and_latents_give_identical_samples_whatever_the_reads() -> None:
    """Same seed and latent sequence: identical samples, even read at other times; seed matters."""

    def run(seed: int, steps: list[float]) -> np.ndarray:
        amp = SimulatedAmplifier(rate=256.0, seed=seed, artefacts=Artefacts(motion_rate_per_min=6))
        amp.start(T0)
        out = []
        for i, step_s in enumerate(steps):
            amp.set_latent(latent(heart_rate_bpm=60.0 + 10 * (i % 3)) if i % 4 else None)
            out += amp.read(T0 + int(step_s * S))
        return np.concatenate([c.data for c in out])

    a = run(17, [5.0, 10.0, 15.0, 20.0])
    np.testing.assert_array_equal(a, run(17, [5.0, 10.0, 15.0, 20.0]))
    assert not np.array_equal(a, run(18, [5.0, 10.0, 15.0, 20.0]))


def test_samples_do_not_depend_on_when_they_are_read() -> None:
    """With one latent, reading in one go or at many irregular times gives the same samples."""
    amp = SimulatedAmplifier(rate=256.0, seed=22, artefacts=Artefacts(motion_rate_per_min=6))
    whole = record(amp, 30.0, latent(heart_rate_bpm=80.0))
    pieces = np.concatenate([c.data for c in _irregular_reads(amp, 30.0, seed=23)])
    np.testing.assert_array_equal(whole, pieces)


def test_restart_replays_the_same_stream() -> None:
    """stop() then start() begins again at sample 0 with the same samples."""
    amp = SimulatedAmplifier(rate=256.0, seed=19)
    first = record(amp, 3.0)
    np.testing.assert_array_equal(first, record(amp, 3.0))


def test_no_artefacts_by_default() -> None:
    """Default: no flat run and no sample sitting at a clipping rail."""
    amp = SimulatedAmplifier(rate=256.0, seed=20, chunk_s=0.5)
    data = record(amp, 60.0)
    for c in range(data.shape[1]):
        x = data[:, c]
        assert np.sum(x == x.max()) <= 2 and np.sum(x == x.min()) <= 2
        # no flat run: 4 equal samples in a row (float32 noise may repeat once, by chance)
        assert not np.any((x[3:] == x[2:-1]) & (x[2:-1] == x[1:-2]) & (x[1:-2] == x[:-3]))


def test_artefacts_appear_when_enabled() -> None:
    """Lead-off gives an exact flat line, saturation clips at the rail, motion makes spikes."""
    rate = 256.0
    art = Artefacts(
        motion_rate_per_min=10.0,
        lead_off=(LeadOff("EDA", 10.0, 15.0),),
        saturation=(Saturation("ECG", -0.3, 0.6),),
    )
    clean = SimulatedAmplifier(rate=rate, seed=21, chunk_s=0.5)
    dirty = SimulatedAmplifier(rate=rate, seed=21, chunk_s=0.5, artefacts=art)
    c, d = record(clean, 60.0), record(dirty, 60.0)
    eda = column(dirty, d, "EDA")
    t = np.arange(len(eda)) / rate
    flat = (t >= 10.0) & (t < 15.0)
    assert np.all(eda[flat] == 0.0) and np.all(eda[~flat] > 1.0)
    ecg = column(dirty, d, "ECG")
    assert ecg.max() == pytest.approx(0.6) and ecg.min() >= -0.3 - 1e-6
    assert np.sum(ecg >= 0.6 - 1e-6) > 50  # R peaks (and spikes) flattened at the rail
    rsp_jump = np.abs(np.diff(column(dirty, d, "RSP") - column(clean, c, "RSP")))
    assert rsp_jump.max() > 0.3  # motion spikes; the clean and dirty RSP otherwise agree
    np.testing.assert_array_equal(column(dirty, d, "TEMP"), column(clean, c, "TEMP"))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"channels": ("ECG", "PPG")}, "unknown channels"),
        ({"rate": 0.0}, "rate must be"),
        ({"rate": float("nan")}, "rate must be"),
        ({"rate": "256"}, "rate must be"),
        ({"chunk_s": 0.0}, "chunk_s must be"),
        ({"channels": ("ECG", "ECG")}, "duplicate"),
    ],
)
def test_bad_settings_raise_value_error(kwargs: dict, message: str) -> None:
    """Unknown channels, a bad rate or chunk duration raise ValueError saying which."""
    with pytest.raises(ValueError, match=message):
        SimulatedAmplifier(**kwargs)


def test_bad_artefacts_raise_value_error() -> None:
    """An artefact on an unknown channel or with inverted bounds is a ValueError."""
    with pytest.raises(ValueError, match="lead-off"):
        Artefacts(lead_off=(LeadOff("XYZ", 0.0, 1.0),))
    with pytest.raises(ValueError, match="saturation"):
        Artefacts(saturation=(Saturation("ECG", 1.0, -1.0),))
    with pytest.raises(ValueError, match="motion_rate"):
        Artefacts(motion_rate_per_min=-1.0)


def test_a_channel_left_out_changes_no_other() -> None:
    """ECG alone equals the ECG column of the four-channel stream with the same seed."""
    full = SimulatedAmplifier(rate=256.0, seed=24, chunk_s=0.5)
    alone = SimulatedAmplifier(rate=256.0, channels=("ECG",), seed=24, chunk_s=0.5)
    np.testing.assert_array_equal(record(full, 20.0)[:, 0], record(alone, 20.0)[:, 0])


def test_non_finite_latent_is_refused_and_the_last_one_kept() -> None:
    """set_latent with a NaN heart rate raises ValueError and the previous latent stays."""
    amp = SimulatedAmplifier(seed=25)
    good = latent(heart_rate_bpm=80.0)
    amp.set_latent(good)
    with pytest.raises(ValueError, match="heart_rate_bpm"):
        amp.set_latent(latent(heart_rate_bpm=float("nan")))
    assert amp.latent is good
