"""Helpers shared by the benchmarks: ports, medians, tables, strict JSON, the machine.

Imported as ``benchlib`` by scripts run as ``python tests/bench/<name>.py`` (their
folder is first on ``sys.path``).
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import os
import platform
import socket
import statistics
from pathlib import Path
from typing import Any


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def median(values: list[float]) -> float:
    vals = [v for v in values if v == v]  # drop NaN
    return statistics.median(vals) if vals else float("nan")


def table(header: list[str], rows: list[list[str]], left: int = 1) -> str:
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        out = [
            c.ljust(w) if i < left else c.rjust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ]
        return "| " + " | ".join(out) + " |"

    sep = (
        "|"
        + "|".join("-" * (w + 1) + (":" if i >= left else "-") for i, w in enumerate(widths))
        + "|"
    )
    return "\n".join([line(header), sep, *(line(r) for r in rows)])


def finite(obj: Any) -> Any:
    """NaN (a figure that could not be measured) as null, so the JSON is strict."""
    if isinstance(obj, float):
        return None if obj != obj else obj
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite(v) for v in obj]
    return obj


def write_json(path: str | Path, doc: dict[str, Any]) -> Path:
    """Strict JSON (NaN/inf → null) to ``path``, its directory made; says where."""
    import json

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(finite(doc), indent=2) + "\n", encoding="utf-8")
    print(f"wrote {out}")
    return out


def machine(packages: tuple[str, ...] = ("eclipse-zenoh", "msgspec", "numpy")) -> dict[str, Any]:
    """What the figures were measured on: CPU, Python, package versions, load."""
    cpu = ""
    with contextlib.suppress(OSError):
        for text in Path("/proc/cpuinfo").read_text().splitlines():
            if text.startswith("model name"):
                cpu = text.split(":", 1)[1].strip()
                break
    versions = {}
    for pkg in packages:
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            versions[pkg] = importlib.metadata.version(pkg)
    return dict(
        nproc=os.cpu_count(),
        usable_cpus=len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        cpu=cpu,
        platform=platform.platform(),
        python=platform.python_version(),
        versions=versions,
        loadavg_at_start=[round(x, 2) for x in os.getloadavg()],
    )


# ---------------------------------------------------------------------------
# Worker processes: every case runs in a spawned process, killed by pid on overrun
# ---------------------------------------------------------------------------


class CaseFailed(RuntimeError):
    """A case that timed out, died or raised in its worker."""


def worker_main(conn: Any, module: str, op: str, kwargs: dict[str, Any]) -> None:
    """The worker's entry: ``module.op(conn, **kwargs)``; an exception goes back as text."""
    import importlib
    import traceback

    try:
        getattr(importlib.import_module(module), op)(conn, **kwargs)
    except BaseException:
        with contextlib.suppress(Exception):
            conn.send({"error": traceback.format_exc()})
    finally:
        conn.close()


class Worker:
    """One spawned process running ``module.op``; killed by pid if it overruns.

    ``daemon=False`` for cases that start processes of their own (a daemon may not).
    """

    def __init__(self, module: str, op: str, *, daemon: bool = True, **kwargs: Any) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=worker_main, args=(child, module, op, kwargs), name=f"bench-{op}",
            daemon=daemon,
        )  # fmt: skip
        self.proc.start()
        child.close()

    def expect(self, what: str, timeout: float) -> Any:
        import time

        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not self.conn.poll(left):
                raise CaseFailed(f"timed out after {timeout:.0f} s waiting for {what!r}")
            try:
                msg = self.conn.recv()
            except EOFError:
                raise CaseFailed(f"worker died waiting for {what!r}") from None
            if "error" in msg:
                raise CaseFailed(msg["error"])
            if what in msg:
                return msg[what]

    def send(self, **msg: Any) -> None:
        with contextlib.suppress(OSError, ValueError):
            self.conn.send(msg)

    def kill(self) -> None:
        """SIGKILL the worker (and its process group, when it leads one)."""
        import signal

        pid = self.proc.pid
        if self.proc.is_alive() and pid is not None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                if os.getpgid(pid) == pid:
                    os.killpg(pid, signal.SIGKILL)
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        self.proc.join(5)

    def stop(self, timeout: float = 10.0) -> None:
        self.proc.join(timeout)
        if self.proc.is_alive():
            self.kill()
        self.conn.close()


def run_in_worker(
    module: str, op: str, timeout: float, *, daemon: bool = True, **kwargs: Any
) -> dict[str, Any] | None:
    """Run ``module.op`` in a fresh process and return its ``result`` (None if it failed)."""
    import sys

    w = Worker(module, op, daemon=daemon, **kwargs)
    try:
        return w.expect("result", timeout)  # type: ignore[no-any-return]
    except CaseFailed as exc:
        print(f"  ! {op}: {str(exc).strip().splitlines()[-1]}", file=sys.stderr, flush=True)
        w.kill()
        return None
    finally:
        w.stop()


# -- a lab's router, for the benchmarks that compare TLS + access control with TCP ---------

_REPO = Path(__file__).resolve().parents[2]


def _cli_env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(_REPO), "PYTHONUNBUFFERED": "1"}


def make_lab(root: Path, port: int) -> Path:
    """``mimics lab init`` for station bed1, its router on ``tls/127.0.0.1:port``."""
    import subprocess
    import sys

    lab = root / "lab"
    out = subprocess.run(
        [sys.executable, "-m", "services.cli", "lab", "init", str(lab), "--stations", "bed1",
         "--router-host", "localhost", "--port", str(port), "--listen", f"tls/127.0.0.1:{port}"],
        env=_cli_env(), cwd=_REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    if out.returncode != 0:
        raise RuntimeError(f"mimics lab init failed: {out.stderr.strip()}")
    return lab


def start_router(*args: str) -> Any:
    """``mimics router ARGS``, once it listens. Its stderr is read on to the end by a
    thread: a pipe nobody reads fills, and the router then blocks on its next log line."""
    import subprocess
    import sys
    import threading

    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "router", *args],
        env=_cli_env(), cwd=_REPO, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert proc.stderr is not None
    line = proc.stderr.readline()
    if "listening" not in line:
        raise RuntimeError(f"the router did not start: {line}{proc.stderr.read()}")
    threading.Thread(target=proc.stderr.read, daemon=True).start()
    return proc
