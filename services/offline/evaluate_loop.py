"""``mimics evaluate-loop``: the closed-loop outcome of each controller, offline.

For every seeded virtual subject and every controller (``fixed``, ``protocol``,
``ada``, ``rl``) one session is run in simulated time, faster than real time and
without the network:

1. a rest baseline of ``rest_s``;
2. ``n_periods`` task periods of ``period_s`` on the game's levels 1..7
   (:data:`common.ball_game.GAME_LEVELS`), starting at level 4;
3. after each period the subject is asked "harder or easier?"
   (:meth:`~common.sim.subject.VirtualSubject.answer`, "same" allowed, as the
   bridge asks it), the active controller proposes the next level, and the level
   is applied through the bridge's own rules: the timeline is an
   :class:`~services.scenario_bridge.session.ExperimentSession` and every proposal
   goes through an :class:`~services.scenario_bridge.arbitration.Arbiter`
   (``max_step`` 2, levels 1..7; a silent controller is *held* at its deadline).

Controllers
-----------
``fixed``
    the arbiter's ``fixed`` mode at level 4: it never moves.
``protocol``
    the session's own proposal (``ExperimentSession.proposed_level_``): 1 or 2
    levels (equally likely) in the answered direction, a random direction on
    "same"; no proposal (held) when there is no answer.
``ada``
    the packaged estimator model (``services/state_estimator/models/default.npz``,
    a weighted vote of KALDAs over the 33 variables), a fresh copy per session,
    on the period's 33 variables computed by the real cores, through the
    service's own :class:`~services.state_estimator.ada.AdaController` (one per
    session, started at the start level): it votes with the valid variables only,
    fuses the verdict, the period's answer and its balls (played, caught, placed)
    into the person's band estimate, learns from the answer with ``partial_fit``
    (each voter from its own valid variable), and proposes the level within
    ``max_step`` the estimate finds most likely in band.
``rl``
    ``make_difficulty_agent(task="band")``, the service's default task (its own band
    estimate from the answers and the balls, :class:`~services.rl_agent.env.BandFeedback`;
    ``RL_TASK``), with the service's default settings (``levels = (1, 7)``,
    ``decision_s = period_s``, ``decisions = n_periods``) and the session's answer
    options: it observes the period's ``difficulty``, ``balls``, ``caught_pct`` and
    ``caught_placed_pct`` (and ``d_scl_mean_us``, which ``band`` does not read), the
    estimator's verdict ``strength`` (the service's estimator runs ada's
    :class:`~services.state_estimator.ada.AdaController` whoever controls, so an
    ``rl`` session runs one too, for its verdicts and their learning only) and the
    period's answer, and decides (and, for a task that learns online, learns
    within the session: ``ONLINE_LEARNING``, off for ``band``) exactly as
    ``RlAgent._decide`` does (the same ``Decider``: ``start`` on the first state,
    ``step`` after). By
    default the agent is **pre-trained** on
    :class:`~services.rl_agent.env.DifficultyEnv` (``rl_pretrain`` sessions,
    default 1000 of ``n_periods`` decisions, same interval, levels and reward,
    answers with "same" for ``preference`` (with binary answers its prior learns
    nothing) and the session's options for ``band``, from start levels 2, 4 and 6
    in turn) on *other* subjects of the
    same population drawn from the family's training models
    (:data:`~common.sim.family.TRAINING_MODELS`; 20 of them, seeds disjoint from
    the evaluated ones): a population prior, never the evaluated person nor a
    held-out model. ``rl_pretrain = 0`` evaluates the agent from scratch (it
    cannot learn much in 6 decisions).

The player is a :class:`~services.sim_game.game.SimGame` (levels 1..7) driven with
the bridge's frames (``StartPeriod``/``EndPeriod``/``AskPreference``/``SetDifficulty``;
answers without delay): its virtual subject is the person, its balls give the
performance (balls spawned, caught, placed successfully: counted from its frames as
the bridge counts them for ``features/performance``, which the estimator prefers to
the robot's aggregate), and its answers are the subject's.

Calibration (``calibration`` K, ``--calibration-periods``): the first K task periods of an
``ada`` or ``rl`` session move as ``protocol`` does while the controller observes them and
learns (its band estimate, its model's ``partial_fit``); its own choices start at period
K + 1. The records of those periods say ``"calibration": true``.

Measurements: a :class:`~services.offline.station.SimStation`, the one
``mimics simulate-dataset`` uses, so the estimator's model was trained on the
same measurement chain: every ``step_s`` (0.125 s) the game is stepped and its
subject's latent state drives the simulated amplifier (256 Hz) into the physio
feature cores and, in task periods, the simulated robot (200 Hz, at the robot
task level of the game level) with its assistance controller (not adaptive), the
trial assembler and the 8 haptic variables; the performance is the game's balls.

Speed: the in-band truth does not depend on the devices (a test holds it), and
neither do the ``fixed`` and ``protocol`` decisions, so those sessions run the
game alone (``measure=False``, milliseconds). ``ada`` and ``rl`` sessions run the
full measurement chain (the robot is the expensive part): about 20 s per session
in one process; the whole default evaluation (48 sessions, rl pre-training
included, 1000 sessions per population) took 243 s with 2 workers.

Outcome
-------
A period is *in band* when the subject's latent challenge averaged over the period
is inside the optimal-challenge band of :mod:`common.sim.subject`:
``|challenge / unit| <= BAND`` (``unit = (hi - lo) / 9`` levels, i.e. within
±0.67 of a game level). The result gives, per controller and population (and over
all), the share of in-band periods overall and from the third period on, plus the
mean share of time in band. Goal: ``ada`` and ``rl`` each in band in at least 80 %
of the periods from the third on, and at least 10 percentage points above
``fixed`` (that is what "clearly above" means here).

Simplifications: the answer is immediate and every decision is made before the next
period starts (no break between periods: the subject goes straight into the next
period, as the bridge does once the decision is in); a ball still rolling at a
period's end is not counted (the bridge waits up to ``close_grace_s`` for it: about
one ball in 30); the estimator and RL shells are replicated in a few lines (no bus).

A game unlike the simulated one: ``perf_shift`` (``--perf-shift``) makes every person
play as if each level were that many reference levels harder, and ``performance_curve``
(``--performance-curve``, a ``mimics fit-performance`` file) is the curve ada and rl
read the balls on (``docs/validation/performance_curve.md``).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import multiprocessing as mp
import numbers
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING, Any

import msgspec
import numpy as np

from common.argparsing import RaisingParser
from common.ball_game import GAME_LEVELS
from common.sim.populations import POPULATION_ALIASES, short_name
from services.offline.cli_args import (
    CONTROLLERS,
    POPULATIONS,
    RL_PRETRAIN_SESSIONS,
    add_evaluate_loop_arguments,
)

if TYPE_CHECKING:
    from services.offline.station import PeriodMeasurement
    from services.scenario_bridge.arbitration import Arbiter, Decision
    from services.scenario_bridge.session import ExperimentSession, StartPeriodAction
    from services.state_estimator.variables import PeriodRow

__all__ = [
    "CONTROLLERS",
    "GOAL_MARGIN",
    "GOAL_SHARE",
    "LoopConfig",
    "LoopResult",
    "add_evaluate_loop_arguments",
    "evaluate_loop",
    "evaluate_loop_main",
    "run_session",
]

_ROW_LABELS = {"fixed": "fixed (level 4)"}
START_LEVEL = 4
MAX_STEP = 2
GOAL_SHARE = 0.80
GOAL_MARGIN = 0.10  # "clearly above fixed": at least 10 percentage points
FROM_PERIOD = 3
_DEADLINE_S = 20.0
_PRETRAIN_SUBJECTS = 20
RL_TASK = "band"  # the RL service's default task
# The preference prior is pre-trained with "same" among the answers whatever the session
# asks: its answer reward is -1 for every other answer, so a prior trained on binary
# answers learns nothing (held-out models, binary answers online: 42.4 % of periods 3-6 in
# band against 66.7 % with the ternary prior). The band task trains as it is asked.
#: the start levels the rl prior is pre-trained from: across the range, whatever the
#: evaluation's (a session may start anywhere)
RL_PRETRAIN_STARTS: tuple[int, ...] = (2, 4, 6)

Progress = Callable[[int, int, str, float], None]
#: the start levels of ``--family``: across the range
FAMILY_STARTS: tuple[int, ...] = (2, 4, 6)
#: the answer options a session offers: the bridge's default, or the study's protocol
ANSWER_OPTIONS: dict[str, list[str] | None] = {"ternary": None, "binary": ["harder", "easier"]}


@dataclass(frozen=True)
class LoopConfig:
    """One evaluation's settings (see :func:`evaluate_loop`)."""

    populations: tuple[str, ...] = POPULATIONS
    n_subjects: int = 4
    controllers: tuple[str, ...] = CONTROLLERS
    n_periods: int = 6
    rest_s: float = 120.0
    period_s: float = 120.0
    seed: int = 0
    rl_pretrain: int = RL_PRETRAIN_SESSIONS
    robot_rate: float = 200.0
    amp_rate: float = 256.0
    step_s: float = 0.125
    models: tuple[str, ...] = ("reference",)  # members of common.sim.family
    start_levels: tuple[int, ...] = (START_LEVEL,)
    answers: str = "ternary"  # "binary": the study's harder/easier, never "same"
    haptics: bool = True  # False: no robot, so no haptic family
    # every person plays as if each level were this many reference levels harder than the
    # simulated game makes it (a game unlike the one the packaged curve was fitted to)
    perf_shift: float = 0.0
    performance_curve: str = ""  # ada's and rl's curve (fit-performance); "" = packaged
    # the first task periods move as the study's data-collection protocol did (1 or 2
    # levels at random in the answered direction) while ada or rl only observe and learn
    calibration: int = 0

    def __post_init__(self) -> None:
        from common.sim.family import MODELS

        bad_models = [m for m in self.models if m not in MODELS]
        if bad_models or not self.models:
            raise ValueError(f"models must be among {', '.join(MODELS)}, got {self.models}")
        object.__setattr__(self, "models", tuple(dict.fromkeys(self.models)))
        lo, hi = GAME_LEVELS
        starts = tuple(dict.fromkeys(self.start_levels))
        if not starts or any(isinstance(k, bool) or not isinstance(k, int) for k in starts):
            raise ValueError(f"start_levels must be integers, got {self.start_levels}")
        if any(not lo <= k <= hi for k in starts):
            raise ValueError(f"start_levels must lie in {lo}..{hi}, got {self.start_levels}")
        object.__setattr__(self, "start_levels", starts)
        if self.answers not in ANSWER_OPTIONS:
            raise ValueError(f"answers must be one of {', '.join(ANSWER_OPTIONS)}")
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
            raise ValueError(f"controllers must be among {CONTROLLERS}, got {self.controllers}")
        object.__setattr__(self, "controllers", ctl)
        for name in ("n_subjects", "n_periods", "seed", "rl_pretrain", "calibration"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"{name} must be an integer, got {v!r}")
        if self.n_subjects < 1 or self.n_periods < 1:
            raise ValueError("n_subjects and n_periods must be >= 1")
        if self.seed < 0 or self.rl_pretrain < 0:
            raise ValueError("seed and rl_pretrain must be >= 0")
        if not 0 <= self.calibration <= self.n_periods:
            raise ValueError(
                f"calibration must be 0..n_periods ({self.n_periods}), got {self.calibration}"
            )
        for name in ("rest_s", "period_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{name} must be a number, got {v!r}")
        if self.rest_s < 10 or self.period_s < 10:
            raise ValueError("rest_s and period_s must be at least 10 s")
        shift = self.perf_shift
        if isinstance(shift, bool) or not isinstance(shift, numbers.Real) or not abs(shift) <= 3:
            raise ValueError(f"perf_shift must be a number in [-3, 3], got {shift!r}")
        if self.performance_curve:
            from common.band import PerformanceCurve

            # a bad file, or one fitted for another game: fail before any work
            PerformanceCurve.load(self.performance_curve, GAME_LEVELS)
        for name, rate in (("robot_rate", self.robot_rate), ("amp_rate", self.amp_rate)):
            n = rate * self.step_s
            if abs(n - round(n)) > 1e-9:
                raise ValueError(f"{name} x step_s must be a whole number of samples")


