"""A whole simulated station in simulated time: the game's player, the devices and the cores.

:class:`SimStation` is what ``mimics up`` runs across six processes, collapsed
into one loop without the network, faster than real time: a
:class:`~services.sim_game.game.SimGame` (the player and its balls), the
:class:`~services.acquisition.devices.simulated.SimulatedAmplifier` and the
:class:`~services.haptics.devices.simulated.SimulatedRobot` expressing the same
person, and the real feature cores
(:class:`~services.acquisition.features.PhysioFeatureExtractor`,
:class:`~services.haptics.trials.TrialAssembler`,
:func:`~services.haptics.variables.haptic_features`). Both offline workflows that
need the loop's measurements use it: ``mimics simulate-dataset``
(:func:`services.offline.simulate_dataset.simulate_subject`) and ``mimics
evaluate-loop`` (:mod:`services.offline.evaluate_loop`). What the
controller does between periods is theirs; the station only plays periods.

Every ``step_s`` (0.125 s) of simulated time the game is stepped (its subject
advances), and the subject's latent state goes to the amplifier (256 Hz,
ECG/EDA/RSP/TEMP, read with an explicit clock, chunks of ``step_s``) and, in task
periods, to the robot. The robot plays its own scripted balls at the robot task
level of the game level (``level_spec(level).task_level``), ticked with an
:class:`~services.haptics.controller.AssistanceController` (``adaptive`` off by
default: the data measure the subject, not the assistance).

Robot rate: the robot is the bottleneck at 1 kHz (~45 µs a tick in Python), so
the station runs it at ``robot_rate = 200`` Hz with one integration step per tick
(``max_dt_s = 1/rate``). Measured over 120 s of the scripted task (seed 3):
healthy level 3: 34 balls, 34 caught, 33 placed at both 1 kHz and 200 Hz;
healthy level 7: 42/41/41 at 1 kHz, 41/41/41 at 200 Hz; impairment 0.5 level 3:
26/25/25 at both; impairment 0.5 level 7: 38/21/21 at 1 kHz, 37/22/21 at 200 Hz.
The haptic variables are computed at the rate they were sampled at.

The period's performance is the game's, counted from its frames as the bridge
counts them for ``features/performance`` (which the estimator prefers to the
robot's aggregate): balls spawned, caught, and placed successfully during the
period. A ball still rolling at the period's end is not counted.

``measure=False`` runs the game and its player alone (no devices, no cores):
the levels, answers and latent truth of a session in milliseconds. ``robot=False``
measures without the robot (a station with an amplifier and a game only): a task
period then has no haptic family.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from common import game_protocol as fr
from common.ball_game import level_spec
from common.sim.subject import BAND
from services.sim_game.game import SimGame

__all__ = [
    "PeriodMeasurement",
    "SimStation",
    "StationSettings",
    "feed_physio",
    "physio_devices",
    "physio_window",
]


# -- the physiological measurement, shared with the gait station (gait_station.py) --------


def physio_devices(amp_rate: float, step_s: float, seed: int, horizon_s: float) -> tuple[Any, Any]:
    """The simulated amplifier (started at 0, chunks of ``step_s``) and its feature core."""
    from services.acquisition.devices.simulated import SimulatedAmplifier
    from services.acquisition.features import PhysioFeatureExtractor

    amp = SimulatedAmplifier(rate=amp_rate, seed=int(seed), chunk_s=step_s, name="sim-amp")
    amp.start(start_ns=0)
    ext = PhysioFeatureExtractor(
        rate=amp_rate,
        channels={"ECG": 0, "EDA": 1, "RSP": 2, "TEMP": 3},
        horizon_s=float(horizon_s) + 10.0,
    )
    return amp, ext


def feed_physio(amp: Any, ext: Any, now_s: float) -> None:
    """The amplifier's chunks due up to ``now_s`` into the feature core."""
    for ch in amp.read(now_ns=round(now_s * 1e9)):
        ext(ch.data, ch.first_sample)


def physio_window(ext: Any, t0: float, t1: float, *, kind: str, period: int) -> Any:
    """The ``physio`` FeatureVector of ``[t0, t1]`` (window ``rest`` or ``period``)."""
    from common.features import to_feature_vector

    w = ext.window(t0, t1)
    t_start_ns, t_end_ns = w.bounds_ns(0)
    return to_feature_vector(
        w,
        family="physio",
        window="rest" if kind == "rest" else "period",  # type: ignore[arg-type]
        t_start_ns=t_start_ns,
        t_end_ns=t_end_ns,
        period=period,
    )


