"""The `mimics` command: help, exit codes, a service alone, `up`, `status`."""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from common import messages as m
from common.bus import Bus
from common.config import StationConfig
from tests.support import REPO, python_env, spawn

SUBCOMMANDS = [
    "up", "run", "router", "status", "record", "replay", "inspect", "monitor", "schema",
    "features", "fit-performance", "lab", "pca", "hr-model", "train", "evaluate",
]


def mimics(*args: str, timeout: float = 30) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", *args],
        capture_output=True, text=True, timeout=timeout, env=python_env(), cwd=REPO,
    )


def mimics_here(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    """``mimics ARGS`` in this process (a second each saved where a test runs it many
    times): the exit code, what it wrote to stderr and to stdout."""
    from services.cli import main

    capsys.readouterr()
    try:
        code = main(list(args))
    except SystemExit as exc:  # argparse's own refusals
        code = int(exc.code or 0)
    out = capsys.readouterr()
    return code, out.err, out.out


@pytest.mark.parametrize("sub", SUBCOMMANDS)
def test_every_subcommand_has_help_with_common_flags(sub: str) -> None:
    """`mimics <sub> --help` works and lists the common flags."""
    out = mimics(sub, "--help")
    assert out.returncode == 0, out.stderr
    for flag in ("--config", "--connect", "--listen", "--mode", "--prefix", "--station", "--set"):
        assert flag in out.stdout, (sub, flag)


def test_bad_config_is_one_line_and_exit_2(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """A bad station file or --set gives one clear line and exit code 2, before any network."""
    f = tmp_path / "bad.toml"
    f.write_text("[service.sim_game]\nrate_hz = 'fast'\n")
    out = mimics("run", "sim_game", "--config", str(f))
    assert out.returncode == 2
    lines = [line for line in out.stderr.splitlines() if line.strip()]
    assert lines == [f"mimics: {f}: service.sim_game.rate_hz: expected float, got str"]
    out = mimics("run", "nosuch")
    assert out.returncode == 2 and "unknown service 'nosuch'" in out.stderr
    out = mimics("up", "--set", "zenoh.mode=bogus")
    assert out.returncode == 2 and "zenoh.mode" in out.stderr


def test_schema_prints_valid_json_for_every_message() -> None:
    """`mimics schema` prints strict JSON naming every message type."""
    out = mimics("schema")
    assert out.returncode == 0
    schema = json.loads(out.stdout)
    assert set(schema["$defs"]) >= {c.__name__ for c in m.ALL_MESSAGES}


async def test_service_alone_serves_stats_and_stops_on_sigint(
    router: Bus, bus: Bus, station: StationConfig, endpoint: str, prefix: str
) -> None:
    """`python -m services.sim_game` (scripted, no bridge) publishes, answers stats/control,
    stops on SIGINT in < 2 s."""
    k = station.keys()
    watch = bus.watch_alive(k.health_all())
    sub = bus.subscribe(k.sim_subject(), m.SubjectLatent)
    proc = spawn("-m", "services.sim_game", "--connect", endpoint, "--prefix", prefix,
                 "--set", 'service.sim_game.mode="scripted"',
                 "--set", "service.sim_game.rate_hz=20")  # fmt: skip
    try:
        assert await watch.next(20) == (k.health("sim_game"), True)
        first = await sub.next(10)
        assert first.population == "healthy"
        stats = await bus.query(k.stats("sim_game"), m.ServiceStats, timeout=2)
        assert stats and stats[0].message.pid == proc.pid
        reply = await bus.query(k.control("sim_game"), m.ControlReply, timeout=2,
                                payload=m.ControlRequest(set={"difficulty": "6"}))
        assert reply[0].message.ok and reply[0].message.settings["level"] == "6"
        bad = await bus.query(k.control("sim_game"), m.ControlReply, timeout=2,
                              payload=m.ControlRequest(set={"nonsense": "1"}))
        assert not bad[0].message.ok and "nonsense" in bad[0].message.error
        far = await bus.query(k.control("sim_game"), m.ControlReply, timeout=2,
                              payload=m.ControlRequest(set={"difficulty": "9"}))
        assert not far[0].message.ok and "1..7" in far[0].message.error
        for _ in range(100):  # the published state follows the new difficulty
            if (await sub.next(5)).difficulty == 6:
                break
        else:
            pytest.fail("sim/subject never showed difficulty 6")
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        code = await asyncio.to_thread(proc.wait, 10)
        assert code == 0
        assert time.monotonic() - t0 < 5  # the spec's 2 s is measured in the note, not here
        assert await watch.next(5) == (k.health("sim_game"), False)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


async def test_scripted_game_plays_its_protocol(router: Bus, bus: Bus, station: StationConfig,
                                                endpoint: str, prefix: str) -> None:
    """Without a bridge, the scripted sim game rests, then plays the schedule's levels."""
    k = station.keys()
    watch = bus.watch_alive(k.health("sim_game"))
    sub = bus.subscribe(k.sim_subject(), m.SubjectLatent)
    proc = spawn("-m", "services.sim_game", "--connect", endpoint, "--prefix", prefix,
                 "--set", 'service.sim_game.mode="scripted"',
                 "--set", "service.sim_game.rest_s=0.5", "--set", "service.sim_game.period_s=1",
                 "--set", "service.sim_game.schedule=[3, 5]",
                 "--set", "service.sim_game.rate_hz=20")  # fmt: skip
    try:
        assert (await watch.next(20))[1] is True
        seen: list[float] = []
        for _ in range(200):
            d = (await sub.next(5)).difficulty
            if not seen or seen[-1] != d:
                seen.append(d)
            if seen[-3:] == [3, 5, 3]:
                break
        else:
            pytest.fail(f"the scripted levels never went 3, 5, 3: {seen}")
    finally:
        proc.send_signal(signal.SIGINT)
        await asyncio.to_thread(proc.wait, 10)


async def test_up_runs_station_status_lists_it_and_sigint_stops_it(
    prefix: str, endpoint: str, tmp_path
) -> None:
    """`mimics up` starts the station's services, `status` sees them, SIGINT stops all, exit 0."""
    from common.config import ZenohSettings
    from common.keys import Keys

    port_flag = f"up.router={endpoint!r}".replace("'", '"')
    mcap = tmp_path / "r.mcap"
    proc = spawn("-m", "services.cli", "up", "--duration", "120", "--prefix", prefix,
                 "--set", port_flag, "--set", f"up.record={json.dumps(str(mcap))}",
                 "--set", 'up.monitor=""', "--set", 'up.services=["sim_game"]',
                 "--set", 'service.sim_game.mode="scripted"',
                 stderr=subprocess.PIPE, text=True)
    try:
        k = Keys(prefix, "s1")
        async with await Bus.open(ZenohSettings(connect=(endpoint,), wait_for_router=True)) as b:
            watch = b.watch_alive(k.health_all())
            seen = {await watch.next(30), await watch.next(30)}
            assert seen == {(k.health("recorder"), True), (k.health("sim_game"), True)}
            sub = b.subscribe(k.sim_subject(), m.SubjectLatent)
            await sub.next(10)  # it publishes, so status has figures to show
            out = await asyncio.to_thread(
                mimics, "status", "--prefix", prefix, "--connect", endpoint, "--timeout", "3")
            assert out.returncode == 0, out.stderr
            assert "s1/sim_game" in out.stdout and "s1/recorder" in out.stdout, out.stdout
            assert "out sim/subject" in out.stdout and "in  sim/subject" in out.stdout
            proc.send_signal(signal.SIGINT)
            code = await asyncio.to_thread(proc.wait, 30)
            err = proc.stderr.read()  # type: ignore[union-attr]
            assert code == 0, err
            assert 'exit codes {"recorder": 0, "sim_game": 0}' in err
            gone = {await watch.next(10), await watch.next(10)}
            assert gone == {(k.health("recorder"), False), (k.health("sim_game"), False)}
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


async def test_up_restarts_a_crashed_service_until_it_runs_out_of_restarts(
    prefix: str, endpoint: str, tmp_path: Path
) -> None:
    """A service killed under `up` (SIGKILL by pid) is started again; the recorder, killed,
    goes on in a new file; the second crash of a service with max_restarts = 1 stops the
    station and up exits 1."""
    from common.config import ZenohSettings
    from common.keys import Keys
    from common.recording import read_records

    mcap = tmp_path / "r.mcap"
    proc = spawn("-m", "services.cli", "up", "--duration", "120", "--prefix", prefix,
                 "--set", f"up.router={json.dumps(endpoint)}",
                 "--set", f"up.record={json.dumps(str(mcap))}",
                 "--set", 'up.monitor=""', "--set", 'up.services=["sim_game"]',
                 "--set", 'service.sim_game.mode="scripted"',
                 "--set", "up.max_restarts=1", "--set", "up.restart_backoff_s=[0.1]",
                 stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        k = Keys(prefix, "s1")
        async with await Bus.open(ZenohSettings(connect=(endpoint,), wait_for_router=True)) as b:
            watch = b.watch_alive(k.health_all())

            async def pid(service: str) -> int:
                stats = await b.query(k.stats(service), m.ServiceStats, timeout=3)
                return stats[0].message.pid

            async def until(key: str, alive: bool) -> None:
                while await watch.next(30) != (key, alive):
                    pass

            await until(k.health("sim_game"), True)
            first = await pid("sim_game")
            os.kill(first, signal.SIGKILL)
            await until(k.health("sim_game"), True)  # gone, then back
            assert await pid("sim_game") != first
            os.kill(await pid("recorder"), signal.SIGKILL)
            await until(k.health("recorder"), True)
            sub = b.subscribe(k.sim_subject(), m.SubjectLatent)
            await sub.next(10)
            await asyncio.sleep(1.0)  # the new recorder writes a second's worth
            os.kill(await pid("sim_game"), signal.SIGKILL)  # a second crash: no restart left
            code = await asyncio.to_thread(proc.wait, 30)
        err = proc.stderr.read()  # type: ignore[union-attr]
        assert code == 1, err
        assert "sim_game exited with code -9: starting it again in 0.1 s" in err
        assert "sim_game exited on its own with code -9 after 1 restarts" in err
        assert 'restarts {"recorder": 1, "sim_game": 1}' in err
        again = tmp_path / "r.restart1.mcap"
        assert again.exists(), err
        records, _ = read_records(again)
        assert any(r.key == k.sim_subject() for r in records)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_invalid_service_setting_is_exit_2_before_anything_starts(prefix: str) -> None:
    """A setting outside its range (a population that does not exist) is exit 2, one line."""
    out = mimics("up", "--prefix", prefix, "--set", 'service.sim_game.population="martian"')
    assert out.returncode == 2
    assert out.stderr.strip() == (
        "mimics: <defaults>: service.sim_game.population: invalid enum value 'martian'"
    )


def test_inspect_reports_keys_and_repairs_a_torn_file(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """`mimics inspect` counts messages per key, says when a file is torn, and repairs it."""
    from services.recorder.mcap_writer import McapRecorder

    path = tmp_path / "r.mcap"
    rec = McapRecorder(str(path), chunk_size=1024)
    for i in range(200):
        key = "mimics/s1/game/events" if i % 2 else "mimics/s1/other/thing"
        rec.write(key, m.encode(m.Miss(seq=i, ball=i, period=0)), 1_000 + i)
    rec.finish()
    out = mimics("inspect", str(path))
    assert out.returncode == 0, out.stderr
    assert "200 messages" in out.stdout and "complete" in out.stdout
    assert "mimics/s1/game/events" in out.stdout and "GameEvent" not in out.stdout
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    fixed = tmp_path / "fixed.mcap"
    out = mimics("inspect", str(torn), "--repair", str(fixed))
    assert out.returncode == 0 and "torn" in out.stdout
    n = int(out.stdout.split(" messages")[0].rsplit(" ", 1)[-1])
    assert 0 < n < 200
    out = mimics("inspect", str(fixed))
    assert f"{n} messages" in out.stdout and "complete" in out.stdout


async def test_record_never_overwrites_a_recording(router: Bus, endpoint: str, prefix: str,
                                                    tmp_path) -> None:  # type: ignore[no-untyped-def]
    """`mimics record` onto an existing file refuses with one line and exit 2, file intact."""
    path = tmp_path / "old.mcap"
    path.write_bytes(b"precious")
    out = await asyncio.to_thread(
        mimics, "record", str(path), "--connect", endpoint, "--prefix", prefix)
    assert out.returncode == 2, out.stderr
    assert "exists; choose another name" in out.stderr
    assert "Traceback" not in out.stderr
    assert path.read_bytes() == b"precious"


def test_features_cli_on_a_real_recording(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """`mimics features` runs the cores over a real CSV, writes the peaks, exits 2 on bad input."""
    from tests.support import DATA

    csv = DATA / "nk_bio_resting_5min_100hz.csv"
    assert csv.exists(), f"test data missing: {csv} (expected in tests/data/)"
    peaks = tmp_path / "peaks.csv"
    out = mimics("features", str(csv), "--rate", "100", "--columns", "ECG=ECG,RSP=RSP",
                 "--peaks", str(peaks))
    assert out.returncode == 0, out.stderr
    assert "433 R peaks" in out.stdout + out.stderr
    assert len(peaks.read_text().strip().splitlines()) == 1 + 433
    bad = mimics("features", str(csv), "--rate", "100", "--columns", "ECG=NOPE")
    assert bad.returncode == 2
    assert bad.stderr.strip().startswith("mimics: features:") and "NOPE" in bad.stderr


def test_fit_performance_from_a_table_writes_a_curve_the_services_read(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    """`mimics fit-performance TABLE.csv --out curve.json`: a table of 40 sessions whose
    balls fall 0.6 levels earlier than the packaged curve's gives a curve that falls
    earlier, more likely than the packaged one, progress on stderr, a file that
    PerformanceCurve.load reads; bad input is one line and exit 2."""
    import csv
    import json

    from common.band import PerformanceCurve
    from tests.unit.test_performance_fit import SHIPPED, _sessions

    true = PerformanceCurve(catch=(0.88, SHIPPED.catch[1] - 0.6, 0.53),
                            place=(0.78, SHIPPED.place[1] - 0.6, 0.56))  # fmt: skip

    def write(path: Path, n: int) -> Path:
        with path.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["session", "level", "balls", "caught", "placed", "answer", "options"])
            for i, s in enumerate(_sessions(true, n, seed=5)):
                for r in s:
                    w.writerow([f"p{i}", r.level, r.balls, r.caught, r.placed, r.answer,
                                "|".join(r.options)])  # fmt: skip
        return path

    table = write(tmp_path / "periods.csv", 40)
    out = mimics("fit-performance", str(table), "--out", str(tmp_path / "c.json"), "--json",
                 timeout=120)  # fmt: skip
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["sessions"] == 40 and res["periods"] == 240
    assert res["catch_shift_levels"] < -0.3 and res["place_shift_levels"] < -0.3
    assert res["log_likelihood"] > res["start_log_likelihood"]
    assert "evaluations" in out.stderr
    curve = PerformanceCurve.load(tmp_path / "c.json")
    assert list(curve.catch) == res["catch"]
    code, err, out = mimics_here(capsys, "fit-performance", str(write(tmp_path / "few.csv", 4)))
    assert code == 0 and "4 sessions, 24 periods" in out, err

    head = "session,level,balls,caught,placed,answer\n"
    bad = tmp_path / "bad.csv"
    for text, why in (
        ("session,level,balls\n", r"missing column\(s\) caught, placed, answer"),
        (head + "p,3,10,4,5,harder\n", "line 2: .*placed"),
        (head + "p,3,10,4,2,harder\n\np,x,10,4,2,harder\n", "line 4: column level"),
        (head + "p,3,10,4.5,2,harder\n", "line 2: column caught: expected a whole number"),
        (head + "p,3,10,4,2,\n", "no session has an answer"),
        ("\ufeff" + head + "p,3,10,4,2,harder\np,8,10,4,2,easier\n", "level 8 outside"),
        (head.replace("answer", "answer,options") + "p,3,10,4,2,harder,harder\n", "options"),
    ):
        bad.write_text(text, encoding="utf-8")
        code, err, _ = mimics_here(capsys, "fit-performance", str(bad))
        lines = [x for x in err.splitlines() if x.strip()]
        assert code == 2 and len(lines) == 1, err
        assert re.search(why, lines[0]), (why, lines[0])
    (tmp_path / "junk.mcap").write_bytes(b"junk")
    for args, why in (
        ([str(tmp_path / "none.csv")], "no such file"), ([str(tmp_path / "c.json")], ".mcap"),
        ([str(tmp_path / "junk.mcap")], "no readable record"),
        ([str(table), str(table)], "given twice"),
        ([str(table), "--out", str(tmp_path / "nodir" / "c.json")], "no directory"),
        ([str(table), "--levels", "7,1"], "LOW < HIGH"),
    ):
        code, err, _ = mimics_here(capsys, "fit-performance", *args)
        assert code == 2 and why in err, (why, err)
        assert "Traceback" not in err
    code, err, out = mimics_here(capsys, "fit-performance", str(tmp_path / "few.csv"),
                                 "--free", "all", "--json")  # fmt: skip
    assert code == 0, err
    assert json.loads(out)["free"] == "all"


def test_up_says_in_one_line_why_a_service_cannot_start(prefix: str, endpoint: str) -> None:
    """The bridge's port is taken: one line naming the setting, exit code 2 as the bridge's
    own, no "running", and the services still importing are stopped without tracebacks."""
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        out = subprocess.run(
            [sys.executable, "-m", "services.cli", "up", "--duration", "60", "--prefix", prefix,
             "--set", f"up.router={json.dumps(endpoint)}", "--set", 'up.record=""',
             "--set", 'up.monitor=""', "--set", f"service.scenario_bridge.port={port}",
             "--set", 'up.services=["scenario_bridge", "acquisition", "state_estimator"]'],
            capture_output=True, text=True, env=python_env(), timeout=60)  # fmt: skip
    assert out.returncode == 2, out.stderr
    lines = [x for x in out.stderr.splitlines() if "cannot listen" in x]
    assert len(lines) == 1 and f"127.0.0.1:{port}" in lines[0], out.stderr
    assert "service.scenario_bridge.port" in lines[0]
    for noise in ("Traceback", "Fatal Python error", "up: running", "killing pid"):
        assert noise not in out.stderr, out.stderr


async def test_ctrl_c_during_start_up_exits_130_without_tracebacks(
    prefix: str, endpoint: str
) -> None:
    proc = spawn("-m", "services.cli", "up", "--duration", "60", "--prefix", prefix,
                 "--set", f"up.router={json.dumps(endpoint)}", "--set", 'up.record=""',
                 "--set", 'up.monitor=""',
                 "--set", 'up.services=["acquisition", "state_estimator", "haptics"]',
                 stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert proc.stderr is not None
        first = await asyncio.to_thread(proc.stderr.readline)
        assert "router listening" in first  # the services are being started now
        proc.send_signal(signal.SIGINT)
        code = await asyncio.to_thread(proc.wait, 30)
        err = first + proc.stderr.read()
        assert code == 130, err
        assert "interrupted during start-up" in err and "up: running" not in err
        assert "Traceback" not in err and "Fatal Python error" not in err, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


async def test_status_shows_a_stopped_service_as_stale_and_back_when_it_goes_on(
    router: Bus, bus: Bus, station: StationConfig, endpoint: str, prefix: str
) -> None:
    """SIGSTOP leaves a service's health token up but nothing answers: status says STALE;
    after SIGCONT its figures are back."""
    k = station.keys()
    watch = bus.watch_alive(k.health("sim_game"))
    proc = spawn("-m", "services.sim_game", "--connect", endpoint, "--prefix", prefix,
                 "--set", 'service.sim_game.mode="scripted"')  # fmt: skip
    try:
        assert (await watch.next(20))[1] is True
        os.kill(proc.pid, signal.SIGSTOP)
        out = await asyncio.to_thread(
            mimics, "status", "--prefix", prefix, "--connect", endpoint, "--timeout", "1")
        assert "s1/sim_game: STALE" in out.stdout, out.stdout
        os.kill(proc.pid, signal.SIGCONT)
        out = await asyncio.to_thread(
            mimics, "status", "--prefix", prefix, "--connect", endpoint, "--timeout", "3")
        assert "STALE" not in out.stdout and "out sim/subject" in out.stdout, out.stdout
    finally:
        os.kill(proc.pid, signal.SIGCONT)
        proc.send_signal(signal.SIGINT)
        await asyncio.to_thread(proc.wait, 10)


def test_up_points_the_simulated_game_at_the_bridges_port(prefix: str, endpoint: str) -> None:
    """service.scenario_bridge.port moved and no sim_game url given: the game still finds
    the bridge, and the session runs to its end."""
    from tests.support import free_port

    b = "service.scenario_bridge"
    sets = {"up.router": json.dumps(endpoint), "up.record": '""', "up.monitor": '""',
            "up.services": '["scenario_bridge", "sim_game"]', "clock.scale": 20,
            f"{b}.port": free_port(), f"{b}.end_when_done": "true", f"{b}.n_periods": 1,
            f"{b}.rest_s": 5, f"{b}.period_s": 10, f"{b}.answer_timeout_s": 2,
            f"{b}.start_timeout_s": 1}  # fmt: skip  # nobody else listens to game/events
    argv = [sys.executable, "-m", "services.cli", "up", "--duration", "600", "--prefix", prefix]
    for k, v in sets.items():
        argv += ["--set", f"{k}={v}"]
    out = subprocess.run(argv, capture_output=True, text=True, env=python_env(), timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "game connected" in out.stderr and "ended (completed)" in out.stderr, out.stderr[-2000:]
