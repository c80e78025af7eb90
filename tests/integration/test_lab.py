"""A lab from `mimics lab init`: a TLS router with per-identity access control, attacked.

One lab (two stations) and one router (`mimics router --zenoh-config`) for the module: the
certificates take seconds to make. Every test joins with the identity files the command
wrote, as a lab's processes would, and checks what each identity can and cannot do.
"""

from __future__ import annotations

import asyncio
import json
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from common import messages as m
from common.bus import Bus, BusUnavailable
from common.config import ZenohSettings
from common.lab import check_private
from tests.support import free_port, python_env, spawn

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl")

PREFIX = "mimics"


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, int]]:
    """The lab's directory and its router's port (the router runs for the module)."""
    port = free_port()
    root = tmp_path_factory.mktemp("lab") / "lab"
    out = subprocess.run(
        [sys.executable, "-m", "services.cli", "lab", "init", str(root), "--stations",
         "bed1,bed2", "--router-host", "localhost", "--port", str(port),
         "--listen", f"tls/127.0.0.1:{port}"],
        capture_output=True, text=True, env=python_env(), timeout=120)  # fmt: skip
    assert out.returncode == 0, out.stderr
    router = spawn("-m", "services.cli", "router", "--zenoh-config",
                   str(root / "router" / "router.json5"),
                   stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert router.stderr is not None
        line = router.stderr.readline()
        assert "listening" in line, line + router.stderr.read()
        yield root, port
    finally:
        router.terminate()
        router.wait(10)


def _features(hr: float) -> m.FeatureVector:
    return m.FeatureVector(family="physio", window="period", t_start_ns=0, t_end_ns=1,
                           names=["hr"], values=[hr], valid=[True])  # fmt: skip


def _as(lab: tuple[Path, int], who: str) -> ZenohSettings:
    return ZenohSettings(mode="client", config_file=str(lab[0] / f"{who}.json5"))


async def _open(lab: tuple[Path, int], *who: str) -> list[Bus]:
    return [await Bus.open(_as(lab, w)) for w in who]


async def _close(*buses: Bus) -> None:
    for b in buses:
        await b.close()


def test_lab_init_writes_private_keys_and_no_secret_in_a_config(
    lab: tuple[Path, int],
) -> None:
    root, _ = lab
    keys = sorted(root.rglob("*-key.pem"))
    assert len(keys) == 1 + 1 + 2 * 11 + 1  # the CA, the router, 11 roles x 2, the admin
    for key in keys:
        check_private(key)  # mode 0600
    assert oct(root.stat().st_mode & 0o777) == "0o700"
    for config in root.rglob("*.json5"):
        assert "PRIVATE KEY" not in config.read_text()  # configs name files, never hold keys
    bridge = json.loads(
        "".join(x for x in (root / "bed1/scenario_bridge.json5").read_text().splitlines(True)
                if not x.startswith("//")))  # fmt: skip
    tls = bridge["transport"]["link"]["tls"]
    assert tls["enable_mtls"] and tls["connect_private_key"].endswith("scenario_bridge-key.pem")
    loose = root / "bed1" / "rl_agent-key.pem"
    loose.chmod(0o644)
    try:
        with pytest.raises(ValueError, match="chmod 600"):
            check_private(loose)
        with pytest.raises(BusUnavailable, match="readable by others"):  # refused before use
            asyncio.run(Bus.open(ZenohSettings(config_file=str(root / "bed1/rl_agent.json5"))))
    finally:
        loose.chmod(0o600)


async def test_only_the_right_senders_reach_a_station(lab: tuple[Path, int]) -> None:
    """Difficulty from the estimator, the agent and the station's operator only; game
    events from the bridge only; nothing from another station."""
    root = lab[0]
    bridge, est, rl, op1, op2, sim = await _open(
        lab, "bed1/scenario_bridge", "bed1/state_estimator", "bed1/rl_agent",
        "bed1/operator", "bed2/operator", "bed1/sim_game")  # fmt: skip
    try:
        key = f"{PREFIX}/bed1/command/difficulty"
        cmds = bridge.subscribe(key, m.DifficultyCommand)
        events = est.subscribe(f"{PREFIX}/bed1/game/events", m.GameEvent)
        senders = {
            "estimator": est.publisher(key, m.DifficultyCommand, congestion="block"),
            "rl": rl.publisher(key, m.DifficultyCommand, congestion="block"),
            "operator": op1.publisher(key, m.DifficultyCommand, congestion="block"),
            "bed2 operator": op2.publisher(key, m.DifficultyCommand, congestion="block"),
            "sim game": sim.publisher(key, m.DifficultyCommand, congestion="block"),
        }
        for name in ("estimator", "rl", "operator"):
            assert await senders[name].wait_matched(10), name
        for i, (name, pub) in enumerate(senders.items()):
            pub.put(m.DifficultyCommand(source="manual", level=1 + i, reason=name))
        ev_pubs = {
            "bridge": bridge.publisher(f"{PREFIX}/bed1/game/events", m.GameEvent,
                                       congestion="block"),
            "rl": rl.publisher(f"{PREFIX}/bed1/game/events", m.GameEvent, congestion="block"),
        }  # fmt: skip
        assert await ev_pubs["bridge"].wait_matched(10)
        ev_pubs["rl"].put(m.PeriodEnd(period=1, kind="task", difficulty=4))  # a forged period end
        ev_pubs["bridge"].put(m.Miss(ball=7, period=1))
        # the bridge's own event comes through; then every allowed command has arrived
        got_event = await events.next(10)
        got = sorted([(await cmds.next(10)).reason for _ in range(3)])
        assert got == ["estimator", "operator", "rl"]
        assert isinstance(got_event, m.Miss) and got_event.ball == 7
        await asyncio.sleep(0.5)  # what was refused would have come by now
        assert cmds.take_pending() == [] and events.take_pending() == []
    finally:
        await _close(bridge, est, rl, op1, op2, sim)
    assert root.exists()


async def test_one_station_cannot_read_or_ask_another(lab: tuple[Path, int]) -> None:
    """bed2's monitor subscribed to every station gets nothing of bed1 (what it gets is what
    reaches its session for its own station's subscription); bed2's operator cannot
    query bed1's control; bed1's agent cannot switch bed1's controller; the admin reads
    both stations' figures and publishes nothing."""
    src1, src2, mon2, op2, rl1, admin = await _open(
        lab, "bed1/acquisition", "bed2/acquisition", "bed2/monitor", "bed2/operator",
        "bed1/rl_agent", "admin/admin")  # fmt: skip
    try:
        spy = mon2.subscribe_raw(f"{PREFIX}/**")  # every station's keys, it asks for
        own = mon2.subscribe_raw(f"{PREFIX}/bed2/**")
        everything = admin.subscribe_raw(f"{PREFIX}/**")
        p1 = src1.publisher(f"{PREFIX}/bed1/features/physio", m.FeatureVector, congestion="block")
        p2 = src2.publisher(f"{PREFIX}/bed2/features/physio", m.FeatureVector, congestion="block")
        assert await p2.wait_matched(10) and await p1.wait_matched(10)  # the admin reads bed1
        for i in range(3):
            p1.put(_features(60.0 + i))
            p2.put(_features(70.0 + i))
        seen = [(await own.next(10)).key for _ in range(3)]
        assert seen == [f"{PREFIX}/bed2/features/physio"] * 3
        admin_keys = {(await everything.next(10)).key for _ in range(6)}
        assert admin_keys == {f"{PREFIX}/bed1/features/physio", f"{PREFIX}/bed2/features/physio"}
        await asyncio.sleep(0.3)
        spied = [x.key for x in spy.take_pending()]  # never bed1's
        assert spied == [f"{PREFIX}/bed2/features/physio"] * 3 and own.take_pending() == []

        async def answer(_q: object) -> m.Message:
            return m.ControlReply(service="scenario_bridge", ok=True)

        bridge1, = await _open(lab, "bed1/scenario_bridge")  # fmt: skip
        try:
            bridge1.serve(f"{PREFIX}/bed1/control/scenario_bridge", answer)
            op1, = await _open(lab, "bed1/operator")  # fmt: skip
            try:
                ok = await op1.query(f"{PREFIX}/bed1/control/scenario_bridge", m.ControlReply,
                                     timeout=5)  # fmt: skip
                assert ok and ok[0].message.ok  # the station's operator may
            finally:
                await _close(op1)
            for who in (op2, rl1, admin):
                refused = await who.query(f"{PREFIX}/bed1/control/scenario_bridge",
                                          m.ControlReply, timeout=1)  # fmt: skip
                assert refused == [], who
        finally:
            await _close(bridge1)
        est1, = await _open(lab, "bed1/state_estimator")  # fmt: skip
        try:
            reader = est1.subscribe(f"{PREFIX}/bed1/features/physio", m.FeatureVector)
            assert await p1.wait_matched(10)
            forged = admin.publisher(f"{PREFIX}/bed1/features/physio", m.FeatureVector,
                                     congestion="block")  # fmt: skip
            forged.put(_features(999.0))  # the admin reads; it may not publish
            await asyncio.sleep(0.3)
            p1.put(_features(61.0))
            assert (await reader.next(10)).values == [61.0]
            await asyncio.sleep(0.3)
            assert reader.take_pending() == []
        finally:
            await _close(est1)
    finally:
        await _close(src1, src2, mon2, op2, rl1, admin)


async def test_without_the_labs_certificate_nobody_joins(
    lab: tuple[Path, int], tmp_path: Path
) -> None:
    """Refused, each with its own reason: no certificate, plain TCP, another lab's CA,
    another lab's certificate; and a router that is down is told apart from all of them."""
    root, port = lab
    tls = {"root_ca_certificate": str(root / "ca.pem")}
    anonymous = tmp_path / "anonymous.json5"  # the right CA, no client certificate
    anonymous.write_text(json.dumps({"mode": "client",
                                     "connect": {"endpoints": [f"tls/localhost:{port}"]},
                                     "transport": {"link": {"tls": tls}}}))  # fmt: skip
    with pytest.raises(BusUnavailable, match="refused this identity's certificate"):
        await Bus.open(ZenohSettings(mode="client", config_file=str(anonymous)))
    with pytest.raises(BusUnavailable):  # plain TCP to the TLS port
        await Bus.open(ZenohSettings(mode="client", connect=(f"tcp/127.0.0.1:{port}",)))
    other = tmp_path / "other"  # a certificate from another lab's CA (made here: the
    # command itself is run by the module's fixture)
    from common.lab import init_lab
    from services.cli import lab_roles

    await asyncio.to_thread(init_lab, other, ["bed1"], lab_roles(), router_hosts=["localhost"],
                            port=port)  # fmt: skip
    with pytest.raises(BusUnavailable, match="not trusted by root_ca_certificate"):
        await Bus.open(ZenohSettings(mode="client", config_file=str(other / "bed1/operator.json5")))
    foreign = json.loads("".join(x for x in (other / "bed1/operator.json5").read_text()
                                 .splitlines(True) if not x.startswith("//")))  # fmt: skip
    foreign["transport"]["link"]["tls"]["root_ca_certificate"] = str(root / "ca.pem")
    impostor = tmp_path / "impostor.json5"
    impostor.write_text(json.dumps(foreign))
    with pytest.raises(BusUnavailable, match="refused this identity's certificate"):
        await Bus.open(ZenohSettings(mode="client", config_file=str(impostor)))
    down = (f"tls/localhost:{free_port()}",)  # the right identity, a router that is not there
    mine = str(root / "bed1/operator.json5")
    with pytest.raises(BusUnavailable, match="nothing answers on localhost"):
        await Bus.open(ZenohSettings(mode="client", config_file=mine, connect=down))


async def test_a_flood_from_an_authorised_client_costs_no_real_data(lab: tuple[Path, int]) -> None:
    """bed1's sim_game identity floods its own key with 2 kB of garbage as fast as it can
    for 3 s while the acquisition publishes raw/physio at 50 Hz (congestion DROP, as the
    service does): the recorder identity gets every chunk, in order (the router queues
    sample streams ahead of the virtual subject's key, whatever the flooder asked for), and
    at most SIMULATION_MAX_HZ puts a second of the flood (zenoh's downsampling, per link)."""
    import numpy as np

    from common.lab import SIMULATION_MAX_HZ

    rec, acq, bad = await _open(lab, "bed1/recorder", "bed1/acquisition", "bed1/sim_game")
    try:
        got = rec.subscribe_raw(f"{PREFIX}/bed1/**")
        raw = acq.publisher(f"{PREFIX}/bed1/raw/physio", m.SampleChunk, congestion="drop")
        flood = bad.publisher(f"{PREFIX}/bed1/sim/subject", m.SubjectLatent, congestion="drop")
        assert await raw.wait_matched(10) and await flood.wait_matched(10)
        nd = m.NDArray(dtype="<f4", shape=[5, 4], data=np.zeros((5, 4), np.float32).tobytes())
        loop = asyncio.get_running_loop()
        until = loop.time() + 3.0

        async def real() -> int:
            n = 0
            while loop.time() < until:
                raw.put(m.SampleChunk(device="physio", t0_ns=1, rate=256.0,
                                      first_sample=5 * n, data=nd))  # fmt: skip
                n += 1
                await asyncio.sleep(0.02)
            return n

        async def attack() -> int:
            n, junk = 0, b"\x00" * 2000
            while loop.time() < until:
                for _ in range(200):
                    flood.put_bytes(junk)
                n += 200
                await asyncio.sleep(0)
            return n

        sent, flooded = await asyncio.gather(real(), attack())
        seqs: list[int] = []
        junk_got = 0
        async with asyncio.timeout(10):
            while len(seqs) < sent:
                for sample in [await got.next(10), *got.take_pending()]:
                    if sample.key.endswith("/raw/physio"):
                        header = m.peek_header(sample.payload)
                        assert header is not None
                        seqs.append(header[1])
                    else:
                        junk_got += 1
        assert seqs == list(range(sent))  # every real chunk, in order: no seq gap
        assert flooded > 100_000 and junk_got > 0  # it was a flood, and some went through
        assert junk_got <= SIMULATION_MAX_HZ * 4  # capped at the router: 3 s and a margin
        print(f"\nflood: {flooded} puts in 3 s, {junk_got} passed the router; "
              f"raw/physio {sent} sent, {len(seqs)} received")  # fmt: skip
    finally:
        await _close(rec, acq, bad)


async def test_the_gait_robot_publishes_its_keys_only_and_only_the_operator_commands_it(
    lab: tuple[Path, int],
) -> None:
    """gait's identity reaches readers on raw/gait but not on command/difficulty; a gait
    command from an identity without the right (the sim game) never reaches the robot."""
    gait, op, sim = await _open(lab, "bed1/gait", "bed1/operator", "bed1/sim_game")
    try:
        raw = op.subscribe(f"{PREFIX}/bed1/raw/gait", m.SampleChunk)
        diff = op.subscribe(f"{PREFIX}/bed1/command/difficulty", m.DifficultyCommand)
        cmds = gait.subscribe(f"{PREFIX}/bed1/command/gait", m.GaitCommand)
        rows = gait.publisher(f"{PREFIX}/bed1/raw/gait", m.SampleChunk, congestion="block")
        forged = gait.publisher(
            f"{PREFIX}/bed1/command/difficulty", m.DifficultyCommand, congestion="block"
        )
        mine = op.publisher(f"{PREFIX}/bed1/command/gait", m.GaitCommand, congestion="block")
        theirs = sim.publisher(f"{PREFIX}/bed1/command/gait", m.GaitCommand, congestion="block")
        assert await rows.wait_matched(10) and await mine.wait_matched(10)
        theirs.put(m.GaitCommand(source="manual", speed_kmh=3.0, reason="sim game"))
        forged.put(m.DifficultyCommand(source="manual", level=9, reason="gait"))
        block = m.NDArray.from_numpy(np.zeros((4, 14), np.float32))
        rows.put(m.SampleChunk(device="gait", t0_ns=1, rate=200.0, first_sample=0, data=block))
        mine.put(m.GaitCommand(source="manual", speed_kmh=1.5, reason="operator"))
        assert (await raw.next(10)).device == "gait"
        assert (await cmds.next(10)).reason == "operator"
        await asyncio.sleep(0.5)  # what was refused would have come by now
        assert cmds.take_pending() == [] and diff.take_pending() == []
    finally:
        await _close(gait, op, sim)