def check_whole_samples(step_s: float, **rates: float) -> None:
    """ValueError unless ``step_s`` is positive and each rate gives whole samples a step
    (the stations advance every device by whole samples)."""
    if not step_s > 0:
        raise ValueError(f"step_s must be positive, got {step_s!r}")
    for name, rate in rates.items():
        if not rate > 0:
            raise ValueError(f"{name} must be positive, got {rate!r}")
        n = rate * step_s
        if abs(n - round(n)) > 1e-9:
            raise ValueError(f"{name} x step_s must be a whole number of samples, got {n}")


@dataclass(frozen=True)
class StationSettings:
    """Device rates and the simulation step (every rate x ``step_s`` whole samples)."""

    robot_rate: float = 200.0
    amp_rate: float = 256.0
    step_s: float = 0.125
    adaptive: bool = False  # the robot's adaptive assistance mode
    measure: bool = True  # False: the game and its player only
    robot: bool = True  # False: no robot, so no haptic family (a station without one)

    def __post_init__(self) -> None:
        check_whole_samples(self.step_s, robot_rate=self.robot_rate, amp_rate=self.amp_rate)


@dataclass
class PeriodMeasurement:
    """One played period: what the estimator and the RL agent would receive, and the truth."""

    period: int
    kind: str  # "rest" or "task"
    level: int
    t_start_s: float
    t_end_s: float
    challenge: float  # the latent challenge averaged over the period (levels)
    time_in_band: float  # share of the period's steps in the optimal-challenge band
    frames: list[Any] = field(default_factory=list)  # the game's frames of the period
    balls: int = 0
    caught: int = 0
    placed: int = 0  # placed successfully
    physio: Any = None  # FeatureVector (window "period" or "rest"); None unmeasured
    haptic: Any = None  # FeatureVector of the robot's rows; None at rest or unmeasured
    unit: float = 1.0  # the subject's level unit
    band: float = BAND  # the subject's half-band, levels: in band is |challenge| <= band

    @property
    def in_band(self) -> bool:
        """The period's mean challenge lies in the person's optimal-challenge band."""
        return bool(abs(self.challenge) <= self.band)

    def performance(self) -> Any:
        """The period's :class:`~services.state_estimator.variables.Performance`."""
        from services.state_estimator.variables import Performance

        return Performance.from_counts(
            difficulty=self.level,
            period=self.period,
            balls=self.balls,
            caught=self.caught,
            placed=self.placed,
        )


