"""Pure reader of WFDB records (PhysioNet): ``.hea`` header, format-212 signals, annotations.

No device protocol here: this module only turns files into arrays, so the file
replay device, the CLI and the validation tests can share it.

Only what MIT-BIH needs is supported: single-segment records whose signals all
live in one ``.dat`` file in format 212 (two 12-bit two's-complement samples
packed in three bytes, signals interleaved frame by frame). Format 16 (little
endian int16) is decoded too because it costs two lines.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "Annotations",
    "SignalSpec",
    "WfdbHeader",
    "WfdbRecord",
    "decode_212",
    "read_annotations_csv",
    "read_header",
    "read_record",
]

DEFAULT_GAIN = 200.0  # ADU per physical unit, WFDB's default when the gain field is 0/absent

_GAIN_RE = re.compile(r"^(?P<gain>[-+0-9.eE]+)(?:\((?P<baseline>[-+0-9]+)\))?(?:/(?P<units>.+))?$")


@dataclass(frozen=True, slots=True)
class SignalSpec:
    """One signal line of a ``.hea`` header."""

    file_name: str
    fmt: int
    gain: float  # ADU per physical unit
    baseline: int  # ADU value of 0 physical units
    units: str
    adc_resolution: int
    adc_zero: int
    initial_value: int | None
    checksum: int | None
    description: str


@dataclass(frozen=True, slots=True)
class WfdbHeader:
    """A parsed ``.hea`` header: record line plus one :class:`SignalSpec` per signal."""

    record_name: str
    n_signals: int
    rate: float
    n_samples: int
    signals: tuple[SignalSpec, ...]

    @property
    def signal_names(self) -> tuple[str, ...]:
        return tuple(s.description for s in self.signals)


@dataclass(frozen=True, slots=True)
class WfdbRecord:
    """A decoded record: ``adc`` (n_samples, n_signals) int16 and ``physical`` float64."""

    header: WfdbHeader
    adc: np.ndarray
    physical: np.ndarray

    @property
    def rate(self) -> float:
        return self.header.rate

    @property
    def signal_names(self) -> tuple[str, ...]:
        return self.header.signal_names

    def signal(self, name: str) -> np.ndarray:
        """Physical values (e.g. mV) of the signal called ``name``, shape (n_samples,)."""
        try:
            i = self.signal_names.index(name)
        except ValueError:
            raise ValueError(f"no signal {name!r} in record; have {self.signal_names}") from None
        return self.physical[:, i]


@dataclass(frozen=True, slots=True)
class Annotations:
    """Beat/rhythm annotations: ``sample`` (int64), ``time_s`` (float64), ``symbol`` (str)."""

    sample: np.ndarray
    time_s: np.ndarray
    symbol: np.ndarray

    def beats(self, symbols: str | None = None) -> Annotations:
        """Only beat annotations (WFDB beat codes), or only those whose symbol is in ``symbols``."""
        keep = np.isin(self.symbol, list(symbols if symbols is not None else BEAT_SYMBOLS))
        return Annotations(self.sample[keep], self.time_s[keep], self.symbol[keep])


# WFDB beat annotation codes (ecgcodes.h / wfdb-python `ann_label_table`, is_beat).
BEAT_SYMBOLS = "NLRBAaJSVrFejnE/fQ?"


def _parse_int(text: str | None) -> int | None:
    return int(text) if text not in (None, "") else None


def read_header(path: str | Path) -> WfdbHeader:
    """Parse a ``.hea`` file (``path`` may omit the suffix).

    Raises
    ------
    ValueError
        If the header is malformed or describes a multi-segment record.
    """
    path = Path(path)
    if path.suffix != ".hea":
        path = path.with_suffix(".hea")
    lines = [ln.split("#", 1)[0].strip() for ln in path.read_text(encoding="ascii").splitlines()]
    lines = [ln for ln in lines if ln]
    if not lines:
        raise ValueError(f"{path}: empty header")
    rec = lines[0].split()
    if "/" in rec[0]:
        raise ValueError(f"{path}: multi-segment records are not supported")
    if len(rec) < 2:
        raise ValueError(f"{path}: record line needs a name and a number of signals")
    name, n_sig = rec[0], int(rec[1])
    rate = float(rec[2].split("/")[0].split("(")[0]) if len(rec) > 2 else 250.0
    n_samples = int(rec[3]) if len(rec) > 3 else 0
    if len(lines) < 1 + n_sig:
        raise ValueError(f"{path}: {n_sig} signals announced, {len(lines) - 1} lines found")
    specs = []
    for ln in lines[1 : 1 + n_sig]:
        f = ln.split(maxsplit=8)
        if len(f) < 2:
            raise ValueError(f"{path}: bad signal line {ln!r}")
        fmt = int(re.match(r"\d+", f[1]).group(0))  # type: ignore[union-attr]
        adc_res = int(f[3]) if len(f) > 3 else 12
        adc_zero = int(f[4]) if len(f) > 4 else 0
        gain, baseline, units = DEFAULT_GAIN, adc_zero, "mV"
        if len(f) > 2:
            m = _GAIN_RE.match(f[2])
            if m is None:
                raise ValueError(f"{path}: bad gain field {f[2]!r}")
            gain = float(m["gain"]) or DEFAULT_GAIN
            if m["baseline"] is not None:
                baseline = int(m["baseline"])
            units = m["units"] or "mV"
        specs.append(
            SignalSpec(
                file_name=f[0],
                fmt=fmt,
                gain=gain,
                baseline=baseline,
                units=units,
                adc_resolution=adc_res,
                adc_zero=adc_zero,
                initial_value=_parse_int(f[5]) if len(f) > 5 else None,
                checksum=_parse_int(f[6]) if len(f) > 6 else None,
                description=f[8] if len(f) > 8 else f"sig{len(specs)}",
            )
        )
    return WfdbHeader(name, n_sig, rate, n_samples, tuple(specs))


def decode_212(raw: bytes | np.ndarray, n_signals: int, n_samples: int | None = None) -> np.ndarray:
    """Decode format-212 bytes into ADU, shape (n_samples, n_signals), int16.

    Every 3 bytes hold two 12-bit two's-complement samples::

        s0 = b0 | (b1 & 0x0F) << 8
        s1 = b2 | (b1 & 0xF0) << 4
    """
    b = np.frombuffer(raw, dtype=np.uint8) if isinstance(raw, bytes | bytearray) else raw
    b = b[: len(b) - len(b) % 3].reshape(-1, 3).astype(np.int16)
    out = np.empty((b.shape[0], 2), dtype=np.int16)
    out[:, 0] = b[:, 0] | ((b[:, 1] & 0x0F) << 8)
    out[:, 1] = b[:, 2] | ((b[:, 1] & 0xF0) << 4)
    flat = out.reshape(-1)
    flat[flat > 2047] -= 4096
    total = len(flat) // n_signals
    if n_samples is not None:
        total = min(total, n_samples)
    return flat[: total * n_signals].reshape(total, n_signals)


def read_record(path: str | Path) -> WfdbRecord:
    """Read a WFDB record (``path`` to the ``.hea``, the ``.dat`` or the bare record name).

    Physical value = (ADU − baseline) / gain, in the header's units (mV for MIT-BIH).
    """
    path = Path(path)
    header = read_header(path.with_suffix(".hea"))
    files = {s.file_name for s in header.signals}
    fmts = {s.fmt for s in header.signals}
    if len(files) != 1 or len(fmts) != 1:
        raise ValueError("only records with all signals in one file of one format are supported")
    fmt = fmts.pop()
    raw = (path.parent / files.pop()).read_bytes()
    n = header.n_samples or None
    if fmt == 212:
        adc = decode_212(raw, header.n_signals, n)
    elif fmt == 16:
        flat = np.frombuffer(raw[: len(raw) - len(raw) % 2], dtype="<i2")
        total = len(flat) // header.n_signals
        total = min(total, n) if n else total
        adc = flat[: total * header.n_signals].reshape(total, header.n_signals).copy()
    else:
        raise ValueError(f"WFDB format {fmt} is not supported (212 and 16 are)")
    gain = np.array([s.gain for s in header.signals])
    base = np.array([s.baseline for s in header.signals], dtype=np.float64)
    physical = (adc.astype(np.float64) - base) / gain
    return WfdbRecord(header, adc, physical)


def read_annotations_csv(path: str | Path) -> Annotations:
    """Read annotations from a CSV with columns ``sample, time_s, symbol``."""
    samples: list[int] = []
    times: list[float] = []
    symbols: list[str] = []
    with Path(path).open(newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            samples.append(int(row["sample"]))
            times.append(float(row["time_s"]))
            symbols.append(row["symbol"])
    return Annotations(
        np.asarray(samples, dtype=np.int64),
        np.asarray(times, dtype=np.float64),
        np.asarray(symbols, dtype=str),
    )
