"""``mimics features FILE``: the feature cores over a recording, one row per window.

Pure (no zenoh, no asyncio). Reads a CSV file (header row, numeric columns; the
rate must be given) or a WFDB record (``FILE`` ending ``.hea`` or ``.dat``; columns
name its signals, e.g. ``ECG=MLII``; the rate comes from the header when omitted),
runs :func:`services.acquisition.features.physio_offline` and prints an aligned
table (``-`` marks an invalid value, the flags follow the table) or, with
``as_json``, one JSON object per window (``null`` for invalid values). With
``peaks_out`` the R peaks go to a CSV file with columns ``time_s,sample``.

Every bad argument raises :class:`ValueError` with a one-line message for the CLI
to print.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TextIO

import numpy as np

from services.acquisition.features import ROLES, PhysioWindow, physio_offline

__all__ = ["load_recording", "main", "parse_columns"]


def parse_columns(text: str) -> dict[str, str]:
    """``"ECG=ECG,EDA=EDA"`` -> ``{"ECG": "ECG", "EDA": "EDA"}`` (roles upper-cased).

    Raises ValueError for an empty spec, an entry without ``=``, an unknown role
    or a role given twice.
    """
    out: dict[str, str] = {}
    for raw in str(text).split(","):
        entry = raw.strip()
        if not entry:
            continue
        role, sep, col = entry.partition("=")
        role, col = role.strip().upper(), col.strip()
        if not sep or not role or not col:
            raise ValueError(f"bad --columns entry {entry!r}: expected ROLE=column")
        if role not in ROLES:
            raise ValueError(f"unknown role {role!r} in --columns; expected {', '.join(ROLES)}")
        if role in out:
            raise ValueError(f"role {role} given twice in --columns")
        out[role] = col
    if not out:
        raise ValueError("--columns is empty: give ROLE=column[,ROLE=column...]")
    return out


def _positive(label: str, value: object) -> float:
    try:
        v = float(value) if not isinstance(value, bool | str | bytes) else math.nan  # type: ignore[arg-type]
    except (TypeError, ValueError):
        v = math.nan
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{label} must be a positive number, got {value!r}")
    return v


def load_recording(
    path: str | Path, *, rate: float | None, columns: Mapping[str, str]
) -> tuple[np.ndarray, float, dict[str, int]]:
    """``(data (n, k), rate, {role: column index})`` of a CSV file or a WFDB record."""
    p = Path(path)
    if not columns:
        raise ValueError("--columns is empty: give ROLE=column[,ROLE=column...]")
    roles = {str(r).upper(): c for r, c in columns.items()}
    for r in roles:
        if r not in ROLES:
            raise ValueError(f"unknown role {r!r} in --columns; expected {', '.join(ROLES)}")
    wanted = list(roles.values())
    if p.suffix.lower() in (".hea", ".dat"):
        from services.acquisition.devices.wfdb import read_record

        hea = p.with_suffix(".hea")
        if not hea.is_file():
            raise ValueError(f"file not found: {hea}")
        try:
            rec = read_record(hea)
        except FileNotFoundError as exc:
            raise ValueError(f"file not found: {exc.filename}") from None
        names = rec.signal_names
        for c in wanted:
            if c not in names:
                raise ValueError(f"{p}: no signal {c!r}; the record has {list(names)}")
        fs = rec.rate if rate is None else _positive("--rate", rate)
        if rate is not None and not math.isclose(fs, rec.rate):
            raise ValueError(f"--rate {fs:g} Hz disagrees with the record's {rec.rate:g} Hz")
        data = rec.physical[:, [names.index(c) for c in wanted]]
    else:
        if not p.is_file():
            raise ValueError(f"file not found: {p}")
        if rate is None:
            raise ValueError(f"{p}: a CSV file needs --rate HZ")
        fs = _positive("--rate", rate)
        from services.acquisition.devices.csvfile import read_csv_columns

        _, data = read_csv_columns(p, wanted)
    return data, fs, {r: i for i, r in enumerate(roles)}


def _fmt(v: float, ok: bool) -> str:
    if not ok:
        return "-"
    return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.0f}"


def _table(windows: list[PhysioWindow], out: TextIO) -> None:
    names = windows[0].names
    head = ["t_start_s", "t_end_s", *names]
    rows = [
        [f"{w.t_start_s:.2f}", f"{w.t_end_s:.2f}"]
        + [_fmt(v, ok) for v, ok in zip(w.values, w.valid, strict=True)]
        for w in windows
    ]
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    print("  ".join(h.rjust(wd) for h, wd in zip(head, widths, strict=True)), file=out)
    for r in rows:
        print("  ".join(c.rjust(wd) for c, wd in zip(r, widths, strict=True)), file=out)
    seen: dict[tuple[str, tuple[str, ...]], int] = {}
    for w in windows:
        for n, fl in zip(w.names, w.flags, strict=True):
            if fl:
                seen[(n, fl)] = seen.get((n, fl), 0) + 1
    grouped: dict[tuple[tuple[str, ...], int], list[str]] = {}
    for (n, fl), k in seen.items():
        grouped.setdefault((fl, k), []).append(n)
    for (fl, k), group in grouped.items():
        print(f"invalid ({k}/{len(windows)} windows, {','.join(fl)}): {' '.join(group)}", file=out)


def _json_lines(windows: list[PhysioWindow], out: TextIO) -> None:
    for w in windows:
        obj = {
            "t_start_s": w.t_start_s,
            "t_end_s": w.t_end_s,
            "names": list(w.names),
            "values": [v if ok else None for v, ok in zip(w.values, w.valid, strict=True)],
            "valid": list(w.valid),
            "flags": [list(f) for f in w.flags],
            "n_beats": w.n_beats,
            "n_scr": w.n_scr,
            "n_breaths": w.n_breaths,
        }
        print(json.dumps(obj, allow_nan=False), file=out)


def write_peaks(path: str | Path, peaks: np.ndarray, rate: float) -> None:
    """R peaks to a CSV file: header ``time_s,sample``, one row per peak."""
    p = Path(path)
    if p.parent and not p.parent.is_dir():
        raise ValueError(f"--peaks: directory not found: {p.parent}")
    with p.open("w", encoding="utf-8") as fh:
        fh.write("time_s,sample\n")
        for s in np.asarray(peaks, dtype=np.int64).tolist():
            fh.write(f"{s / rate:.6f},{s}\n")


def main(
    path: str | Path,
    *,
    rate: float | None = None,
    columns: Mapping[str, str] | str,
    window_s: float | None = None,
    step_s: float | None = None,
    as_json: bool = False,
    peaks_out: str | Path | None = None,
    rr_artefacts: str = "reject",
    out: TextIO | None = None,
) -> int:
    """Features of a recording, printed to ``out`` (default stdout); returns 0.

    ``columns`` is ``{role: column}`` or the ``--columns`` text. ``step_s``
    defaults to ``window_s``. Raises ValueError with a one-line message for a
    missing file, an unknown column or role, a bad rate, a window or step <= 0.
    """
    out = sys.stdout if out is None else out
    cols = parse_columns(columns) if isinstance(columns, str) else dict(columns)
    if window_s is not None:
        window_s = _positive("--window", window_s)
    if step_s is not None:
        if window_s is None:
            raise ValueError("--step needs --window")
        step_s = _positive("--step", step_s)
    tic = time.perf_counter()
    data, fs, channels = load_recording(path, rate=rate, columns=cols)
    res = physio_offline(
        data, fs, channels, window_s=window_s, step_s=step_s, rr_artefacts=rr_artefacts
    )
    elapsed = time.perf_counter() - tic
    duration = len(data) / fs
    if not res.windows:
        raise ValueError(f"the recording lasts {duration:.1f} s, less than --window {window_s:g} s")
    if as_json:
        _json_lines(res.windows, out)
    else:
        _table(res.windows, out)
    if peaks_out is not None:
        write_peaks(peaks_out, res.peaks, fs)
    summary = (
        f"features: {len(res.windows)} window(s), {len(res.peaks)} R peaks, "
        f"{duration:.1f} s at {fs:g} Hz in {elapsed:.2f} s"
        + (f"; peaks written to {peaks_out}" if peaks_out is not None else "")
    )
    print(summary, file=sys.stderr if as_json else out)
    return 0
