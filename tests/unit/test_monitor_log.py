"""StationLogger: every message type → rerun entities, read back from a real .rrd file."""

from __future__ import annotations

import math
import subprocess
import sys
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rerun as rr

from common import messages as m
from services.monitor.blueprint import station_blueprint
from services.monitor.rerun_log import StationLogger, read_rrd

T0 = 1_700_000_000_000_000_000
RATE = 250.0
CHANNELS = ["ecg", "eda", "resp", "temp"]
UNITS = ["mV", "uS", "a.u.", "degC"]


def info(version: int = 0) -> m.StreamInfo:
    return m.StreamInfo(
        device="physio", kind="physio", source="sim", rate=RATE,
        channels=CHANNELS, units=UNITS, version=version,
    )


def sine_chunk(k: int, n: int = 32, n_channels: int = 4) -> m.SampleChunk:
    """Chunk k of a stream: channel c holds sin(2π (c+1) t) + 10 c."""
    first = k * n
    t = (first + np.arange(n)) / RATE
    data = np.stack([np.sin(2 * np.pi * (c + 1) * t) + 10 * c for c in range(n_channels)], 1)
    return m.SampleChunk(
        device="physio", t0_ns=T0 + round(first * 1e9 / RATE), rate=RATE, first_sample=first,
        data=m.NDArray.from_numpy(data.astype("<f4")),
    )


def logged(tmp_path: Path, messages: list[tuple[str, Any]], *, layout: str = "channel",
           stream_info: m.StreamInfo | None = None) -> tuple[dict[str, list[dict[str, Any]]],
                                                          StationLogger]:
    """Log ``(relative key, message)`` pairs into a fresh .rrd; return its rows and the logger."""
    path = tmp_path / f"{uuid.uuid4().hex}.rrd"
    rec = rr.RecordingStream("mimics-test", recording_id=uuid.uuid4())
    rec.save(path)
    logger = StationLogger(rec, "s1", raw_layout=layout)  # type: ignore[arg-type]
    if stream_info is not None:
        logger.set_stream_info("physio", stream_info)
    for key, msg in messages:
        logger.log(key, msg)
    rec.flush()
    rec.disconnect()  # writes the footer
    return read_rrd(path), logger


def scalars(rows: list[dict[str, Any]], timeline: str = "time") -> tuple[list[int], list[float]]:
    """(times, values) of the single-valued scalar rows of one entity."""
    pts = [(r[timeline], r["Scalars:scalars"][0]) for r in rows
           if not r["static"] and r.get("Scalars:scalars")]
    return [t for t, _ in pts], [v for _, v in pts]


def test_sample_chunks_round_trip_per_channel(tmp_path: Path) -> None:
    """Chunks become raw/<device>/<channel> with every value at its sample time, named by info."""
    chunks = [sine_chunk(k) for k in range(3)]
    rows, logger = logged(tmp_path, [("raw/physio", c) for c in chunks], stream_info=info())
    for c, name in enumerate(CHANNELS):
        entity = rows[f"raw/physio/{name}"]
        times, values = scalars(entity, "sample_time")
        want_t = np.concatenate([ch.times_ns() for ch in chunks])
        want_v = np.concatenate([ch.data.to_numpy()[:, c] for ch in chunks]).astype(np.float64)
        np.testing.assert_array_equal(times, want_t)
        np.testing.assert_array_equal(values, want_v)
        assert scalars(entity, "time")[0] == times  # the shared timeline carries them too
        legend = [r for r in entity if r["static"]]
        assert legend[0]["SeriesLines:names"] == [f"{name} [{UNITS[c]}]"]
    assert "info/physio" in rows
    assert "| ecg | mV |" in rows["info/physio"][0]["TextDocument:text"][0]
    assert logger.counts["SampleChunk"] == 3
    assert logger.channels == {"physio": CHANNELS}


def test_sample_chunks_one_entity_per_device(tmp_path: Path) -> None:
    """Layout 'device': one entity raw/<device>, one row per sample holding every channel."""
    chunk = sine_chunk(0)
    rows, _ = logged(tmp_path, [("raw/physio", chunk)], layout="device", stream_info=info())
    entity = rows["raw/physio"]
    data = [r for r in entity if not r["static"]]
    assert [r["sample_time"] for r in data] == chunk.times_ns().tolist()
    np.testing.assert_array_equal(
        np.array([r["Scalars:scalars"] for r in data]), chunk.data.to_numpy().astype(np.float64)
    )
    names = next(r["SeriesLines:names"] for r in entity if r["static"])
    assert names == [f"{c} [{u}]" for c, u in zip(CHANNELS, UNITS, strict=True)]
    assert not any(k.startswith("raw/physio/") for k in rows)


def test_channels_fall_back_to_numbers_without_info(tmp_path: Path) -> None:
    """Without a StreamInfo (or one that does not fit), channels are named ch0..chN."""
    rows, _ = logged(tmp_path, [("raw/physio", sine_chunk(0, n_channels=3))])
    assert {k for k in rows if k.startswith("raw/")} == {"raw/physio/ch0", "raw/physio/ch1",
                                                        "raw/physio/ch2"}
    rows, _ = logged(tmp_path, [("raw/physio", sine_chunk(0, n_channels=2))], stream_info=info())
    assert {k for k in rows if k.startswith("raw/")} >= {"raw/physio/ch0", "raw/physio/ch1"}


