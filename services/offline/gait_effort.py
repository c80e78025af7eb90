"""The gait effort task's composition: the simulated Lokomat and the study's heart-rate model.

:class:`services.rl_agent.gait_env.GaitEffortEnv` is given its robot and its heart-rate
model (services never import each other); this module, a composition like the rest of
``services/offline/``, gives it :class:`services.gait.lokomat.SimulatedLokomat` and
:func:`services.state_estimator.hr_model.identify`, and draws the walker populations the
benchmark and the tests train and evaluate on.
"""

from __future__ import annotations

import msgspec
import numpy as np

from common.sim.walker import VirtualWalker, WalkerParams
from services.gait.lokomat import LokomatSettings, SimulatedLokomat
from services.rl_agent.gait_env import GaitEffortEnv, GaitEnvSettings
from services.state_estimator.hr_model import HeartRateModel, HrParams, identify, simulate

__all__ = ["FittedHr", "fit_hr", "make_gait_effort_env", "walker_population"]

#: the Lokomat's tick for training: its ramps are per tick (exact at any rate), the walker's
#: fastest lag is 8 s; 4 Hz is 50x faster than the stream's 200 Hz
TRAIN_RATE_HZ = 4.0


class FittedHr:
    """The study's heart-rate model identified on a warm-up: run online (1 s steps) on the
    measured inputs, and forecast where holding new inputs takes the heart rate."""

    def __init__(self, params: HrParams, r2: float) -> None:
        self.params = params
        self.r2 = r2
        self.hr_rest = params.hr_rest
        self._model = HeartRateModel(params)
        self._speed: list[float] = []
        self._power: list[float] = []

    def step(self, dt: float, speed: float, power: float) -> float:
        if dt != 1.0:
            raise ValueError("FittedHr steps at 1 s (the warm-up's sampling)")
        self._speed.append(speed)
        self._power.append(power)
        return self._model.step(dt, speed, power)

    def forecast(self, seconds: float, speed: float, power: float) -> float:
        """The model's heart rate after the inputs so far, then ``speed`` and ``power`` held
        for ``seconds`` (:func:`~services.state_estimator.hr_model.simulate`, exact)."""
        n = max(1, round(seconds))
        v = np.r_[self._speed, np.full(n, speed)]
        p = np.r_[self._power, np.full(n, power)]
        return float(simulate(self.params, 1.0, speed=v, power=p)[-1])


def fit_hr(
    t: np.ndarray, hr: np.ndarray, speed: np.ndarray, power: np.ndarray, seed: int = 0,
    *, maxiter: int = 20, popsize: int = 6,
) -> FittedHr:  # fmt: skip
    """:func:`~services.state_estimator.hr_model.identify` on the warm-up (speed and power);
    a short global search (~0.2 s; the warm-up's few steps need no more)."""
    fit = identify(t, hr, speed=speed, power=power, seed=seed, maxiter=maxiter, popsize=popsize)
    return FittedHr(fit.params, fit.r2_identify)


def make_robot(walker: VirtualWalker, seed: int, rate: float = TRAIN_RATE_HZ) -> SimulatedLokomat:
    """The simulated Lokomat at ``rate`` Hz with ``walker`` in it, BWS 0.3 to start."""
    return SimulatedLokomat(walker, seed=seed, settings=LokomatSettings(rate=rate))


def walker_population(
    n: int, seed: int, impairment: tuple[float, float] = (0.3, 0.7),
    population: str = "chronic_stroke",
) -> list[WalkerParams]:  # fmt: skip
    """``n`` walkers of ``population`` (seeds ``seed, seed + 1, …``), each impairment drawn
    uniformly in ``impairment`` (the population's own draw sets the rest)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        p = WalkerParams.sample(population, seed=seed + i)
        imp = float(rng.uniform(*impairment))
        out.append(msgspec.structs.replace(p, impairment=imp, subject=f"w{seed + i}"))
    return out


def make_gait_effort_env(
    walkers: list[WalkerParams], settings: GaitEnvSettings | None = None,
    rate: float = TRAIN_RATE_HZ,
) -> GaitEffortEnv:  # fmt: skip
    """The effort task on ``walkers`` with the simulated Lokomat and the study's HR model."""
    return GaitEffortEnv(
        walkers, lambda w, s: make_robot(w, s, rate), fit_hr, settings or GaitEnvSettings()
    )
