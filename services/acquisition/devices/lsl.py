"""LSL inlet: an amplifier that publishes a Lab Streaming Layer stream.

The stream is found by name and/or type (``resolve_bypred``; a clear
:class:`LslStreamNotFound` when none answers within ``timeout_s``); channels are
mapped by config (``{"ECG": 0, "EDA": 3}``: role -> channel index of the stream;
default every channel under its LSL label, or ``ch<i>``).

Unlike the other devices this one is driven by the *remote* clock: samples come
when the outlet sends them, so ``read()`` returns whatever has arrived, cut into
chunks of ``max(1, round(chunk_s * rate))`` samples (a remainder waits for the
next read). ``now_ns`` and ``start_ns`` are accepted for the protocol and unused.

Timestamps
----------
Sample ``i`` stamped ``ts`` by the outlet (its ``local_clock``) is at
``(ts + time_correction()) * 1e9 + offset_ns`` Unix ns, where
``time_correction()`` is liblsl's estimate of the outlet-to-inlet clock offset
(re-asked every ``correction_every_s``) and ``offset_ns`` the Unix time minus this
host's ``local_clock``, measured at start (the tightest of a few bracketed reads).
A chunk's ``t0_ns`` is its first sample's time; ``first_sample`` counts samples
received since start.

A *gap* is a step between consecutive timestamps larger than ``gap_s`` (default
``max(0.1 s, 5 / rate)``, more than any amplifier block); a step back is
*out of order*. Both are counted (:attr:`LslInletDevice.gaps`,
:attr:`~LslInletDevice.backwards`) and logged, and a chunk ends at them so the
next chunk's ``t0_ns`` shows the jump; the samples are kept. Across a gap the
sample index jumps too: a step of ``s`` seconds skips ``round(s * rate) - 1``
indices (:attr:`~LslInletDevice.samples_missing`), so sample indices keep
measuring time. The feature cores see the skipped indices as missing samples
(NaN-filled up to their horizon, a restart beyond it) and flag the windows over
them; nothing is ever allocated for the hole itself.

Pure: pylsl (imported when first needed), numpy and the standard library; no zenoh,
no asyncio.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping
from typing import Any, Self

import numpy as np

from common.devices.base import (
    DEFAULT_CHUNK_S,
    DeviceChunk,
    DeviceInfo,
    DeviceLifecycle,
    chunk_samples,
    default_units,
)

__all__ = ["LslInletDevice", "LslStreamNotFound", "unix_offset_ns"]

log = logging.getLogger(__name__)

_MAX_LOGS = 10
_PULL_MAX = 4096  # samples per pull_chunk call


class LslStreamNotFound(LookupError):
    """No LSL stream matched within the timeout."""


def _pylsl() -> Any:
    try:
        import pylsl
        import pylsl.util
    except ImportError as exc:  # pragma: no cover - pylsl is a dependency
        raise RuntimeError(
            "the LSL inlet needs pylsl (pip install pylsl; its wheel bundles liblsl)"
        ) from exc
    return pylsl


def unix_offset_ns(local_clock: Any, *, tries: int = 5) -> int:
    """Unix ns minus ``local_clock()`` ns: the read bracketed most tightly by two clock reads."""
    best: tuple[int, int] | None = None
    for _ in range(tries):
        a = time.time_ns()
        lc = local_clock()
        b = time.time_ns()
        cand = (b - a, (a + b) // 2 - round(lc * 1e9))
        if best is None or cand[0] < best[0]:
            best = cand
    assert best is not None
    return best[1]


def _quote(text: str) -> str:
    if "'" in text:
        raise ValueError(f"stream name/type may not contain a quote: {text!r}")
    return f"'{text}'"


class LslInletDevice(DeviceLifecycle):
    """Streams an LSL outlet's samples as device chunks (``info.source == "lsl"``).

    Parameters
    ----------
    name, type : str, optional
        The stream's name and/or type (at least one).
    channels : mapping of str to int, optional
        ``{role: channel index}``; default every channel.
    timeout_s : float
        How long to look for the stream, and to open it.
    chunk_s : float
        Chunk duration, s.
    gap_s : float, optional
        Timestamp step counted as a gap; default ``max(0.1, 5 / rate)``.
    correction_every_s : float
        How often ``time_correction()`` is asked again.
    max_buflen_s : int
        How many seconds the inlet buffers when reads stall (liblsl ``max_buflen``).
    """

    def __init__(
        self,
        *,
        name: str | None = None,
        type: str | None = None,
        channels: Mapping[str, int] | None = None,
        timeout_s: float = 5.0,
        chunk_s: float = DEFAULT_CHUNK_S,
        gap_s: float | None = None,
        correction_every_s: float = 5.0,
        max_buflen_s: int = 60,
    ) -> None:
        if name is None and type is None:
            raise ValueError("give the LSL stream's name or type (or both)")
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"timeout_s must be a positive number of seconds, got {timeout_s!r}")
        chunk_samples(chunk_s, 1.0)  # validates chunk_s
        if channels is not None:
            channels = dict(channels)
            if not channels:
                raise ValueError("channels is empty: map at least one role to an index")
            bad = {
                r: i
                for r, i in channels.items()
                if not isinstance(i, int) or isinstance(i, bool) or i < 0
            }
            if bad:
                raise ValueError(f"channel indices must be integers >= 0, got {bad}")
        self._query = (name, type)
        self._channels = channels
        self._timeout_s = float(timeout_s)
        self._chunk_s = float(chunk_s)
        self._gap_s = gap_s
        self._correction_every_s = float(correction_every_s)
        self._max_buflen_s = int(max_buflen_s)
        self._stream: Any = None  # the resolved pylsl.StreamInfo
        self._info: DeviceInfo | None = None
        self._columns: np.ndarray | None = None
        self._inlet: Any = None  # the open inlet while running
        self._lsl_inlet: Any = None
        self._reset_counters()

    def _reset_counters(self) -> None:
        self._next_sample = 0
        self._pending = np.empty((0, 0), dtype=np.float32)
        self._pending_ts = np.empty(0)
        self._last_ts: float | None = None
        self._correction = 0.0
        self._correction_at = -math.inf
        self._offset_ns = 0
        self.gaps = 0
        self.samples_missing = 0
        self._pending_fill = 0  # indices to skip before the pending block's first sample
        self.backwards = 0

    # -- resolving ----------------------------------------------------------------

    def resolve(self) -> Self:
        """Find the stream (if not yet found) and fix :attr:`info`; returns self."""
        if self._stream is not None:
            return self
        pylsl = _pylsl()
        name, type_ = self._query
        terms = [
            f"name={_quote(name)}" if name is not None else "",
            f"type={_quote(type_)}" if type_ is not None else "",
        ]
        pred = " and ".join(t for t in terms if t)
        found = pylsl.resolve_bypred(pred, 1, self._timeout_s)
        if not found:
            raise LslStreamNotFound(
                f"no LSL stream with {pred} found within {self._timeout_s:g} s "
                "(is the outlet running and reachable by multicast/UDP on this host?)"
            )
        if len(found) > 1:
            log.warning(
                "%d LSL streams match %s; taking %s from %s",
                len(found),
                pred,
                found[0].source_id() or found[0].uid(),
                found[0].hostname(),
            )
        # the resolved description is shallow: the channel labels come with the inlet's
        inlet = pylsl.StreamInlet(found[0], max_buflen=self._max_buflen_s, recover=True)
        try:
            stream = inlet.info(timeout=self._timeout_s)
        except pylsl.util.TimeoutError:
            raise LslStreamNotFound(
                f"LSL stream with {pred} found but its description did not come within "
                f"{self._timeout_s:g} s"
            ) from None
        rate = stream.nominal_srate()
        if not rate > 0:
            raise ValueError(
                f"LSL stream {stream.name()!r} has an irregular rate; an amplifier needs one"
            )
        if stream.channel_format() in (pylsl.cf_string, pylsl.cf_undefined):
            raise ValueError(f"LSL stream {stream.name()!r} does not carry numbers")
        n = stream.channel_count()
        labels = stream.get_channel_labels() or [None] * n
        units = stream.get_channel_units() or [None] * n
        if self._channels is None:
            roles = [lab or f"ch{i}" for i, lab in enumerate(labels)]
            if len(set(roles)) != n:
                roles = [f"ch{i}" for i in range(n)]
            index = list(range(n))
        else:
            roles, index = list(self._channels), list(self._channels.values())
            out = [i for i in index if i >= n]
            if out:
                raise ValueError(
                    f"channel indices {out} out of range: stream {stream.name()!r} has {n}"
                )
        guessed = default_units(roles)
        self._info = DeviceInfo(
            name=name if name is not None else stream.name(),
            channels=tuple(roles),
            units=tuple(units[i] or g for i, g in zip(index, guessed, strict=True)),
            rate=rate,
            source="lsl",
        )
        self._columns = np.asarray(index, dtype=np.intp)
        self._stream = stream
        self._lsl_inlet = inlet
        return self

    # -- protocol ---------------------------------------------------------------

    @property
    def info(self) -> DeviceInfo:
        """What the stream holds (resolves the stream on first use)."""
        self.resolve()
        assert self._info is not None
        return self._info

    @property
    def running(self) -> bool:
        return self._inlet is not None

    @property
    def samples_read(self) -> int:
        """Samples delivered since start (the next chunk's ``first_sample``)."""
        return self._next_sample

    @property
    def offset_ns(self) -> int:
        """Unix ns minus this host's ``local_clock`` ns, measured at start."""
        return self._offset_ns

    @property
    def correction_s(self) -> float:
        """The latest ``time_correction()`` (outlet clock to this host's), s."""
        return self._correction

    def start(self, start_ns: int | None = None) -> Self:
        """Open the inlet and measure the clock offsets; returns self. ``start_ns`` is unused."""
        if self.running:
            raise RuntimeError(f"device {self.info.name!r} is already running")
        self.resolve()
        pylsl = _pylsl()
        inlet = self._lsl_inlet
        try:
            inlet.open_stream(timeout=self._timeout_s)
        except pylsl.util.TimeoutError:
            raise LslStreamNotFound(
                f"LSL stream {self.info.name!r} found but could not be opened "
                f"within {self._timeout_s:g} s"
            ) from None
        self._reset_counters()
        self._pending = np.empty((0, self.info.n_channels), dtype=np.float32)
        self._offset_ns = unix_offset_ns(pylsl.local_clock)
        self._inlet = inlet
        self._update_correction(time.monotonic(), force=True)
        return self

    def stop(self) -> None:
        """Close the inlet (idempotent); samples not yet read are dropped."""
        inlet, self._inlet = self._inlet, None
        if inlet is not None:
            inlet.close_stream()

    def _update_correction(self, now: float, *, force: bool = False) -> None:
        if not force and now - self._correction_at < self._correction_every_s:
            return
        try:
            self._correction = float(
                self._inlet.time_correction(timeout=self._timeout_s if force else 0.05)
            )
        except Exception as exc:  # a timeout: keep the last estimate
            log.warning("LSL time_correction failed (%s); keeping %.6f s", exc, self._correction)
        self._correction_at = now

    def read(self, now_ns: int | None = None) -> list[DeviceChunk]:
        """The whole chunks received so far, oldest first (never blocks)."""
        if self._inlet is None:
            raise RuntimeError(f"device {self.info.name!r} is not running: call start()")
        self._update_correction(time.monotonic())
        blocks, stamps = [self._pending], [self._pending_ts]
        while True:
            data, ts = self._inlet.pull_chunk(timeout=0.0, max_samples=_PULL_MAX, as_numpy=True)
            if len(ts) == 0:
                break
            assert self._columns is not None
            blocks.append(np.asarray(data)[:, self._columns].astype(np.float32, copy=False))
            stamps.append(np.asarray(ts, dtype=np.float64))
            if len(ts) < _PULL_MAX:
                break
        data = np.concatenate(blocks) if len(blocks) > 1 else blocks[0]
        ts = np.concatenate(stamps) if len(stamps) > 1 else stamps[0]
        new_from = self._pending_ts.shape[0]
        breaks, fills = self._breaks(ts, new_from)
        n = chunk_samples(self._chunk_s, self.info.rate)
        out: list[DeviceChunk] = []
        i = 0
        while data.shape[0] - i >= 1:
            skip = fills.get(i, 0)
            stop = i + n
            at = int(np.searchsorted(breaks, i, side="right"))
            nxt = int(breaks[at]) if at < breaks.size else None
            if nxt is not None and nxt < stop:
                stop = nxt  # end at the gap; a short chunk
            elif stop > data.shape[0]:
                break  # not a whole chunk yet
            self._next_sample += skip
            self.samples_missing += skip
            out.append(
                DeviceChunk(
                    t0_ns=round((ts[i] + self._correction) * 1e9) + self._offset_ns,
                    first_sample=self._next_sample,
                    data=np.ascontiguousarray(data[i:stop]),
                )
            )
            self._next_sample += stop - i
            i = stop
        self._pending, self._pending_ts = data[i:], ts[i:]
        self._pending_fill = fills.get(i, 0) if i < data.shape[0] else 0
        return out

    def _breaks(self, ts: np.ndarray, new_from: int) -> tuple[np.ndarray, dict[int, int]]:
        """Indices > 0 where a chunk must start (after a gap or a step back), and the
        sample indices to skip before each gap (index 0 included); counts new ones."""
        fills: dict[int, int] = {0: self._pending_fill} if new_from and self._pending_fill else {}
        if ts.size == 0:
            return np.empty(0, dtype=np.intp), fills
        gap_s = self._gap_s if self._gap_s is not None else max(0.1, 5.0 / self.info.rate)
        prev = np.concatenate([[self._last_ts if self._last_ts is not None else ts[0]], ts[:-1]])
        if new_from:
            prev[0] = ts[0]  # pending samples were judged when they came
        step = ts - prev
        bad = np.flatnonzero((step > gap_s) | (step < 0))
        for j in bad[bad >= new_from]:
            if step[j] < 0:
                self.backwards += 1
                kind, count = "went back", self.backwards
                step[j] = -step[j]
            else:
                self.gaps += 1
                kind, count = "jumped", self.gaps
                fills[int(j)] = max(0, round(float(step[j]) * self.info.rate) - 1)
            if count <= _MAX_LOGS:
                log.warning(
                    "LSL %s: timestamp %s by %.1f ms at sample %d",
                    self.info.name,
                    kind,
                    step[j] * 1e3,
                    self._next_sample + int(j),
                )
        self._last_ts = float(ts[-1])
        return bad[bad > 0], fills
