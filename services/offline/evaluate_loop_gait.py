"""``mimics evaluate-loop --station-type gait``: the gait station's closed loop, offline.

The gait twin of :mod:`services.offline.evaluate_loop`: for every seeded virtual walker
(:class:`~common.sim.walker.VirtualWalker`) and every controller, one session in simulated
time, faster than real time and without the network.

The walkers, and what is held out
---------------------------------
Walker ``i`` of population ``P`` and seed ``S`` is walker ``i`` of ``mimics
simulate-dataset --station-type gait --population P --seed S`` (the same person: the same
:class:`~common.sim.walker.WalkerParams` draw and name, e.g. ``chronic-gait-0-000``);
``--subjects N`` evaluates walkers ``0..N-1``. Nothing is trained on them:

* ``ada``'s model is trained in the run on the walkers of seed ``S + 10000``
  (:data:`ADA_SEED_OFFSET`; ``--ada-train`` of them per population, through the dataset
  protocol of :func:`~services.offline.gait_station.simulate_gait_subject`, binary
  answers, the evaluation's rest and period lengths, the Lokomat at ``robot_rate``), or
  is the packaged gait model (a model under ``services/state_estimator/models/`` whose
  variables are the gait station's) when its saved training subjects hold none of the
  evaluated walkers (``--ada-model auto``, the default; ``train`` always trains; a file
  is used as given, after the same check);
* ``rl`` is trained (:func:`~services.rl_agent.effort_task.train_effort`,
  ``--effort-train`` sessions, agent seed ``S``) on 30 walkers of seed ``S + 20000``
  (:data:`EFFORT_SEED_OFFSET`, :data:`EFFORT_WALKERS`).

The output names all three sets.

Level controllers (``fixed``, ``protocol``, ``ada``)
-----------------------------------------------------
A :class:`~services.offline.gait_station.GaitSimStation` (the Lokomat with the walker in
it, the simulated amplifier and the feature cores) plays the bridge's own timeline: an
:class:`~services.scenario_bridge.session.ExperimentSession` (a rest, standing, then
``n_periods`` task periods of ``period_s``; default the arm's 120 s rest and 6 x 120 s) on
the gait levels :data:`~common.gait_levels.GAIT_LEVEL_RANGE` (1..7,
:data:`~common.gait_levels.GAIT_LEVELS`: speed and guidance), starting at level 4. After
each task period the walker is asked "harder or easier?"
(:meth:`~common.sim.walker.VirtualWalker.answer`, "same" allowed; ``--answers binary``:
conditioned on not "same"), from a generator of the session's own, and the next level
goes through an :class:`~services.scenario_bridge.arbitration.Arbiter` (``max_step`` 2; a
silent controller is held at its deadline):

``fixed``
    the arbiter's ``fixed`` mode at the start level: it never moves.
``protocol``
    the session's own proposal (1 or 2 levels in the answered direction, a random
    direction on "same").
``ada``
    the estimator service's :class:`~services.state_estimator.ada.AdaController` (through
    :class:`services.offline.evaluate_loop._Ada`, the arm evaluation's), one per session,
    fed each period's row (:func:`~services.state_estimator.variables.gait_period_variables`,
    the model's variables of it) and the answer; no balls at this station, so no
    performance reading. A model trained in the run is a weighted vote of KALDAs on the
    group ``all`` of :data:`~services.state_estimator.variables.GAIT_GROUPS` (the packaged
    arm model's method and group; the variables valid in at least half of the training
    periods). A model that reads the heart-rate residual gets it as the dataset's rows
    do: the walker's own heart-rate model calibrated with the dataset's seed
    (:func:`~services.offline.gait_station.calibrate_hr_model`) and stepped through the
    session's periods.

Only ``ada`` reads the measurements, so ``fixed`` and ``protocol`` sessions tick the
Lokomat at ``fast_rate`` (8 Hz, one tick a step) instead of ``robot_rate`` (200 Hz): the
walker's states are exact first-order steps and the Lokomat's ramps are per tick, so the
truth does not depend on it (``simulate_gait_subject`` of chronic walker 0, seed 0: its
six period challenges at 8 Hz within 4e-5 of 200 Hz's), and the answers come from the
session's generator, not the walker's.

rl: the effort task
-------------------
At the gait station rl commands speed and guidance, not the level, so its session is
the effort task's (:func:`~services.rl_agent.effort_task.run_session` on
:func:`~services.offline.gait_effort.make_gait_effort_env`, settings ``effort``, default
:class:`~services.rl_agent.gait_env.GaitEnvSettings`: a 7-min warm-up, then 25 decisions of
60 s), greedy, with the task's heart-rate shield. Its baseline is the same session under
fixed guidance (row ``fixed guidance``: the ``hold`` policy, shield off, as the effort
benchmark's), on the same walker with the same seed, so the warm-up, the walker's noise and
the chest belt's noise are the same and only the actions differ. For these two rows a
*period* is one decision window.

Outcome
-------
Per controller: the share of periods whose challenge averaged over the period lies in the
walker's band (``|challenge| <= 1``, the walker's own definition), overall and from period
3 on (:data:`~services.offline.evaluate_loop.FROM_PERIOD`), and the share of time in band;
the walker's latent effort (its mean over the task periods, or over the decision windows);
the effort gained over fixed: ``protocol`` and ``ada`` minus ``fixed`` (level), rl minus
fixed guidance, paired per walker; and the share of the task time with the heart rate in
the safe band. The safe band is the effort task's (Karvonen, ``band_high`` 0.3 of the heart
rate reserve above rest, below ``rest - margin_bpm`` counting as out too), here with the
walker's own rest and maximal heart rate and its true heart rate, so that every controller
is held to the same band; rl's rows also give the task's own reading (the chest belt against
the band of the heart-rate model identified on the warm-up), its measured effort (the
patient's power relative to the warm-up's) and the share of its actions the shield replaced.

Figures
-------
``mimics evaluate-loop --station-type gait`` with its defaults: 4 chronic walkers
(``chronic-gait-0-000..003``, impairment 0.20-0.44); ada's model the packaged
``models/gait.npz`` (an ADIM vote on the group ``all``, trained on 28 walkers of seeds 1
and 2); rl trained on 100 sessions of 30 walkers of seed 20000. It took **83 s** wall
with 2 workers on this 2-core machine (164 CPU-seconds; load average 0.4-1.6,
``tests/bench/evaluate_loop_gait.py``): rl's training 75 s on one worker while the other
ran the sessions, an ada session 13-14 s (the Lokomat at 200 Hz), a fixed or protocol
session 3.7 s (8 Hz), an effort session 0.6-1.1 s. ``--subjects 12`` (the same four and
eight more, impairment 0.10-0.69) and ``--ada-model train`` (ada's model trained in the run
on 12 walkers of seed 10000: 63 of their 72 periods complete, a KALDA vote on 29 variables)
were measured too; with the training (12 walkers of 14 minutes at 200 Hz, each calibrating
its heart-rate model) the default run took 457 s and ``--subjects 12`` 643 s, while other
jobs loaded the machine (load average 3-6).

=======================  ===============  ============  ======  ==============  ==========
controller               in band          time in band  effort  gain over       HR in band
                         (all / from 3)                         fixed
=======================  ===============  ============  ======  ==============  ==========
4 walkers
fixed (level 4)          54 / 69 %        52 %          0.446                   100 %
protocol                 71 / 88 %        71 %          0.567   +0.121 (+27 %)  88 %
ada (gait.npz)           83 / 100 %       83 %          0.566   +0.120 (+27 %)  100 %
ada (trained in run)     88 / 100 %       87 %          0.585   +0.140 (+31 %)  100 %
fixed guidance           0 / 0 %          0 %           0.335                   100 %
rl                       64 / 70 %        64 %          0.486   +0.152 (+45 %)  100 %
12 walkers
fixed (level 4)          57 / 65 %        57 %          0.467                   100 %
protocol                 71 / 79 %        71 %          0.559   +0.092 (+20 %)  86 %
ada (gait.npz)           88 / 100 %       88 %          0.588   +0.121 (+26 %)  92 %
ada (trained in run)     85 / 94 %        86 %          0.608   +0.142 (+30 %)  85 %
fixed guidance           8 / 8 %          8 %           0.354                   100 %
rl                       59 / 63 %        59 %          0.475   +0.122 (+34 %)  100 %
=======================  ===============  ============  ======  ==============  ==========

rl over fixed guidance, measured effort (the patient's power over the warm-up's): 1.00 ->
1.47 (+47 %) on the 4 walkers, 1.00 -> 1.39 (+40 %) on the 12; over the session's last half
+0.147 and +0.108 latent; per walker (12) from -0.001 to +0.263, two of them about 0. The
task's own heart-rate reading (the chest belt in the band of the model identified on the
warm-up) is 100 % in band for rl and fixed guidance alike; the shield replaced 25 % and 22 %
of rl's actions. rl raises the effort without keeping the challenge in the walker's band
(it is not its goal: 63 % of its windows from the third on, against fixed guidance's 8 %);
ada keeps the challenge in band at the cost of the heart rate, which neither level
controller reads: on the 12 walkers two of its sessions with gait.npz (impairment 0.21 and
0.24, at levels 7 and 6) have the heart rate above the safe band (0.3 of the heart-rate
reserve) for most of their last three periods, four with the model trained in the run
(impairment 0.21-0.69, levels 5-7). The one session of the latter with periods out of the
challenge band from period 3 (impairment 0.69) drifts above it at level 5 as the walker
tires.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from common.argparsing import RaisingParser
from common.gait_levels import GAIT_LEVEL_RANGE
from common.sim.populations import POPULATION_ALIASES, short_name
from common.sim.walker import VirtualWalker, WalkerOutput, WalkerParams
from services.offline.cli_args import (
    CONTROLLERS,
    RL_PRETRAIN_SESSIONS,
    add_evaluate_loop_arguments,
)
from services.offline.evaluate_loop import (
    _DEADLINE_S,
    ANSWER_OPTIONS,
    FROM_PERIOD,
    START_LEVEL,
    _Ada,
    _arbiter,
    _clean,
    _experiment_session,
    _share,
    progress_line,
)
from services.rl_agent.gait_env import GaitEnvSettings

if TYPE_CHECKING:
    from services.scenario_bridge.arbitration import Decision
    from services.scenario_bridge.session import StartPeriodAction

__all__ = [
    "ADA_SEED_OFFSET",
    "EFFORT_SEED_OFFSET",
    "EFFORT_WALKERS",
    "GaitLoopConfig",
    "GaitLoopResult",
    "evaluate_loop_gait",
    "evaluate_loop_gait_main",
    "fit_ada_model",
    "run_effort_session",
    "run_level_session",
    "train_effort_agent",
    "true_hr_band",
    "walker_params",
]

#: ada's training walkers: simulate-dataset --station-type gait --seed S + ADA_SEED_OFFSET
ADA_SEED_OFFSET = 10_000
#: rl's training walkers: the same draw at seed S + EFFORT_SEED_OFFSET
EFFORT_SEED_OFFSET = 20_000
EFFORT_WALKERS = 30  # the effort benchmark's training population (tests/bench/effort_rl.py)
GAIT_POPULATIONS: tuple[str, ...] = ("chronic_stroke",)
LEVEL_CONTROLLERS: tuple[str, ...] = ("fixed", "protocol", "ada")
HOLD = "hold"  # rl's baseline: the effort task under fixed guidance
_LABELS = {"hold": "fixed guidance"}
#: whose effort each row's gain is over
BASELINE = {"protocol": "fixed", "ada": "fixed", "rl": HOLD}
#: the arm-only options and their defaults: given for the gait station, a one-line error
_ARM_ONLY = {
    "family": False,
    "models": ("reference",),
    "no_haptics": False,
    "perf_shift": 0.0,
    "performance_curve": "",
    "calibration_periods": 0,
    "rl_pretrain": RL_PRETRAIN_SESSIONS,
}

Progress = Callable[[int, int, str, float], None]


@dataclass(frozen=True)
class GaitLoopConfig:
    """One gait evaluation's settings (see the module docstring)."""

    populations: tuple[str, ...] = GAIT_POPULATIONS
    n_subjects: int = 4
    controllers: tuple[str, ...] = CONTROLLERS
    n_periods: int = 6
    rest_s: float = 120.0
    period_s: float = 120.0
    seed: int = 0
    start_levels: tuple[int, ...] = (START_LEVEL,)
    answers: str = "ternary"  # "binary": the study's harder/easier, never "same"
    robot_rate: float = 200.0  # the Lokomat where the measurements are read (ada)
    fast_rate: float = 8.0  # fixed and protocol: the truth does not depend on it
    amp_rate: float = 256.0
    step_s: float = 0.125
    ada_model: str = "auto"  # "auto", "train" or a model file
    ada_train: int = 12  # walkers per population ada's model is trained on in the run
    effort_train: int = 100  # effort-task sessions rl is trained on
    effort: GaitEnvSettings = field(default_factory=GaitEnvSettings)

    def __post_init__(self) -> None:
        from services.offline.station import check_whole_samples

        pops = []
        for p in self.populations:
            if p not in POPULATION_ALIASES:
                raise ValueError(f"unknown population {p!r}; use healthy, subacute or chronic")
            pops.append(POPULATION_ALIASES[p])
        if not pops:
            raise ValueError("at least one population is needed")
        object.__setattr__(self, "populations", tuple(dict.fromkeys(pops)))
        ctl = tuple(dict.fromkeys(self.controllers))
        bad = [c for c in ctl if c not in CONTROLLERS]
        if bad or not ctl:
            raise ValueError(
                f"controllers must be among {', '.join(CONTROLLERS)}, got {bad[0] if bad else ''!r}"
            )
        object.__setattr__(self, "controllers", ctl)
        for name in ("n_subjects", "n_periods", "seed", "ada_train", "effort_train"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"{name} must be an integer, got {v!r}")
        if self.n_subjects < 1 or self.n_periods < 1:
            raise ValueError("n_subjects and n_periods must be >= 1")
        if self.seed < 0 or self.effort_train < 0:
            raise ValueError("seed and effort_train must be >= 0")
        if self.ada_train < 2:
            raise ValueError(f"ada_train must be >= 2 walkers, got {self.ada_train}")
        lo, hi = GAIT_LEVEL_RANGE
        starts = tuple(dict.fromkeys(self.start_levels))
        if not starts or any(isinstance(k, bool) or not isinstance(k, int) for k in starts):
            raise ValueError(f"start_levels must be integers, got {self.start_levels}")
        if any(not lo <= k <= hi for k in starts):
            raise ValueError(f"start_levels must lie in {lo}..{hi}, got {self.start_levels}")
        object.__setattr__(self, "start_levels", starts)
        if self.answers not in ANSWER_OPTIONS:
            raise ValueError(f"answers must be one of {', '.join(ANSWER_OPTIONS)}")
        for name in ("rest_s", "period_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{name} must be a number, got {v!r}")
        if self.rest_s < 10 or self.period_s < 10:
            raise ValueError("rest_s and period_s must be at least 10 s")
        check_whole_samples(
            self.step_s, robot_rate=self.robot_rate, fast_rate=self.fast_rate,
            amp_rate=self.amp_rate,
        )  # fmt: skip
        if not isinstance(self.effort, GaitEnvSettings):
            raise ValueError("effort must be a GaitEnvSettings")
        if self.ada_model not in ("auto", "train") and not os.path.isfile(self.ada_model):
            raise ValueError(f"--ada-model: no such file {self.ada_model!r} (or auto, train)")

    @property
    def options(self) -> tuple[str, ...]:
        """The answers the question offers."""
        return tuple(ANSWER_OPTIONS[self.answers] or ("harder", "same", "easier"))


