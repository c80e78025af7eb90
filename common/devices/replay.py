"""MCAP replay: the raw chunks of a recording streamed again as if live.

Reads the :class:`~common.messages.SampleChunk` messages of ``<prefix>/<station>/raw/<device>``
from an MCAP recording (the recorder's format: one channel per key, msgpack
payloads) front to back with the non-seeking reader, so a torn file (a recorder
killed mid-chunk) replays up to its last complete chunk. The recording says
nothing about channel names (``info/<device>`` is a queryable, not recorded), so
they come from ``channels=`` or are ``ch0 .. chN-1``; the rate comes from the chunks.

Timing and gaps
---------------
The recorded ``first_sample`` indices are kept, relative to the first chunk's: a
replayed chunk starting at recorded sample ``r`` has ``first_sample = r`` and is
stamped ``t0_ns = start_ns + round(r * 1e9 / rate)`` (the stream's own timeline,
so ``t0_ns`` and ``first_sample`` agree as for every device). It is delivered by
``read(now_ns)`` once its last sample is due on the target clock, i.e. when
``now_ns >= start_ns + round(last * 1e9 / (rate * speed))``: ``speed=2`` replays
twice as fast as recorded. A *gap* in the recording (``first_sample`` jumping
ahead) is replayed as a gap -- the same jump in ``first_sample`` and ``t0_ns``,
nothing invented to fill it -- counted in :attr:`McapReplayDevice.gaps` /
:attr:`~McapReplayDevice.gap_samples` and logged once at load. Chunks that go back
or overlap what came before are trimmed (counted in
:attr:`~McapReplayDevice.overlap_samples`); undecodable payloads are skipped and
counted in :attr:`~McapReplayDevice.rejected`.

With ``chunk_s=None`` the recorded chunk boundaries are replayed; otherwise each
gap-free run is cut into chunks of ``max(1, round(chunk_s * rate))`` samples (the
last one before a gap, or at the end, may be shorter). With ``loop=True`` the
recording starts again after its last sample; the sample index keeps counting
(cycle ``c`` adds ``c * span`` to ``first_sample``, ``span`` = recorded samples
including gaps).

Pure: msgspec, numpy and the standard library over :mod:`common.recording` (the one
reader of recordings); no zenoh, no asyncio. The acquisition service replays
``raw/physio`` with it, the haptics service ``raw/haptic``.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Self

import numpy as np

from common.devices.base import (
    DeviceChunk,
    DeviceInfo,
    DeviceLifecycle,
    chunk_samples,
    default_units,
    start_time_ns,
)
from common.messages import MessageRejected, SampleChunk, decode
from common.recording import ReadReport, iter_records

__all__ = ["McapReplayDevice", "RawSegment", "read_raw_chunks"]

log = logging.getLogger(__name__)

_MAX_GAP_LOGS = 10


class RawSegment:
    """One recorded chunk after trimming: ``first_sample`` (relative) and float32 ``data``."""

    __slots__ = ("data", "first_sample", "t0_ns")

    def __init__(self, first_sample: int, t0_ns: int, data: np.ndarray) -> None:
        self.first_sample = first_sample
        self.t0_ns = t0_ns
        self.data = data


def read_raw_chunks(
    path: str | Path, *, device: str = "physio", key: str | None = None
) -> tuple[str, list[SampleChunk], dict[str, int | bool | str]]:
    """The decoded SampleChunks of one raw key, in file order, and what reading found.

    ``key`` is the full key (``mimics/s1/raw/physio``); by default the one key of the
    file ending in ``/raw/<device>`` (ValueError when there is none or several).
    Returns ``(key, chunks, report)`` with report keys ``rejected`` (undecodable
    payloads skipped), ``torn`` (the file ends without its footer) and ``error``.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"MCAP file not found: {p}")
    suffix = f"/raw/{device}"
    by_key: dict[str, list[bytes]] = {}
    read = ReadReport(str(p))
    for record in iter_records(p, report=read):
        if (record.key == key) if key is not None else record.key.endswith(suffix):
            by_key.setdefault(record.key, []).append(record.payload)
    report: dict[str, int | bool | str] = {
        "rejected": 0,
        "torn": not read.complete,
        "error": read.error,
    }
    if not by_key:
        want = key if key is not None else f"*{suffix}"
        raise ValueError(f"{p}: no messages on {want}")
    if len(by_key) > 1:
        raise ValueError(f"{p}: several keys end in {suffix}: {sorted(by_key)}; pass key=")
    ((topic, payloads),) = by_key.items()
    chunks: list[SampleChunk] = []
    for payload in payloads:
        try:
            chunks.append(decode(payload, SampleChunk))
        except MessageRejected as exc:
            report["rejected"] = int(report["rejected"]) + 1
            log.warning("%s: %s: skipping an undecodable chunk: %s", p, topic, exc)
    if not chunks:
        raise ValueError(f"{p}: no decodable SampleChunk on {topic}")
    return topic, chunks, report


