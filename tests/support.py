"""Helpers for tests: paths, free ports, child processes with this repo importable."""

from __future__ import annotations

import asyncio
import os
import socket
import subprocess
import sys
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
#: the real recordings the tests and benchmarks read (sources and licences: tests/data/README.md)
DATA = REPO / "tests" / "data"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def python_env() -> dict[str, str]:
    """Environment for child processes: this repo importable, output unbuffered."""
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def spawn(*args: str, **kwargs: object) -> subprocess.Popen[bytes]:
    """Start ``python -m …`` (or any module) as a child process of the test."""
    return subprocess.Popen(  # type: ignore[call-overload]
        [sys.executable, *args], env=python_env(), cwd=REPO, **kwargs
    )


async def drive_station(
    argv: list[str],
    endpoint: str,
    keys: Any,
    on_task_start: Callable[[Any, Any], Awaitable[Any]],
) -> tuple[int, str, dict[int, Any]]:
    """Run ``mimics up`` (``argv``) to its end, calling ``on_task_start(bus, start)`` at each
    task period's ``PeriodStart`` as an operator at a console would (the end-to-end station
    tests switch controllers this way). Returns the exit code, stderr, and what each call
    returned by period (None returns are left out)."""
    from common import messages as m
    from common.bus import Bus
    from common.config import ZenohSettings

    proc = await asyncio.create_subprocess_exec(
        *argv, cwd=REPO, env=python_env(), stderr=asyncio.subprocess.PIPE
    )
    err = asyncio.create_task(proc.stderr.read())  # type: ignore[union-attr]
    results: dict[int, Any] = {}
    try:
        settings = ZenohSettings(connect=(endpoint,), wait_for_router=True)
        async with await Bus.open(settings) as bus:
            events = bus.subscribe(keys.game_events(), m.GameEvent)
            done = asyncio.create_task(proc.wait())
            while not done.done():
                nxt = asyncio.create_task(events.next(1e6))
                finished, _ = await asyncio.wait({nxt, done}, return_when=asyncio.FIRST_COMPLETED)
                if nxt not in finished:
                    nxt.cancel()
                    break
                ev = nxt.result()
                if isinstance(ev, m.PeriodStart) and ev.kind == "task":
                    got = await on_task_start(bus, ev)
                    if got is not None:
                        results[ev.period] = got
            code = await asyncio.wait_for(done, 60)
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
    return code, (await err).decode(errors="replace"), results
