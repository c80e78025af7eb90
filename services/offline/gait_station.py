"""A simulated gait station in simulated time: the Lokomat, the walker in it, the cores.

:class:`GaitSimStation` is :class:`~services.offline.station.SimStation` for the gait
robot: a :class:`~services.gait.lokomat.SimulatedLokomat` with a
:class:`~common.sim.walker.VirtualWalker` in it, the simulated amplifier expressing
the walker through its :meth:`~common.sim.walker.VirtualWalker.latent` (the amplifier
and its feature core are SimStation's: :func:`~services.offline.station.physio_devices`,
:func:`~services.offline.station.feed_physio`,
:func:`~services.offline.station.physio_window`), and the gait core
(:func:`~services.gait.variables.gait_features`) over each task period's rows. It plays
rest and task periods; what happens between them is the caller's
(:func:`simulate_gait_subject`, for ``mimics simulate-dataset --station-type gait``).

Every ``step_s`` (0.125 s) the walker's latent state goes to the amplifier (256 Hz) and
the Lokomat is ticked ``rate x step_s`` times (200 Hz: 25 ticks; the walker is stepped
at each tick at the belt's actual speed, guidance and support).

Levels
------
A gait "level" is a (speed, guidance) setting of the Lokomat:
:data:`common.gait_levels.GAIT_LEVELS` (7 levels, one table for the live gait service,
the gait game and this station).
A period's setting is commanded at its start within the Lokomat's safety rules
(repeated commands within its step limits); the belt and the guidance then ramp
(0.2 km/h/s, 0.2 /s), so a period starts with a few seconds of ramp, as on the robot.

Rest
----
The rest period is **standing** (the belt stopped, ``stop_belt``), the guidance and
support left as they are: the walker's physiology relaxes toward its resting state,
which is the baseline the physiological variables are relative to (as the arm
station's rest). Standing, not a slow walk, so that the baseline does not depend on a
level, and the rest-relative variables measure the whole response to walking.

Period variables
----------------
:func:`~services.state_estimator.variables.gait_period_variables`: ``level`` (the
performance-like variable: the level played), the rest-relative physiological
variables (``d_<name>``), the rest-relative heart-rate residual (``d_hr_residual_bpm``)
and :data:`~common.features.GAIT_NAMES`
(:data:`~services.state_estimator.variables.GAIT_VARIABLES`, 30).

The heart-rate residual
-----------------------
Each walker's heart-rate model is its own (:func:`calibrate_hr_model`): before the
dataset's session, on another day, the walker walks the calibration protocol
(:data:`CALIBRATION_WALK`: the effort task's warm-up), its heart rate read once a
second (the chest belt's 1 bpm of noise) with the belt speed and the walker's power
(the Lokomat's ``power_w``), and the study's model is identified on it
(:func:`~services.state_estimator.hr_model.identify`, speed and power, seeded; the
effort task's short global search). In the session the model is then stepped through
the rest and the task periods exactly as the estimator does online
(:class:`~services.state_estimator.hr_model.SessionHrModel`: each period's mean speed
and power held over its duration, the state carried over, the session's measured
resting heart rate in place of the model's), and ``d_hr_residual_bpm`` is the period's
residual minus the rest's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from common.gait_levels import GAIT_LEVEL_RANGE, GAIT_LEVELS, gait_level
from services.offline.station import (
    check_whole_samples,
    feed_physio,
    physio_devices,
    physio_window,
)

__all__ = [
    "CALIBRATION_WALK",
    "GaitPeriod",
    "GaitSimStation",
    "GaitStationSettings",
    "HrCalibration",
    "calibrate_hr_model",
    "simulate_gait_subject",
]

#: the calibration walk a walker's heart-rate model is identified on: (seconds, speed km/h,
#: guidance), BWS :data:`CALIBRATION_BWS` throughout. The effort task's warm-up
#: (``services/rl_agent/gait_env.py: WARMUP``; copied, a test holds them equal): standing,
#: then two speeds and two guidances, the steps that excite the model's speed, acceleration
#: and power elements
CALIBRATION_WALK: tuple[tuple[float, float, float], ...] = (
    (60.0, 0.0, 1.0),
    (120.0, 1.0, 1.0),
    (120.0, 1.6, 1.0),
    (120.0, 1.6, 0.7),
)
CALIBRATION_BWS = 0.3
#: the Lokomat's tick in the calibration: its ramps are per tick (exact at any rate) and the
#: walker's fastest lag is 8 s (the effort task's training rate)
CALIBRATION_RATE_HZ = 4.0
#: the chest belt's noise on the heart rate read once a second
CALIBRATION_HR_NOISE_BPM = 1.0


@dataclass(frozen=True)
class GaitStationSettings:
    """The Lokomat's and the amplifier's rates and the step (whole samples per step)."""

    rate: float = 200.0  # the Lokomat's stream
    amp_rate: float = 256.0
    step_s: float = 0.125

    def __post_init__(self) -> None:
        check_whole_samples(self.step_s, rate=self.rate, amp_rate=self.amp_rate)


@dataclass
class GaitPeriod:
    """One played gait period: the features and the walker's truth."""

    period: int
    kind: str  # "rest" or "task"
    level: int
    t_start_s: float
    t_end_s: float
    challenge: float  # the walker's challenge averaged over the period (band units)
    time_in_band: float  # share of the period's steps with |challenge| <= 1
    physio: Any = None  # FeatureVector (window "period" or "rest")
    gait: Any = None  # GaitResult of the period's Lokomat rows; None at rest


