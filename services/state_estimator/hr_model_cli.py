"""``mimics hr-model fit`` and ``mimics hr-model predict``: the heart-rate model on a CSV.

The model and its identification are :mod:`services.state_estimator.hr_model`; this
module reads the recording's columns, prints and saves. ``fit`` identifies the model on
the first ``--identify-s`` seconds (the study's 13 minutes by default; 0: all of it),
predicts the rest with the parameters fixed, prints the parameters, R² of the fit, of
the whole recording and of the predicted part and the prediction residual's RMS, and
saves the model as versioned JSON (``--out``; no pickle). ``predict`` runs a saved model
on a recording and writes the predicted heart rate and the residual (recorded −
predicted) as CSV.

Every bad input is a :class:`ValueError` with one line (a missing column, a cell that
is no number, time that goes back or has a gap, a heart rate that is missing or out of
range, a recording too short for ``--identify-s``), which :func:`main` turns into the
CLI's :class:`~common.config.ConfigError` (``mimics: hr-model fit: …``, exit code 2).
Nothing is fitted on what the checks refuse.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from common.config import ConfigError
from services.state_estimator import hr_model as hm

__all__ = ["fit_main", "main", "predict_main", "read_columns"]

#: what each input column is called in the model file and on the command line
ROLES = {"time": "--time-column", "hr": "--hr-column", "power": "--power-column",
         "speed": "--speed-column"}  # fmt: skip
UNITS = {"hr_rest": "bpm", "k_speed": "bpm per speed unit", "k_accel": "bpm per speed unit",
         "k_power": "bpm/W", "k_fatigue_speed": "bpm per speed unit",
         "k_fatigue_power": "bpm/W"}  # fmt: skip


def read_columns(path: str | Path, columns: dict[str, str]) -> dict[str, np.ndarray]:
    """``{role: values}`` for ``columns`` (``{role: column name}``) of a CSV with a header.

    An empty cell, ``nan`` or ``NA`` is NaN (the recording's checks then refuse it);
    anything else that is not a number is a ValueError naming its line and column.
    """
    p = Path(path)
    try:
        with p.open(newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f)
            header = [h.strip() for h in next(reader, [])]
            if not header:
                raise ValueError(f"{p}: empty, no header line")
            missing = [c for c in columns.values() if c not in header]
            if missing:
                raise ValueError(f"{p}: no column {missing[0]!r} (columns: {', '.join(header)})")
            idx = {role: header.index(name) for role, name in columns.items()}
            data: dict[str, list[float]] = {role: [] for role in columns}
            for line, row in enumerate(reader, start=2):
                if not any(cell.strip() for cell in row):
                    continue
                if len(row) != len(header):
                    raise ValueError(f"{p} line {line}: {len(row)} cells, the header has "
                                     f"{len(header)}")  # fmt: skip
                for role, i in idx.items():
                    cell = row[i].strip()
                    if not cell or cell.lower() in ("nan", "na"):
                        data[role].append(math.nan)
                        continue
                    try:
                        data[role].append(float(cell))
                    except ValueError:
                        raise ValueError(f"{p} line {line}: column {columns[role]!r}: "
                                         f"{cell!r} is not a number") from None  # fmt: skip
    except FileNotFoundError:
        raise ValueError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise ValueError(f"{p}: a directory, not a CSV file") from None
    except UnicodeDecodeError:
        raise ValueError(f"{p}: not a UTF-8 text file") from None
    if not next(iter(data.values())):
        raise ValueError(f"{p}: no data rows after the header")
    return {role: np.asarray(v, dtype=np.float64) for role, v in data.items()}


def _finite(obj: Any) -> Any:
    if isinstance(obj, float):
        return None if not math.isfinite(obj) else obj
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def _r(x: float, digits: int = 3) -> str:
    return "–" if not math.isfinite(x) else f"{x:.{digits}f}"


def fit_main(args: argparse.Namespace, out: TextIO | None = None,
             err: TextIO | None = None) -> int:  # fmt: skip
    """``mimics hr-model fit``: identify, print, save (see the module docstring)."""
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    if not (args.power_column or args.speed_column):
        raise ValueError("give --power-column, --speed-column or both: the model needs an input")
    if not math.isfinite(args.identify_s) or args.identify_s < 0:
        raise ValueError(f"--identify-s {args.identify_s:g}: seconds, ≥ 0 (0: all of it)")
    columns = {"time": args.time_column, "hr": args.hr_column}
    if args.power_column:
        columns["power"] = args.power_column
    if args.speed_column:
        columns["speed"] = args.speed_column
    data = read_columns(args.file, columns)
    n = len(data["time"])

    def progress(generation: int, sse: float) -> None:
        print(f"hr-model fit: global search, generation {generation}, RMS error "
              f"{math.sqrt(sse / n_id):.2f} bpm", file=err, flush=True)  # fmt: skip

    ident = args.identify_s if args.identify_s > 0 else None
    n_id = n if ident is None else int(np.searchsorted(data["time"] - data["time"][0], ident))
    n_id = max(n_id, 1)
    import scipy.optimize  # noqa: F401  (imported before the clock starts)

    t0 = time.perf_counter()
    fit = hm.identify(data["time"], data["hr"], speed=data.get("speed"), power=data.get("power"),
                      identify_s=ident, seed=args.seed,
                      progress=None if args.no_progress or args.json else progress)  # fmt: skip
    seconds = time.perf_counter() - t0
    summary = fit.summary()
    summary["seconds"] = seconds
    doc = hm.model_document(fit.params, fit.inputs, columns=columns, source=str(args.file),
                            fit={k: v for k, v in summary.items() if k != "params"})  # fmt: skip
    if args.out:
        path = Path(args.out)
        try:
            path.write_text(json.dumps(_finite(doc), indent=2, allow_nan=False) + "\n",
                            encoding="utf-8")  # fmt: skip
        except OSError as exc:
            raise ValueError(f"--out {path}: {exc.strerror or exc}") from None
    if args.json:
        print(json.dumps(_finite({**summary, "file": str(args.file), "model": args.out}),
                         indent=2, allow_nan=False), file=out)  # fmt: skip
        return 0
    active = hm.active_names(fit.inputs)
    print(f"{args.file}: {n} samples every {fit.dt:g} s, inputs {', '.join(fit.inputs)}; "
          f"identified on the first {fit.identify_s:g} s ({fit.n_identify} samples)"
          + (f", predicted {n - fit.n_identify} samples" if fit.n_identify < n else ""),
          file=out)  # fmt: skip
    print("parameters:", file=out)
    for name, value in fit.params.as_dict().items():
        if name in active:
            unit = UNITS.get(name, "s")
            flag = "  (on its search bound)" if name in fit.at_bounds else ""
            print(f"  {name:<17} {value:>12.5g}  {unit}{flag}", file=out)
    off = [n for n in hm.PARAM_NAMES if n not in active]
    if off:
        print(f"  (not identified, input absent: {', '.join(off)})", file=out)
    print(f"R² identified part {_r(fit.r2_identify)}, whole recording {_r(fit.r2_whole)}, "
          f"predicted part {_r(fit.r2_predicted)}", file=out)  # fmt: skip
    if fit.n_identify < n:
        print(
            f"prediction residual (recorded − predicted) RMS {_r(fit.rms_predicted, 2)} bpm "
            f"over the predicted part; fit RMS {_r(fit.rms_identify, 2)} bpm",
            file=out,
        )
    else:
        print(f"fit residual RMS {_r(fit.rms_identify, 2)} bpm (the whole recording was "
              "identified: nothing predicted)", file=out)  # fmt: skip
    print(f"identification: {fit.generations} generations of the global search, "
          f"{fit.evaluations} simulations, {seconds:.2f} s", file=out)  # fmt: skip
    if args.out:
        print(f"saved {args.out}", file=out)
    return 0


def load_model(path: str | Path) -> dict[str, Any]:
    """A model file's document (checked by :func:`hr_model.read_model_document`)."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{p}: {exc}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: not JSON ({exc.msg}, line {exc.lineno})") from None
    try:
        hm.read_model_document(doc)
    except ValueError as exc:
        raise ValueError(f"{p}: {exc}") from None
    return doc  # type: ignore[no-any-return]


def predict_main(args: argparse.Namespace, out: TextIO | None = None,
                 err: TextIO | None = None) -> int:  # fmt: skip
    """``mimics hr-model predict``: a saved model on a recording (see the module docstring)."""
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    doc = load_model(args.model)
    params, inputs = hm.read_model_document(doc)
    saved = doc.get("columns") if isinstance(doc.get("columns"), dict) else {}
    columns: dict[str, str] = {}
    for role, flag in ROLES.items():
        given = getattr(args, flag.removeprefix("--").replace("-", "_"))
        if role in ("power", "speed") and role not in inputs:
            if given:
                raise ValueError(f"{flag}: the model has no {role} input (its inputs: "
                                 f"{', '.join(inputs)})")  # fmt: skip
            continue
        if role == "hr" and args.no_hr:
            continue
        name = given or saved.get(role)
        if not name:
            raise ValueError(f"give {flag}: the model does not name its column")
        columns[role] = str(name)
    try:
        data = read_columns(args.file, columns)
    except ValueError as exc:
        if "hr" in columns and f"no column {columns['hr']!r}" in str(exc):
            raise ValueError(f"{exc}; --no-hr predicts without a heart rate") from None
        raise
    hr = data.get("hr")
    dt = hm.check_recording(data["time"], hr, speed=data.get("speed"), power=data.get("power"))
    pred = hm.simulate(params, dt, speed=data.get("speed"), power=data.get("power"))
    figures: dict[str, Any] = {"file": str(args.file), "model": str(args.model),
                               "samples": len(pred), "dt": dt}  # fmt: skip
    header = ["time", "hr_predicted"]
    cols = [data["time"], pred]
    if hr is not None:
        resid = hr - pred
        figures.update(r2=hm.r_squared(hr, pred), rms_residual=float(np.sqrt(np.mean(resid**2))),
                       mean_residual=float(np.mean(resid)))  # fmt: skip
        header += ["hr", "residual"]
        cols += [hr, resid]
    try:
        sink = open(args.out, "w", newline="", encoding="utf-8") if args.out else out  # noqa: SIM115
    except OSError as exc:
        raise ValueError(f"--out {args.out}: {exc.strerror or exc}") from None
    try:
        w = csv.writer(sink, lineterminator="\n")
        w.writerow(header)
        for row in zip(*cols, strict=True):
            w.writerow([f"{x:.6g}" if i == 0 else f"{x:.3f}" for i, x in enumerate(row)])
    finally:
        if args.out:
            sink.close()
    where = out if args.out else err
    if args.json:
        print(json.dumps(_finite(figures), allow_nan=False), file=where)
    elif hr is not None:
        print(f"{args.file}: {len(pred)} samples; R² {_r(figures['r2'])}, residual (recorded − "
              f"predicted) RMS {_r(figures['rms_residual'], 2)} bpm, mean "
              f"{_r(figures['mean_residual'], 2)} bpm"
              + (f"; wrote {args.out}" if args.out else ""), file=where)  # fmt: skip
    else:
        print(f"{args.file}: {len(pred)} samples predicted"
              + (f"; wrote {args.out}" if args.out else ""), file=where)  # fmt: skip
    return 0


def main(args: argparse.Namespace) -> int:
    """``mimics hr-model ACTION``: a bad input is a one-line ConfigError (exit code 2)."""
    action = args.hr_model_command
    run = {"fit": fit_main, "predict": predict_main}[action]
    try:
        return run(args)
    except ValueError as exc:
        raise ConfigError(f"hr-model {action}: {exc}") from None