# ---------------------------------------------------------------------- seeds, subject


def _seeds(
    seed: int, population: str, index: int, model: str = "reference"
) -> list[np.random.SeedSequence]:
    from common.sim.family import MODELS

    pop_id = POPULATIONS.index(population)
    # the reference model keeps the keys it always had: its people are the same people
    key: tuple[int, ...] = (pop_id, int(index))
    if model != "reference":
        key = (*key, 1 + list(MODELS).index(model))
    return np.random.SeedSequence(int(seed), spawn_key=key).spawn(5)


def _subject_params(population: str, seed: int, index: int, model: str = "reference") -> Any:
    from common.sim.family import sample_person

    ss = _seeds(seed, population, index, model)[0]
    tag = "" if model == "reference" else f"{model}-"
    name = f"{short_name(population)}-{tag}{seed}-{index:03d}"
    return sample_person(
        model, population, int(ss.generate_state(1)[0]), levels=GAME_LEVELS, subject=name
    )


# ---------------------------------------------------------------------- controllers


@lru_cache(maxsize=4)
def _ada_band(curve: str, levels: tuple[int, int] = GAME_LEVELS) -> Any:
    """ada's band settings on ``curve`` (read once per process, not once per session)."""
    from services.state_estimator.ada import ada_band

    return ada_band(curve, levels)


