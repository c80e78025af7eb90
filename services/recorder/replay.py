"""Replay a recording onto the bus: every payload unchanged, on its own key, on time.

Timing follows the recorded receive times (``log_time``) divided by ``speed``,
scheduled against one target clock taken at the start, so that it does not drift
however long the file; ``fast=True`` publishes as fast as the network takes it.

Not losing the first records. A fresh zenoh session does not yet know who
subscribes, and a ``put`` made before it does goes nowhere. So one publisher per
key is declared up front (the keys come from the file's summary) and the replay
waits, for at most ``match_timeout_s`` (2 s), until each of them matches a
subscriber; keys nobody listens to are reported in ``ReplayReport.unmatched``.
While it runs, a replay holds the liveliness token ``health/replay`` of the station.
At the end it lingers ``linger_s`` before closing the session, because closing
right after a burst loses what zenoh still queues (``docs/notes/zenoh-python.md``).

Delivery. At recorded speed, keys whose key-table delivery is ``stream`` are
published with congestion DROP (as live, newest wins) and everything else with
BLOCK. With ``fast=True`` everything uses BLOCK: a replay faster than real time
would otherwise drop whatever a slow subscriber cannot take at once; BLOCK makes
the replay wait for the slowest subscriber instead.

``remap=("mimics/s1", "mimics/s2")`` moves the keys under one prefix to another,
so a recording can be replayed beside live data; keys outside it are replayed
unchanged (with a warning).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import signal
import sys
import time
from dataclasses import dataclass, field

from common.bus import Bus, BusUnavailable, Congestion, Publisher
from common.config import StationConfig
from common.keys import lookup
from common.recording import ReadReport, iter_records, summary

log = logging.getLogger("mimics.replay")

__all__ = ["ReplayReport", "congestion_for", "main", "remap_key", "replay"]

_YIELD_EVERY = 256  # records between turns given to the event loop when running behind


@dataclass(slots=True)
class ReplayReport:
    """What a replay did (filled in as it goes, so a progress printer can read it)."""

    path: str
    total: int = 0  # records in the file
    records: int = 0  # records published so far
    per_key: dict[str, int] = field(default_factory=dict)  # by destination key
    unmatched: list[str] = field(default_factory=list)  # keys nobody subscribed to at start
    stopped: bool = False  # ended early by ``stop``
    duration_s: float = 0.0  # from the first record to the last
    recorded_s: float = 0.0  # the recording's own span
    max_late_s: float = 0.0  # worst lateness against the target clock (timed replay)
    read: ReadReport | None = None
    started: float = 0.0  # time.monotonic() at the first record


def remap_key(key: str, remap: tuple[str, str] | None) -> str:
    """``key`` with its prefix ``remap[0]`` replaced by ``remap[1]`` (else unchanged)."""
    if remap is None:
        return key
    old, new = remap
    if key == old or key.startswith(old + "/"):
        return new + key[len(old) :]
    return key


def _check_remap(remap: tuple[str, str] | None) -> tuple[str, str] | None:
    if remap is None:
        return None
    old, new = (part.strip().strip("/") for part in remap)
    for part in (old, new):
        if not part or any(c in part for c in "*$?#"):
            raise ValueError(f"remap {remap!r}: prefixes must be plain keys, no wildcards")
    return old, new


def congestion_for(key: str, *, fast: bool = False) -> Congestion:
    """DROP for the key table's ``stream`` keys at recorded speed, BLOCK otherwise."""
    if fast:
        return "block"
    parts = key.split("/")
    for i in range(len(parts) - 1, 0, -1):
        try:
            row = lookup("/".join(parts[i:]))
        except ValueError:
            continue
        return "drop" if row.delivery == "stream" else "block"
    return "block"  # a key the table does not know: do not lose it


async def _pause(delay: float, stop: asyncio.Event) -> None:
    if delay > 0.05:  # long gaps: stay responsive to stop
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), delay)
    else:
        await asyncio.sleep(delay)


