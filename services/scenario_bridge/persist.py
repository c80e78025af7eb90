"""The bridge's session on disk, so that a bridge started again (after a crash, by `up`'s
supervisor) resumes the session instead of starting a new one.

The file holds one JSON object: the session's and the arbiter's snapshots
(``session.py``, ``arbitration.py``), the session id, the counts of the running
periods' balls, the assistance modes last sent, and *when*: the session time at the
save and the station's wall time then (``common/clock.py``: every process of a station
shares that clock, where a scaled monotonic clock is its process's own). It is written
atomically (a temporary file renamed over it) whenever the session changes, so a
SIGKILL leaves the last state whole.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

VERSION = 1


def save(path: str | Path, state: dict[str, Any]) -> None:
    """Write ``state`` to ``path`` atomically (a reader sees the old or the new, whole)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump({"version": VERSION, **state}, f, allow_nan=False)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load(path: str | Path) -> dict[str, Any] | None:
    """The saved state, None if there is none; ValueError if it cannot be used."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise ValueError(f"{path}: cannot read: {exc}") from None
    try:
        state = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not a bridge state file: {exc}") from None
    if not isinstance(state, dict) or state.get("version") != VERSION:
        raise ValueError(f"{path}: not a bridge state file of version {VERSION}")
    return state
