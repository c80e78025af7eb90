"""Every message of a station → rerun entities (the monitor's core: no zenoh, no asyncio).

:class:`StationLogger` writes into one :class:`rerun.RecordingStream` (one station,
one recording) and is called with the *relative* key a message came on::

    logger = StationLogger(recording, "s1")
    logger.set_stream_info("physio", info)           # channel names and units
    logger.log("raw/physio", chunk)                   # → raw/physio/<channel>
    logger.log("features/physio", feature_vector)     # → features/physio/<window>/<name>

Entities and timelines
----------------------
============================  ================================================  ===========
message (key)                 entities                                          archetypes
============================  ================================================  ===========
SampleChunk (raw/<d>)         ``raw/<d>/<channel>`` (layout ``channel``) or     Scalars
                              ``raw/<d>`` with one series per channel
                              (layout ``device``)
StreamInfo (info/<d>)         ``info/<d>`` (static, once per version)           TextDocument
FeatureVector                 ``features/<family>/<window>/<name>``             Scalars
UserState (state/<e>)         ``state/<e>/label``;                              TextLog;
                              ``state/<e>/probability/<class>``,                Scalars
                              ``state/<e>/{difficulty_delta,confidence,…}``
CompactState                  ``state/compact/<name>``                          Scalars
DifficultyCommand             ``command/difficulty/<source>``                   Scalars
GaitCommand                   ``command/gait/<source>/{speed_kmh,guidance,bws}``  Scalars
                              (the setpoints it gives; NaN "unchanged" not drawn)
FuzzyState (state/fuzzy)      ``state/fuzzy/{arousal,valence,effort}`` (valid   Scalars
                              ones only)
AssistanceCommand             ``command/assistance``                            TextLog
game events                   ``game/events``; ``game/difficulty`` (from        TextLog;
                              PeriodStart and DifficultyApplied)                Scalars
SubjectLatent                 ``sim/subject/<field>`` (numeric fields)          Scalars
AssistanceState               ``haptics/assistance/<field>``                    Scalars
TrialParameters               ``haptics/trial/<name>``, ``haptics/trial/success``  Scalars
============================  ================================================  ===========

Timelines: ``time`` (timestamp, publisher clock) on everything, so all views line
up; ``sample_time`` (the same instants) on raw samples only; ``period`` (sequence)
wherever a message names its game period. Sample chunks go in with
``send_columns`` and explicit time columns (stateless); every other message sets
its timelines afresh on this recording (``reset_time`` + ``set_time``) right
before it is logged, so coroutines sharing the thread cannot leak timelines into
each other.

A value that is not valid (flagged invalid, NaN) is never drawn: if the entity
held a value before, a non-recursive ``Clear`` is logged at that time, which
time-series views draw as a hole; otherwise nothing is logged.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable, Collection, Sequence
from pathlib import Path
from typing import Any, Literal

import msgspec
import numpy as np
import pyarrow as pa
import rerun as rr

from common import messages as m

RawLayout = Literal["channel", "device"]

#: timeline names
TIME = "time"
SAMPLE_TIME = "sample_time"
PERIOD = "period"

_SCALARS = rr.Scalars.descriptor_scalars()
_CLEAR = rr.Clear(recursive=False)

_EVENT_LEVEL: dict[type, str] = {
    m.PeriodStart: rr.TextLogLevel.INFO,
    m.PeriodEnd: rr.TextLogLevel.INFO,
    m.Spawn: rr.TextLogLevel.DEBUG,
    m.Catch: rr.TextLogLevel.DEBUG,
    m.Place: rr.TextLogLevel.DEBUG,  # a failed place is raised to WARN below
    m.Miss: rr.TextLogLevel.WARN,
    m.PreferenceAnswer: rr.TextLogLevel.INFO,
    m.DifficultyApplied: rr.TextLogLevel.INFO,  # held: WARN
}

#: the numeric fields of SubjectLatent (its names and the envelope are left out)
_SUBJECT_FIELDS: tuple[str, ...] = tuple(
    f.name for f in msgspec.structs.fields(m.SubjectLatent) if f.type is float
)


class _Index:
    """A prebuilt time column (implements ``rr.TimeColumnLike``)."""

    __slots__ = ("_array", "_name")

    def __init__(self, name: str, array: pa.Array) -> None:
        self._name = name
        self._array = array

    def timeline_name(self) -> str:
        return self._name

    def as_arrow_array(self) -> pa.Array:
        return self._array


class _Batch:
    """A prebuilt arrow array of values (implements ``rr.ComponentBatchLike``)."""

    __slots__ = ("_array",)

    def __init__(self, array: pa.Array) -> None:
        self._array = array

    def as_arrow_array(self) -> pa.Array:
        return self._array


def path_part(name: str) -> str:
    """One entity-path part from a free-form name (``"m/s"`` stays one part)."""
    return rr.escape_entity_path_part(name)


def channel_names(info: m.StreamInfo | None, n_channels: int) -> list[str]:
    """The channel names of ``info`` if they fit ``n_channels``, else ``ch0..chN``."""
    if info is not None and len(info.channels) == n_channels:
        return list(info.channels)
    return [f"ch{i}" for i in range(n_channels)]


def _fields_text(msg: m.Message) -> str:
    parts = []
    for f in msg.__struct_fields__:
        if f in ("seq", "t_ns"):
            continue
        v = getattr(msg, f)
        if isinstance(v, float):
            if math.isnan(v):
                continue
            v = f"{v:.4g}"
        parts.append(f"{f}={v}")
    return " ".join(parts)


class StationLogger:
    """Logs one station's messages into one rerun recording.

    Parameters
    ----------
    recording
        The stream to log into (its sinks are the caller's business).
    station
        The station id, kept for the blueprint and the info documents.
    raw_layout
        ``"channel"``: one entity per channel, ``raw/<device>/<channel>`` (one
        ``send_columns`` per channel and chunk; channels of different units get
        their own plots). ``"device"``: one entity per device, ``raw/<device>``,
        with one named series per channel (one ``send_columns`` per chunk, the
        cheapest).

    Attributes
    ----------
    counts : collections.Counter
        Messages logged, by type name.
    ignored : collections.Counter
        Messages not drawn (control and statistics messages, unknown types), by type name.
    layout_version : int
        Grows whenever a device or its channel names change (time to re-send a blueprint).
    """

    def __init__(
        self, recording: rr.RecordingStream, station: str, *, raw_layout: RawLayout = "channel"
    ) -> None:
        if raw_layout not in ("channel", "device"):
            raise ValueError(f"raw_layout must be 'channel' or 'device', not {raw_layout!r}")
        self.recording = recording
        self.station = station
        self.raw_layout: RawLayout = raw_layout
        self.counts: collections.Counter[str] = collections.Counter()
        self.ignored: collections.Counter[str] = collections.Counter()
        self.layout_version = 0
        self._info: dict[str, m.StreamInfo] = {}
        self._channels: dict[str, tuple[str, ...]] = {}  # device → names in use
        self._paths: dict[tuple[str, tuple[str, ...]], list[str]] = {}
        self._offsets: dict[tuple[int, int], np.ndarray] = {}
        self._has_value: set[str] = set()
        self._handlers: dict[type, Callable[[str, Any], None]] = {
            m.SampleChunk: self._chunk,
            m.StreamInfo: self._stream_info,
            m.FeatureVector: self._features,
            m.UserState: self._user_state,
            m.CompactState: self._compact,
            m.DifficultyCommand: self._difficulty_command,
            m.GaitCommand: self._gait_command,
            m.FuzzyState: self._fuzzy,
            m.AssistanceCommand: self._assistance_command,
            m.SubjectLatent: self._subject,
            m.AssistanceState: self._assistance,
            m.TrialParameters: self._trial,
            **{cls: self._game_event for cls in _EVENT_LEVEL},
        }

    # -- public -------------------------------------------------------------

    @property
    def logged(self) -> int:
        """Messages logged so far."""
        return sum(self.counts.values())

    @property
    def devices(self) -> list[str]:
        """Devices seen so far (by chunk or stream info), in order of appearance."""
        return list(self._channels)

    @property
    def channels(self) -> dict[str, list[str]]:
        """Channel names in use per device."""
        return {d: list(c) for d, c in self._channels.items()}

    def stream_info(self, device: str) -> m.StreamInfo | None:
        return self._info.get(device)

    def set_stream_info(self, device: str, info: m.StreamInfo) -> None:
        """Remember ``info`` for naming ``device``'s channels; log it once per version."""
        old = self._info.get(device)
        self._info[device] = info
        if old is not None and (old.version, old.channels, old.units, old.rate) == (
            info.version, info.channels, info.units, info.rate
        ):
            return
        self._use_channels(device, tuple(info.channels))
        rows = "\n".join(
            f"| {c} | {u} |" for c, u in zip(info.channels, info.units, strict=True)
        )
        text = (
            f"# {device} ({info.kind}, {info.source})\n\n"
            f"station {self.station}, {info.rate:g} Hz, {info.dtype}, version {info.version}\n\n"
            f"| channel | unit |\n|---|---|\n{rows}\n"
        )
        rec = self.recording
        rec.log(
            f"info/{path_part(device)}",
            rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN),
            static=True,
        )
        # names for the legend, static so that they hold on every timeline
        if self.raw_layout == "device":
            names = [f"{c} [{u}]" if u else c for c, u in zip(info.channels, info.units,
                                                               strict=True)]
            rec.log(f"raw/{path_part(device)}", rr.SeriesLines(names=names), static=True)
        else:
            for c, u in zip(info.channels, info.units, strict=True):
                label = f"{c} [{u}]" if u else c
                rec.log(
                    f"raw/{path_part(device)}/{path_part(c)}",
                    rr.SeriesLines(names=[label]),
                    static=True,
                )

    def log(self, relative_key: str, message: Any) -> bool:
        """Log one message that came on ``relative_key``; False if it was ignored."""
        handler = self._handlers.get(type(message))
        if handler is None:
            self.ignored[type(message).__name__] += 1
            return False
        handler(relative_key, message)
        self.counts[type(message).__name__] += 1
        return True

    def log_chunks(self, relative_key: str, chunks: Sequence[m.SampleChunk]) -> None:
        """Log several :class:`~common.messages.SampleChunk` s of one key at once.

        The same rows as logging them one by one, in fewer and larger columns: what a
        monitor does with the chunks that arrived together (a station faster than real
        time sends many). Chunks of another width than the first are skipped.
        """
        if not chunks:
            return
        self._chunks(relative_key, chunks)
        self.counts["SampleChunk"] += len(chunks)

    # -- helpers ------------------------------------------------------------

    def _at(self, t_ns: int, period: int = -1) -> None:
        rec = self.recording
        rec.reset_time()
        rec.set_time(TIME, timestamp=np.datetime64(int(t_ns), "ns"))
        if period >= 0:
            rec.set_time(PERIOD, sequence=int(period))

    def _scalar(self, path: str, value: float) -> None:
        if math.isfinite(value):
            self.recording.log(path, rr.Scalars(float(value)))
            self._has_value.add(path)
        elif path in self._has_value:
            self.recording.log(path, _CLEAR)

    def _use_channels(self, device: str, names: tuple[str, ...]) -> None:
        if self._channels.get(device) != names:
            self._channels[device] = names
            self.layout_version += 1

    def _device_paths(self, device: str, names: Sequence[str]) -> list[str]:
        key = (device, tuple(names))
        paths = self._paths.get(key)
        if paths is None:
            base = f"raw/{path_part(device)}"
            paths = [base] if self.raw_layout == "device" else [
                f"{base}/{path_part(n)}" for n in names
            ]
            self._paths[key] = paths
        return paths

    # -- one method per message type ------------------------------------------

    def _chunk(self, key: str, chunk: m.SampleChunk) -> None:
        self._chunks(key, [chunk])

    def _chunks(self, key: str, chunks: Sequence[m.SampleChunk]) -> None:
        """Chunks of one device as one ``send_columns`` per entity (the per-call cost, not
        the samples, is what a chunk costs: ten 20 ms chunks cost about one)."""
        first = chunks[0]
        device = key.split("/", 1)[1] if key.startswith("raw/") else first.device
        blocks = [c.data.to_numpy() for c in chunks]
        c = blocks[0].shape[1]
        blocks = [b for b in blocks if b.shape[0] and b.shape[1] == c]
        if not blocks or c == 0:
            return
        data = blocks[0] if len(blocks) == 1 else np.concatenate(blocks)
        stamps = [ch.times_ns() for ch in chunks if ch.data.shape[0] and ch.data.shape[1] == c]
        times_ns = stamps[0] if len(stamps) == 1 else np.concatenate(stamps)
        n = data.shape[0]
        names = channel_names(self._info.get(device), c)
        self._use_channels(device, tuple(names))
        times = pa.array(times_ns.view("datetime64[ns]"), pa.timestamp("ns"))
        indexes = [_Index(SAMPLE_TIME, times), _Index(TIME, times)]
        send = self.recording.send_columns
        paths = self._device_paths(device, names)
        if self.raw_layout == "device":
            offsets = self._offsets.get((n, c))
            if offsets is None:
                offsets = self._offsets[(n, c)] = np.arange(n + 1, dtype=np.int32) * c
            values = pa.array(np.ascontiguousarray(data, dtype=np.float64).reshape(-1))
            send(paths[0], indexes, [rr.ComponentColumn(_SCALARS, _Batch(values),
                                                        offsets=offsets)])
            return
        offsets = self._offsets.get((n, 1))
        if offsets is None:
            offsets = self._offsets[(n, 1)] = np.arange(n + 1, dtype=np.int32)
        columns = np.ascontiguousarray(data.T, dtype=np.float64)
        for path, column in zip(paths, columns, strict=True):
            send(path, indexes, [rr.ComponentColumn(_SCALARS, _Batch(pa.array(column)),
                                                    offsets=offsets)])

    def _stream_info(self, key: str, info: m.StreamInfo) -> None:
        device = key.split("/", 1)[1] if key.startswith("info/") else info.device
        self.set_stream_info(device, info)

    def _features(self, _key: str, fv: m.FeatureVector) -> None:
        self._at(fv.t_end_ns, fv.period)
        base = f"features/{path_part(fv.family)}/{path_part(fv.window)}"
        for name, value, ok in zip(fv.names, fv.values, fv.valid, strict=True):
            self._scalar(f"{base}/{path_part(name)}", value if ok else math.nan)

    def _user_state(self, key: str, us: m.UserState) -> None:
        self._at(us.t_ns, us.period)
        base = key if key.startswith("state/") else f"state/{path_part(us.estimator)}"
        probs = ""
        if us.probabilities:
            probs = " (" + ", ".join(
                f"{c} {p:.2f}" for c, p in zip(us.classes, us.probabilities, strict=True)
            ) + ")"
        text = f"period {us.period}: {us.label}{probs}, delta {us.difficulty_delta:+d}"
        self.recording.log(f"{base}/label", rr.TextLog(text, level=rr.TextLogLevel.INFO))
        for cls, p in zip(us.classes, us.probabilities, strict=False):
            self._scalar(f"{base}/probability/{path_part(cls)}", p)
        self._scalar(f"{base}/difficulty_delta", float(us.difficulty_delta))
        for f in ("confidence", "effort", "arousal", "valence"):
            self._scalar(f"{base}/{f}", getattr(us, f))

    def _compact(self, _key: str, cs: m.CompactState) -> None:
        self._at(cs.t_ns, cs.period)
        for name, value in zip(cs.names, cs.values, strict=True):
            self._scalar(f"state/compact/{path_part(name)}", value)

    def _difficulty_command(self, _key: str, dc: m.DifficultyCommand) -> None:
        self._at(dc.t_ns, dc.period)
        self._scalar(f"command/difficulty/{path_part(dc.source)}", float(dc.level))

    def _gait_command(self, _key: str, gc: m.GaitCommand) -> None:
        self._at(gc.t_ns, gc.period)
        base = f"command/gait/{path_part(gc.source)}"
        for name in ("speed_kmh", "guidance", "bws"):
            value = getattr(gc, name)
            if math.isfinite(value):  # NaN is "leave it", not a hole in the setpoint
                self._scalar(f"{base}/{name}", value)

    def _fuzzy(self, _key: str, fs: m.FuzzyState) -> None:
        self._at(fs.t_ns, fs.period)
        for name in ("arousal", "valence", "effort"):
            self._scalar(f"state/fuzzy/{name}", getattr(fs, name))

    def _assistance_command(self, _key: str, ac: m.AssistanceCommand) -> None:
        self._at(ac.t_ns)
        self.recording.log(
            "command/assistance", rr.TextLog(_fields_text(ac), level=rr.TextLogLevel.INFO)
        )

    def _game_event(self, _key: str, ev: Any) -> None:
        self._at(ev.t_ns, ev.period)
        level = _EVENT_LEVEL[type(ev)]
        if (isinstance(ev, m.Place) and not ev.success) or (
            isinstance(ev, m.DifficultyApplied) and ev.held
        ):
            level = rr.TextLogLevel.WARN
        text = f"{type(ev).__name__} {_fields_text(ev)}"
        self.recording.log("game/events", rr.TextLog(text, level=level))
        if isinstance(ev, m.PeriodStart):
            self._scalar("game/difficulty", float(ev.difficulty))
        elif isinstance(ev, m.DifficultyApplied):
            self._scalar("game/difficulty", float(ev.level))

    def _subject(self, _key: str, sl: m.SubjectLatent) -> None:
        self._at(sl.t_ns)
        for f in _SUBJECT_FIELDS:
            self._scalar(f"sim/subject/{f}", getattr(sl, f))

    def _assistance(self, _key: str, st: m.AssistanceState) -> None:
        self._at(st.t_ns)
        for f in ("stiffness", "completion_time", "force", "force_max"):
            self._scalar(f"haptics/assistance/{f}", getattr(st, f))
        self._scalar("haptics/assistance/stale", float(st.stale))

    def _trial(self, _key: str, tp: m.TrialParameters) -> None:
        self._at(tp.t_end_ns, tp.period)
        for name, value in zip(tp.names, tp.values, strict=True):
            self._scalar(f"haptics/trial/{path_part(name)}", value)
        self._scalar("haptics/trial/success", float(tp.success))


