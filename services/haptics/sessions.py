"""Recorded sessions → one row of haptic parameters each, for ``mimics haptics-stats``.

A session is an MCAP recording made by ``mimics record`` / ``mimics up``. Its row:

- the mean over its trials (``haptics/trial`` with ``trial >= 0``) of every trial
  parameter (invalid values are NaN and left out of the mean);
- catching and placing efficiency: the mean of the session's period aggregates
  (``trial = -1``), NaN when it has none (the aggregates carry no ball counts, so
  periods are not weighted by their number of balls);
- grouping fields: ``session`` (the file name without extension), ``population`` and
  ``subject`` (from the first ``sim/subject`` message, "" when none), ``assistance``
  (``on`` when most ``haptics/assistance`` messages had the ``adaptive`` mode on,
  else ``off``), and every key of the recorder's metadata (``station``, …).

Reading is the shell part of the statistics; the numbers come from
:mod:`services.haptics.group_stats`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from common import messages as m
from common.features import PARAMETER_NAMES
from common.recording import METADATA_NAME, ReadReport, iter_records

__all__ = ["EFFICIENCIES", "session_row", "session_rows"]

EFFICIENCIES: tuple[str, ...] = ("catching_efficiency", "placing_efficiency")


def session_row(path: str | Path) -> dict[str, object]:
    """The row of one recording (see the module docstring); ValueError if unreadable."""
    p = Path(path)
    if not p.exists():
        raise ValueError(f"no such recording: {p}")
    report = ReadReport(str(p))
    trials: dict[str, list[float]] = {n: [] for n in PARAMETER_NAMES}
    periods: dict[str, list[float]] = {n: [] for n in EFFICIENCIES}
    assist_on = assist_all = 0
    latent: m.SubjectLatent | None = None
    n_trials = 0
    try:
        for rec in iter_records(p, report=report):
            if rec.key.endswith("/haptics/trial"):
                msg = _decode(rec.payload)
                if not isinstance(msg, m.TrialParameters):
                    continue
                target = trials if msg.trial >= 0 else periods
                n_trials += msg.trial >= 0
                for name, value in zip(msg.names, msg.values, strict=True):
                    if name in target:
                        target[name].append(value)
            elif rec.key.endswith("/haptics/assistance"):
                msg = _decode(rec.payload)
                if isinstance(msg, m.AssistanceState):
                    assist_all += 1
                    assist_on += "adaptive" in msg.mode.split(",")
            elif latent is None and rec.key.endswith("/sim/subject"):
                msg = _decode(rec.payload)
                if isinstance(msg, m.SubjectLatent):
                    latent = msg
    except Exception as exc:  # a file that is not an MCAP at all
        raise ValueError(f"{p}: not a readable recording ({exc})") from None
    row: dict[str, object] = dict(report.metadata.get(METADATA_NAME, {}))
    row.update(
        session=p.stem,
        population=latent.population if latent is not None else "",
        subject=latent.subject if latent is not None else "",
        assistance="on" if assist_all and assist_on * 2 > assist_all else "off",
        n_trials=n_trials,
    )
    for name, values in (*trials.items(), *periods.items()):
        x = np.asarray(values, dtype=float)
        x = x[np.isfinite(x)]
        row[name] = float(x.mean()) if len(x) else math.nan
    return row


def session_rows(paths: Sequence[str | Path]) -> list[dict[str, object]]:
    """:func:`session_row` of each path, in order."""
    if not paths:
        raise ValueError("no sessions given")
    return [session_row(p) for p in paths]


def _decode(payload: bytes) -> m.Message | None:
    try:
        return m.decode(payload)
    except m.MessageRejected:
        return None
