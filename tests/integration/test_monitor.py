"""The monitor over real zenoh: a station's messages end up in a readable .rrd; sinks guarded."""

from __future__ import annotations

import asyncio
import socket
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rerun as rr

from common import messages as m
from common.bus import Bus, IncomingQuery
from common.config import ConfigError, StationConfig, load
from common.keys import Keys
from common.service import run_service
from services.monitor.rerun_log import read_rrd
from services.monitor.service import Monitor, MonitorSettings, viewer_address, viewer_url
from tests.support import free_port

RATE = 250.0
CHANNELS = ["ecg", "eda", "resp", "temp"]
UNITS = ["mV", "uS", "a.u.", "degC"]
T0 = 1_700_000_000_000_000_000


def monitor_config(prefix: str, endpoint: str, *monitor: str) -> StationConfig:
    """The test station (as the ``station`` fixture) plus ``service.monitor.*`` overrides."""
    return load(
        None,
        [f'prefix="{prefix}"', f'zenoh.connect=["{endpoint}"]', "up.stats_interval_s=1.0",
         *(f"service.monitor.{o}" for o in monitor)],
    )


def chunk(k: int, n: int = 32) -> m.SampleChunk:
    first = k * n
    t = (first + np.arange(n)) / RATE
    data = np.stack([np.sin(2 * np.pi * (c + 1) * t) + 10 * c for c in range(4)], 1)
    return m.SampleChunk(device="physio", t0_ns=T0 + round(first * 1e9 / RATE), rate=RATE,
                         first_sample=first, data=m.NDArray.from_numpy(data.astype("<f4")))


async def start_monitor(bus: Bus, config: StationConfig) -> tuple[asyncio.Task[int],
                                                                 asyncio.Event]:
    """Run the monitor in-process; return once its health token is up."""
    k = config.keys()
    stop = asyncio.Event()
    watch = bus.watch_alive(k.health("monitor"))
    runner = asyncio.create_task(run_service(Monitor, config, stop=stop, install_signals=False))
    while True:
        got = await asyncio.wait_for(watch.next(), 15)
        if got == (k.health("monitor"), True):
            break
    watch.close()
    return runner, stop


async def monitor_figures(bus: Bus, k: Keys) -> dict[str, str]:
    replies = await bus.query(k.control("monitor"), m.ControlReply, timeout=2)
    assert replies and replies[0].message is not None, replies
    return replies[0].message.settings


async def wait_for_figure(bus: Bus, k: Keys, name: str, at_least: int,
                          timeout: float = 15.0) -> dict[str, str]:
    """Poll control/monitor until figure ``name`` reaches ``at_least`` (or fail at the deadline)."""
    deadline = time.monotonic() + timeout
    while True:
        figures = await monitor_figures(bus, k)
        if int(figures[name]) >= at_least:
            return figures
        assert time.monotonic() < deadline, f"{name} stuck at {figures[name]} < {at_least}"
        await asyncio.sleep(0.02)  # poll pacing, bounded by the deadline above


