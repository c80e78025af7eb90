"""Datasets of period rows for the state estimator: npz files, simulation, recordings.

A :class:`Dataset` holds one row per task period: the 33 variables of
:mod:`.variables` (NaN where invalid) and the subject's answer after the period,
``"harder"`` (the task was too easy) or ``"easier"`` (too hard).

Files (:meth:`Dataset.save` / :meth:`Dataset.load`) are ``.npz`` archives that load
with ``allow_pickle=False``: numbers as float64/int64, strings as fixed-width
unicode arrays, plus ``format`` (``"mimics-estimator-dataset"``) and ``version``.

Simulated data collection (:func:`simulate_dataset`)
----------------------------------------------------
Each virtual subject (:mod:`common.sim.subject`) is the player of the simulated
ball game (:class:`~services.sim_game.game.SimGame`, levels 1..7 as in ``mimics
up``) and goes through the protocol of the data-collection sessions, in simulated
time, faster than real time and without the network:

1. a rest baseline of ``rest_s`` (2 min), resting;
2. ``n_periods`` (6) task periods of ``period_s`` (2 min). After each, the subject
   answers "harder or easier?". "Same" is not offered: the answer is drawn from the
   subject's answer probabilities conditioned on not "same" (exactly what
   re-drawing :meth:`~common.sim.subject.VirtualSubject.answer` until it is not
   "same" gives, without the loop);
3. the difficulty then moves 1 or 2 levels (equally likely) in the answered
   direction, within a range of 7 consecutive levels around the starting level:
   ``[start - 3, start + 3]``, shifted to fit inside the game's levels (with the
   game's 7 levels, all of them); at an edge of the range it moves less, or stays.

The starting level (``start_level=None``) is the subject's capability at the
start, rounded, plus -1, 0 or +1 at random: near the optimal-challenge band, so
that both answers occur.

The measurements are those of the running station, made by a
:class:`~services.sim_game.station.SimStation`: the simulated amplifier and robot
express the player, the real feature cores give the rest and period features as
the live services do, and the performance variables are the game's balls (spawned,
caught, placed successfully), which is what the online estimator uses
(``features/performance`` from the bridge). A model trained on these rows is
trained on what it will see in the loop. The robot's rate and its equivalence with
1 kHz are described there.

``challenge`` is the subject's latent challenge (difficulty minus capability,
levels) averaged over the period: ground truth for research, NaN for recordings.

Subjects run in parallel (``multiprocessing``, spawn, ``workers`` processes); each
subject's randomness comes from ``SeedSequence(seed, spawn_key=(index,))``, so a
dataset does not depend on the number of workers.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from services.scenario_bridge.protocol import SetDifficulty
from services.state_estimator.variables import (
    ALL_NAMES,
    Performance,
    group_names,
    period_variables,
)

__all__ = [
    "FORMAT",
    "LABELS",
    "POPULATION_ALIASES",
    "VERSION",
    "Dataset",
    "McapReport",
    "SimConfig",
    "add_simulate_arguments",
    "dataset_from_mcap",
    "simulate_dataset",
    "simulate_main",
    "simulate_subject",
]

FORMAT = "mimics-estimator-dataset"
VERSION = 1
#: the two labels; "harder" = the task was too easy, "easier" = too hard
LABELS: tuple[str, str] = ("easier", "harder")
#: command-line population names
POPULATION_ALIASES: dict[str, str] = {
    "healthy": "healthy",
    "subacute": "subacute_stroke",
    "chronic": "chronic_stroke",
    "subacute_stroke": "subacute_stroke",
    "chronic_stroke": "chronic_stroke",
}
_SHORT = {"healthy": "healthy", "subacute_stroke": "subacute", "chronic_stroke": "chronic"}
_RANGE_LEVELS = 7
_FIELDS = ("X", "y", "subject", "population", "period", "difficulty", "challenge")


# ---------------------------------------------------------------------- the dataset


def _str_array(values: Iterable[object]) -> np.ndarray:
    a = np.asarray([str(v) for v in values], dtype=str)
    return a if a.size else np.zeros(0, dtype="<U1")


@dataclass(frozen=True, eq=False)
class Dataset:
    """Period rows: ``X`` (n, n_vars) float64 (NaN where invalid) and their labels.

    ``y`` are the answers (``"harder"``/``"easier"``), ``subject``/``population``
    strings, ``period`` and ``difficulty`` ints, ``challenge`` the latent challenge
    (NaN for recorded data). Arrays are normalised and checked on construction.
    """

    X: np.ndarray
    names: tuple[str, ...]
    y: np.ndarray
    subject: np.ndarray
    population: np.ndarray
    period: np.ndarray
    difficulty: np.ndarray
    challenge: np.ndarray
    info: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.names)
        X = np.asarray(self.X, dtype=np.float64)
        if X.ndim == 1 and X.size == 0:
            X = X.reshape(0, len(names))
        if X.ndim != 2 or X.shape[1] != len(names):
            raise ValueError(f"X must have shape (n, {len(names)}), got {X.shape}")
        if len(set(names)) != len(names):
            raise ValueError("Dataset: variable names must be unique")
        n = X.shape[0]
        cols = {
            "y": _str_array(self.y),
            "subject": _str_array(self.subject),
            "population": _str_array(self.population),
            "period": np.asarray(self.period, dtype=np.int64).reshape(-1),
            "difficulty": np.asarray(self.difficulty, dtype=np.int64).reshape(-1),
            "challenge": np.asarray(self.challenge, dtype=np.float64).reshape(-1),
        }
        for k, v in cols.items():
            if len(v) != n:
                raise ValueError(f"Dataset: {k} has {len(v)} rows, X has {n}")
        bad = sorted(set(cols["y"].tolist()) - set(LABELS))
        if bad:
            raise ValueError(f"Dataset: labels must be {' or '.join(LABELS)}, got {bad}")
        object.__setattr__(self, "X", X)
        object.__setattr__(self, "names", names)
        for k, v in cols.items():
            object.__setattr__(self, k, v)

    def __len__(self) -> int:
        return int(self.X.shape[0])

    @property
    def valid(self) -> np.ndarray:
        """Boolean (n, n_vars): the finite values."""
        return np.isfinite(self.X)

    def subjects(self) -> list[str]:
        """The subjects, in order of first appearance."""
        return list(dict.fromkeys(self.subject.tolist()))

    def select(self, group: str | Sequence[str]) -> Dataset:
        """The columns of a group of :data:`~.variables.GROUPS` (or a list of names)."""
        wanted = group_names(group) if isinstance(group, str) else tuple(group)
        missing = [n for n in wanted if n not in self.names]
        if missing:
            raise ValueError(f"variables not in the dataset: {', '.join(missing)}")
        idx = [self.names.index(n) for n in wanted]
        return self._replace(X=self.X[:, idx], names=wanted)

    def rows(self, mask: np.ndarray | Sequence[int]) -> Dataset:
        """The rows selected by a boolean mask or indices."""
        m = np.asarray(mask)
        return self._replace(**{k: getattr(self, k)[m] for k in _FIELDS})

    def of_subject(self, subject: str) -> Dataset:
        return self.rows(self.subject == subject)

    def _replace(self, **kw: Any) -> Dataset:
        base = {k: getattr(self, k) for k in (*_FIELDS, "names", "info")}
        base.update(kw)
        return Dataset(**base)

    @staticmethod
    def concat(datasets: Sequence[Dataset]) -> Dataset:
        """Rows of several datasets with the same variables, in order."""
        ds = list(datasets)
        if not ds:
            raise ValueError("concat needs at least one dataset")
        names = ds[0].names
        for d in ds[1:]:
            if d.names != names:
                raise ValueError("concat: the datasets have different variables")
        return Dataset(
            X=np.concatenate([d.X for d in ds]),
            names=names,
            **{k: np.concatenate([getattr(d, k) for d in ds]) for k in _FIELDS[1:]},
            info={"concat": [d.info for d in ds]},
        )

    @classmethod
    def empty(cls, names: Sequence[str] = ALL_NAMES) -> Dataset:
        n = len(names)
        z = np.zeros(0)
        return cls(np.zeros((0, n)), tuple(names), z, z, z, z, z, z)

    # -- files ------------------------------------------------------------------

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write an npz (no pickles); returns the path written."""
        p = Path(path)
        arrays: dict[str, np.ndarray] = {
            "format": np.asarray(FORMAT),
            "version": np.asarray(VERSION, dtype=np.int64),
            "names": _str_array(self.names),
            "info": np.asarray(json.dumps(self.info, default=str)),
        }
        for k in _FIELDS:
            arrays[k] = getattr(self, k)
        with open(p, "wb") as f:
            np.savez_compressed(f, **arrays)
        return p

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Dataset:
        """Read a file written by :meth:`save`; ValueError for anything else."""
        p = Path(path)
        try:
            z = np.load(p, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise ValueError(f"{p}: not a dataset file ({exc})") from None
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise ValueError(f"{p}: not a dataset file (a bare .npy array)")
        with z:
            keys = set(z.files)
            if "format" not in keys or str(z["format"]) != FORMAT:
                raise ValueError(f"{p}: not a {FORMAT} file")
            version = int(z["version"]) if "version" in keys else -1
            if version != VERSION:
                raise ValueError(f"{p}: dataset version {version}, this code reads {VERSION}")
            missing = sorted({*_FIELDS, "names"} - keys)
            if missing:
                raise ValueError(f"{p}: dataset file lacks {', '.join(missing)}")
            try:
                info = json.loads(str(z["info"])) if "info" in keys else {}
            except json.JSONDecodeError:
                info = {}
            return cls(
                names=tuple(z["names"].tolist()),
                info=info,
                **{k: z[k] for k in _FIELDS},
            )


# ---------------------------------------------------------------------- simulation


@dataclass(frozen=True)
class SimConfig:
    """The simulated protocol and devices (see the module docstring)."""

    population: str = "healthy"
    seed: int = 0
    rest_s: float = 120.0
    period_s: float = 120.0
    n_periods: int = 6
    start_level: int | None = None
    adaptive: bool = False
    robot_rate: float = 200.0
    amp_rate: float = 256.0
    step_s: float = 0.125
    levels: tuple[int, int] = (1, 7)  # the game's levels (services.sim_game.game.LEVELS)

    def __post_init__(self) -> None:
        pop = POPULATION_ALIASES.get(self.population)
        if pop is None:
            raise ValueError(
                f"unknown population {self.population!r}; use healthy, subacute or chronic"
            )
        object.__setattr__(self, "population", pop)
        for name in ("rest_s", "period_s", "robot_rate", "amp_rate", "step_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{name} must be a number, got {v!r}")
            if v <= 0 and not (name == "rest_s" and v == 0):
                raise ValueError(f"{name} must be positive, got {v!r}")
        if self.rest_s < 0:
            raise ValueError(f"rest_s must be >= 0, got {self.rest_s}")
        if isinstance(self.n_periods, bool) or not isinstance(self.n_periods, int):
            raise ValueError(f"n_periods must be an integer, got {self.n_periods!r}")
        if self.n_periods < 1:
            raise ValueError(f"n_periods must be >= 1, got {self.n_periods}")
        if self.period_s < 10 * self.step_s:
            raise ValueError(f"period_s must be at least {10 * self.step_s:g} s")
        lo, hi = self.levels
        if self.start_level is not None and not (
            isinstance(self.start_level, int) and lo <= self.start_level <= hi
        ):
            raise ValueError(f"start_level must be an integer in [{lo}, {hi}]")
        for name, rate in (("robot_rate", self.robot_rate), ("amp_rate", self.amp_rate)):
            n = rate * self.step_s
            if abs(n - round(n)) > 1e-9:
                raise ValueError(f"{name} x step_s must be a whole number of samples, got {n}")


def level_range(start: int, levels: tuple[int, int]) -> tuple[int, int]:
    """The 7 consecutive levels ``[start - 3, start + 3]`` shifted to fit in ``levels``."""
    lo, hi = levels
    width = _RANGE_LEVELS - 1
    if hi - lo <= width:
        return lo, hi
    a = min(max(start - width // 2, lo), hi - width)
    return a, a + width


def _subject_seeds(seed: int, index: int) -> list[np.random.SeedSequence]:
    return np.random.SeedSequence(int(seed), spawn_key=(int(index),)).spawn(4)


def simulate_subject(index: int, config: SimConfig) -> dict[str, Any]:
    """One virtual subject through the protocol; the rows as plain arrays.

    The subject is the player of a :class:`~services.sim_game.game.SimGame` on
    ``config.levels`` and is measured by a :class:`~services.sim_game.station.SimStation`
    (the amplifier, the robot and the real cores, as in ``mimics up``).

    Returns a dict with ``X`` (n_periods, 33), ``y``, ``subject``, ``population``,
    ``period``, ``difficulty``, ``challenge`` and ``elapsed_s`` (wall-clock).
    Deterministic for ``(config.seed, index)``.
    """
    from common.sim.subject import SubjectParams
    from services.sim_game.game import SimGame
    from services.sim_game.station import SimStation, StationSettings

    t_wall = time.perf_counter()
    c = config
    ss_params, ss_amp, ss_robot, ss_proto = _subject_seeds(c.seed, index)
    rng = np.random.default_rng(ss_proto)
    name = f"{_SHORT.get(c.population, c.population)}-{c.seed}-{index:03d}"
    params = SubjectParams.sample(
        c.population, seed=int(ss_params.generate_state(1)[0]), levels=c.levels, subject=name
    )
    game = SimGame(c.levels, seed=int(rng.integers(2**31)), params=params, answer_delay_s=0.0)
    subject = game.subject
    lo, hi = subject.levels
    if c.start_level is None:
        start = int(min(hi, max(lo, round(subject.capability) + int(rng.integers(-1, 2)))))
    else:
        start = int(c.start_level)
    r_lo, r_hi = level_range(start, (lo, hi))
    game.on_frame(SetDifficulty(level=start, source="protocol"), 0.0)
    station = SimStation(
        game,
        horizon_s=c.rest_s + c.n_periods * c.period_s,
        seeds=(int(ss_amp.generate_state(1)[0]), int(ss_robot.generate_state(1)[0])),
        settings=StationSettings(
            robot_rate=c.robot_rate, amp_rate=c.amp_rate, step_s=c.step_s, adaptive=c.adaptive
        ),
    )
    if c.rest_s > 0:
        station.rest(0, c.rest_s)
    level = start
    X, y, periods, diffs, chall = [], [], [], [], []
    for p in range(1, c.n_periods + 1):
        m = station.task(p, level, c.period_s)
        row_vars = period_variables(m.physio, station.rest_features, m.haptic, m.performance())
        probs = subject.answer_probabilities()
        p_h, p_e = probs["harder"], probs["easier"]
        answer = "harder" if float(rng.random()) * (p_h + p_e) < p_h else "easier"
        X.append(row_vars.values)
        y.append(answer)
        periods.append(p)
        diffs.append(m.level)
        chall.append(m.challenge)
        move = int(rng.integers(1, 3)) * (1 if answer == "harder" else -1)
        level = int(min(r_hi, max(r_lo, level + move)))
    n = len(y)
    return {
        "X": np.asarray(X, dtype=np.float64).reshape(n, len(ALL_NAMES)),
        "y": np.asarray(y),
        "subject": np.asarray([name] * n),
        "population": np.asarray([params.population] * n),
        "period": np.asarray(periods, dtype=np.int64),
        "difficulty": np.asarray(diffs, dtype=np.int64),
        "challenge": np.asarray(chall, dtype=np.float64),
        "range": (r_lo, r_hi),
        "start": start,
        "elapsed_s": time.perf_counter() - t_wall,
    }


def _worker(task: tuple[int, SimConfig]) -> tuple[int, dict[str, Any]]:
    index, config = task
    return index, simulate_subject(index, config)


Progress = Callable[[int, int, str, float], None]


def simulate_dataset(
    n_subjects: int,
    population: str = "healthy",
    *,
    seed: int = 0,
    rest_s: float = 120.0,
    period_s: float = 120.0,
    n_periods: int = 6,
    start_level: int | None = None,
    adaptive: bool = False,
    robot_rate: float = 200.0,
    workers: int | None = None,
    progress: Progress | None = None,
    first_index: int = 0,
) -> Dataset:
    """Virtual subjects through the data-collection protocol (see the module docstring).

    Parameters
    ----------
    n_subjects : int
        How many subjects (>= 1), indices ``first_index ..``.
    population : str
        ``healthy``, ``subacute``/``subacute_stroke`` or ``chronic``/``chronic_stroke``.
    seed : int
        With a subject's index, seeds everything about it.
    rest_s, period_s, n_periods : protocol
        Rest baseline, task period length (s) and number of task periods.
    start_level : int, optional
        The first period's level for every subject; default near each one's capability.
    adaptive : bool
        Adaptive haptic assistance on (default off for data collection).
    robot_rate : float
        Simulated robot rate, Hz (default 200; 1000 for the real rate).
    workers : int, optional
        Processes (spawn); default ``os.cpu_count()``; 1 runs in this process.
    progress : callable, optional
        ``progress(done, total, subject, elapsed_s)`` after each subject.

    Returns
    -------
    Dataset
        ``n_subjects * n_periods`` rows; ``info`` holds the configuration and
        per-subject timings.
    """
    if isinstance(n_subjects, bool) or not isinstance(n_subjects, int) or n_subjects < 1:
        raise ValueError(f"n_subjects must be a positive integer, got {n_subjects!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    config = SimConfig(
        population=population,
        seed=seed,
        rest_s=float(rest_s),
        period_s=float(period_s),
        n_periods=n_periods,
        start_level=start_level,
        adaptive=bool(adaptive),
        robot_rate=float(robot_rate),
    )
    if workers is None:
        workers = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    workers = min(workers, n_subjects)
    tasks = [(first_index + i, config) for i in range(n_subjects)]
    results: dict[int, dict[str, Any]] = {}
    t0 = time.perf_counter()

    def done(index: int, res: dict[str, Any]) -> None:
        results[index] = res
        if progress is not None:
            progress(len(results), n_subjects, str(res["subject"][0]), float(res["elapsed_s"]))

    if workers == 1:
        for task in tasks:
            done(*_worker(task))
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers) as pool:
            for index, res in pool.imap_unordered(_worker, tasks):
                done(index, res)
    order = [results[i] for i, _ in tasks]
    cat = {k: np.concatenate([r[k] for r in order]) for k in _FIELDS}
    info = {
        "source": "simulate_dataset",
        "config": asdict(config),
        "n_subjects": n_subjects,
        "workers": workers,
        "wall_s": time.perf_counter() - t0,
        "subject_s": [float(r["elapsed_s"]) for r in order],
        "level_ranges": [list(r["range"]) for r in order],
        "start_levels": [int(r["start"]) for r in order],
    }
    return Dataset(names=ALL_NAMES, info=info, **cat)


# ---------------------------------------------------------------------- recordings


@dataclass
class McapReport:
    """What :func:`dataset_from_mcap` found and left out."""

    files: int = 0
    periods: int = 0  # task periods seen (PeriodStart kind task)
    rows: int = 0
    skipped_no_label: int = 0  # no PreferenceAnswer for the period
    skipped_same: int = 0  # the answer was "same"
    undecodable: int = 0
    notes: list[str] = field(default_factory=list)


_WANTED_KEYS = ("features/physio", "features/haptic", "haptics/trial", "game/events", "sim/subject")


@dataclass
class _Period:
    difficulty: int | None = None
    t_start_ns: int | None = None
    t_end_ns: int | None = None
    physio: Any = None
    haptic: Any = None
    aggregate: Any = None
    answer: str | None = None
    challenge: list[float] = field(default_factory=list)


def dataset_from_mcap(
    paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    *,
    report: McapReport | None = None,
) -> Dataset:
    """The period rows of recorded sessions (one or more ``.mcap`` files).

    Per task period (``game/events`` ``PeriodStart`` with ``kind="task"``: its
    ``difficulty`` and ``period``): the ``features/physio`` ``period`` window, the
    latest ``rest`` window of a rest period before it (the baseline), the
    ``features/haptic`` ``period`` window, the ``haptics/trial`` period aggregate
    (``trial == -1``: catching and placing efficiency give the percentages) and the
    ``PreferenceAnswer`` of that period (the label). Missing pieces make the
    variables that need them invalid; periods without a "harder"/"easier" answer
    are skipped and counted in ``report``. ``sim/subject``, when recorded, gives the
    subject, population and the challenge (mean over the period); otherwise the
    subject is the file's stem and the population ``"unknown"``.
    """
    from common import messages as m
    from services.haptics.parameters import PERIOD_NAMES
    from services.recorder.mcap_reader import iter_records

    rep = report if report is not None else McapReport()
    if isinstance(paths, str | os.PathLike):
        paths = [paths]
    X, y, subj, pops, periods, diffs, chall = [], [], [], [], [], [], []
    ce_i, pe_i = PERIOD_NAMES.index("catching_efficiency"), PERIOD_NAMES.index("placing_efficiency")
    for path in paths:
        rep.files += 1
        per: dict[int, _Period] = {}
        rests: dict[int, Any] = {}  # rest period index -> physio rest FeatureVector
        rest_periods: list[int] = []
        subject_name = Path(path).stem
        population = "unknown"
        current: int | None = None
        for rec in iter_records(path):
            if not rec.key.endswith(_WANTED_KEYS):
                continue
            try:
                msg = m.decode(rec.payload)
            except m.MessageRejected:
                rep.undecodable += 1
                continue
            if isinstance(msg, m.PeriodStart):
                if msg.kind == "rest":
                    rest_periods.append(msg.period)
                    current = None
                    continue
                rep.periods += 1
                pr = per.setdefault(msg.period, _Period())
                pr.difficulty, pr.t_start_ns = msg.difficulty, msg.t_ns
                current = msg.period
            elif isinstance(msg, m.PeriodEnd):
                if msg.period in per:
                    per[msg.period].t_end_ns = msg.t_ns
                current = None
            elif isinstance(msg, m.PreferenceAnswer):
                per.setdefault(msg.period, _Period()).answer = msg.answer
            elif isinstance(msg, m.FeatureVector) and msg.window in ("rest", "period"):
                if msg.family == "physio" and msg.window == "rest":
                    rests[msg.period] = msg
                elif msg.window == "period" and msg.family in ("physio", "haptic"):
                    setattr(per.setdefault(msg.period, _Period()), msg.family, msg)
            elif isinstance(msg, m.TrialParameters) and msg.trial == -1:
                per.setdefault(msg.period, _Period()).aggregate = msg
            elif isinstance(msg, m.SubjectLatent):
                subject_name, population = msg.subject, msg.population
                if current is not None:
                    per[current].challenge.append(msg.challenge)
        for p in sorted(per):
            pr = per[p]
            if pr.answer is None:
                rep.skipped_no_label += 1
                continue
            if pr.answer not in LABELS:
                rep.skipped_same += 1
                continue
            rest_before = [r for r in rests if r < p]
            rest_fv = rests[max(rest_before)] if rest_before else None
            if rest_fv is None:
                rep.notes.append(f"{path}: period {p} has no rest baseline before it")
            perf = None
            if pr.difficulty is not None:
                ce = pe = math.nan
                agg = pr.aggregate
                if agg is not None and list(agg.names[:2]) == list(PERIOD_NAMES[:2]):
                    ce, pe = agg.values[ce_i], agg.values[pe_i]
                perf = Performance.from_efficiencies(
                    difficulty=pr.difficulty,
                    period=p,
                    catching_efficiency=ce,
                    placing_efficiency=pe,
                )
            row = period_variables(pr.physio, rest_fv, pr.haptic, perf)
            X.append(row.values)
            y.append(pr.answer)
            subj.append(subject_name)
            pops.append(population)
            periods.append(p)
            diffs.append(pr.difficulty if pr.difficulty is not None else -1)
            chall.append(float(np.mean(pr.challenge)) if pr.challenge else math.nan)
            rep.rows += 1
    if not X:
        ds = Dataset.empty()
        return Dataset(**{**{k: getattr(ds, k) for k in (*_FIELDS, "names")}, "info": _info(rep)})
    return Dataset(
        X=np.asarray(X),
        names=ALL_NAMES,
        y=y,
        subject=subj,
        population=pops,
        period=periods,
        difficulty=diffs,
        challenge=chall,
        info=_info(rep),
    )


def _info(rep: McapReport) -> dict[str, Any]:
    return {"source": "mcap", **{k: getattr(rep, k) for k in rep.__dataclass_fields__}}


# ---------------------------------------------------------------------- command line


class _ArgError(ValueError):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise _ArgError(f"simulate-dataset: {message}")


def add_simulate_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``simulate-dataset`` options to ``parser`` (for ``services.cli``)."""
    parser.add_argument("--subjects", type=int, required=True, help="number of virtual subjects")
    parser.add_argument(
        "--population",
        required=True,
        choices=("healthy", "subacute", "chronic"),
        help="population preset",
    )
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    parser.add_argument("--workers", type=int, default=None, help="processes (default: all CPUs)")
    parser.add_argument("--periods", type=int, default=6, help="task periods (default 6)")
    parser.add_argument("--period-s", type=float, default=120.0, help="period length, s (120)")
    parser.add_argument("--rest-s", type=float, default=120.0, help="rest baseline, s (120)")
    parser.add_argument(
        "--start-level", type=int, default=None, help="first level (default: near capability)"
    )
    parser.add_argument("--adaptive", action="store_true", help="adaptive assistance on")
    parser.add_argument("--robot-rate", type=float, default=200.0, help="robot rate, Hz (200)")
    return parser


def simulate_main(argv: Sequence[str] | argparse.Namespace | None = None) -> int:
    """``mimics simulate-dataset``: write ``OUT/dataset.npz``, ``README.txt`` and ``summary.json``.

    ``argv`` is the option list (default ``sys.argv[1:]``) or a parsed namespace
    (from :func:`add_simulate_arguments`). Progress goes to stderr, one line per
    subject. Returns 0; bad arguments raise ValueError with a one-line message.
    """
    if isinstance(argv, argparse.Namespace):
        args = argv
    else:
        parser = add_simulate_arguments(_Parser(prog="mimics simulate-dataset"))
        args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    if args.subjects is None or args.subjects < 1:
        raise ValueError(f"--subjects must be >= 1, got {args.subjects}")
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    if args.periods < 1:
        raise ValueError(f"--periods must be >= 1, got {args.periods}")
    if not (math.isfinite(args.period_s) and args.period_s >= 10):
        raise ValueError(f"--period-s must be at least 10 s, got {args.period_s}")
    if not (math.isfinite(args.rest_s) and args.rest_s >= 10):
        raise ValueError(f"--rest-s must be at least 10 s, got {args.rest_s}")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    population = POPULATION_ALIASES.get(args.population)
    if population is None:
        raise ValueError(
            f"--population must be healthy, subacute or chronic, not {args.population}"
        )
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)

    t0 = time.perf_counter()

    def progress(done: int, total: int, subject: str, elapsed: float) -> None:
        print(
            f"simulate-dataset: {done}/{total} {subject} {elapsed:.1f} s "
            f"(total {time.perf_counter() - t0:.1f} s)",
            file=sys.stderr,
            flush=True,
        )

    ds = simulate_dataset(
        args.subjects,
        population,
        seed=args.seed,
        rest_s=args.rest_s,
        period_s=args.period_s,
        n_periods=args.periods,
        start_level=getattr(args, "start_level", None),
        adaptive=bool(getattr(args, "adaptive", False)),
        robot_rate=float(getattr(args, "robot_rate", 200.0)),
        workers=args.workers,
        progress=progress,
    )
    path = ds.save(out / "dataset.npz")
    summary = _summary(ds)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    (out / "README.txt").write_text(_readme(summary))
    print(
        f"simulate-dataset: {len(ds)} periods of {args.subjects} subjects -> {path} "
        f"in {time.perf_counter() - t0:.1f} s",
        file=sys.stderr,
    )
    return 0


def _summary(ds: Dataset) -> dict[str, Any]:
    cfg = ds.info.get("config", {})
    sub_s = ds.info.get("subject_s", [])
    return {
        "format": FORMAT,
        "version": VERSION,
        "rows": len(ds),
        "subjects": len(ds.subjects()),
        "variables": len(ds.names),
        "labels": {lab: int((ds.y == lab).sum()) for lab in LABELS},
        "valid_fraction": float(ds.valid.mean()) if len(ds) else math.nan,
        "mean_challenge": {
            lab: float(np.nanmean(ds.challenge[ds.y == lab])) if (ds.y == lab).any() else None
            for lab in LABELS
        },
        "config": cfg,
        "seconds_per_subject": float(np.mean(sub_s)) if sub_s else None,
        "wall_s": ds.info.get("wall_s"),
    }


def _readme(s: dict[str, Any]) -> str:
    cfg = s.get("config", {})
    return (
        "Simulated data-collection dataset (mimics simulate-dataset)\n"
        "\n"
        "dataset.npz: load with services.state_estimator.dataset.Dataset.load(path)\n"
        "  (or numpy.load(path, allow_pickle=False)): X (rows x 33 variables, NaN where\n"
        "  invalid), names, y ('harder' = task too easy, 'easier' = too hard), subject,\n"
        "  population, period, difficulty, challenge (latent, ground truth), info (JSON).\n"
        "\n"
        f"population {cfg.get('population')}, seed {cfg.get('seed')}, "
        f"rest {cfg.get('rest_s')} s, {cfg.get('n_periods')} periods of "
        f"{cfg.get('period_s')} s, adaptive assistance {cfg.get('adaptive')}, "
        f"robot {cfg.get('robot_rate')} Hz\n"
        f"{s['rows']} rows of {s['subjects']} subjects; labels {s['labels']}; "
        f"valid fraction {s['valid_fraction']:.3f}\n"
        "Protocol: rest, then task periods; after each the subject answers harder or\n"
        "easier and the level moves 1 or 2 levels that way within 7 levels around the\n"
        "start (see the docstring of services/state_estimator/dataset.py).\n"
    )