def fv(period: int, t_end_ns: int, values: list[float], valid: list[bool]) -> m.FeatureVector:
    return m.FeatureVector(
        family="physio", window="period", t_start_ns=t_end_ns - 60 * 10**9, t_end_ns=t_end_ns,
        names=["hr", "rmssd"], values=values, valid=valid, period=period,
    )


def test_features_valid_only_with_holes(tmp_path: Path) -> None:
    """Valid features are scalars at the window end; invalid ones are never drawn as values."""
    t1, t2 = T0 + 60 * 10**9, T0 + 120 * 10**9
    msgs = [
        ("features/physio", fv(1, t1, [72.0, math.nan], [True, False])),
        ("features/physio", fv(2, t2, [0.0, 41.0], [False, True])),  # invalid, not NaN
    ]
    rows, _ = logged(tmp_path, msgs)
    hr = rows["features/physio/period/hr"]
    assert scalars(hr) == ([t1], [72.0])
    assert scalars(hr, "period") == ([1], [72.0])
    # hr turned invalid after a value: a Clear at t2 makes a hole, no fake value
    clears = [r for r in hr if r.get("Clear:is_recursive")]
    assert [r["time"] for r in clears] == [t2]
    rmssd = rows["features/physio/period/rmssd"]
    assert scalars(rmssd) == ([t2], [41.0])
    assert not any(r.get("Clear:is_recursive") for r in rmssd)  # never valid before: absent


def test_state_commands_events_subject_haptics(tmp_path: Path) -> None:
    """Every other message type lands on its documented entities, with period and levels."""
    t = T0 + 5 * 10**9
    us = m.UserState(
        estimator="lda", period=3, label="over", classes=["under", "optimal", "over"],
        probabilities=[0.1, 0.2, 0.7], difficulty_delta=-1, t_ns=t,
    )
    events: list[Any] = [
        m.PeriodStart(period=3, kind="task", difficulty=4, duration_s=60.0, t_ns=t),
        m.Miss(ball=7, period=3, t_ns=t + 1),
        m.Place(ball=8, period=3, success=True, t_ns=t + 2),
        m.DifficultyApplied(period=3, level=3, previous=4, source="ada", t_ns=t + 3),
    ]
    subject = m.SubjectLatent(
        subject="v1", population="healthy", difficulty=4.0, skill=3.5, challenge=0.5,
        arousal=0.6, valence=0.1, effort=0.7, fatigue=0.2, p_catch=0.8, p_place=0.7,
        heart_rate_bpm=80.0, hrv_scale=0.9, lf_hf_ratio=2.0, scl_us=5.0, scr_rate_per_min=3.0,
        scr_amplitude_us=0.4, resp_rate_bpm=15.0, resp_depth=1.1, skin_temp_c=33.0, t_ns=t,
    )
    msgs: list[tuple[str, Any]] = [
        ("state/lda", us),
        ("state/compact", m.CompactState(period=3, names=["challenge"], values=[0.4], t_ns=t)),
        ("command/difficulty", m.DifficultyCommand(source="ada", level=3, period=3, t_ns=t)),
        ("command/gait", m.GaitCommand(source="rl", speed_kmh=1.8, period=3, t_ns=t)),
        ("state/fuzzy", m.FuzzyState(period=3, arousal=0.4, arousal_valid=True, t_ns=t)),
        *[("game/events", e) for e in events],
        ("sim/subject", subject),
        ("haptics/assistance", m.AssistanceState(
            stiffness=200.0, completion_time=math.nan, force=1.5, force_max=10.0, t_ns=t)),
        ("haptics/trial", m.TrialParameters(
            trial=1, period=3, t_start_ns=t - 10**9, t_end_ns=t, success=False,
            names=["path_length"], values=[0.42])),
        ("stats/recorder", m.ServiceStats(service="recorder", pid=1, host="h", started_ns=0)),
    ]
    rows, logger = logged(tmp_path, msgs)
    label = rows["state/lda/label"]
    assert label[0]["TextLog:text"][0].startswith("period 3: over")
    assert label[0]["period"] == 3
    assert scalars(rows["state/lda/probability/over"]) == ([t], [pytest.approx(0.7)])
    assert "state/lda/effort" not in rows  # NaN and never valid: absent
    assert scalars(rows["state/compact/challenge"]) == ([t], [pytest.approx(0.4)])
    assert scalars(rows["command/difficulty/ada"]) == ([t], [3.0])
    assert scalars(rows["command/gait/rl/speed_kmh"]) == ([t], [pytest.approx(1.8)])
    assert "command/gait/rl/guidance" not in rows  # NaN: unchanged, nothing drawn
    assert scalars(rows["state/fuzzy/arousal"]) == ([t], [pytest.approx(0.4)])
    assert "state/fuzzy/effort" not in rows  # invalid: never a guess
    ev = rows["game/events"]
    assert [r["TextLog:text"][0].split()[0] for r in ev] == [
        "PeriodStart", "Miss", "Place", "DifficultyApplied"]
    assert [r["TextLog:level"][0] for r in ev] == ["INFO", "WARN", "DEBUG", "INFO"]
    assert scalars(rows["game/difficulty"]) == ([t, t + 3], [4.0, 3.0])
    assert scalars(rows["sim/subject/heart_rate_bpm"]) == ([t], [80.0])
    assert "sim/subject/subject" not in rows
    assert scalars(rows["haptics/assistance/stiffness"]) == ([t], [200.0])
    assert "haptics/assistance/completion_time" not in rows
    assert scalars(rows["haptics/trial/path_length"]) == ([t], [pytest.approx(0.42)])
    assert scalars(rows["haptics/trial/success"]) == ([t], [0.0])
    assert logger.ignored == {"ServiceStats": 1}
    assert logger.logged == len(msgs) - 1


