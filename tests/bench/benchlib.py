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