class _Ada:
    """The estimator service's ``ada`` controller (its :class:`AdaController`), no bus.

    ``loaded`` (a :class:`~services.state_estimator.methods.LoadedModel`; default the
    packaged model) and ``levels`` are another station's (the gait station's
    evaluate-loop, ``evaluate_loop_gait.py``)."""

    def __init__(
        self,
        start_level: int,
        options: Sequence[str],
        curve: str = "",
        *,
        loaded: Any = None,
        levels: tuple[int, int] = GAME_LEVELS,
    ) -> None:
        from services.state_estimator.ada import AdaController
        from services.state_estimator.settings import DEFAULT_MODEL

        if loaded is None:
            loaded = _packaged_model(str(DEFAULT_MODEL))
        band = _ada_band(curve, levels)
        self.ctl = AdaController(
            loaded.estimator, levels, start=start_level, max_step=MAX_STEP, band=band
        )
        self.names = list(loaded.variables or ())
        self.options = tuple(options)

    @property
    def learned(self) -> int:
        return self.ctl.updates

    def decide(
        self, row: Any, level: int, answer: str | None, counts: tuple[int, int, int] | None
    ) -> tuple[int, dict[str, Any]]:
        """The proposed level and what the period's record keeps of the decision."""
        idx = [row.names.index(n) for n in self.names]
        x = row.values[idx]
        ok = row.valid[idx] & np.isfinite(x)
        v = self.ctl.classify(x, ok)
        move = self.ctl.period(
            level, v, answer, np.where(ok, x, np.nan), self.options, performance=counts
        )
        return move.level, {
            "decision": v.decision if v is not None else math.nan,
            "soft_decision": v.soft if v is not None else math.nan,
            "strength": move.strength,
            "band_mean": move.band_mean,
            "band_sd": move.band_sd,
            "reliability": move.reliability,
            "verdict_gain": move.verdict_gain,
        }