def test_stream_info_logged_once_per_version(tmp_path: Path) -> None:
    """The same StreamInfo twice is one document; a new version replaces it and renames."""
    path = tmp_path / "info.rrd"
    rec = rr.RecordingStream("mimics-test", recording_id=uuid.uuid4())
    rec.save(path)
    logger = StationLogger(rec, "s1")
    logger.set_stream_info("physio", info())
    v0 = logger.layout_version
    logger.set_stream_info("physio", info())
    assert logger.layout_version == v0
    renamed = m.StreamInfo(device="physio", kind="physio", source="sim", rate=RATE,
                           channels=["a", "b", "c", "d"], units=["", "", "", ""], version=1)
    logger.set_stream_info("physio", renamed)
    assert logger.layout_version == v0 + 1
    logger.log("raw/physio", sine_chunk(0))
    rec.disconnect()
    rows = read_rrd(path)
    assert len(rows["info/physio"]) == 2
    assert {"raw/physio/a", "raw/physio/d"} <= set(rows)


def test_blueprint_builds_for_both_layouts(tmp_path: Path) -> None:
    """The station blueprint is accepted by rerun and stored alongside the recording."""
    path = tmp_path / "bp.rrd"
    rec = rr.RecordingStream("mimics-test", recording_id=uuid.uuid4())
    rec.save(path, default_blueprint=station_blueprint("s1", ["physio", "haptic"]))
    rec.send_blueprint(station_blueprint("s1", ["physio"], channels={"physio": CHANNELS}))
    rec.send_blueprint(station_blueprint("s1", ["physio"], raw_layout="device"))
    rec.disconnect()
    import rerun.chunk as rc

    assert len(rc.RrdReader(str(path)).blueprints()) == 3


def test_logger_rejects_unknown_layout() -> None:
    """A typo in the layout is a ValueError, not a silent default."""
    rec = rr.RecordingStream("mimics-test", recording_id=uuid.uuid4())
    with pytest.raises(ValueError, match="raw_layout"):
        StationLogger(rec, "s1", raw_layout="channels")  # type: ignore[arg-type]


def test_core_imports_neither_zenoh_nor_asyncio() -> None:
    """The monitor's core and blueprint load without zenoh or asyncio (cores compute)."""
    code = ("import sys, services.monitor.rerun_log, services.monitor.blueprint; "
            "print(sorted({'zenoh', 'asyncio', 'common.bus'} & set(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).resolve().parents[2])
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("layout", ["channel", "device"])
def test_chunks_logged_together_give_the_same_rows(tmp_path: Path, layout: str) -> None:
    """log_chunks (what the monitor does with the chunks of one batch) gives every sample
    at its own time, exactly the values logging them one by one gives; counted per chunk."""
    chunks = [sine_chunk(k) for k in range(5)]
    one_by_one, _ = logged(tmp_path, [("raw/physio", c) for c in chunks], layout=layout,
                           stream_info=info())  # fmt: skip
    path = tmp_path / "together.rrd"
    rec = rr.RecordingStream("mimics-test", recording_id=uuid.uuid4())
    rec.save(path)
    logger = StationLogger(rec, "s1", raw_layout=layout)  # type: ignore[arg-type]
    logger.set_stream_info("physio", info())
    logger.log_chunks("raw/physio", chunks[:2])
    logger.log_chunks("raw/physio", chunks[2:])
    rec.flush()
    rec.disconnect()
    together = read_rrd(path)
    assert logger.counts["SampleChunk"] == 5
    entities = [e for e in one_by_one if e.startswith("raw/physio")]
    assert entities and sorted(entities) == sorted(e for e in together if e.startswith("raw/"))
    for e in entities:
        def samples(rows: list[dict[str, Any]]) -> list[tuple[int, list[float]]]:
            return sorted((r["sample_time"], list(r["Scalars:scalars"])) for r in rows
                          if not r["static"] and r.get("Scalars:scalars"))  # fmt: skip

        assert samples(together[e]) == samples(one_by_one[e]), e
        assert len(samples(together[e])) == 5 * 32