class SimStation:
    """The game, its player and (``measure``) the devices and cores, in simulated time.

    Parameters
    ----------
    game : SimGame
        The game and its player; the station sends it the period frames.
    horizon_s : float
        The longest session to be played (the amplifier features' history).
    seeds : tuple of int
        ``(amplifier, robot)`` device seeds.
    settings : StationSettings
        Rates, step, assistance, ``measure``.
    """

    def __init__(
        self,
        game: SimGame,
        *,
        horizon_s: float,
        seeds: tuple[int, int] = (0, 0),
        settings: StationSettings | None = None,
    ) -> None:
        self.game = game
        self.subject = game.subject
        self.settings = s = settings if settings is not None else StationSettings()
        self.dt = s.step_s
        self.step_no = 0
        self.rest_features: Any = None  # the latest rest window's FeatureVector
        self.amp: Any = None
        self.robot: Any = None
        if not s.measure:
            return
        from services.haptics.controller import AssistanceController, ControllerSettings
        from services.haptics.devices.simulated import SimulatedRobot
        from services.haptics.safety import LimiterSettings
        from services.haptics.trials import TrialAssembler

        lv = game.level  # the robot's task starts at the game's level
        self.amp, self.ext = physio_devices(s.amp_rate, self.dt, int(seeds[0]), horizon_s)
        rate = s.robot_rate
        self.robot = SimulatedRobot(
            rate=rate,
            seed=int(seeds[1]),
            level=level_spec(lv, game.levels).task_level,
            max_dt_s=1.0 / rate,
        )
        self.robot.start(start_ns=0)
        self.ctl = AssistanceController(
            ControllerSettings(
                modes=("adaptive",) if s.adaptive else (),
                limiter=LimiterSettings(period=1.0 / rate, stale_timeout=max(0.01, 2.5 / rate)),
            )
        )
        self.asm = TrialAssembler(rate, horizon_s=max(60.0, 2 * float(horizon_s)))
        self.ticks_per_step = round(rate * self.dt)
        self.tick = 0

    @property
    def t(self) -> float:
        """Simulated seconds since the start."""
        return self.step_no * self.dt

    def send(self, frame: Any) -> list[Any]:
        """A bridge frame to the game now; the game's frames due up to now."""
        return self.game.on_frame(frame, self.t)

    def rest(self, period: int, duration_s: float) -> PeriodMeasurement:
        """A rest period: the subject rests; the physio ``rest`` window is the baseline."""
        return self._play(period, "rest", duration_s)

    def task(self, period: int, level: int, duration_s: float) -> PeriodMeasurement:
        """A task period at ``level``: the game's balls, and (measured) the robot's."""
        return self._play(period, "task", duration_s, level)

    # -- internals -----------------------------------------------------------------

    def _play(
        self, period: int, kind: str, duration_s: float, level: int | None = None
    ) -> PeriodMeasurement:
        game, subject = self.game, self.subject
        lv = game.level if level is None else int(level)
        game.on_frame(
            fr.StartPeriod(period=period, kind=kind, duration_s=float(duration_s), level=lv),
            self.t,
        )
        lv = game.level  # clipped to the game's levels
        measure = self.settings.measure
        with_robot = measure and kind == "task" and self.settings.robot
        if with_robot:
            self.robot.set_level(float(level_spec(lv, game.levels).task_level))
            self.asm.new_period(period)
        t0 = self.t
        frames: list[Any] = []
        blocks: list[np.ndarray] = []
        ch_sum, inb, n = 0.0, 0, 0
        limit = subject.band_levels
        for _ in range(round(duration_s / self.dt)):
            if measure:
                lat = subject.latent()
                self.amp.set_latent(lat)
                if with_robot:
                    self.robot.set_latent(lat)
            self.step_no += 1
            now = self.t
            frames.extend(game.step(now))
            if measure:
                feed_physio(self.amp, self.ext, now)
                if with_robot:
                    blocks.append(self._robot_step())
            if kind == "task":
                c = subject.challenge
                ch_sum += c
                inb += abs(c) <= limit
                n += 1
        t1 = self.t
        game.on_frame(fr.EndPeriod(period=period), t1)
        balls = sum(isinstance(f, fr.BallSpawned) for f in frames)
        caught = min(sum(isinstance(f, fr.BallCaught) for f in frames), balls)
        placed = min(sum(isinstance(f, fr.BallPlaced) and f.success for f in frames), caught)
        m = PeriodMeasurement(
            period=period,
            kind=kind,
            level=lv,
            t_start_s=t0,
            t_end_s=t1,
            challenge=ch_sum / n if n else float("nan"),
            time_in_band=inb / n if n else float("nan"),
            frames=frames,
            balls=balls,
            caught=caught,
            placed=placed,
            unit=subject.unit,
            band=subject.band_levels,
        )
        if measure:
            self._features(m, blocks)
        return m

    def _robot_step(self) -> np.ndarray:
        from services.haptics.loop import context_of

        robot, ctl, rate = self.robot, self.ctl, self.settings.robot_rate
        block = np.empty((self.ticks_per_step, robot.info.n_channels))
        events: list[Any] = []
        ctx = None
        for i in range(self.ticks_per_step):
            self.tick += 1
            row = robot.tick(self.tick)
            ctx = context_of(robot)
            robot.command(ctl.step(self.tick / rate, row, ctx))
            block[i] = row
            ev = robot.drain_events()
            if ev:
                events.extend(ev)
        self.asm.feed(block, events, ctx.line if ctx is not None else None)
        self.asm.completed()  # the trial parameters are not needed here
        return block

    def _features(self, m: PeriodMeasurement, blocks: list[np.ndarray]) -> None:
        from common.features import to_feature_vector

        t0, t1 = m.t_start_s, m.t_end_s
        if t1 <= t0:
            return
        m.physio = physio_window(self.ext, t0, t1, kind=m.kind, period=m.period)
        if m.kind == "rest":
            self.rest_features = m.physio
            return
        if not blocks:  # no robot: no haptic family
            return
        from services.haptics.variables import haptic_features

        rate = self.settings.robot_rate
        m.haptic = to_feature_vector(
            haptic_features(np.concatenate(blocks), rate),
            family="haptic",
            window="period",
            t_start_ns=round(t0 * 1e9),
            t_end_ns=round(t1 * 1e9),
            period=m.period,
        )