# ---------------------------------------------------------------------- walkers, seeds


def walker_params(population: str, seed: int, index: int) -> WalkerParams:
    """Walker ``index`` of ``simulate-dataset --station-type gait --seed seed``: the same
    draw and name as :func:`~services.offline.gait_station.simulate_gait_subject`."""
    import msgspec

    from services.offline.simulate_dataset import _subject_seeds

    population = POPULATION_ALIASES[population]
    ss_params = _subject_seeds(seed, index)[0]
    params = WalkerParams.sample(population, seed=int(ss_params.generate_state(1)[0]))
    name = f"{short_name(population)}-gait-{seed}-{index:03d}"
    return msgspec.structs.replace(params, subject=name)


def _session_seeds(seed: int, index: int) -> dict[str, int]:
    """The devices' seeds (the dataset protocol's), the session's, the answers' and the
    effort task's, all from walker ``index``'s seed sequences."""
    from services.offline.simulate_dataset import _subject_seeds

    _, ss_amp, ss_lok, ss_proto = _subject_seeds(seed, index)
    s_session, s_answers, s_effort = ss_proto.spawn(3)
    return {
        "amp": int(ss_amp.generate_state(1)[0]),
        "lokomat": int(ss_lok.generate_state(1)[0]),
        "session": int(s_session.generate_state(1)[0] >> 1),
        "answers": int(s_answers.generate_state(1)[0]),
        "effort": int(s_effort.generate_state(1)[0] >> 1),
    }