@lru_cache(maxsize=2)
def _packaged_model(path: str) -> Any:
    from services.state_estimator.methods import load_model

    return load_model(path)


def _rl_options(answers: str) -> tuple[str, ...]:
    return tuple(ANSWER_OPTIONS[answers] or ("harder", "same", "easier"))


@lru_cache(maxsize=8)
def _rl_env_settings(cfg: LoopConfig) -> Any:
    """The agent's EnvSettings for ``cfg`` (frozen, so shared by the sessions; the curve
    file is read once per process)."""
    from dataclasses import replace

    from services.rl_agent.settings import RlSettings

    settings = RlSettings(
        task=RL_TASK, levels=GAME_LEVELS, decision_s=float(cfg.period_s),
        decisions=cfg.n_periods, performance_curve=cfg.performance_curve,
    )  # fmt: skip
    return replace(settings.env(), answer_options=_rl_options(cfg.answers))


@lru_cache(maxsize=8)
def _pretrained_agent(
    population: str,
    seed: int,
    n_sessions: int,
    period_s: float,
    n_periods: int,
    answers: str = "ternary",
) -> Any:
    """An agent pre-trained on DifficultyEnv with other subjects of ``population``, drawn
    from the family's training models, asked as the evaluation asks (``answers``)."""
    from common.sim.family import TRAINING_MODELS
    from services.rl_agent.policies import make_difficulty_agent
    from services.rl_agent.pretrain import pretrain_agent

    if n_sessions == 0:
        return make_difficulty_agent(seed, task=RL_TASK)
    settings = _rl_env_settings(
        LoopConfig(
            populations=(population,), period_s=period_s, n_periods=n_periods, answers=answers
        )
    )
    root = np.random.SeedSequence(int(seed), spawn_key=(POPULATIONS.index(population), 10**6))
    agent, _ = pretrain_agent(
        population,
        settings,
        task=RL_TASK,
        sessions=n_sessions,
        subjects=_PRETRAIN_SUBJECTS,
        seed=root,
        agent_seed=seed,
        models=TRAINING_MODELS,
        start_levels=RL_PRETRAIN_STARTS,
    )
    return agent


class _Rl:
    """The RL service's decisions (its Decider) without the bus."""

    def __init__(self, cfg: LoopConfig, population: str, seed: int) -> None:
        from services.rl_agent.decider import Decider
        from services.rl_agent.policies import ONLINE_LEARNING

        self.env = _rl_env_settings(cfg)
        self.options = _rl_options(cfg.answers)
        agent = copy.deepcopy(
            _pretrained_agent(
                population, seed, cfg.rl_pretrain, float(cfg.period_s), cfg.n_periods,
                cfg.answers if RL_TASK == "band" else "ternary",
            )
        )
        agent.learning = ONLINE_LEARNING[RL_TASK]  # as the service: the task's default
        self.decider = Decider(agent, self.env)
        self.rewards: list[float] = []

    def decide(
        self,
        row: Any,
        level: int,
        t_session_s: float,
        answer: str | None,
        counts: tuple[int, int, int] | None = None,
        strength: float = math.nan,
    ) -> int | None:
        """The proposed level: the period's answer (with the options its question offered),
        balls and the estimator's verdict (``strength``, its soft vote per unit weight) go
        into the agent's band estimate first, as in the service."""
        names = (
            "difficulty", "caught_placed_pct", "d_scl_mean_us", "balls", "caught_pct",
            "strength",
        )  # fmt: skip
        values = (
            float(level), float(row["caught_placed_pct"]), float(row["d_scl_mean_us"]),
            float(counts[0]) if counts else math.nan, float(row["caught_pct"]), float(strength),
        )  # fmt: skip
        move = self.decider.decide(
            names, values, answer=answer, t_session_s=t_session_s, options=self.options
        )
        if move is None:
            return None
        if not move.new_episode:
            self.rewards.append(move.reward)
        return move.level

    @property
    def target_subject(self) -> float:
        return self.decider.target_subject


# ---------------------------------------------------------------------- one session


def run_session(
    population: str,
    index: int,
    controller: str,
    cfg: LoopConfig,
    model: str = "reference",
    start_level: int = START_LEVEL,
) -> dict[str, Any]:
    """One subject, one controller: the session's levels, decisions and in-band truth."""
    t_wall = time.perf_counter()
    run = _SessionRun(POPULATION_ALIASES[population], index, controller, cfg, model, start_level)
    periods = run.play()
    out: dict[str, Any] = {
        "population": run.population,
        "model": model,
        "start_level": start_level,
        "subject": run.params.subject,
        "index": index,
        "controller": controller,
        "capability_start": run.capability_start,
        "periods": periods,
        "clipped": run.arbiter.clipped_,
        "elapsed_s": time.perf_counter() - t_wall,
    }
    if run.ada is not None:
        out["learned"] = run.ada.learned
    if run.rl is not None:
        out["rewards"] = run.rl.rewards
    return out