async def replay(
    config: StationConfig,
    path: str,
    *,
    speed: float = 1.0,
    fast: bool = False,
    remap: tuple[str, str] | None = None,
    stop: asyncio.Event | None = None,
    match_timeout_s: float = 2.0,
    linger_s: float = 0.5,
    report: ReplayReport | None = None,
) -> ReplayReport:
    """Publish every record of ``path`` on the bus of ``config`` (see the module doc).

    Raises ``FileNotFoundError`` and ``ValueError`` (bad speed or remap); a torn
    file is replayed as far as it can be read (``report.read`` says how far).
    """
    if not fast and not (speed > 0 and math.isfinite(speed)):
        raise ValueError(f"speed must be a positive number, got {speed}")
    remap = _check_remap(remap)
    stop = stop or asyncio.Event()
    report = report if report is not None else ReplayReport(str(path))
    keys = await _keys_of(path, remap, report)
    async with await Bus.open(config.zenoh) as bus:
        pubs = _Publishers(bus, remap, fast=fast)
        for key in keys:
            pubs.get(key)
        bus.token(config.keys().health("replay"))  # `mimics status` shows the replay
        await pubs.wait_matched(match_timeout_s, report)
        await _play(path, pubs, report, stop, speed=speed, fast=fast)
        if report.records:
            await asyncio.sleep(linger_s)  # let zenoh send what it still queues
    return report


async def _keys_of(path: str, remap: tuple[str, str] | None, report: ReplayReport) -> list[str]:
    """The recording's keys, from its summary (which also fills ``total`` and ``recorded_s``)."""
    summ = await asyncio.to_thread(summary, path)
    report.total = summ.messages
    report.recorded_s = summ.duration_s
    if summ.report is not None and summ.report.torn:
        log.warning("replay: %s", summ.report.describe())
    outside = [k for k in summ.keys if remap and remap_key(k, remap) == k]
    if outside:
        log.warning(
            "replay: %d keys are not under %s and keep their names: %s",
            len(outside),
            remap[0] if remap else "",
            ", ".join(outside[:5]),
        )
    return list(summ.keys)


class _Publishers:
    """One publisher per recorded key, declared on first use, on its remapped key."""

    def __init__(self, bus: Bus, remap: tuple[str, str] | None, *, fast: bool) -> None:
        self.bus, self.remap, self.fast = bus, remap, fast
        self.pubs: dict[str, Publisher] = {}

    def get(self, src: str) -> Publisher:
        pub = self.pubs.get(src)
        if pub is None:
            dst = remap_key(src, self.remap)
            congestion = congestion_for(dst, fast=self.fast)
            # fast = bulk: batching (express off) is what makes BLOCK quick
            pub = self.pubs[src] = self.bus.publisher(
                dst, None, congestion=congestion, express=False if self.fast else None
            )
        return pub

    async def wait_matched(self, timeout_s: float, report: ReplayReport) -> None:
        """Wait until each publisher has a subscriber; the ones left go to ``report``."""
        pubs = list(self.pubs.values())
        matched = await asyncio.gather(*(p.wait_matched(timeout_s) for p in pubs))
        report.unmatched = [p.key for p, ok in zip(pubs, matched, strict=True) if not ok]
        if report.unmatched:
            log.warning(
                "replay: no subscriber after %.1f s for %s",
                timeout_s,
                ", ".join(report.unmatched),
            )


class _Schedule:
    """Recorded time (``log_time``) over ``speed`` against one target clock taken at start."""

    def __init__(self, speed: float) -> None:
        self.loop = asyncio.get_running_loop()
        self.speed = speed
        self.t0 = self.loop.time()
        self.first_log: int | None = None

    async def wait(self, log_time_ns: int, stop: asyncio.Event, report: ReplayReport) -> bool:
        """Sleep until the record is due (or ``stop``); whether it had to sleep."""
        if self.first_log is None:
            self.first_log = log_time_ns
        target = self.t0 + (log_time_ns - self.first_log) / 1e9 / self.speed
        delay = target - self.loop.time()
        if delay > 0:
            await _pause(delay, stop)
            return True
        report.max_late_s = max(report.max_late_s, -delay)
        return False