def true_hr_band(params: WalkerParams, settings: GaitEnvSettings) -> tuple[float, float]:
    """The effort task's safe band with the walker's own rest and maximal heart rate."""
    from services.rl_agent.gait_env import hr_band

    return hr_band(params.rest_hr_bpm, params.hr_max, settings.band_high)


def _hr_in(hr: float, band: tuple[float, float], margin: float) -> bool:
    # as the effort task counts it: below the floor by more than the margin is out too
    return band[0] - margin <= hr <= band[1]


class _TallyWalker(VirtualWalker):
    """The walker, tallying its latent effort and true heart rate at every tick the
    Lokomat steps it (the station keeps only the challenge)."""

    def __init__(self, params: WalkerParams, band: tuple[float, float], margin: float) -> None:
        super().__init__(params)
        self.hr_band, self.margin = band, margin
        self.clear()

    def clear(self) -> None:
        self.t_s = self.effort_s = self.hr_in_s = 0.0

    def step(self, dt: float, speed_kmh: float, guidance: float, bws: float) -> WalkerOutput:
        out = super().step(dt, speed_kmh, guidance, bws)
        self.t_s += dt
        self.effort_s += dt * out.effort
        self.hr_in_s += dt * _hr_in(out.heart_rate_bpm, self.hr_band, self.margin)
        return out


def _answer(walker: VirtualWalker, rng: np.random.Generator, answers: str) -> str:
    if answers == "ternary":
        return walker.answer(rng)
    from services.offline.simulate_dataset import _draw_answer

    return _draw_answer(walker.answer_probabilities(), float(rng.random()), "binary")