class GaitSimStation:
    """The Lokomat with ``walker`` in it, the amplifier and the cores, in simulated time.

    Parameters
    ----------
    walker : VirtualWalker
    horizon_s : float
        The longest session to be played (the amplifier features' history).
    seeds : tuple of int
        ``(amplifier, lokomat)`` device seeds.
    settings : GaitStationSettings
    """

    def __init__(
        self,
        walker: Any,
        *,
        horizon_s: float,
        seeds: tuple[int, int] = (0, 0),
        settings: GaitStationSettings | None = None,
    ) -> None:
        from services.gait.lokomat import LokomatSettings, SimulatedLokomat

        self.settings = s = settings if settings is not None else GaitStationSettings()
        self.dt = s.step_s
        self.step_no = 0
        self.lokomat = SimulatedLokomat(
            walker, seed=int(seeds[1]), settings=LokomatSettings(rate=s.rate)
        )
        self.lokomat.start(start_ns=0)
        self.walker = self.lokomat.walker
        self.amp, self.ext = physio_devices(s.amp_rate, self.dt, int(seeds[0]), horizon_s)
        self.ticks_per_step = round(s.rate * self.dt)
        self.tick = 0
        self.rest_features: Any = None
        self.level = GAIT_LEVEL_RANGE[0]

    @property
    def t(self) -> float:
        """Simulated seconds since the start."""
        return self.step_no * self.dt

    def rest(self, period: int, duration_s: float) -> GaitPeriod:
        """A rest period, standing (belt stopped); its physio window is the baseline."""
        self.lokomat.stop_belt()
        return self._play(period, "rest", duration_s)

    def task(self, period: int, level: int, duration_s: float) -> GaitPeriod:
        """A task period at gait ``level`` (:data:`GAIT_LEVELS`)."""
        spec = gait_level(level)
        self.level = spec.level
        self.lokomat.reach(speed_kmh=spec.speed_kmh, guidance=spec.guidance, bws=spec.bws)
        return self._play(period, "task", duration_s)

    def _play(self, period: int, kind: str, duration_s: float) -> GaitPeriod:
        walker, lok = self.walker, self.lokomat
        t0 = self.t
        blocks: list[np.ndarray] = []
        ch_sum, inb, n = 0.0, 0, 0
        for _ in range(round(duration_s / self.dt)):
            self.amp.set_latent(walker.latent())
            self.step_no += 1
            block = np.empty((self.ticks_per_step, len(lok.info.channels)))
            for i in range(self.ticks_per_step):
                self.tick += 1
                block[i] = lok.tick(self.tick)
            feed_physio(self.amp, self.ext, self.t)
            if kind == "task":
                blocks.append(block)
                c = float(walker.output.challenge)
                ch_sum += c
                inb += abs(c) <= 1.0
                n += 1
        t1 = self.t
        m = GaitPeriod(
            period=period,
            kind=kind,
            level=self.level,
            t_start_s=t0,
            t_end_s=t1,
            challenge=ch_sum / n if n else float("nan"),
            time_in_band=inb / n if n else float("nan"),
        )
        if t1 > t0:
            m.physio = physio_window(self.ext, t0, t1, kind=kind, period=period)
        if kind == "rest":
            self.rest_features = m.physio
        elif blocks:
            from services.gait.variables import gait_features

            m.gait = gait_features(np.concatenate(blocks), self.settings.rate)
        return m