class McapReplayDevice(DeviceLifecycle):
    """Replays the raw chunks of one device from an MCAP recording (``source == "replay"``).

    Parameters
    ----------
    path : str or Path
        The recording.
    device : str
        The device whose ``raw/<device>`` key is replayed (default ``"physio"``).
    key : str, optional
        The full key, when the file holds several stations or prefixes.
    speed : float
        Replay speed relative to the recording (> 0).
    loop : bool
        Start again after the last sample.
    chunk_s : float, optional
        Chunk duration, s; None keeps the recorded chunks.
    channels : sequence of str, optional
        Channel names (as many as the recorded columns); default ``ch0 .. chN-1``.
    units : mapping, optional
        ``{channel: unit}``; default by channel name.
    name : str, optional
        Device name; default ``device``.
    clock : callable, optional
        Now in ns for ``start()``/``read()`` without a time; default wall clock.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        device: str = "physio",
        key: str | None = None,
        speed: float = 1.0,
        loop: bool = False,
        chunk_s: float | None = None,
        channels: Sequence[str] | None = None,
        units: Mapping[str, str] | None = None,
        name: str | None = None,
        clock: Callable[[], int] | None = None,
    ) -> None:
        if not (isinstance(speed, int | float) and math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed must be a positive number, got {speed!r}")
        self._path = Path(path)
        self.key, chunks, report = read_raw_chunks(path, device=device, key=key)
        self.rejected = int(report["rejected"])
        self.torn = bool(report["torn"])
        if self.torn:
            log.warning("%s: torn recording, replaying up to %s", path, report["error"])
        first = chunks[0]
        rate = float(first.rate)
        width = first.data.shape[1]
        for c in chunks:
            if c.rate != rate or c.data.shape[1] != width:
                raise ValueError(
                    f"{path}: {self.key} changes from {width} channels at {rate} Hz to "
                    f"{c.data.shape[1]} at {c.rate} Hz (sample {c.first_sample}); "
                    "replay one stream description at a time"
                )
        names = tuple(channels) if channels is not None else tuple(f"ch{i}" for i in range(width))
        if len(names) != width:
            raise ValueError(f"{len(names)} channel names for {width} recorded channels: {names}")
        unit_map = dict(units or {})
        unknown = set(unit_map) - set(names)
        if unknown:
            raise ValueError(f"units for unknown channels {sorted(unknown)}; channels {names}")
        self._info = DeviceInfo(
            name=name if name is not None else device,
            channels=names,
            units=tuple(
                unit_map.get(c, u) for c, u in zip(names, default_units(names), strict=True)
            ),
            rate=rate,
            source="replay",
        )
        self._segments, self.gaps, self.gap_samples, self.overlap_samples = self._assemble(chunks)
        last = self._segments[-1]
        self._span = last.first_sample + last.data.shape[0]
        self.recorded_t0_ns = int(first.t0_ns)
        self._pieces = self._cut(chunk_s)
        self._chunk_s = chunk_s
        self._speed = float(speed)
        self._loop = bool(loop)
        self._clock = clock if clock is not None else time.time_ns
        self._start_ns: int | None = None
        self._next = 0  # index into the pieces, counting over loops
        self._ended = False

    def _assemble(self, chunks: list[SampleChunk]) -> tuple[list[RawSegment], int, int, int]:
        base = int(chunks[0].first_sample)
        segments: list[RawSegment] = []
        gaps = gap_samples = overlap = 0
        expected = 0
        for c in chunks:
            rel = int(c.first_sample) - base
            data = np.asarray(c.data.to_numpy(), dtype=np.float32)
            n = data.shape[0]
            if n == 0:
                continue
            if rel < expected:  # goes back or overlaps: keep only what is new
                drop = min(n, expected - rel)
                overlap += drop
                data, rel = data[drop:], rel + drop
                if data.shape[0] == 0:
                    continue
            elif rel > expected:
                missing = rel - expected
                gaps += 1
                gap_samples += missing
                if gaps <= _MAX_GAP_LOGS:
                    log.warning(
                        "%s: %s: gap of %d samples (%.3f s) before recorded sample %d",
                        self._path,
                        self.key,
                        missing,
                        missing / self._info.rate,
                        rel + base,
                    )
            segments.append(RawSegment(rel, int(c.t0_ns), np.ascontiguousarray(data)))
            expected = rel + data.shape[0]
        if gaps > _MAX_GAP_LOGS:
            log.warning(
                "%s: %s: %d gaps in all, %d samples missing",
                self._path,
                self.key,
                gaps,
                gap_samples,
            )
        if overlap:
            log.warning(
                "%s: %s: %d samples overlapped earlier chunks and were dropped",
                self._path,
                self.key,
                overlap,
            )
        return segments, gaps, gap_samples, overlap

    def _cut(self, chunk_s: float | None) -> list[RawSegment]:
        if chunk_s is None:
            return self._segments
        n = chunk_samples(float(chunk_s), self._info.rate)
        runs: list[RawSegment] = []  # merge touching segments into gap-free runs
        for s in self._segments:
            prev = runs[-1] if runs else None
            if prev is not None and prev.first_sample + prev.data.shape[0] == s.first_sample:
                runs[-1] = RawSegment(
                    prev.first_sample, prev.t0_ns, np.concatenate([prev.data, s.data])
                )
            else:
                runs.append(s)
        return [
            RawSegment(r.first_sample + i, 0, r.data[i : i + n])
            for r in runs
            for i in range(0, r.data.shape[0], n)
        ]

    # -- protocol ---------------------------------------------------------------

    @property
    def info(self) -> DeviceInfo:
        return self._info

    @property
    def running(self) -> bool:
        return self._start_ns is not None

    @property
    def ended(self) -> bool:
        """Without looping: the last recorded sample has been delivered."""
        return self._ended

    @property
    def span(self) -> int:
        """Samples from the first to the last recorded one, gaps included."""
        return self._span

    @property
    def n_samples(self) -> int:
        """Samples actually recorded (gaps excluded)."""
        return sum(s.data.shape[0] for s in self._segments)

    @property
    def n_chunks(self) -> int:
        """Chunks one pass delivers."""
        return len(self._pieces)

    def start(self, start_ns: int | None = None) -> Self:
        """Start replaying with recorded sample 0 due at ``start_ns`` (default now)."""
        if self.running:
            raise RuntimeError(f"device {self._info.name!r} is already running")
        self._start_ns = start_time_ns(self._clock, start_ns)
        self._next = 0
        self._ended = False
        return self

    def stop(self) -> None:
        """Stop replaying (idempotent)."""
        self._start_ns = None

    def read(
        self, now_ns: int | None = None, *, max_chunks: int | None = None
    ) -> list[DeviceChunk]:
        """Every chunk whose last sample is due by ``now_ns`` (default now), oldest first."""
        if self._start_ns is None:
            raise RuntimeError(f"device {self._info.name!r} is not running: call start()")
        if max_chunks is not None and max_chunks < 1:
            raise ValueError(f"max_chunks must be >= 1 or None, got {max_chunks}")
        now = int(self._clock() if now_ns is None else now_ns)
        elapsed = now - self._start_ns
        pace = self._info.rate * self._speed
        rate = self._info.rate
        pieces = self._pieces
        out: list[DeviceChunk] = []
        while not self._ended and (max_chunks is None or len(out) < max_chunks):
            cycle, i = divmod(self._next, len(pieces))
            if cycle and not self._loop:
                self._ended = True
                break
            piece = pieces[i]
            k = cycle * self._span + piece.first_sample
            last = k + piece.data.shape[0] - 1
            if round(last * 1e9 / pace) > elapsed:
                break
            out.append(
                DeviceChunk(
                    t0_ns=self._start_ns + round(k * 1e9 / rate),
                    first_sample=k,
                    data=piece.data.copy(),
                )
            )
            self._next += 1
            if not self._loop and self._next == len(pieces):
                self._ended = True
        return out

    # -- offline ----------------------------------------------------------------

    def read_all(self, *, fill: float | None = math.nan) -> np.ndarray:
        """The whole recording, float32 ``(n, n_channels)``.

        With ``fill`` (default NaN) gaps are rows of ``fill``, so row ``k`` is recorded
        sample ``k`` (``n == span``); with ``fill=None`` the recorded samples are
        concatenated (``n == n_samples``) and the gaps vanish: mind them.
        """
        if fill is None:
            return np.concatenate([s.data for s in self._segments])
        out = np.full((self._span, self._info.n_channels), fill, dtype=np.float32)
        for s in self._segments:
            out[s.first_sample : s.first_sample + s.data.shape[0]] = s.data
        return out