class _SessionRun:
    """One session's parts: the player, its measurements, the bridge's rules, a controller.

    The bridge's parts are its own cores: the timeline is an ``ExperimentSession`` and
    every proposal goes through an ``Arbiter`` (the module docstring).
    """

    def __init__(
        self,
        population: str,
        index: int,
        controller: str,
        cfg: LoopConfig,
        model: str = "reference",
        start_level: int = START_LEVEL,
    ) -> None:
        from common import game_protocol as fr
        from services.offline.station import SimStation, StationSettings
        from services.sim_game.game import SimGame

        self.population, self.controller, self.cfg = population, controller, cfg
        self.params = _subject_params(population, cfg.seed, index, model)
        if cfg.perf_shift:
            shift = self.params.perf_shift + cfg.perf_shift
            self.params = msgspec.structs.replace(self.params, perf_shift=shift)
        _, ss_amp, ss_robot, ss_proto, ss_table = _seeds(cfg.seed, population, index, model)
        # the player: the simulated game's own virtual subject (its balls, its answers)
        game = SimGame(
            GAME_LEVELS,
            seed=int(ss_table.generate_state(1)[0] >> 1),
            params=self.params,
            answer_delay_s=0.0,
        )
        game.on_frame(fr.SetDifficulty(level=start_level), 0.0)
        self.capability_start = float(game.subject.capability)
        self.measured = controller in ("ada", "rl")
        self.station = SimStation(
            game,
            horizon_s=cfg.rest_s + cfg.n_periods * cfg.period_s,
            seeds=(int(ss_amp.generate_state(1)[0]), int(ss_robot.generate_state(1)[0])),
            settings=StationSettings(
                robot_rate=cfg.robot_rate,
                amp_rate=cfg.amp_rate,
                step_s=cfg.step_s,
                measure=self.measured,
                robot=cfg.haptics,
            ),
        )
        options = ANSWER_OPTIONS[cfg.answers] or ("harder", "same", "easier")
        # the estimator service runs ada whoever controls: its verdicts reach rl too
        estimates = controller in ("ada", "rl")
        self.ada = _Ada(start_level, options, cfg.performance_curve) if estimates else None
        self.rl = _Rl(cfg, population, cfg.seed) if controller == "rl" else None
        self.session = _experiment_session(
            cfg, int(ss_proto.generate_state(1)[0] >> 1), start_level
        )
        self.arbiter = _arbiter(controller, start_level)
        self.first_task_t: float | None = None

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
                self.station.rest(start.period, start.duration_s)
            else:
                periods.append(self._task(start))
            # the frames sent after a period do not advance the station's clock
            actions = self.session.step(self.station.t)

    def _task(self, start: StartPeriodAction) -> dict[str, Any]:
        """A task period, its question and the next level, as the bridge runs them."""
        from common import game_protocol as fr
        from services.scenario_bridge.session import AskAction
        from services.state_estimator.variables import period_variables

        p, level = start.period, start.level
        if self.first_task_t is None:
            self.first_task_t = self.station.t
        m = self.station.task(p, level, start.duration_s)
        t = self.station.t
        actions = self.session.step(t)
        assert any(isinstance(a, AskAction) for a in actions)
        answer = self._ask(p, t)
        decision = self.arbiter.period_ended(p, t)
        row = None
        if self.measured:
            row = period_variables(m.physio, self.station.rest_features, m.haptic, m.performance())
        session_t = t - self.cfg.period_s - self.first_task_t
        counts = (m.balls, m.caught, m.placed)
        proposed, extra = self._propose(p, level, row, answer, session_t, counts)
        decision = self._settle(decision, proposed, p, t)
        self.session.set_level(decision.level)
        self.station.send(fr.SetDifficulty(level=decision.level, source=self.controller))
        return _period_record(start, decision, proposed, answer, m, row, extra)

    def _ask(self, period: int, t: float) -> str | None:
        from common import game_protocol as fr

        options = ANSWER_OPTIONS[self.cfg.answers]
        ask = (
            fr.AskPreference(period=period, options=options)
            if options
            else fr.AskPreference(period=period)
        )
        replies = self.station.send(ask)
        answer = next((f.answer for f in replies if isinstance(f, fr.Answer)), None)
        if answer is not None:
            self.session.on_answer(period, answer, t)
        return answer

    def _propose(
        self,
        period: int,
        level: int,
        row: PeriodRow | None,
        answer: str | None,
        session_t: float,
        counts: tuple[int, int, int] | None = None,
    ) -> tuple[int | None, dict[str, Any]]:
        """The controller's proposal (None: none) and what it adds to the period's record."""
        if self.controller == "protocol":
            return self.session.proposed_level_, {}
        # task periods are numbered from 1 (the rest baseline is period 0)
        if period <= self.cfg.calibration and self.controller in ("ada", "rl"):
            # a calibration period: the protocol moves; ada and rl observe and learn
            _, extra = self._decide(row, level, answer, session_t, counts)
            return self.session.proposed_level_, {**extra, "calibration": True}
        return self._decide(row, level, answer, session_t, counts)

    def _decide(
        self,
        row: PeriodRow | None,
        level: int,
        answer: str | None,
        session_t: float,
        counts: tuple[int, int, int] | None,
    ) -> tuple[int | None, dict[str, Any]]:
        """ada's or rl's proposal (None: none) and what it adds to the period's record."""
        extra: dict[str, Any] = {}
        if self.ada is not None and row is not None:
            proposed, extra = self.ada.decide(row, level, answer, counts)
            if self.rl is None:
                return proposed, extra
            # an rl session keeps the verdict it read, not ada's own band estimate
            extra = {"strength": extra["strength"], "soft_decision": extra["soft_decision"]}
            proposed = self.rl.decide(row, level, session_t, answer, counts, extra["strength"])
            extra["target_subject"] = self.rl.target_subject
            return proposed, extra
        return None, extra

    def _settle(
        self, decision: Decision | None, proposed: int | None, period: int, t: float
    ) -> Decision:
        """The arbiter's decision: the period's own, else the offer, else held at the deadline."""
        if decision is None and proposed is not None:
            decision = self.arbiter.offer(
                self.controller, int(proposed), period, t, self.controller
            )
        if decision is None:
            decision = self.arbiter.tick(t + _DEADLINE_S + 1.0)
        assert decision is not None
        return decision