# ---------------------------------------------------------------------- ada's model


def _packaged_gait_model() -> str | None:
    """The packaged model whose variables are the gait station's, if there is one."""
    from services.state_estimator.methods import load_model
    from services.state_estimator.settings import DEFAULT_MODEL
    from services.state_estimator.variables import is_gait

    for path in sorted(DEFAULT_MODEL.parent.glob("*.npz")):
        try:
            if is_gait(load_model(path).variables or ()):
                return str(path)
        except ValueError:
            continue
    return None


def _usable(loaded: Any, evaluated: set[str]) -> str:
    """Why the model cannot be used for ``evaluated`` walkers ("" when it can)."""
    from services.state_estimator.variables import GAIT_VARIABLES

    names = set(loaded.variables or ())
    if not names or not names <= set(GAIT_VARIABLES):
        return "its variables are not the gait station's"
    trained = set(loaded.meta.get("subjects") or ())
    if not trained:
        return "it does not say which walkers it was trained on"
    if trained & evaluated:
        return f"it was trained on evaluated walkers ({', '.join(sorted(trained & evaluated))})"
    return ""


def _ada_rows(population: str, index: int, cfg: GaitLoopConfig) -> dict[str, Any]:
    """One training walker through the dataset protocol (binary answers)."""
    from services.offline.gait_station import simulate_gait_subject
    from services.offline.simulate_dataset import SimConfig

    sim = SimConfig(
        population=population, seed=cfg.seed + ADA_SEED_OFFSET, rest_s=float(cfg.rest_s),
        period_s=float(cfg.period_s), n_periods=cfg.n_periods, robot_rate=cfg.robot_rate,
        amp_rate=cfg.amp_rate, step_s=cfg.step_s, station="gait", answers="binary",
    )  # fmt: skip
    return simulate_gait_subject(index, sim)


def fit_ada_model(rows: Sequence[dict[str, Any]]) -> Any:
    """A weighted vote of KALDAs on the group ``all`` of the training walkers' rows (the
    packaged arm model's method and group: :data:`~services.state_estimator.variables.
    GAIT_GROUPS`), the variables valid in at least half of the periods, the periods with
    all of them valid. Returns a :class:`~services.state_estimator.methods.LoadedModel`."""
    from services.state_estimator.methods import LoadedModel, make
    from services.state_estimator.variables import GAIT_GROUPS, GAIT_VARIABLES

    group = [GAIT_VARIABLES.index(n) for n in GAIT_GROUPS["all"]]
    X = np.vstack([r["X"] for r in rows])[:, group]
    y = np.concatenate([r["y"] for r in rows])
    subjects = sorted({str(s) for r in rows for s in r["subject"]})
    cols = np.isfinite(X).mean(axis=0) >= 0.5
    if not cols.any():
        raise ValueError("ada: no gait variable is valid in half of the training periods")
    keep = np.isfinite(X[:, cols]).all(axis=1)
    classes = sorted(set(y[keep].tolist()))
    if len(classes) < 2:
        raise ValueError(
            f"ada: the training walkers' {int(keep.sum())} valid periods hold "
            f"{len(classes)} answer(s); more walkers are needed (--ada-train)"
        )
    model = make("kalda", vote=True, n_classes=len(classes))
    model.fit(X[keep][:, cols], y[keep])
    names = tuple(n for n, c in zip(GAIT_GROUPS["all"], cols, strict=True) if c)
    meta = {"subjects": subjects, "train_periods": int(keep.sum()), "method": "kalda vote"}
    return LoadedModel(estimator=model, variables=names, meta=meta)


# ---------------------------------------------------------------------- level sessions


def run_level_session(
    population: str,
    index: int,
    controller: str,
    cfg: GaitLoopConfig,
    start_level: int = START_LEVEL,
    ada_model: Any = None,
) -> dict[str, Any]:
    """One walker, one level controller (``fixed``, ``protocol`` or ``ada``, which needs
    ``ada_model``, a LoadedModel): the periods' levels, decisions and truth."""
    if controller not in LEVEL_CONTROLLERS:
        raise ValueError(f"not a level controller: {controller!r}")
    if controller == "ada" and ada_model is None:
        raise ValueError("an ada session needs ada_model")
    t_wall = time.perf_counter()
    run = _LevelRun(POPULATION_ALIASES[population], index, controller, cfg, start_level, ada_model)
    periods = run.play()
    out: dict[str, Any] = {
        "population": run.params.population,
        "subject": run.params.subject,
        "index": index,
        "controller": controller,
        "start_level": start_level,
        "impairment": run.params.impairment,
        "hr_band": list(run.walker.hr_band),
        "periods": periods,
        "clipped": run.arbiter.clipped_,
        "elapsed_s": time.perf_counter() - t_wall,
    }
    if run.ada is not None:
        out["learned"] = run.ada.learned
    return out


