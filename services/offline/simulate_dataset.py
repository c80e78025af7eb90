"""``mimics simulate-dataset``: virtual subjects through the data-collection protocol.

Each virtual subject (:mod:`common.sim.subject`) is the player of the simulated
ball game (:class:`~services.sim_game.game.SimGame`, levels 1..7 as in ``mimics
up``) and goes through the protocol of the data-collection sessions, in simulated
time, faster than real time and without the network:

1. a rest baseline of ``rest_s`` (2 min), resting;
2. ``n_periods`` (6) task periods of ``period_s`` (2 min). After each, the subject
   answers "harder or easier?". "Same" is not offered (``answers="binary"``, the
   study's protocol): the answer is drawn from the subject's answer probabilities
   conditioned on not "same" (exactly what re-drawing
   :meth:`~common.sim.subject.VirtualSubject.answer` until it is not "same" gives,
   without the loop). With ``answers="three"`` "same" is offered and the answer is
   drawn from all three probabilities (one uniform draw, as ``answer`` does);
3. the difficulty then moves 1 or 2 levels (equally likely) in the answered
   direction, within a range of 7 consecutive levels around the starting level:
   ``[start - 3, start + 3]``, shifted to fit inside the game's levels (with the
   game's 7 levels, all of them); at an edge of the range it moves less, or stays.
   After "same" it stays (and no move is drawn).

The starting level (``start_level=None``) is the subject's capability at the
start, rounded, plus -1, 0 or +1 at random: near the optimal-challenge band, so
that both answers occur.

With a ``schedule`` (e.g. ``(1, 3, 5, 7)``) every subject plays those levels instead,
one period each, in that order, whatever it answers: the design of a study of fixed
levels of increasing demand (such as the exergame table in ``tests/data/gdd_exergame``),
for a simulated twin of its table (``dataset.csv``, label ``level``). With
``schedule="random"`` (``--schedule random``, ``SimConfig.random_schedule``) each subject
plays ``n_periods`` levels drawn at random instead: every level once, in a random order,
before any level comes again (with 6 periods, 6 of the 7 levels). Levels below, in and
above each person's band all occur, so all three answers do (``--answers three``: the
answer-driven protocol holds the level on "same", which then dominates), and time and
fatigue do not line up with the level.

The measurements are those of the running station, made by a
:class:`~services.offline.station.SimStation`: the simulated amplifier and robot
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

The rows are a :class:`~services.state_estimator.dataset.Dataset`.

``station="gait"`` (``--station-type gait``) runs the same protocol on the gait station
instead (:mod:`services.offline.gait_station`): a virtual walker in the simulated
Lokomat, rest standing, task periods at the 7 gait levels (speed, guidance) of
:data:`~common.gait_levels.GAIT_LEVELS`, the answers drawn from the
walker's answer probabilities; the rows then have the gait station's variables
(:data:`~services.state_estimator.variables.GAIT_VARIABLES`: ``level``, the
rest-relative physiological variables, the rest-relative heart-rate residual from the
walker's own heart-rate model, calibrated on a walk before the session, and the gait
variables) and its input groups (``level``, ``gait``, ``psychophysiology``,
``physio_residual``, ``level+gait``, ``all``, ``all_residual``). ``info`` then has
``hr_calibration``: each walker's model, its R² on the calibration walk and its cost.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common.argparsing import RaisingParser
from common.ball_game import GAME_LEVELS
from common.game_protocol import SetDifficulty
from common.sim.populations import POPULATION_ALIASES, short_name
from services.offline.cli_args import add_simulate_arguments
from services.state_estimator.dataset import (
    _FIELDS,
    ALL_LABELS,
    FORMAT,
    LABELS,
    VERSION,
    Dataset,
)
from services.state_estimator.variables import ALL_NAMES, GAIT_VARIABLES, period_variables

__all__ = [
    "ANSWER_MODES",
    "SimConfig",
    "add_simulate_arguments",
    "level_range",
    "simulate_dataset",
    "simulate_main",
    "simulate_subject",
]

_RANGE_LEVELS = 7
#: ``answers``: the study's harder/easier, or harder/same/easier ("ternary": the same,
#: as ``mimics evaluate-loop`` names it)
ANSWER_MODES: tuple[str, ...] = ("binary", "three", "ternary")
#: ``station``: the arm station (game, amplifier, robot) or the gait station (Lokomat)
STATIONS: tuple[str, ...] = ("arm", "gait")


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
    levels: tuple[int, int] = GAME_LEVELS  # the game's levels
    schedule: tuple[int, ...] = ()  # fixed levels, one period each (empty: answer-driven)
    random_schedule: bool = False  # levels drawn per subject (schedule_of), not answer-driven
    answers: str = "binary"  # "three": "same" is offered too (and holds the level)
    station: str = "arm"  # "gait": the Lokomat and a virtual walker (gait_station.py)

    def __post_init__(self) -> None:
        if self.station not in STATIONS:
            raise ValueError(f"station must be arm or gait, got {self.station!r}")
        if self.station == "gait" and self.adaptive:
            raise ValueError("adaptive assistance is the arm robot's; not for the gait station")
        if self.answers not in ANSWER_MODES:
            raise ValueError(f"answers must be binary or three, got {self.answers!r}")
        if self.answers == "ternary":
            object.__setattr__(self, "answers", "three")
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
        bad = [v for v in self.schedule if not (isinstance(v, int) and lo <= v <= hi)]
        if bad:
            raise ValueError(f"schedule levels must be integers in [{lo}, {hi}], got {bad[0]!r}")
        if self.schedule and self.random_schedule:
            raise ValueError("a fixed schedule or a random one, not both")
        if self.schedule and len(self.schedule) != self.n_periods:
            raise ValueError(
                f"a schedule of {len(self.schedule)} levels for {self.n_periods} periods"
            )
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


def _subject_seeds(seed: int, index: int, n: int = 4) -> list[np.random.SeedSequence]:
    """The subject's ``n`` seed sequences (the first four the same for any ``n``)."""
    return np.random.SeedSequence(int(seed), spawn_key=(int(index),)).spawn(n)