def _experiment_session(
    cfg: Any,
    seed: int,
    start_level: int,
    levels: tuple[int, int] = GAME_LEVELS,
    answer_options: Sequence[str] | None = None,
) -> ExperimentSession:
    """The bridge's session for ``cfg``'s ``rest_s``, ``n_periods`` and ``period_s`` (a
    :class:`LoopConfig`, or the gait station's); ``answer_options`` None: all three."""
    from services.scenario_bridge.session import ExperimentSession, SessionSettings

    extra = {} if answer_options is None else {"answer_options": tuple(answer_options)}
    return ExperimentSession(
        SessionSettings(
            rest_s=float(cfg.rest_s),
            n_periods=cfg.n_periods,
            period_s=float(cfg.period_s),
            levels=levels,
            start_level=start_level,
            seed=seed,
            **extra,
        )
    )


def _arbiter(controller: str, start_level: int, levels: tuple[int, int] = GAME_LEVELS) -> Arbiter:
    from services.scenario_bridge.arbitration import Arbiter, ArbitrationSettings

    return Arbiter(
        ArbitrationSettings(
            active=controller,  # type: ignore[arg-type]
            levels=levels,
            max_step=MAX_STEP,
            deadline_s=_DEADLINE_S,
            fixed_level=start_level,  # "fixed" holds the session's start level
            start_level=start_level,
        )
    )


def _period_record(
    start: StartPeriodAction,
    decision: Decision,
    proposed: int | None,
    answer: str | None,
    m: PeriodMeasurement,
    row: PeriodRow | None,
    extra: dict[str, Any],
) -> dict[str, Any]:
    rec: dict[str, Any] = {
        "period": start.period,
        "level": start.level,
        "next_level": decision.level,
        "held": bool(decision.held),
        "proposed": proposed,
        "answer": answer,
        "challenge": m.challenge,
        "in_band": m.in_band,
        "time_in_band": m.time_in_band,
        "balls": m.balls,
        "caught": m.caught,
        "placed": m.placed,
        "caught_placed_pct": 100.0 * m.placed / m.balls if m.balls else None,
    }
    if row is not None:
        rec["d_scl_mean_us"] = row["d_scl_mean_us"]
        rec["valid_variables"] = int(row.valid.sum())
    rec.update(extra)
    return rec


def _worker(task: tuple[str, int, str, LoopConfig, str, int]) -> dict[str, Any]:
    return run_session(*task)


# ---------------------------------------------------------------------- the result


def _share(values: list[bool]) -> float | None:
    return float(np.mean(values)) if values else None