class _LevelRun:
    """One level session's parts: the station, the bridge's session and arbiter, a controller."""

    def __init__(
        self,
        population: str,
        index: int,
        controller: str,
        cfg: GaitLoopConfig,
        start_level: int,
        ada_model: Any,
    ) -> None:
        from services.offline.gait_station import GaitSimStation, GaitStationSettings

        self.controller, self.cfg = controller, cfg
        self.params = walker_params(population, cfg.seed, index)
        seeds = _session_seeds(cfg.seed, index)
        self.walker = _TallyWalker(self.params, true_hr_band(self.params, cfg.effort),
                                   cfg.effort.margin_bpm)  # fmt: skip
        rate = cfg.robot_rate if controller == "ada" else cfg.fast_rate
        self.station = GaitSimStation(
            self.walker,
            horizon_s=cfg.rest_s + cfg.n_periods * cfg.period_s,
            seeds=(seeds["amp"], seeds["lokomat"]),
            settings=GaitStationSettings(rate=rate, amp_rate=cfg.amp_rate, step_s=cfg.step_s),
        )
        self.rng = np.random.default_rng(seeds["answers"])
        self.session = _experiment_session(
            cfg, seeds["session"], start_level, GAIT_LEVEL_RANGE, ANSWER_OPTIONS[cfg.answers]
        )
        self.arbiter = _arbiter(controller, start_level, GAIT_LEVEL_RANGE)
        self.ada = (
            _Ada(start_level, cfg.options, loaded=ada_model, levels=GAIT_LEVEL_RANGE)
            if controller == "ada"
            else None
        )
        self.hr = self._hr_model(index) if self.ada is not None else None
        self.hr_rest: Any = None

    def _hr_model(self, index: int) -> Any:
        """The walker's own heart-rate model, calibrated as the dataset's walkers are
        (the same seed), when ada's model reads the heart-rate residual; else None."""
        from services.state_estimator.variables import HR_RESIDUAL

        if self.ada is None or HR_RESIDUAL not in self.ada.names:
            return None
        from services.offline.gait_station import calibrate_hr_model
        from services.offline.simulate_dataset import _subject_seeds
        from services.state_estimator.hr_model import SessionHrModel

        ss_cal = _subject_seeds(self.cfg.seed, index, 5)[4]
        cal = calibrate_hr_model(self.params, int(ss_cal.generate_state(1)[0]))
        hr = SessionHrModel(cal.params, cal.inputs)
        hr.reset()
        return hr

    def play(self) -> list[dict[str, Any]]:
        """Every period of the timeline; the task periods' records."""
        from services.scenario_bridge.session import EndSessionAction, StartPeriodAction

        periods: list[dict[str, Any]] = []
        actions = self.session.step(0.0)
        while True:
            start = next((a for a in actions if isinstance(a, StartPeriodAction)), None)
            if any(isinstance(a, EndSessionAction) for a in actions) or start is None:
                return periods
            if start.kind == "rest":
                r = self.station.rest(start.period, start.duration_s)
                if self.hr is not None:
                    from services.offline.gait_station import _STANDING, _hr_vector

                    self.hr_rest = _hr_vector(self.hr, r, _STANDING)
            else:
                periods.append(self._task(start))
            actions = self.session.step(self.station.t)

    def _task(self, start: StartPeriodAction) -> dict[str, Any]:
        """A task period at its level, the question, the next level through the arbiter."""
        from services.scenario_bridge.session import AskAction
        from services.state_estimator.variables import gait_period_variables

        p, level = start.period, start.level
        w = self.walker
        w.clear()
        m = self.station.task(p, level, start.duration_s)
        effort, hr_in = w.effort_s / w.t_s, w.hr_in_s / w.t_s
        t = self.station.t
        actions = self.session.step(t)
        if not any(isinstance(a, AskAction) for a in actions):
            raise RuntimeError(f"the session did not ask after period {p}")
        answer = _answer(w, self.rng, self.cfg.answers)
        self.session.on_answer(p, answer, t)
        decision = self.arbiter.period_ended(p, t)
        proposed: int | None = None
        extra: dict[str, Any] = {}
        if self.controller == "protocol":
            proposed = self.session.proposed_level_
        elif self.ada is not None:
            hr_p = None
            if self.hr is not None:  # stepped through every period, as the estimator does
                from services.offline.gait_station import _hr_vector

                hr_p = _hr_vector(self.hr, m, m.gait.as_dict() if m.gait is not None else {})
            row = gait_period_variables(
                m.physio, self.station.rest_features, m.gait, m.level, hr_p, self.hr_rest
            )
            proposed, extra = self.ada.decide(row, level, answer, None)
            idx = [row.names.index(n) for n in self.ada.names]
            extra["valid_variables"] = int(row.valid[idx].sum())
        decision = self._settle(decision, proposed, p, t)
        self.session.set_level(decision.level)
        return {
            "period": p,
            "level": level,
            "next_level": decision.level,
            "held": bool(decision.held),
            "proposed": proposed,
            "answer": answer,
            "challenge": m.challenge,
            "in_band": bool(abs(m.challenge) <= 1.0),
            "time_in_band": m.time_in_band,
            "effort": effort,
            "hr_in_band": hr_in,
            **extra,
        }

    def _settle(self, decision: Decision | None, proposed: int | None, period: int,
                t: float) -> Decision:  # fmt: skip
        """The arbiter's decision: its own (fixed), else the offer, else held at the deadline."""
        if decision is None and proposed is not None:
            decision = self.arbiter.offer(
                self.controller, int(proposed), period, t, self.controller
            )
        if decision is None:
            decision = self.arbiter.tick(t + _DEADLINE_S + 1.0)
        if decision is None:
            raise RuntimeError(f"the arbiter decided nothing for period {period}")
        return decision


# ---------------------------------------------------------------------- effort sessions


class _Probe:
    """The Lokomat as the effort task sees it, reading the walker's challenge and true
    heart rate after every second it runs (the task reports neither per window)."""

    def __init__(self, robot: Any) -> None:
        self._robot = robot
        self.samples: list[tuple[float, float]] = []

    def run(self, seconds: float) -> np.ndarray:
        rows = self._robot.run(seconds)
        o = self._robot.walker.output
        self.samples.append((o.challenge, o.heart_rate_bpm))
        return rows

    def __getattr__(self, name: str) -> Any:
        return getattr(self._robot, name)


def train_effort_agent(population: str, cfg: GaitLoopConfig) -> Any:
    """rl: the effort task's agent trained on :data:`EFFORT_WALKERS` walkers of seed
    ``cfg.seed + EFFORT_SEED_OFFSET`` (``cfg.effort_train`` sessions, agent seed ``cfg.seed``)."""
    from services.offline.gait_effort import make_gait_effort_env
    from services.rl_agent.effort_task import make_effort_agent, train_effort

    walkers = [
        walker_params(population, cfg.seed + EFFORT_SEED_OFFSET, j) for j in range(EFFORT_WALKERS)
    ]
    env = make_gait_effort_env(walkers, cfg.effort)
    return train_effort(env, make_effort_agent(cfg.seed), range(cfg.effort_train))