@dataclass(frozen=True)
class HrCalibration:
    """A walker's heart-rate model, identified on its calibration walk."""

    params: Any  # HrParams
    inputs: tuple[str, ...]
    r2: float  # on the calibration walk
    seconds: float  # wall-clock: the walk and the identification

    def summary(self) -> dict[str, Any]:
        return {"r2": self.r2, "seconds": self.seconds, "params": self.params.as_dict()}


def calibrate_hr_model(params: Any, seed: int) -> HrCalibration:
    """Identify ``params``' (a :class:`~common.sim.walker.WalkerParams`) own heart-rate model
    on :data:`CALIBRATION_WALK` (see the module docstring); deterministic for ``seed``.

    The walker is a fresh one (another day, rested, its own arousal fluctuations drawn from
    ``seed``): the dataset's session starts as it would without a calibration."""
    from common.sim.walker import VirtualWalker
    from services.gait.lokomat import LokomatSettings, SimulatedLokomat
    from services.state_estimator.hr_model import identify

    t_wall = time.perf_counter()
    walker = VirtualWalker(params)
    lok = SimulatedLokomat(walker, seed=seed, settings=LokomatSettings(rate=CALIBRATION_RATE_HZ))
    walker.reset(seed=seed)
    rng = np.random.default_rng(seed)
    ch = {c: i for i, c in enumerate(lok.info.channels)}
    t, hr, speed, power = [], [], [], []
    for secs, v, g in CALIBRATION_WALK:
        lok.reach(speed_kmh=v, guidance=g, bws=CALIBRATION_BWS)
        for _ in range(round(secs)):
            rows = lok.run(1.0)
            t.append(lok.t)
            noise = CALIBRATION_HR_NOISE_BPM * rng.standard_normal()
            hr.append(walker.output.heart_rate_bpm + noise)
            speed.append(float(np.mean(rows[:, ch["speed_kmh"]])))
            power.append(float(np.mean(rows[:, ch["power_w"]])))
    fit = identify(np.asarray(t), np.asarray(hr), speed=np.asarray(speed),
                   power=np.asarray(power), seed=seed, maxiter=20, popsize=6)  # fmt: skip
    return HrCalibration(fit.params, fit.inputs, fit.r2_identify, time.perf_counter() - t_wall)


def start_level(walker: Any) -> int:
    """The level whose setting challenges ``walker`` least now (|challenge| smallest)."""
    xs = [abs(walker.demand(g.speed_kmh, g.guidance, g.bws)[2]) for g in GAIT_LEVELS]
    return GAIT_LEVELS[int(np.argmin(xs))].level


@dataclass
class _Rows:
    X: list[np.ndarray] = field(default_factory=list)
    y: list[str] = field(default_factory=list)
    period: list[int] = field(default_factory=list)
    level: list[int] = field(default_factory=list)
    challenge: list[float] = field(default_factory=list)