def _cell(sessions: list[dict[str, Any]]) -> dict[str, Any]:
    """One summary cell: shares in band, time in band, moves, and the worst decile (the
    mean from-period-3 share of the worst tenth of the sessions, at least one)."""
    per = [r for s in sessions for r in s["periods"]]
    late = [r for r in per if r["period"] >= FROM_PERIOD]
    shares = sorted(
        v for s in sessions
        if (v := _share([r["in_band"] for r in s["periods"] if r["period"] >= FROM_PERIOD]))
        is not None
    )  # fmt: skip
    worst = shares[: max(1, len(shares) // 10)] if shares else []
    return {
        "sessions": len(sessions),
        "periods": len(per),
        "in_band": _share([r["in_band"] for r in per]),
        "in_band_from_3": _share([r["in_band"] for r in late]),
        "worst_decile_from_3": float(np.mean(worst)) if worst else None,
        "time_in_band": _share([r["time_in_band"] for r in per]),
        "mean_abs_move": _share([abs(r["next_level"] - r["level"]) for r in per]),  # type: ignore[misc]
    }


@dataclass
class LoopResult:
    """Sessions and their summary; :meth:`table` and :meth:`to_json` present them."""

    config: LoopConfig
    sessions: list[dict[str, Any]]
    wall_s: float = 0.0
    workers: int = 1
    summary: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.summary:
            self.summary = self._summarise()

    def columns(self) -> list[tuple[str, Callable[[dict[str, Any]], bool]]]:
        """The summary's columns: each population, each model and start level (when
        there are several), and all; each with the sessions it holds."""
        cfg = self.config
        cols: list[tuple[str, Callable[[dict[str, Any]], bool]]] = [
            (p, lambda s, p=p: s["population"] == p) for p in cfg.populations
        ]
        if len(cfg.models) > 1:
            cols += [(m, lambda s, m=m: s.get("model", "reference") == m) for m in cfg.models]
        if len(cfg.start_levels) > 1:
            cols += [
                (f"start {k}", lambda s, k=k: s.get("start_level", START_LEVEL) == k)
                for k in cfg.start_levels
            ]
        return [*cols, ("all", lambda s: True)]

    def _summarise(self) -> dict[str, dict[str, dict[str, Any]]]:
        out: dict[str, dict[str, dict[str, Any]]] = {}
        for c in self.config.controllers:
            out[c] = {}
            for col, holds in self.columns():
                ss = [s for s in self.sessions if s["controller"] == c and holds(s)]
                out[c][col] = _cell(ss)
        return out
    def goal(self) -> dict[str, Any]:
        """PASS/MISS per adaptive controller: >= 80 % from period 3 on and >= fixed + 10 pp."""
        fixed = self.summary.get("fixed", {}).get("all", {}).get("in_band_from_3")
        res: dict[str, Any] = {"share": GOAL_SHARE, "margin_over_fixed": GOAL_MARGIN}
        for c in ("ada", "rl"):
            if c not in self.summary:
                continue
            v = self.summary[c]["all"]["in_band_from_3"]
            ok = v is not None and v >= GOAL_SHARE
            if fixed is not None:
                ok = ok and v is not None and v >= fixed + GOAL_MARGIN
            res[c] = {"in_band_from_3": v, "verdict": "PASS" if ok else "MISS"}
        verdicts = [res[c]["verdict"] for c in ("ada", "rl") if c in res]
        res["verdict"] = "PASS" if verdicts and all(v == "PASS" for v in verdicts) else "MISS"
        return res

    def table(self) -> str:
        cols = [c for c, _ in self.columns()]
        heads = [short_name(c) for c in cols]
        lines = [
            "Share of task periods in the person's optimal-challenge band "
            f"(|mean challenge| <= their band), overall / from period {FROM_PERIOD} on",
            f"{'controller':<17}" + "".join(f"{h:>18}" for h in heads),
        ]

        def pct(v: float | None) -> str:
            return "  -" if v is None else f"{100 * v:3.0f}"

        for c in self.config.controllers:
            cells = []
            for col in cols:
                s = self.summary[c][col]
                cells.append(f"{pct(s['in_band']):>5} % / {pct(s['in_band_from_3']):>3} %")
            lines.append(f"{_ROW_LABELS.get(c, c):<17}" + "".join(f"{x:>18}" for x in cells))
        worst = "  ".join(
            f"{c} {pct(self.summary[c]['all']['worst_decile_from_3']).strip()} %"
            for c in self.config.controllers
        )
        lines.append(f"worst decile of sessions, from period {FROM_PERIOD} on: {worst}")
        cfg = self.config
        n = self.summary[cfg.controllers[0]]["all"]["sessions"]
        lines.append(
            f"({n} sessions per controller: models {', '.join(cfg.models)}; start levels "
            f"{', '.join(map(str, cfg.start_levels))}; {cfg.answers} answers; "
            f"{'with' if cfg.haptics else 'without'} the haptic family; {cfg.n_periods} "
            f"periods of {cfg.period_s:g} s after {cfg.rest_s:g} s rest, seed {cfg.seed}; "
            f"rl pre-trained on {cfg.rl_pretrain} DifficultyEnv sessions; "
            + (f"people {cfg.perf_shift:+g} reference levels off the game; "
               if cfg.perf_shift else "")
            + (f"curve {cfg.performance_curve}; " if cfg.performance_curve else "")
            + f"{self.wall_s:.0f} s wall, {self.workers} workers)"
        )  # fmt: skip
        g = self.goal()
        for c in ("ada", "rl"):
            if c in g:
                v = g[c]["in_band_from_3"]
                lines.append(
                    f"goal {c}: >= {100 * GOAL_SHARE:.0f} % of periods from period "
                    f"{FROM_PERIOD} on and >= fixed + {100 * GOAL_MARGIN:.0f} pp: "
                    f"{pct(v).strip()} % -> {g[c]['verdict']}"
                )
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        cfg = asdict(self.config)
        return _clean(
            {
                "config": cfg,
                "wall_s": self.wall_s,
                "workers": self.workers,
                "summary": self.summary,
                "goal": self.goal(),
                "sessions": self.sessions,
            }
        )

    def to_json(self, **kw: Any) -> str:
        return json.dumps(self.to_dict(), allow_nan=False, **kw)


def _clean(x: Any) -> Any:
    """Plain JSON values: NaN/inf -> None, numpy scalars -> Python, tuples -> lists."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return [_clean(v) for v in x.tolist()]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


# ---------------------------------------------------------------------- the evaluation


def evaluate_loop(
    populations: Sequence[str] = POPULATIONS,
    n_subjects: int = 4,
    controllers: Sequence[str] = CONTROLLERS,
    *,
    n_periods: int = 6,
    rest_s: float = 120.0,
    period_s: float = 120.0,
    seed: int = 0,
    workers: int | None = None,
    progress: Progress | None = None,
    rl_pretrain: int = RL_PRETRAIN_SESSIONS,
    models: Sequence[str] = ("reference",),
    start_levels: Sequence[int] = (START_LEVEL,),
    answers: str = "ternary",
    haptics: bool = True,
    perf_shift: float = 0.0,
    performance_curve: str = "",
    calibration: int = 0,
) -> LoopResult:
    """Every seeded subject of every population under every controller (module docstring).

    ``workers`` processes (spawn; default ``os.cpu_count()``; 1 = this process);
    ``progress(done, total, label, elapsed_s)`` after each session. The result does
    not depend on ``workers``.
    """
    cfg = LoopConfig(
        populations=tuple(populations),
        n_subjects=n_subjects,
        controllers=tuple(controllers),
        n_periods=n_periods,
        rest_s=float(rest_s),
        period_s=float(period_s),
        seed=seed,
        rl_pretrain=rl_pretrain,
        models=tuple(models),
        start_levels=tuple(int(k) for k in start_levels),
        answers=answers,
        haptics=bool(haptics),
        perf_shift=perf_shift,
        performance_curve=str(performance_curve),
        calibration=calibration,
    )
    if workers is None:
        workers = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    # the expensive (measured) sessions first, so that the pool stays busy
    tasks = [
        (pop, i, c, cfg, model, start)
        for c in sorted(cfg.controllers, key=lambda c: c not in ("ada", "rl"))
        for pop in cfg.populations
        for model in cfg.models
        for start in cfg.start_levels
        for i in range(cfg.n_subjects)
    ]
    workers = min(workers, len(tasks))
    t0 = time.perf_counter()
    results: list[dict[str, Any]] = []

    def done(res: dict[str, Any]) -> None:
        results.append(res)
        if progress is not None:
            label = f"{res['controller']} {res['subject']} from {res['start_level']}"
            progress(len(results), len(tasks), label, float(res["elapsed_s"]))

    if workers == 1:
        for task in tasks:
            done(_worker(task))
    else:
        with mp.get_context("spawn").Pool(workers) as pool:
            for res in pool.imap_unordered(_worker, tasks):
                done(res)
    rank = {c: k for k, c in enumerate(cfg.controllers)}
    pops = {p: k for k, p in enumerate(cfg.populations)}
    mods = {m: k for k, m in enumerate(cfg.models)}
    results.sort(
        key=lambda r: (
            rank[r["controller"]], pops[r["population"]], mods[r["model"]], r["start_level"],
            r["index"],
        )
    )  # fmt: skip
    return LoopResult(cfg, results, wall_s=time.perf_counter() - t0, workers=workers)


# ---------------------------------------------------------------------- command line


def progress_line(what: str) -> Callable[[int, int, str, float], None]:
    """The progress callback of a long offline run: one line on stderr per finished session,
    with its own and the run's elapsed time."""
    t0 = time.perf_counter()

    def progress(done: int, total: int, label: str, elapsed: float) -> None:
        print(f"{what}: {done}/{total} {label} {elapsed:.1f} s "
              f"(total {time.perf_counter() - t0:.1f} s)", file=sys.stderr, flush=True)  # fmt: skip

    return progress


def evaluate_loop_main(args: Sequence[str] | argparse.Namespace | None = None) -> int:
    """``mimics evaluate-loop``: the table (or ``--json``) on stdout, progress on stderr.

    Returns 0 (the goal verdict is printed, not the exit code); bad arguments raise
    ValueError with a one-line message.
    """
    if isinstance(args, argparse.Namespace):
        ns = args
    else:
        parser = add_evaluate_loop_arguments(RaisingParser(prog="mimics evaluate-loop"))
        ns = parser.parse_args(list(sys.argv[1:] if args is None else args))
    if getattr(ns, "station_type", "arm") == "gait":
        from services.offline.evaluate_loop_gait import evaluate_loop_gait_main

        return evaluate_loop_gait_main(ns)
    if ns.workers is not None and ns.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {ns.workers}")
    if getattr(ns, "family", False):
        from common.sim.family import HELD_OUT_MODELS

        ns.models, ns.start_levels, ns.answers = HELD_OUT_MODELS, FAMILY_STARTS, "binary"
    progress = progress_line("evaluate-loop")

    res = evaluate_loop(
        ns.populations or POPULATIONS,
        ns.subjects,
        ns.controllers,
        n_periods=ns.periods,
        rest_s=ns.rest_s,
        period_s=ns.period_s,
        seed=ns.seed,
        workers=ns.workers,
        progress=progress,
        rl_pretrain=getattr(ns, "rl_pretrain", RL_PRETRAIN_SESSIONS),
        models=ns.models,
        start_levels=ns.start_levels,
        answers=ns.answers,
        haptics=not ns.no_haptics,
        perf_shift=getattr(ns, "perf_shift", 0.0),
        performance_curve=getattr(ns, "performance_curve", ""),
        calibration=getattr(ns, "calibration_periods", 0),
    )
    if getattr(ns, "json", False):
        print(res.to_json(indent=2))
    else:
        print(res.table())
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(evaluate_loop_main())
