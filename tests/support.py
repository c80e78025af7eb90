"""Helpers for tests: paths, free ports, child processes with this repo importable."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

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