def read_rrd(
    path: str | Path, entities: Collection[str] | None = None
) -> dict[str, list[dict[str, Any]]]:
    """The rows of every entity of the first recording in an ``.rrd`` file (for tests, tools).

    ``entities`` limits the rows to those paths (every chunk is still read, but only
    theirs are converted: a long station's raw streams are most of the cost).

    Returns ``{entity_path: [row, …]}`` with paths as logged (no leading ``/``).
    A row maps each timeline to an int (ns for timestamps, the number for
    sequences), each component (``"Scalars:scalars"``, ``"TextLog:text"``,
    ``"Clear:is_recursive"``, …) to its list of values, and ``"static"`` to a bool.
    Rows are sorted by ``time`` (static rows first).
    """
    import rerun.chunk as rc

    rows: dict[str, list[dict[str, Any]]] = collections.defaultdict(list)
    for chunk in rc.RrdReader(str(path)).stream():
        entity = chunk.entity_path.lstrip("/")
        if entities is not None and entity not in entities:
            continue
        batch = chunk.to_record_batch()
        columns: dict[str, list[Any]] = {}
        for name, column in zip(batch.schema.names, batch.columns, strict=True):
            if name.startswith("rerun.controls."):
                continue
            if pa.types.is_timestamp(column.type) or pa.types.is_duration(column.type):
                column = column.cast(pa.int64())
            columns[name] = column.to_pylist()
        for i in range(chunk.num_rows):
            row = {name: values[i] for name, values in columns.items()}
            row["static"] = chunk.is_static
            rows[entity].append(row)
    for entity_rows in rows.values():
        entity_rows.sort(key=lambda r: (not r["static"], r.get(TIME) or 0))
    return dict(rows)