async def test_monitor_logs_a_station_to_rrd(
    bus: Bus, prefix: str, endpoint: str, tmp_path: Path
) -> None:
    """Chunks (named by the info queryable), features, states and events reach the .rrd."""
    path = tmp_path / "station.rrd"
    config = monitor_config(prefix, endpoint, f'save="{path}"')
    k = config.keys()
    info = m.StreamInfo(device="physio", kind="physio", source="sim", rate=RATE,
                        channels=CHANNELS, units=UNITS)
    asked: list[str] = []

    async def serve_info(q: IncomingQuery) -> m.Message:
        asked.append(q.key)
        return info

    bus.serve(k.info("physio"), serve_info)
    runner, stop = await start_monitor(bus, config)

    raw = bus.publisher(k.raw("physio"), m.SampleChunk, congestion="block")
    feats = bus.publisher(k.features("physio"), m.FeatureVector, congestion="block")
    state = bus.publisher(k.state("lda"), m.UserState, congestion="block")
    events = bus.publisher(k.game_events(), m.GameEvent, congestion="block")
    for pub in (raw, feats, state, events):
        assert await pub.wait_matched(5)

    chunks = [chunk(i) for i in range(8)]
    for c in chunks:
        raw.put(c)
    t_end = T0 + 60 * 10**9
    feats.put(m.FeatureVector(family="physio", window="period", t_start_ns=T0, t_end_ns=t_end,
                              names=["hr", "rmssd"], values=[71.5, float("nan")],
                              valid=[True, False], period=1))
    state.put(m.UserState(estimator="lda", period=1, label="optimal",
                          classes=["under", "optimal", "over"], probabilities=[0.2, 0.7, 0.1]))
    game: list[Any] = [
        m.PeriodStart(period=1, kind="task", difficulty=5, duration_s=60.0),
        m.Miss(ball=3, period=1),
        m.DifficultyApplied(period=1, level=6, previous=5, source="ada"),
    ]
    for e in game:
        events.put(e)
    # undecodable bytes and a message of the wrong type for its key: counted, not drawn
    feats.put_bytes(b"\xc1 not msgpack")
    events.put_bytes(m.encode(chunk(99)))

    n = len(chunks) + 1 + 1 + len(game)
    await wait_for_figure(bus, k, "logged", n)
    figures = await wait_for_figure(bus, k, "rejected", 2)
    assert figures["devices"] == "physio"
    stats = (await bus.query(k.stats("monitor"), m.ServiceStats, timeout=2))[0].message
    rejected = {s.key: s.rejected for s in stats.keys if s.rejected}
    assert rejected == {k.features("physio"): 1, k.game_events(): 1}

    stop.set()
    assert await asyncio.wait_for(runner, 10) == 0
    assert asked == [k.info("physio")]  # asked once, on the first chunk

    rows = read_rrd(path)
    for c, name in enumerate(CHANNELS):
        data = [r for r in rows[f"raw/physio/{name}"] if not r["static"]]
        assert [r["sample_time"] for r in data] == np.concatenate(
            [ch.times_ns() for ch in chunks]).tolist()
        np.testing.assert_array_equal(
            [r["Scalars:scalars"][0] for r in data],
            np.concatenate([ch.data.to_numpy()[:, c] for ch in chunks]).astype(np.float64))
    assert "| ecg | mV |" in rows["info/physio"][0]["TextDocument:text"][0]
    hr = [r for r in rows["features/physio/period/hr"] if r.get("Scalars:scalars")]
    assert [(r["time"], r["period"], r["Scalars:scalars"]) for r in hr] == [(t_end, 1, [71.5])]
    assert "features/physio/period/rmssd" not in rows
    assert rows["state/lda/label"][0]["TextLog:text"][0].startswith("period 1: optimal")
    assert [r["TextLog:text"][0].split()[0] for r in rows["game/events"]] == [
        "PeriodStart", "Miss", "DifficultyApplied"]
    assert [r["Scalars:scalars"] for r in rows["game/difficulty"]] == [[5.0], [6.0]]
    assert not any(k_.startswith("raw/physio/ch") for k_ in rows)


async def test_monitor_without_sink_refuses_to_start(
    router: Bus, prefix: str, endpoint: str
) -> None:
    """No save/serve/connect/spawn: a configuration error, exit 2, not watching in vain."""
    config = monitor_config(prefix, endpoint)
    assert await asyncio.wait_for(
        run_service(Monitor, config, stop=asyncio.Event(), install_signals=False), 15
    ) == 2


class SilentViewer:
    """A TCP port that accepts connections and never answers: a hung viewer."""

    def __init__(self) -> None:
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(8)
        self.port = self.sock.getsockname()[1]
        self.conns: list[socket.socket] = []
        self._thread = threading.Thread(target=self._accept, daemon=True)
        self._thread.start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            self.conns.append(conn)

    def close(self) -> None:
        self.sock.close()
        for c in self.conns:
            c.close()


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the footer may wait on the viewer
async def test_monitor_stops_promptly_with_a_hung_viewer(
    bus: Bus, prefix: str, endpoint: str, tmp_path: Path
) -> None:
    """A viewer that accepts and goes silent delays neither stop nor the data in the .rrd."""
    viewer = SilentViewer()
    try:
        path = tmp_path / "hung.rrd"
        url = f"rerun+http://127.0.0.1:{viewer.port}/proxy"
        config = monitor_config(prefix, endpoint, f'save="{path}"', f'connect="{url}"')
        k = config.keys()
        runner, stop = await start_monitor(bus, config)
        assert (await monitor_figures(bus, k))["sinks"].endswith(f"viewer {url}")
        raw = bus.publisher(k.raw("physio"), m.SampleChunk, congestion="block")
        assert await raw.wait_matched(5)
        for i in range(4):
            raw.put(chunk(i))
        await wait_for_figure(bus, k, "logged", 4)
        stopped_at = time.monotonic()
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0
        # run_service allows stop() 2 s; the monitor's budget is 1.4 s, plus closing the bus
        took = time.monotonic() - stopped_at
        print(f"stop took {took:.2f} s")
        assert took < 4.0
        data = [r for r in read_rrd(path)["raw/physio/ch0"] if not r["static"]]
        assert len(data) == 4 * 32
    finally:
        viewer.close()


