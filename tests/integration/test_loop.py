"""The whole loop, end to end: `mimics up` with the bridge, the simulated game and every
service, one short session per controller, checked from the recording."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import defaultdict

import pytest

from common import messages as m
from tests.support import REPO, python_env


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# a short protocol: 10 s rest, 12 s task periods (EDA needs >= 10 s); the deadline leaves
# room for a ball still in play at a period's end (its performance waits for it, <= 5 s)
SESSION = {
    "rest_s": 10, "period_s": 12, "answer_timeout_s": 4, "deadline_s": 8,
}  # fmt: skip
#: task periods per controller: two where the second period's path matters (the protocol's
#: moves; the RL agent's first reward), one for ada (its verdict and command are per period)
PERIODS = {"protocol": 2, "ada": 1, "rl": 2}


@pytest.mark.parametrize("controller", ["protocol", "ada", "rl"])
def test_the_loop_closes(controller: str, prefix: str, endpoint: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Events flow; each task period has its three feature families; the estimator
    classifies; the active controller's commands are applied within the rules; the
    recording holds every key without seq gaps."""
    from common.recording import read_records

    mcap, rrd = tmp_path / "loop.mcap", tmp_path / "loop.rrd"
    # the protocol run is `make run`'s path too: the monitor on, every exit code checked
    monitor = str(rrd) if controller == "protocol" else ""
    n = PERIODS[controller]
    sets = [f"service.scenario_bridge.{k}={v}" for k, v in {**SESSION, "n_periods": n}.items()]
    port = _free_port()
    sets += [f"service.scenario_bridge.port={port}",
             f'service.sim_game.url="ws://127.0.0.1:{port}"']  # fmt: skip
    args = [sys.executable, "-m", "services.cli", "up", "--duration", "90", "--prefix", prefix,
            "--controller", controller, "--set", f"up.router={json.dumps(endpoint)}",
            "--set", f"up.record={json.dumps(str(mcap))}",
            "--set", f"up.monitor={json.dumps(monitor)}"]  # fmt: skip
    for s in sets:
        args += ["--set", s]
    out = subprocess.run(args, capture_output=True, text=True, timeout=150, env=python_env(),
                         cwd=REPO)  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    assert "session" in out.stderr and "ended" in out.stderr  # the game ended the session
    codes = {"recorder": 0, "scenario_bridge": 0, "acquisition": 0, "haptics": 0,
             "state_estimator": 0, "rl_agent": 0, "sim_game": 0}  # fmt: skip
    if monitor:
        codes = {"recorder": 0, "monitor": 0, **{k: v for k, v in codes.items() if k != "recorder"}}
    assert f"exit codes {json.dumps(codes)}" in out.stderr, out.stderr[-2000:]

    records, report = read_records(mcap)
    assert report.complete
    root = f"{prefix}/s1/"
    by_key: dict[str, list[m.Message]] = defaultdict(list)
    for r in records:
        by_key[r.key.removeprefix(root)].append(m.decode(r.payload))
    for key in ("game/events", "sim/subject", "raw/physio", "raw/haptic", "features/physio",
                "features/haptic", "features/performance", "haptics/trial", "state/fusion",
                "state/compact", "command/difficulty"):  # fmt: skip
        assert by_key.get(key), f"nothing recorded on {key}"

    # no seq gaps: per key, and per source on command/difficulty (one publisher each)
    for key, msgs in by_key.items():
        groups: dict[str, list[int]] = defaultdict(list)
        for msg in msgs:
            src = msg.source if isinstance(msg, m.DifficultyCommand) else ""
            groups[src].append(msg.seq)
        for src, seqs in groups.items():
            assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), (key, src, seqs[:20])
            assert seqs[0] == 0, (key, src)  # from the first message on

    # raw streams: every sample, in order (the amplifier's chunks, the 1 kHz robot's blocks)
    for key in ("raw/physio", "raw/haptic"):
        chunks = by_key[key]
        assert [c.first_sample for c in chunks] == [
            i * chunks[0].n_samples for i in range(len(chunks))], key  # fmt: skip
    assert by_key["raw/haptic"][0].n_samples == 20  # 20 ms blocks
    if monitor:
        from services.monitor.rerun_log import read_rrd

        entities = read_rrd(rrd)
        assert len(entities.get("sim/subject/heart_rate_bpm", [])) >= len(by_key["sim/subject"]) - 2
        assert "raw/physio/ECG" in entities  # channel names from the info/physio queryable

    events = by_key["game/events"]
    starts = [e for e in events if isinstance(e, m.PeriodStart)]
    tasks = list(range(1, n + 1))
    assert [(e.period, e.kind) for e in starts] == [(0, "rest")] + [(k, "task") for k in tasks]
    assert any(isinstance(e, m.Spawn) for e in events)
    assert [e.period for e in events if isinstance(e, m.PreferenceAnswer)] == tasks

    for family in ("physio", "haptic", "performance"):
        periods = {f.period for f in by_key[f"features/{family}"] if f.window == "period"}
        assert set(tasks) <= periods, (family, periods)
    verdicts = [s for s in by_key["state/fusion"] if s.period in tasks]
    assert len(verdicts) == n and all(v.label in ("too_easy", "too_hard") for v in verdicts)

    applied = [e for e in events if isinstance(e, m.DifficultyApplied)]
    assert [a.period for a in applied] == tasks
    for a in applied:
        assert a.source == controller, applied
        assert 1 <= a.level <= 7 and abs(a.level - a.previous) <= 2
        assert not a.held, a  # the active controller decided in time
    if controller == "ada":
        asked = {v.period: v.difficulty_delta for v in verdicts}
        assert all(a.level - a.previous in (asked[a.period], 0) for a in applied)