def schedule_of(
    config: SimConfig, rng: np.random.Generator, levels: tuple[int, int]
) -> tuple[int, ...]:
    """The subject's levels, one per period: the fixed schedule, or with
    ``random_schedule`` a draw from ``rng`` (every level of ``levels`` once, in a random
    order, before any comes again), or ``()`` for the answer-driven protocol."""
    if not config.random_schedule:
        return tuple(config.schedule)
    lo, hi = levels
    out: list[int] = []
    while len(out) < config.n_periods:
        out.extend(int(v) for v in rng.permutation(np.arange(lo, hi + 1)))
    return tuple(out[: config.n_periods])


def simulate_subject(index: int, config: SimConfig) -> dict[str, Any]:
    """One virtual subject through the protocol; the rows as plain arrays.

    The subject is the player of a :class:`~services.sim_game.game.SimGame` on
    ``config.levels`` and is measured by a :class:`~services.offline.station.SimStation`
    (the amplifier, the robot and the real cores, as in ``mimics up``).

    Returns a dict with ``X`` (n_periods, 33), ``y``, ``subject``, ``population``,
    ``period``, ``difficulty``, ``challenge`` and ``elapsed_s`` (wall-clock).
    Deterministic for ``(config.seed, index)``.
    """
    from common.sim.subject import SubjectParams
    from services.offline.station import SimStation, StationSettings
    from services.sim_game.game import SimGame

    t_wall = time.perf_counter()
    c = config
    ss_params, ss_amp, ss_robot, ss_proto = _subject_seeds(c.seed, index)
    rng = np.random.default_rng(ss_proto)
    name = f"{short_name(c.population)}-{c.seed}-{index:03d}"
    params = SubjectParams.sample(
        c.population, seed=int(ss_params.generate_state(1)[0]), levels=c.levels, subject=name
    )
    game = SimGame(c.levels, seed=int(rng.integers(2**31)), params=params, answer_delay_s=0.0)
    subject = game.subject
    lo, hi = subject.levels
    schedule = schedule_of(c, rng, (lo, hi))
    if schedule:
        start = schedule[0]
    elif c.start_level is None:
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
        answer = _draw_answer(probs, float(rng.random()), c.answers)
        X.append(row_vars.values)
        y.append(answer)
        periods.append(p)
        diffs.append(m.level)
        chall.append(m.challenge)
        if answer != "same":  # "same" holds the level (and draws no move)
            move = int(rng.integers(1, 3)) * (1 if answer == "harder" else -1)
            level = int(min(r_hi, max(r_lo, level + move)))
        if schedule and p < len(schedule):
            level = schedule[p]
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