async def test_monitor_serves_grpc_on_loopback(
    bus: Bus, prefix: str, endpoint: str
) -> None:
    """serve_port alone is a sink: a gRPC server on 127.0.0.1:PORT while the monitor runs."""
    port = free_port()
    config = monitor_config(prefix, endpoint, f"serve_port={port}")
    runner, stop = await start_monitor(bus, config)
    try:
        figures = await monitor_figures(bus, config.keys())
        assert figures["sinks"] == f"serving rerun+http://127.0.0.1:{port}/proxy"
        _, writer = await asyncio.wait_for(asyncio.open_connection("127.0.0.1", port), 5)
        writer.close()
        await writer.wait_closed()
    finally:
        stop.set()
        assert await asyncio.wait_for(runner, 10) == 0


async def test_monitor_with_only_a_dead_viewer_exits(
    router: Bus, prefix: str, endpoint: str
) -> None:
    """connect= to a port nobody listens on, and no other sink: exit code 1, not a hang."""
    url = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    config = monitor_config(prefix, endpoint, f'connect="{url}"')
    assert await asyncio.wait_for(
        run_service(Monitor, config, stop=asyncio.Event(), install_signals=False), 15
    ) == 1


async def test_monitor_survives_a_viewer_that_goes_away(
    bus: Bus, prefix: str, endpoint: str, tmp_path: Path
) -> None:
    """A live viewer (a rerun gRPC server) that closes mid-run: logging and stop carry on."""
    port = free_port()
    viewer = rr.RecordingStream("viewer", recording_id=uuid.uuid4())
    viewer.set_sinks(rr.GrpcServerSink(bind_ip="127.0.0.1", port=port))
    path = tmp_path / "gone.rrd"
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    config = monitor_config(prefix, endpoint, f'save="{path}"', f'connect="{url}"')
    k = config.keys()
    runner, stop = await start_monitor(bus, config)
    assert (await monitor_figures(bus, k))["sinks"].endswith(f"viewer {url}")
    raw = bus.publisher(k.raw("physio"), m.SampleChunk, congestion="block")
    assert await raw.wait_matched(5)
    raw.put(chunk(0))
    await wait_for_figure(bus, k, "logged", 1)
    viewer.disconnect()  # the viewer goes away
    for i in range(1, 4):
        raw.put(chunk(i))
    await wait_for_figure(bus, k, "logged", 4)
    stop.set()
    assert await asyncio.wait_for(runner, 10) == 0
    assert len([r for r in read_rrd(path)["raw/physio/ch0"] if not r["static"]]) == 4 * 32


def test_settings_check_ports_and_viewer_urls() -> None:
    """Bad ports and non-rerun URLs are config errors; http://HOST:PORT means its /proxy."""
    with pytest.raises(ConfigError, match="serve_port"):
        monitor_config("p", "tcp/127.0.0.1:1", "serve_port=70000").section(
            "monitor", MonitorSettings)
    with pytest.raises(ConfigError, match="connect"):
        monitor_config("p", "tcp/127.0.0.1:1", 'connect="tcp/127.0.0.1:9876"').section(
            "monitor", MonitorSettings)
    assert viewer_url("http://127.0.0.1:9876") == "rerun+http://127.0.0.1:9876/proxy"
    assert viewer_url("rerun+http://h:1/proxy") == "rerun+http://h:1/proxy"
    assert viewer_address("rerun+https://h.example/proxy") == ("h.example", 443)
