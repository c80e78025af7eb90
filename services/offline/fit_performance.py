"""``mimics fit-performance``: a lab's performance curve from its recorded sessions.

Reads sessions (MCAP recordings of ``mimics up``, or a CSV table of periods), fits the
curve with :func:`common.performance_fit.fit_curve` and writes it as JSON for the
estimator's and the RL agent's ``performance_curve`` setting.

From a recording, per task period: the level (``game/events`` ``PeriodStart``, kind
``task``), the balls (``features/performance``: ``balls``, ``caught_pct``,
``caught_placed_pct`` of its ``period`` window) and the person's answer
(``PreferenceAnswer``, with the options the question offered). A file is one session;
a period number that does not grow starts another (a bridge that ran twice). Periods
without balls are evidence only through their answer.

From a CSV: one row per period with the columns ``session``, ``level``, ``balls``,
``caught``, ``placed``, ``answer`` (empty: not answered) and optionally ``options``
(``harder|easier`` for the study's protocol; default all three), in period order.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import common.messages as m
from common.band import counts_of
from common.performance_fit import ANSWERS, CurveFit, PeriodReading, fit_curve

__all__ = ["fit_performance_main", "sessions_from_csv", "sessions_from_mcap"]

_KEYS = ("game/events", "features/performance")


class _Period:
    __slots__ = ("answer", "counts", "level", "options")

    def __init__(self, level: int) -> None:
        self.level = level
        self.counts: tuple[int, int, int] | None = None
        self.answer: str | None = None
        self.options: tuple[str, ...] = ANSWERS


def sessions_from_mcap(
    path: str | os.PathLike[str], levels: tuple[int, int] | None = None
) -> list[list[PeriodReading]]:
    """The sessions of one recording (see the module docstring). ValueError naming the
    file for a file that holds no readable record, a period whose answer is not among its
    options, and (with ``levels``) a session that announced other levels."""
    from common.recording import ReadReport, iter_records

    report = ReadReport(str(path))
    sessions: list[dict[int, _Period]] = []
    for rec in iter_records(path, report=report):
        if not rec.key.endswith(_KEYS):
            continue
        try:
            msg = m.decode(rec.payload)
        except m.MessageRejected:
            continue  # not ours to judge here: `mimics inspect` reports them
        if isinstance(msg, m.PeriodStart):
            if msg.kind != "task":
                continue
            if levels is not None and msg.levels is not None and msg.levels != tuple(levels):
                lo, hi = msg.levels
                raise ValueError(
                    f"{path}: the session's game has levels {lo}..{hi}, not "
                    f"{levels[0]}..{levels[1]} (--levels)"
                )
            if not sessions or msg.period <= max(sessions[-1], default=-1):
                sessions.append({})  # the period count started again: another session
            sessions[-1][msg.period] = _Period(msg.difficulty)
            continue
        period = sessions[-1].get(getattr(msg, "period", -1)) if sessions else None
        if period is None:
            continue
        if isinstance(msg, m.PreferenceAnswer):
            period.answer = msg.answer
            if msg.options:
                period.options = tuple(msg.options)
        elif (
            isinstance(msg, m.FeatureVector)
            and msg.family == "performance"
            and msg.window == "period"
        ):
            period.counts = counts_of(msg.as_dict())
    if report.records == 0:
        why = f": {report.error}" if report.error else ""
        raise ValueError(f"{path}: no readable record (not an MCAP recording?){why}")
    if report.torn:
        print(f"fit-performance: {path}: torn recording, read up to its last complete "
              f"record ({report.records} records)", file=sys.stderr)  # fmt: skip
    out = []
    for s in sessions:
        readings = []
        for k, p in sorted(s.items()):
            try:
                readings.append(PeriodReading(
                    float(p.level), *(p.counts or (0, 0, 0)), answer=p.answer,
                    options=p.options,
                ))  # fmt: skip
            except ValueError as exc:
                raise ValueError(f"{path}, period {k}: {exc}") from None
        if readings:
            out.append(readings)
    return out


def _count(row: dict[str, str | None], column: str) -> int:
    text = (row.get(column) or "").strip()
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"column {column}: expected a count, got {text!r}") from None
    if not (math.isfinite(value) and value == int(value)):
        raise ValueError(f"column {column}: expected a whole number, got {text!r}")
    return int(value)


def sessions_from_csv(path: str | os.PathLike[str]) -> list[list[PeriodReading]]:
    """The sessions of a CSV table of periods (see the module docstring); ValueError
    naming the file, line and column for anything it cannot read. Blank lines are
    skipped; a byte-order mark is allowed."""
    need = ("session", "level", "balls", "caught", "placed", "answer")
    sessions: dict[str, list[PeriodReading]] = {}
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.DictReader(f)
            missing = [c for c in need if c not in (reader.fieldnames or ())]
            if missing:
                raise ValueError(f"{path}: missing column(s) {', '.join(missing)}")
            for row in reader:
                try:
                    level_text = (row.get("level") or "").strip()
                    try:
                        level = float(level_text)
                    except ValueError:
                        raise ValueError(f"column level: expected a number, got "
                                         f"{level_text!r}") from None  # fmt: skip
                    answer = (row.get("answer") or "").strip() or None
                    opts = (row.get("options") or "").strip()
                    options = tuple(o.strip() for o in opts.split("|")) if opts else ANSWERS
                    reading = PeriodReading(
                        level, _count(row, "balls"), _count(row, "caught"),
                        _count(row, "placed"), answer=answer, options=options,
                    )  # fmt: skip
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"{path}, line {reader.line_num}: {exc}") from None
                sessions.setdefault(str(row["session"]), []).append(reading)
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except csv.Error as exc:
        raise ValueError(f"{path}: {exc}") from None
    return list(sessions.values())


def _read(paths: Sequence[str], levels: tuple[int, int]) -> list[list[PeriodReading]]:
    sessions: list[list[PeriodReading]] = []
    seen: set[Path] = set()
    for path in paths:
        p = Path(path)
        if not p.exists():
            raise ValueError(f"{path}: no such file")
        if not p.is_file():
            raise ValueError(f"{path}: not a file")
        if p.resolve() in seen:
            raise ValueError(f"{path}: given twice (its sessions would count twice)")
        seen.add(p.resolve())
        suffix = p.suffix.lower()
        if suffix == ".csv":
            sessions += sessions_from_csv(path)
        elif suffix == ".mcap":
            sessions += sessions_from_mcap(path, levels)
        else:
            raise ValueError(f"{path}: expected a .mcap recording or a .csv table")
    return sessions


def _falls(shift: float, se: float = math.nan) -> str:
    err = f" ± {se:.2f}" if math.isfinite(se) else ""
    when = "later" if shift >= 0 else "earlier"
    return f"falls {abs(shift):.2f}{err} levels {when} than the packaged curve"


def _report(fit: CurveFit, read: int) -> str:
    c, p = fit.curve.catch, fit.curve.place
    gain = fit.log_likelihood - fit.start_log_likelihood
    if not fit.converged:
        verdict = "the search did not converge (a bound or its budget): do not use this curve"
    elif fit.p_value < 0.05:
        verdict = (f"the packaged curve does not fit these sessions (p = {fit.p_value:.2g}): "
                   "use this one")  # fmt: skip
    else:
        verdict = (f"the packaged curve fits these sessions as well (p = {fit.p_value:.2g}): "
                   "keep it, or record more sessions")  # fmt: skip
    left = read - fit.sessions
    return "\n".join([
        f"{fit.sessions} sessions, {fit.periods} periods with balls ({fit.answered} answered)"
        + (f"; {left} session(s) without an answer left out" if left else "")
        + f"; fitted: {'one shift' if fit.free == 'shift' else 'all six parameters'}",
        f"catch  a {c[0]:.3f}  m {c[1]:+.3f}  s {c[2]:.3f}   "
        f"({_falls(fit.shift('catch'), fit.shift_se)})",
        f"place  a {p[0]:.3f}  m {p[1]:+.3f}  s {p[2]:.3f}   ({_falls(fit.shift('place'))})",
        f"log likelihood {fit.log_likelihood:.1f} (packaged curve {fit.start_log_likelihood:.1f}, "
        f"{gain:+.1f}; likelihood-ratio test, {fit.parameters} degree(s) of freedom)",
        verdict,
    ])  # fmt: skip


def _check_writable(out: str) -> None:
    parent = Path(out).resolve().parent
    if not parent.is_dir():
        raise ValueError(f"--out {out}: no directory {parent}")
    if not os.access(parent, os.W_OK) or (Path(out).exists() and not os.access(out, os.W_OK)):
        raise ValueError(f"--out {out}: not writable")


def fit_performance_main(args: argparse.Namespace) -> int:
    """``mimics fit-performance``; ValueError with a one-line message on bad input."""
    levels: tuple[int, int] = (int(args.levels[0]), int(args.levels[1]))
    if args.out:
        _check_writable(args.out)  # before the fit, not after it
    sessions = _read(args.files, levels)
    if not sessions:
        raise ValueError("no task period in the given files")
    t0 = time.perf_counter()

    def progress(evaluations: int, best: float) -> None:
        print(f"fit-performance: {evaluations} evaluations, log likelihood {best:.1f} "
              f"({time.perf_counter() - t0:.1f} s)", file=sys.stderr, flush=True)  # fmt: skip

    fit = fit_curve(sessions, levels, free=args.free, progress=progress)
    print(f"fit-performance: done in {time.perf_counter() - t0:.1f} s", file=sys.stderr,
          flush=True)  # fmt: skip
    if args.out:  # what the curve rests on goes with it; load() checks the levels
        fit.curve.save(args.out, fitted_by="mimics fit-performance", levels=list(levels),
                       sessions_read=len(sessions), **fit.as_dict())  # fmt: skip
    if args.json:
        doc = {**fit.as_dict(), "sessions_read": len(sessions), "out": args.out or None}
        print(json.dumps(doc, allow_nan=False))
    else:
        print(_report(fit, len(sessions)))
        if args.out:
            print(f"written to {args.out}: set performance_curve = {json.dumps(args.out)} in "
                  "[service.state_estimator] and [service.rl_agent]")  # fmt: skip
    return 0