async def _play(
    path: str,
    pubs: _Publishers,
    report: ReplayReport,
    stop: asyncio.Event,
    *,
    speed: float,
    fast: bool,
) -> None:
    """Publish the records in order, on time unless ``fast``, until the end or ``stop``."""
    read = report.read = ReadReport(str(path))
    schedule = _Schedule(speed)
    report.started = time.monotonic()
    since_yield = 0
    for rec in iter_records(path, report=read):
        if stop.is_set():
            report.stopped = True
            break
        if not fast and await schedule.wait(rec.log_time_ns, stop, report):
            since_yield = 0
            if stop.is_set():
                report.stopped = True
                break
        pub = pubs.get(rec.key)
        pub.put_bytes(rec.payload)
        report.records += 1
        report.per_key[pub.key] = report.per_key.get(pub.key, 0) + 1
        since_yield += 1
        if since_yield >= _YIELD_EVERY:  # let stop, progress and zenoh's wake-ups run
            since_yield = 0
            await asyncio.sleep(0)
    report.duration_s = schedule.loop.time() - schedule.t0


# ---------------------------------------------------------------------------
# For the CLI: `mimics replay FILE [--speed X | --fast] [--remap A=B]`
# ---------------------------------------------------------------------------


def _progress_line(report: ReplayReport, rate: float) -> str:
    if not report.started:
        return f"replay: waiting for subscribers ({report.total} records to go)"
    pct = 100.0 * report.records / report.total if report.total else 100.0
    return f"replay: {report.records}/{report.total} records ({pct:.1f} %), {rate:.0f} rec/s"


async def _print_progress(report: ReplayReport, interval_s: float = 2.0) -> None:
    last = 0
    while True:
        await asyncio.sleep(interval_s)
        print(_progress_line(report, (report.records - last) / interval_s), file=sys.stderr)
        last = report.records


def main(
    config: StationConfig,
    path: str,
    speed: float = 1.0,
    fast: bool = False,
    remap: tuple[str, str] | None = None,
) -> int:
    """Replay with progress on stderr; 0 done, 1 unreadable file, 2 bad arguments, 130 stopped."""

    async def run() -> int:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        report = ReplayReport(path)
        printer = loop.create_task(_print_progress(report))
        try:
            await replay(
                config, path, speed=speed, fast=fast, remap=remap, stop=stop, report=report
            )
        finally:
            printer.cancel()
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)
        how = "as fast as possible" if fast else f"at {speed:g}x"
        keys = len(report.per_key)
        line = (
            f"replay: {report.records} records on {keys} key{'' if keys == 1 else 's'} "
            f"in {report.duration_s:.1f} s "
            f"({how}) from {path}"
        )
        if report.read is not None and (report.read.torn or report.read.skipped_chunks):
            line += f"; {report.read.describe()}"
        if report.stopped:
            line += "; stopped before the end"
        print(line, file=sys.stderr)
        if report.stopped:
            return 130
        return 0 if report.records or not report.read or not report.read.error else 1

    try:
        return asyncio.run(run())
    except FileNotFoundError:
        print(f"mimics replay: {path}: no such file", file=sys.stderr)
        return 1
    except BusUnavailable as exc:
        hint = "" if str(exc).endswith("?") else "; is `mimics up` or a router running?"
        print(f"mimics replay: {exc}{hint} (or give --connect)", file=sys.stderr)
        return 1
    except ValueError as exc:
        print(f"mimics replay: {exc}", file=sys.stderr)
        return 2