def simulate_gait_subject(index: int, config: Any) -> dict[str, Any]:
    """One virtual walker through the protocol of ``mimics simulate-dataset`` on the gait
    station (``config`` a :class:`~services.offline.simulate_dataset.SimConfig`): its
    heart-rate model calibrated (:func:`calibrate_hr_model`), then rest (standing), then task
    periods at gait levels; after each the walker answers from
    :meth:`~common.sim.walker.VirtualWalker.answer_probabilities` (binary or three) and
    the level moves as in the arm protocol, or follows the schedule (fixed or drawn at
    random). The start level is the least challenging for the walker (:func:`start_level`)
    plus -1, 0 or +1, or ``config.start_level``. ``config.robot_rate`` is the Lokomat's rate.
    Returns the arrays of :func:`~services.offline.simulate_dataset.simulate_subject` (``X``
    with :data:`~services.state_estimator.variables.GAIT_VARIABLES`) and ``calibration``
    (:meth:`HrCalibration.summary`)."""
    import msgspec

    from common.sim.populations import short_name
    from common.sim.walker import VirtualWalker, WalkerParams
    from services.offline.simulate_dataset import (
        _draw_answer,
        _subject_seeds,
        level_range,
        schedule_of,
    )
    from services.state_estimator.hr_model import SessionHrModel
    from services.state_estimator.variables import GAIT_VARIABLES, gait_period_variables

    t_wall = time.perf_counter()
    c = config
    ss_params, ss_amp, ss_lok, ss_proto, ss_cal = _subject_seeds(c.seed, index, 5)
    rng = np.random.default_rng(ss_proto)
    name = f"{short_name(c.population)}-gait-{c.seed}-{index:03d}"
    params = WalkerParams.sample(c.population, seed=int(ss_params.generate_state(1)[0]))
    params = msgspec.structs.replace(params, subject=name)
    calibration = calibrate_hr_model(params, int(ss_cal.generate_state(1)[0]))
    hr = SessionHrModel(calibration.params, calibration.inputs)
    walker = VirtualWalker(params)
    lo, hi = GAIT_LEVEL_RANGE
    schedule = schedule_of(c, rng, (lo, hi))
    if schedule:
        start = int(schedule[0])
    elif c.start_level is None:
        start = int(min(hi, max(lo, start_level(walker) + int(rng.integers(-1, 2)))))
    else:
        start = int(c.start_level)
    r_lo, r_hi = level_range(start, (lo, hi))
    station = GaitSimStation(
        walker,
        horizon_s=c.rest_s + c.n_periods * c.period_s,
        seeds=(int(ss_amp.generate_state(1)[0]), int(ss_lok.generate_state(1)[0])),
        settings=GaitStationSettings(rate=c.robot_rate, amp_rate=c.amp_rate, step_s=c.step_s),
    )
    hr.reset()
    hr_rest = None
    if c.rest_s > 0:
        r = station.rest(0, c.rest_s)
        hr_rest = _hr_vector(hr, r, _STANDING)
    rows = _Rows()
    level = start
    for p in range(1, c.n_periods + 1):
        m = station.task(p, level, c.period_s)
        hr_p = _hr_vector(hr, m, m.gait.as_dict() if m.gait is not None else {})
        row = gait_period_variables(m.physio, station.rest_features, m.gait, m.level, hr_p,
                                    hr_rest)  # fmt: skip
        answer = _draw_answer(station.walker.answer_probabilities(), float(rng.random()), c.answers)
        rows.X.append(row.values)
        rows.y.append(answer)
        rows.period.append(p)
        rows.level.append(m.level)
        rows.challenge.append(m.challenge)
        if answer != "same":
            move = int(rng.integers(1, 3)) * (1 if answer == "harder" else -1)
            level = int(min(r_hi, max(r_lo, level + move)))
        if schedule and p < len(schedule):
            level = schedule[p]
    n = len(rows.y)
    return {
        "X": np.asarray(rows.X, dtype=np.float64).reshape(n, len(GAIT_VARIABLES)),
        "y": np.asarray(rows.y),
        "subject": np.asarray([name] * n),
        "population": np.asarray([params.population] * n),
        "period": np.asarray(rows.period, dtype=np.int64),
        "difficulty": np.asarray(rows.level, dtype=np.int64),
        "challenge": np.asarray(rows.challenge, dtype=np.float64),
        "range": (r_lo, r_hi),
        "start": start,
        "calibration": {"subject": name, **calibration.summary(), "rest_source": hr.rest_source},
        "elapsed_s": time.perf_counter() - t_wall,
    }


#: a standing rest's gait means, as the gait service publishes them (the belt stopped)
_STANDING = {"speed_mean_kmh": 0.0, "power_pos_mean_w": 0.0}


def _hr_vector(hr: Any, m: GaitPeriod, gait: dict[str, float]) -> Any:
    """The period's ``features/hr_model`` vector, as the estimator makes it online."""
    return hr.vector(
        m.physio, gait, window="rest" if m.kind == "rest" else "period", period=m.period,
        t_start_ns=round(m.t_start_s * 1e9), t_end_ns=round(m.t_end_s * 1e9),
    )  # fmt: skip
