"""CSV replay: a recording streamed as if an amplifier were producing it.

Files like ``tests/data/*.csv``: one header row of column names, then one row
of numbers per sample; the rate is given by the user (the file does not say).
Channels are chosen and renamed by config (``columns={"ECG": "ECG", "EDA": "EDA"}``
maps device channel -> file column). Replay runs against the target clock like
every device (:mod:`services.acquisition.devices.base`), optionally looping (the
sample index keeps counting; row ``k % n_rows`` is replayed); without looping the
last chunk may be shorter and :attr:`~CsvFileDevice.ended` then turns true.
:meth:`~CsvFileDevice.read_all` gives the whole recording at once for offline use.
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from common.checks import check_rate
from common.devices.base import DEFAULT_CHUNK_S, DeviceInfo, default_units
from services.acquisition.devices.base import ClockedDevice

__all__ = ["CsvFileDevice", "read_csv_columns"]


def read_csv_columns(
    path: str | Path, columns: Sequence[str] | None = None, *, delimiter: str = ","
) -> tuple[tuple[str, ...], np.ndarray]:
    """The named ``columns`` (default all) of a CSV file, as float64 ``(n_rows, n_columns)``.

    Raises ValueError (with the file, line and column) for a missing file, a file
    without header or rows, a missing column or a non-numeric value. "nan"/"inf"
    are numbers here: judging them is the features' job.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"CSV file not found: {p}")
    with p.open(newline="", encoding="utf-8") as f:
        reader = csv.reader(f, delimiter=delimiter)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise ValueError(f"{p}: empty file, expected a header row") from None
        wanted = list(header) if columns is None else list(columns)
        missing = [c for c in wanted if c not in header]
        if missing:
            raise ValueError(f"{p}: no column {missing[0]!r}; the file has {header}")
        idx = [header.index(c) for c in wanted]
        rows: list[list[float]] = []
        for line, row in enumerate(reader, start=2):
            if not row or all(not cell.strip() for cell in row):
                continue  # blank line
            if len(row) != len(header):
                raise ValueError(
                    f"{p}, line {line}: {len(row)} fields, the header has {len(header)}"
                )
            try:
                rows.append([float(row[i]) for i in idx])
            except ValueError:
                bad = next(i for i in idx if not _is_number(row[i]))
                raise ValueError(
                    f"{p}, line {line}, column {header[bad]!r}: {row[bad]!r} is not a number"
                ) from None
    if not rows:
        raise ValueError(f"{p}: no data rows after the header")
    return tuple(wanted), np.asarray(rows, dtype=np.float64).reshape(len(rows), len(idx))


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


class CsvFileDevice(ClockedDevice):
    """Replays the columns of a CSV file on its clock, the station's (``info.source == "file"``).

    Parameters
    ----------
    path : str or Path
        The CSV file (header row, numeric columns).
    rate : float
        Its sampling rate, Hz (> 0).
    columns : mapping or sequence of str, optional
        ``{channel: file column}``, or a list of columns kept under their own
        names; default every column.
    units : mapping, optional
        ``{channel: unit}``; default by channel name (ECG mV, EDA uS, TEMP degC,
        else a.u.).
    loop : bool
        Start again at the first row after the last one.
    chunk_s : float
        Chunk duration, s.
    name : str, optional
        Device name; default the file's stem.
    clock : callable, optional
        Now in ns for ``start()``/``read()`` without a time; default wall clock.
    """

    def __init__(
        self,
        path: str | Path,
        rate: float,
        columns: Mapping[str, str] | Sequence[str] | None = None,
        *,
        units: Mapping[str, str] | None = None,
        loop: bool = False,
        chunk_s: float = DEFAULT_CHUNK_S,
        name: str | None = None,
        delimiter: str = ",",
        clock: Callable[[], int] | None = None,
    ) -> None:
        rate = check_rate(rate)
        if isinstance(columns, str):
            raise ValueError(f"columns must be a mapping or a list of names, got {columns!r}")
        if isinstance(columns, Mapping):
            channels, file_columns = tuple(columns), tuple(columns.values())
        elif columns is not None:
            channels = file_columns = tuple(columns)
        else:
            channels = file_columns = None  # type: ignore[assignment]
        if columns is not None and not channels:
            raise ValueError("columns is empty: name at least one channel")
        found, data = read_csv_columns(path, file_columns, delimiter=delimiter)
        channels = channels if channels is not None else found
        unit_map = dict(units or {})
        unknown = set(unit_map) - set(channels)
        if unknown:
            raise ValueError(f"units for unknown channels {sorted(unknown)}; channels {channels}")
        guessed = default_units(channels)
        self._path = Path(path)
        self._data = data.astype(np.float32)
        self._loop = bool(loop)
        self._info = DeviceInfo(
            name=name if name is not None else self._path.stem,
            channels=tuple(channels),
            units=tuple(unit_map.get(c, g) for c, g in zip(channels, guessed, strict=True)),
            rate=float(rate),
            source="file",
        )
        super().__init__(chunk_s=chunk_s, clock=clock)
        self.chunk_n  # noqa: B018 -- validates chunk_s now

    @property
    def path(self) -> Path:
        return self._path

    @property
    def n_rows(self) -> int:
        """Samples in the file."""
        return int(self._data.shape[0])

    @property
    def duration_s(self) -> float:
        return self.n_rows / self._info.rate

    @property
    def loop(self) -> bool:
        return self._loop

    def read_all(self) -> np.ndarray:
        """The whole recording, float32 ``(n_rows, n_channels)`` (a copy)."""
        return self._data.copy()

    def _available(self, first_sample: int, n: int) -> int:
        return n if self._loop else max(0, min(n, self.n_rows - first_sample))

    def _generate(self, first_sample: int, n: int) -> np.ndarray:
        rows = self.n_rows
        start = first_sample % rows
        if start + n <= rows:
            return self._data[start : start + n].copy()
        return self._data[(start + np.arange(n)) % rows]