def run_effort_session(
    population: str, index: int, policy: str, cfg: GaitLoopConfig, agent: Any = None
) -> dict[str, Any]:
    """One walker in the effort task: ``policy`` ``"rl"`` (``agent``, greedy, shielded) or
    ``"hold"`` (fixed guidance, no shield), the same seed for both."""
    from services.offline.gait_effort import make_gait_effort_env
    from services.rl_agent.effort_task import run_session

    if policy not in ("rl", HOLD):
        raise ValueError(f"policy must be rl or hold, got {policy!r}")
    if policy == "rl" and agent is None:
        raise ValueError("an rl session needs its agent")
    t_wall = time.perf_counter()
    params = walker_params(population, cfg.seed, index)
    settings = cfg.effort if policy == "rl" else replace(cfg.effort, shield=False)
    env = make_gait_effort_env([params], settings)
    probes: list[_Probe] = []
    make_robot = env.make_robot

    def probed(walker: VirtualWalker, seed: int) -> _Probe:
        probes.append(_Probe(make_robot(walker, seed)))
        return probes[-1]

    env.make_robot = probed  # type: ignore[assignment]
    seed = _session_seeds(cfg.seed, index)["effort"]
    # a copy: greedy ties are broken by the agent's generator, so one session must not
    # move the next one's (in a pool every task gets its own copy anyway)
    agent = copy.deepcopy(agent) if policy == "rl" else None
    res = run_session(env, seed, agent=agent, options={"walker": 0})
    samples = np.asarray(probes[-1].samples)
    warm = sum(round(secs) for secs, _, _ in settings.warmup)
    d = round(settings.decision_s)
    n = len(res["latent"])
    if len(samples) != warm + n * d:
        raise RuntimeError(f"the probe read {len(samples)} s, expected {warm + n * d}")
    band, margin = true_hr_band(params, settings), settings.margin_bpm
    periods = []
    for k in range(n):
        ch, hr = samples[warm + k * d : warm + (k + 1) * d].T
        c = float(np.mean(ch))
        periods.append({
            "period": k + 1,
            "speed_kmh": res["speed"][k], "guidance": res["guidance"][k],
            "challenge": c, "in_band": bool(abs(c) <= 1.0),
            "time_in_band": float(np.mean(np.abs(ch) <= 1.0)),
            "effort": res["latent"][k], "measured": res["measured"][k],
            "hr_in_band": float(np.mean([_hr_in(h, band, margin) for h in hr])),
            "task_hr_in_band": res["in_band"][k], "shielded": bool(res["shielded"][k]),
            "reward": res["reward"][k],
        })  # fmt: skip
    return {
        "population": params.population,
        "subject": params.subject,
        "index": index,
        "controller": "rl" if policy == "rl" else HOLD,
        "seed": seed,
        "impairment": params.impairment,
        "hr_band": list(band),
        "task_band": list(env.band),
        "periods": periods,
        "elapsed_s": time.perf_counter() - t_wall,
    }


# ---------------------------------------------------------------------- the result


def _mean(values: Sequence[float]) -> float | None:
    return float(np.mean(values)) if len(values) else None


