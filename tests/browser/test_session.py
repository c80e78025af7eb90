"""A person's whole short session in a browser: `mimics up --game browser --controller ada`
(the station without the simulated game: the pointer is the robot), the page opened at the
address `up` prints, balls caught and placed with real pointer input, the questions answered
with clicks, until the session ends and the station stops by itself. Checked from the
recording: the pointer's stream, the haptics service's trials from the person's movement,
every feature family, the estimator's verdicts, and ada deciding the level (the loop adapting
to the person). Real time (a person plays at the wall clock): ~30 s."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import time
from bisect import bisect_left, bisect_right
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest

from common import messages as m
from tests.browser.page import _state, catch_and_place
from tests.support import REPO, free_port, python_env

pytestmark = pytest.mark.browser

SESSION = {"rest_s": 4, "n_periods": 2, "period_s": 8, "answer_timeout_s": 6,
           "deadline_s": 8, "close_grace_s": 3, "seed": 5}  # fmt: skip
PREFIX = "browsersession"


def _listening(port: int, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise AssertionError(f"the bridge did not listen on {port} within {timeout} s")


@pytest.fixture(scope="module")
def session(browser: Any, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Run the station, play it in the browser, return what the recording and `up` said."""
    from common.recording import read_records

    tmp = tmp_path_factory.mktemp("browser-session")
    mcap = tmp / "session.mcap"
    port = free_port()
    sets = {**{f"service.scenario_bridge.{k}": v for k, v in SESSION.items()},
            "service.scenario_bridge.port": port,
            "service.state_estimator.deadline_s": 6,
            "up.router": json.dumps(f"tcp/127.0.0.1:{free_port()}"),
            "up.record": json.dumps(str(mcap)), "up.monitor": '""'}  # fmt: skip
    argv = [sys.executable, "-m", "services.cli", "up", "--game", "browser", "--controller",
            "ada", "--duration", "120", "--prefix", PREFIX]  # fmt: skip
    for k, v in sets.items():
        argv += ["--set", f"{k}={v}"]
    err = (tmp / "up.stderr").open("w+b")
    proc = subprocess.Popen(argv, cwd=REPO, env=python_env(), stderr=err)
    played: dict[str, int] = defaultdict(int)
    try:
        _listening(port, 30)
        browser.get(f"http://127.0.0.1:{port}/game")
        deadline = time.monotonic() + 90
        while proc.poll() is None and time.monotonic() < deadline:
            st = _state(browser) or {}
            if st.get("question"):
                browser.find_element("css selector",
                                     '#answers button[data-answer="harder"]').click()  # fmt: skip
                played["answered"] += 1
                time.sleep(0.3)
            elif st.get("phase") == "task":
                played["caught"] += catch_and_place(browser, timeout=2.0)
            else:
                time.sleep(0.1)
        browser.save_screenshot(str(Path("test-artifacts") / "session-end.png"))
        code = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err.seek(0)
    stderr = err.read().decode(errors="replace")
    by_key: dict[str, list[m.Message]] = defaultdict(list)
    records, report = read_records(mcap)
    for r in records:
        by_key[r.key.removeprefix(f"{PREFIX}/s1/")].append(m.decode(r.payload))
    return {"code": code, "stderr": stderr, "by_key": by_key, "complete": report.complete,
            "played": dict(played), "port": port}  # fmt: skip


def test_up_prints_the_addresses_and_the_session_ends_the_station(session: dict) -> None:
    port = session["port"]
    assert session["code"] == 0, session["stderr"][-3000:]
    assert f"play in a browser: http://127.0.0.1:{port}/game" in session["stderr"]
    assert f"http://127.0.0.1:{port}/console?token=" in session["stderr"]
    assert '"sim_game": 0' in session["stderr"].split("exit codes")[-1]  # the shadow, stopped
    assert session["complete"]


def test_the_person_played_and_the_loop_adapted_to_them(session: dict) -> None:
    """Their balls and answers reached the bus; ada classified each task period and decided
    the level from it; every family of features came per period, the haptic ones from the
    pointer's movement (trials with a measured path), and the pointer is on the recording."""
    by, played = session["by_key"], session["played"]
    assert played.get("caught", 0) >= 2 and played.get("answered") == 2, played
    events = by["game/events"]
    placed = [e for e in events if isinstance(e, m.Place) and e.success]
    assert len(placed) >= 1
    assert [e.period for e in events if isinstance(e, m.PreferenceAnswer)] == [1, 2]
    applied = [e for e in events if isinstance(e, m.DifficultyApplied) and e.period == 1]
    assert applied and applied[0].source == "ada" and not applied[0].held, applied
    verdicts = [s for s in by["state/fusion"] if s.period in (1, 2)]
    assert {v.period for v in verdicts} == {1, 2}
    assert any(c.source == "ada" for c in by["command/difficulty"])
    for family in ("physio", "haptic", "performance"):
        periods = {f.period for f in by[f"features/{family}"] if f.window == "period"}
        assert {1, 2} <= periods, (family, periods)
    trials = [t for t in by["haptics/trial"] if t.trial >= 0]
    assert trials, "no trial from the pointer"
    # the carry to the basket, measured from the pointer (a mouse has no force: flagged)
    paths = [dict(zip(t.names, t.values, strict=True))["transport_path_m"] for t in trials]
    assert any(math.isfinite(x) and x > 0.05 for x in paths), paths
    assert all(t.flags[t.names.index("reach_force_n")] == "not_measured" for t in trials)
    chunks = by["raw/pointer"]
    assert chunks and sum(c.n_samples for c in chunks) > 100


def test_the_amplifiers_subject_is_the_persons_shadow(session: dict) -> None:
    """sim_game in shadow mode: sim/subject recorded, its challenge moved by the person's
    balls (up after a miss, down after a catch: the last latent before each against the
    first 50 ms after, when nothing else that moves it came between)."""
    latents = sorted(session["by_key"]["sim/subject"], key=lambda x: x.t_ns)
    assert latents and all(x.subject.startswith("shadow-") for x in latents)
    moving = [e for e in session["by_key"]["game/events"] if isinstance(
        e, m.Catch | m.Miss | m.Place | m.DifficultyApplied | m.PeriodStart)]  # fmt: skip
    stamps = [x.t_ns for x in latents]
    right = wrong = 0
    for e in moving:
        i, j = bisect_left(stamps, e.t_ns) - 1, bisect_right(stamps, e.t_ns + 50_000_000)
        if not isinstance(e, m.Catch | m.Miss) or i < 0 or j >= len(latents):
            continue
        if any(stamps[i] < o.t_ns <= stamps[j] for o in moving if o is not e):
            continue
        moved = latents[j].challenge - latents[i].challenge
        moved *= 1 if isinstance(e, m.Miss) else -1
        right += moved > 0
        wrong += moved < 0
    assert right >= 1 and wrong == 0, (right, wrong)