def _draw_answer(probs: dict[str, float], u: float, answers: str) -> str:
    """The answer for the uniform draw ``u``: binary, ``P(harder | not same)``; three,
    the cumulative probabilities in the order easier, same, harder
    (:data:`common.sim.subject.ANSWERS`, as ``VirtualSubject.answer``)."""
    if answers == "binary":
        p_h, p_e = probs["harder"], probs["easier"]
        return "harder" if u * (p_h + p_e) < p_h else "easier"
    from common.sim.subject import ANSWERS

    total = sum(probs[a] for a in ANSWERS)
    acc = 0.0
    for a in ANSWERS:
        acc += probs[a] / total
        if u < acc:
            return a
    return ANSWERS[-1]


def _worker(task: tuple[int, SimConfig]) -> tuple[int, dict[str, Any]]:
    index, config = task
    if config.station == "gait":
        from services.offline.gait_station import simulate_gait_subject

        return index, simulate_gait_subject(index, config)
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
    schedule: Sequence[int] | str | None = None,
    answers: str = "binary",
    station: str = "arm",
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
    schedule : sequence of int or "random", optional
        Fixed levels, one period each (``n_periods`` is then their number), or
        ``"random"``: ``n_periods`` levels drawn per subject (:func:`schedule_of`).
    answers : str
        ``"binary"`` (the study's harder/easier) or ``"three"`` (harder/same/easier:
        labels include ``"same"``, which holds the level).
    station : str
        ``"arm"`` (the game, amplifier and robot) or ``"gait"`` (the Lokomat and a
        virtual walker; ``robot_rate`` is then the Lokomat's rate).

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
    random_schedule = isinstance(schedule, str)
    if random_schedule and schedule != "random":
        raise ValueError(f"schedule must be levels or 'random', got {schedule!r}")
    sched = tuple(int(v) for v in schedule) if schedule and not random_schedule else ()
    config = SimConfig(
        population=population,
        seed=seed,
        rest_s=float(rest_s),
        period_s=float(period_s),
        n_periods=len(sched) if sched else n_periods,
        schedule=sched,
        random_schedule=random_schedule,
        start_level=start_level,
        adaptive=bool(adaptive),
        robot_rate=float(robot_rate),
        answers=answers,
        station=station,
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
    if config.station == "gait":  # each walker's own heart-rate model (gait_station.py)
        info["hr_calibration"] = [r["calibration"] for r in order]
    names = GAIT_VARIABLES if config.station == "gait" else ALL_NAMES
    return Dataset(names=names, info=info, **cat)


# ---------------------------------------------------------------------- command line


def simulate_main(argv: Sequence[str] | argparse.Namespace | None = None) -> int:
    """``mimics simulate-dataset``: write ``OUT/dataset.npz``, ``README.txt`` and ``summary.json``.

    ``argv`` is the option list (default ``sys.argv[1:]``) or a parsed namespace
    (from :func:`add_simulate_arguments`). Progress goes to stderr, one line per
    subject. Returns 0; bad arguments raise ValueError with a one-line message.
    """
    if isinstance(argv, argparse.Namespace):
        args = argv
    else:
        parser = add_simulate_arguments(RaisingParser(prog="mimics simulate-dataset"))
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
        schedule=getattr(args, "schedule", None),
        answers=getattr(args, "answers", "binary"),
        station=getattr(args, "station_type", "arm"),
    )
    path = ds.save(out / "dataset.npz")
    ds.to_csv(out / "dataset.csv")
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
    labels = ALL_LABELS if cfg.get("answers") == "three" else LABELS
    return {
        "format": FORMAT,
        "version": VERSION,
        "rows": len(ds),
        "subjects": len(ds.subjects()),
        "variables": len(ds.names),
        "labels": {lab: int((ds.y == lab).sum()) for lab in labels},
        "valid_fraction": float(ds.valid.mean()) if len(ds) else math.nan,
        "mean_challenge": {
            lab: float(np.nanmean(ds.challenge[ds.y == lab])) if (ds.y == lab).any() else None
            for lab in labels
        },
        "station": cfg.get("station", "arm"),
        **_calibration_summary(ds.info.get("hr_calibration")),
        "config": cfg,
        "seconds_per_subject": float(np.mean(sub_s)) if sub_s else None,
        "wall_s": ds.info.get("wall_s"),
    }


def _calibration_summary(cal: Any) -> dict[str, Any]:
    """The gait walkers' heart-rate calibrations in brief (nothing for the arm)."""
    if not cal:
        return {}
    r2 = [float(c["r2"]) for c in cal]
    secs = [float(c["seconds"]) for c in cal]
    return {
        "hr_calibration": {
            "r2_median": float(np.median(r2)),
            "r2_min": float(np.min(r2)),
            "seconds_per_subject": float(np.mean(secs)),
        }
    }


def _readme(s: dict[str, Any]) -> str:
    cfg = s.get("config", {})
    three = cfg.get("answers") == "three"
    gait = cfg.get("station") == "gait"
    return (
        "Simulated data-collection dataset (mimics simulate-dataset)\n"
        "\n"
        + (
            "Station: gait (--station-type gait): a virtual walker in the simulated Lokomat;\n"
            "  rest standing, task periods at gait levels 1-7 (speed 1.0-3.0 km/h,\n"
            "  guidance 1.0-0.4: services/offline/gait_station.py); difficulty = level.\n"
            "  Variables: level, the rest-relative physiological variables, the rest-\n"
            "  relative heart-rate residual d_hr_residual_bpm (each walker's own heart-rate\n"
            "  model, identified on a calibration walk before the session) and the gait\n"
            "  variables; groups for mimics evaluate --groups: level, gait,\n"
            "  psychophysiology, physio_residual, level+gait, all, all_residual.\n"
            if gait
            else "Station: arm (the ball game, the amplifier and the haptic robot).\n"
        )
        + "\n"
        "dataset.npz: load with services.state_estimator.dataset.Dataset.load(path)\n"
        "  (or numpy.load(path, allow_pickle=False)): "
        f"X (rows x {s['variables']} variables, NaN where\n"
        "  invalid), names, y ('harder' = task too easy, 'easier' = too hard"
        + (", 'same' = suitable" if three else "")
        + "), subject,\n"
        "  population, period, difficulty, challenge (latent, ground truth), info (JSON).\n"
        "\n"
        f"population {cfg.get('population')}, seed {cfg.get('seed')}, "
        f"rest {cfg.get('rest_s')} s, {cfg.get('n_periods')} periods of "
        f"{cfg.get('period_s')} s, adaptive assistance {cfg.get('adaptive')}, "
        f"{'Lokomat' if gait else 'robot'} {cfg.get('robot_rate')} Hz\n"
        f"{s['rows']} rows of {s['subjects']} subjects; labels {s['labels']}; "
        f"valid fraction {s['valid_fraction']:.3f}\n"
        + (
            f"Protocol: rest, then the fixed levels {list(cfg['schedule'])}, one period each,\n"
            "whatever the subject answers (it still answers harder or easier: y).\n"
            if cfg.get("schedule")
            else "Protocol: rest, then each subject's levels drawn at random (every level\n"
            "once, in a random order, before any comes again), one period each, whatever\n"
            "the subject answers (its answers are y).\n"
            if cfg.get("random_schedule")
            else "Protocol: rest, then task periods; after each the subject answers harder or\n"
            "easier and the level moves 1 or 2 levels that way within 7 levels around the\n"
            "start (see the docstring of services/offline/simulate_dataset.py).\n"
            + (
                "'Same' was offered too (--answers three): after it the level stays.\n"
                if three
                else ""
            )
        )
        + "dataset.csv: the same rows as a feature table (mimics evaluate dataset.csv\n"
        "  --subject-column subject --label-column difficulty|answer --exclude period,challenge).\n"
    )