def _session_effort(s: dict[str, Any], key: str = "effort", last_half: bool = False) -> float:
    per = s["periods"][len(s["periods"]) // 2 :] if last_half else s["periods"]
    return float(np.mean([r[key] for r in per]))


def _pair_key(s: dict[str, Any]) -> tuple[str, int, int]:
    return (s["population"], s["index"], s.get("start_level", 0))


def _cell(sessions: list[dict[str, Any]]) -> dict[str, Any]:
    per = [r for s in sessions for r in s["periods"]]
    late = [r for r in per if r["period"] >= FROM_PERIOD]
    out: dict[str, Any] = {
        "sessions": len(sessions),
        "periods": len(per),
        "in_band": _share([r["in_band"] for r in per]),
        "in_band_from_3": _share([r["in_band"] for r in late]),
        "time_in_band": _mean([r["time_in_band"] for r in per]),
        "effort": _mean([_session_effort(s) for s in sessions]),
        "hr_in_band": _mean([r["hr_in_band"] for r in per]),
    }
    if per and "measured" in per[0]:
        out["measured"] = _mean([_session_effort(s, "measured") for s in sessions])
        out["effort_last_half"] = _mean([_session_effort(s, last_half=True) for s in sessions])
        out["task_hr_in_band"] = _mean([r["task_hr_in_band"] for r in per])
        out["shielded"] = _mean([float(r["shielded"]) for r in per])
    return out


def _gain(sessions: list[dict[str, Any]], base: list[dict[str, Any]]) -> dict[str, Any]:
    """The row's effort minus its baseline's, paired per walker (and start level)."""
    by = {_pair_key(s): s for s in base}
    pairs = [(s, by[_pair_key(s)]) for s in sessions if _pair_key(s) in by]
    if not pairs:
        return {}
    out: dict[str, Any] = {}
    for name, key, half in (("effort", "effort", False), ("measured", "measured", False),
                            ("effort_last_half", "effort", True)):  # fmt: skip
        if key not in pairs[0][0]["periods"][0]:
            continue
        d = [_session_effort(s, key, half) - _session_effort(b, key, half) for s, b in pairs]
        ref = _mean([_session_effort(b, key, half) for _, b in pairs])
        out[f"{name}_gain"] = _mean(d)
        out[f"{name}_gain_pct"] = 100 * _mean(d) / ref if ref else None  # type: ignore[operator]
        if name == "effort":
            out["per_walker"] = [
                {"subject": s["subject"], "gain": g} for (s, _), g in zip(pairs, d, strict=True)
            ]
    return out


@dataclass
class GaitLoopResult:
    """Sessions and their summary; :meth:`table` and :meth:`to_json` present them."""

    config: GaitLoopConfig
    sessions: list[dict[str, Any]]
    ada: dict[str, Any] = field(default_factory=dict)  # which model, trained on whom
    rl: dict[str, Any] = field(default_factory=dict)  # per population: its training
    wall_s: float = 0.0
    workers: int = 1
    summary: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.summary:
            self.summary = self._summarise()

    @property
    def rows(self) -> list[str]:
        """The table's rows: the level controllers, then fixed guidance and rl."""
        ctl = self.config.controllers
        rows = [c for c in ctl if c in LEVEL_CONTROLLERS]
        return rows + ([HOLD, "rl"] if "rl" in ctl else [])

    def _summarise(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for c in self.rows:
            ss = [s for s in self.sessions if s["controller"] == c]
            out[c] = _cell(ss)
            base = BASELINE.get(c)
            if base is not None:
                out[c].update(_gain(ss, [s for s in self.sessions if s["controller"] == base]))
        return out

    def walkers(self) -> str:
        cfg = self.config
        last = cfg.n_subjects - 1
        names = ", ".join(f"{short_name(p)}-gait-{cfg.seed}-000..{last:03d}"
                          for p in cfg.populations)  # fmt: skip
        return (
            f"walkers {names} (simulate-dataset --station-type gait --seed {cfg.seed}, "
            f"walkers 0..{last})"
        )

    def table(self) -> str:
        cfg = self.config

        def pct(v: float | None) -> str:
            return "  -" if v is None else f"{100 * v:3.0f}"

        def num(v: float | None, fmt: str = ".3f") -> str:
            return "-" if v is None else format(v, fmt)

        lines = [
            "Gait station: share of periods whose mean challenge lies in the walker's band "
            f"(|challenge| <= 1), overall / from period {FROM_PERIOD} on; the walker's mean "
            "latent effort; HR in the safe band",
            f"{'controller':<18}{'in band':>14}{'time in band':>14}{'effort':>9}"
            f"{'gain over fixed':>20}{'HR in band':>12}",
        ]
        for c in self.rows:
            s = self.summary[c]
            label = f"fixed (level {cfg.start_levels[0]})" if c == "fixed" and len(
                cfg.start_levels) == 1 else _LABELS.get(c, c)  # fmt: skip
            gain = "-"
            if s.get("effort_gain") is not None:
                rel = s.get("effort_gain_pct")
                gain = f"{s['effort_gain']:+.3f}" + ("" if rel is None else f" ({rel:+.0f} %)")
            band = f"{pct(s['in_band'])} % / {pct(s['in_band_from_3'])} %"
            lines.append(
                f"{label:<18}{band:>14}{pct(s['time_in_band']):>12} %{num(s['effort']):>9}"
                f"{gain:>20}{pct(s['hr_in_band']):>10} %"
            )
        if "rl" in self.summary:
            r, h = self.summary["rl"], self.summary[HOLD]
            e = cfg.effort
            lines.append(
                f"rl over fixed guidance (the effort task: {e.n_decisions} decisions of "
                f"{e.decision_s:g} s after its warm-up; a period is a decision window; the same "
                f"walkers and seeds): latent effort {num(r.get('effort_gain'), '+.3f')}, last "
                f"half {num(r.get('effort_last_half_gain'), '+.3f')}; measured effort "
                f"{num(h.get('measured'), '.2f')} -> {num(r.get('measured'), '.2f')} "
                f"({num(r.get('measured_gain'), '+.2f')}); HR in the task's own band (the chest "
                f"belt, the warm-up's HR model): rl {pct(r['task_hr_in_band']).strip()} %, fixed "
                f"guidance {pct(h['task_hr_in_band']).strip()} %; rl's actions shielded "
                f"{pct(r['shielded']).strip()} %"
            )
        held = [self.walkers()]
        if self.ada:
            held.append(f"ada: {self.ada['description']}")
        if "rl" in cfg.controllers:
            held.append(
                f"rl trained on {cfg.effort_train} effort-task sessions of {EFFORT_WALKERS} "
                f"walkers of seed {cfg.seed + EFFORT_SEED_OFFSET}"
            )
        lines.append("(" + "; ".join(held) + ")")
        lines.append(
            f"(level sessions: {cfg.n_periods} periods of {cfg.period_s:g} s after "
            f"{cfg.rest_s:g} s rest, start level {', '.join(map(str, cfg.start_levels))}, "
            f"{cfg.answers} answers; gains: protocol and ada over fixed, rl over fixed guidance, "
            f"paired per walker; HR band: the walker's rest + {cfg.effort.band_high:g} of its "
            f"heart-rate reserve; {self.wall_s:.0f} s wall, {self.workers} workers)"
        )
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return _clean(
            {
                "station": "gait",
                "config": asdict(self.config),
                "walkers": self.walkers(),
                "ada": self.ada,
                "rl": self.rl,
                "wall_s": self.wall_s,
                "workers": self.workers,
                "summary": self.summary,
                "sessions": self.sessions,
            }
        )

    def to_json(self, **kw: Any) -> str:
        return json.dumps(self.to_dict(), allow_nan=False, **kw)


# ---------------------------------------------------------------------- the evaluation


def _worker(task: tuple[Any, ...]) -> tuple[tuple[Any, ...], Any]:
    kind, *args = task
    if kind == "level":  # population, index, controller, cfg, start level[, model]
        return (kind, args[0], args[1], args[2], args[4]), run_level_session(*args)
    if kind == "effort":  # population, index, policy, cfg[, agent]
        return (kind, *args[:3]), run_effort_session(*args)
    if kind == "ada_rows":  # population, index, cfg
        return (kind, *args[:2]), _ada_rows(*args)
    if kind == "effort_train":
        pop, cfg = args
        t = time.perf_counter()
        agent = train_effort_agent(pop, cfg)
        return (kind, pop), {"agent": agent, "elapsed_s": time.perf_counter() - t}
    raise ValueError(f"unknown task {kind!r}")


def _label(key: tuple[Any, ...], res: Any, cfg: GaitLoopConfig) -> str:
    kind = key[0]
    if kind == "effort_train":
        return f"rl trained on {cfg.effort_train} sessions ({short_name(key[1])})"
    if kind == "ada_rows":
        return f"ada training walker {res['subject'][0]}" if len(res["subject"]) else "ada rows"
    if kind == "level":
        return f"{res['controller']} {res['subject']} from {res['start_level']}"
    return f"{_LABELS.get(res['controller'], res['controller'])} {res['subject']}"


def evaluate_loop_gait(
    populations: Sequence[str] = GAIT_POPULATIONS,
    n_subjects: int = 4,
    controllers: Sequence[str] = CONTROLLERS,
    *,
    workers: int | None = None,
    progress: Progress | None = None,
    **settings: Any,
) -> GaitLoopResult:
    """Every walker under every controller (module docstring); ``settings`` are
    :class:`GaitLoopConfig`'s other fields. ``workers`` processes (spawn; default
    ``os.cpu_count()``; 1 = this process); ``progress(done, total, label, elapsed_s)``
    after each task. The result does not depend on ``workers``."""
    cfg = GaitLoopConfig(
        populations=tuple(populations), n_subjects=n_subjects, controllers=tuple(controllers),
        **settings,
    )  # fmt: skip
    if workers is None:
        workers = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    t0 = time.perf_counter()
    ctl = cfg.controllers
    subjects = [(p, i) for p in cfg.populations for i in range(cfg.n_subjects)]
    evaluated = {walker_params(p, cfg.seed, i).subject for p, i in subjects}
    ada_info: dict[str, Any] = {}
    model = None
    if "ada" in ctl:
        model, ada_info = _ada_model(cfg, evaluated)
    # phase 1: what needs nothing trained in the run, the longest tasks first (so that the
    # pool stays busy): rl's training, then ada's training walkers or its sessions
    ada_sessions = [
        ("level", p, i, "ada", cfg, k) for p, i in subjects for k in cfg.start_levels
    ] if "ada" in ctl else []  # fmt: skip
    first: list[tuple[Any, ...]] = []
    if "rl" in ctl:
        first += [("effort_train", p, cfg) for p in cfg.populations]
    if "ada" in ctl and model is None:
        first += [("ada_rows", p, j, cfg) for p in cfg.populations for j in range(cfg.ada_train)]
    ada_first = model is not None  # a packaged or given model: its sessions need no wait
    if ada_first:
        first += [(*t, model) for t in ada_sessions]
    first += [
        ("level", p, i, c, cfg, k)
        for c in ctl if c in ("fixed", "protocol")
        for p, i in subjects for k in cfg.start_levels
    ]  # fmt: skip
    if "rl" in ctl:
        first += [("effort", p, i, HOLD, cfg) for p, i in subjects]
    total = len(first) + len(subjects) * ("rl" in ctl) + len(ada_sessions) * (not ada_first)
    results: dict[tuple[Any, ...], Any] = {}
    pool = mp.get_context("spawn").Pool(min(workers, total)) if workers > 1 else None

    def run(tasks: list[tuple[Any, ...]]) -> None:
        it = map(_worker, tasks) if pool is None else pool.imap_unordered(_worker, tasks)
        for key, res in it:
            results[key] = res
            if progress is not None:
                progress(len(results), total, _label(key, res, cfg), float(res["elapsed_s"]))

    try:
        run(first)
        if "ada" in ctl and model is None:
            rows = [results[k] for k in sorted(k for k in results if k[0] == "ada_rows")]
            model = fit_ada_model(rows)
            ada_info = {
                "model": "trained in the run",
                "subjects": model.meta["subjects"],
                "variables": list(model.variables),
                "train_periods": model.meta["train_periods"],
                "train_s": sum(float(r["elapsed_s"]) for r in rows),
                "description": (
                    f"a KALDA vote on {len(model.variables)} variables trained in the run on "
                    f"{len(rows)} walkers of seed {cfg.seed + ADA_SEED_OFFSET} "
                    f"({model.meta['train_periods']} periods)" + ada_info.get("why", "")
                ),
            }
        second: list[tuple[Any, ...]] = []
        if not ada_first:
            second += [(*t, model) for t in ada_sessions]
        if "rl" in ctl:
            second += [
                ("effort", p, i, "rl", cfg, results[("effort_train", p)]["agent"])
                for p, i in subjects
            ]
        run(second)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    rank = {c: k for k, c in enumerate((*LEVEL_CONTROLLERS, HOLD, "rl"))}
    pops = {p: k for k, p in enumerate(cfg.populations)}
    sessions = sorted(
        (v for k, v in results.items() if k[0] in ("level", "effort")),
        key=lambda s: (rank[s["controller"]], pops[s["population"]], s.get("start_level", 0),
                       s["index"]),
    )  # fmt: skip
    rl_info = {
        short_name(p): {
            "walkers": f"{short_name(p)}-gait-{cfg.seed + EFFORT_SEED_OFFSET}-000.."
            f"{EFFORT_WALKERS - 1:03d}",
            "sessions": cfg.effort_train,
            "train_s": results[("effort_train", p)]["elapsed_s"],
        }
        for p in cfg.populations
        if ("effort_train", p) in results
    }
    return GaitLoopResult(
        cfg, sessions, ada=ada_info, rl=rl_info, wall_s=time.perf_counter() - t0,
        workers=workers,
    )  # fmt: skip


def _ada_model(cfg: GaitLoopConfig, evaluated: set[str]) -> tuple[Any, dict[str, Any]]:
    """ada's model when one is given or packaged and usable (else None: train in the run)
    and what the result says of it."""
    from services.state_estimator.methods import load_model

    if cfg.ada_model == "train":
        return None, {}
    path = _packaged_gait_model() if cfg.ada_model == "auto" else cfg.ada_model
    if path is None:
        return None, {"why": " (no packaged gait model)"}
    loaded = load_model(path)
    why = _usable(loaded, evaluated)
    if why and cfg.ada_model != "auto":
        raise ValueError(f"--ada-model {path}: {why}")
    if why:
        return None, {"why": f" (the packaged {os.path.basename(path)} is not used: {why})"}
    subjects = list(loaded.meta.get("subjects") or ())
    return loaded, {
        "model": path,
        "subjects": subjects,
        "variables": list(loaded.variables or ()),
        "description": f"{path}, trained on {len(subjects)} walkers none of which is evaluated",
    }


# ---------------------------------------------------------------------- command line


def evaluate_loop_gait_main(args: Sequence[str] | argparse.Namespace | None = None) -> int:
    """``mimics evaluate-loop --station-type gait``: the table (or ``--json``) on stdout,
    progress on stderr. Returns 0; bad arguments raise ValueError with a one-line message."""
    if isinstance(args, argparse.Namespace):
        ns = args
    else:
        parser = add_evaluate_loop_arguments(RaisingParser(prog="mimics evaluate-loop"))
        ns = parser.parse_args(["--station-type", "gait", *(sys.argv[1:] if args is None
                                                             else args)])  # fmt: skip
    for name, default in _ARM_ONLY.items():
        if getattr(ns, name, default) != default:
            raise ValueError(f"--{name.replace('_', '-')} is the arm station's, not the gait's")
    if ns.workers is not None and ns.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {ns.workers}")
    progress = progress_line("evaluate-loop gait")

    res = evaluate_loop_gait(
        ns.populations or GAIT_POPULATIONS,
        ns.subjects,
        ns.controllers,
        workers=ns.workers,
        progress=progress,
        n_periods=ns.periods,
        rest_s=ns.rest_s,
        period_s=ns.period_s,
        seed=ns.seed,
        start_levels=tuple(ns.start_levels),
        answers=ns.answers,
        ada_model=ns.ada_model,
        ada_train=ns.ada_train,
        effort_train=ns.effort_train,
    )
    print(res.to_json(indent=2) if ns.json else res.table())
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(evaluate_loop_gait_main())
