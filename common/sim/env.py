"""A gymnasium-style environment around the virtual subject, for difficulty controllers.

Gymnasium's API without gymnasium at runtime (DESIGN §10): the spaces are two tiny
classes here, :class:`Box` and :class:`Discrete`, with the attributes and the
``contains``/``sample`` methods controllers and tests use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from common.sim.populations import get_population
from common.sim.subject import (
    BAND,
    SubjectParams,
    VirtualSubject,
    check_levels,
    sample_subject,
)

__all__ = ["ANSWER_CODES", "Box", "Discrete", "SubjectEnv"]

#: Observation code of each answer.
ANSWER_CODES: dict[str, float] = {"easier": -1.0, "same": 0.0, "harder": 1.0}

# Measurement noise on the period means: what a real amplifier and feature
# extractor leave on a one-minute average.
HR_NOISE_BPM = 1.0
SCL_NOISE_US = 0.1
RESP_NOISE_BPM = 0.5


@dataclass(frozen=True)
class Box:
    """A box in R^n: ``low <= x <= high`` element-wise, like ``gymnasium.spaces.Box``."""

    low: np.ndarray
    high: np.ndarray
    dtype: type = np.float32
    shape: tuple[int, ...] = field(init=False)

    def __post_init__(self) -> None:
        low = np.asarray(self.low, dtype=self.dtype)
        high = np.asarray(self.high, dtype=self.dtype)
        if low.shape != high.shape or np.any(low > high):
            raise ValueError("Box: low and high must have one shape and low <= high")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        object.__setattr__(self, "shape", low.shape)

    def contains(self, x: Any) -> bool:
        """Whether ``x`` has the box's shape, is finite and lies within the bounds."""
        a = np.asarray(x)
        return bool(
            a.shape == self.shape
            and np.all(np.isfinite(a))
            and np.all(a >= self.low)
            and np.all(a <= self.high)
        )

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """A uniform draw inside the box."""
        return rng.uniform(self.low, self.high).astype(self.dtype)


@dataclass(frozen=True)
class Discrete:
    """The integers ``0 .. n-1``, like ``gymnasium.spaces.Discrete``."""

    n: int
    shape: tuple[int, ...] = ()
    dtype: type = np.int64

    def contains(self, x: Any) -> bool:
        """Whether ``x`` is an integer (not a bool) in ``0 .. n-1``."""
        if isinstance(x, np.ndarray) and x.shape == ():
            x = x.item()
        if isinstance(x, bool | np.bool_) or not isinstance(x, int | np.integer):
            return False
        return 0 <= int(x) < self.n

    def sample(self, rng: np.random.Generator) -> int:
        """A uniform draw."""
        return int(rng.integers(self.n))


class SubjectEnv:
    """Choose the next period's difficulty for a virtual subject.

    One episode is ``n_periods`` task periods of ``period_s`` simulated seconds.
    Each :meth:`step` applies the action to the difficulty (clipped to the
    levels), simulates one period with a ball every ``ball_interval_s`` seconds,
    asks the subject "harder or easier?" at the period's end, and returns what a
    controller could observe.

    Actions (``Discrete(3)``):

    ======  ===========================
    action  effect on the difficulty
    ======  ===========================
    0       easier by one level
    1       same
    2       harder by one level
    ======  ===========================

    Observations (``Box`` of shape ``(7,)``, float32), over the period just played:

    =====  ================  ================  ========================================
    index  name              bounds            meaning
    =====  ================  ================  ========================================
    0      catch_rate        [0, 1]            balls caught / balls spawned
    1      place_rate        [0, 1]            balls placed / balls caught (0 if none)
    2      hr_delta_bpm      [-60, 120]        mean heart rate − resting heart rate
    3      scl_delta_us      [-40, 80]         mean SCL − resting SCL
    4      resp_delta_bpm    [-40, 60]         mean breathing rate − resting rate
    5      difficulty        [lowest, highest] level played
    6      answer            [-1, 1]           −1 "easier", 0 "same", +1 "harder"
    =====  ================  ================  ========================================

    After :meth:`reset` (nothing played yet) indices 0–4 and 6 are 0 and index 5
    is the starting level. Physiological means carry small Gaussian measurement
    noise (1 bpm, 0.1 µS, 0.5 /min).

    Reward: ``-|c| + in_band_bonus * (|c| <= 1)`` with ``c`` the period's mean
    challenge in reference levels (see :mod:`common.sim.subject`), so the best a
    controller can do is keep the subject in the optimal-challenge band.
    ``terminated`` is always False; ``truncated`` becomes True after the last
    period.

    Parameters
    ----------
    population : str
        Preset each episode's subject is drawn from (when ``params`` is None).
    params : SubjectParams, optional
        A fixed individual for every episode instead of a fresh draw.
    levels : tuple of int
        The game's ``(lowest, highest)`` level.
    n_periods : int
        Periods per episode (>= 1).
    period_s : float
        Length of a period, simulated s (at least one ``dt``).
    dt : float
        Integration step, s.
    start_level : int, optional
        Difficulty of the first period before the first action; default the lowest.
    ball_interval_s : float
        Seconds between balls (at least one ball per period).
    in_band_bonus : float
        Reward added for a period whose mean challenge is inside the band.
    noise : float
        The subject's fluctuation scale (see :class:`VirtualSubject`).
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - gymnasium's convention

    def __init__(
        self,
        *,
        population: str = "healthy",
        params: SubjectParams | None = None,
        levels: tuple[int, int] = (1, 10),
        n_periods: int = 10,
        period_s: float = 60.0,
        dt: float = 0.1,
        start_level: int | None = None,
        ball_interval_s: float = 4.0,
        in_band_bonus: float = 1.0,
        noise: float = 1.0,
    ) -> None:
        self.levels = check_levels(levels)
        if params is None:
            get_population(population)
        elif not isinstance(params, SubjectParams):
            raise ValueError(f"params must be SubjectParams, got {type(params).__name__}")
        if isinstance(n_periods, bool) or not isinstance(n_periods, int) or n_periods < 1:
            raise ValueError(f"n_periods must be a positive integer, got {n_periods!r}")
        for name, v in (("period_s", period_s), ("dt", dt), ("ball_interval_s", ball_interval_s)):
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {v!r}")
        self.steps_per_period = round(period_s / dt)
        if self.steps_per_period < 1:
            raise ValueError(f"period_s {period_s} is shorter than one step of {dt} s")
        self.n_balls = max(1, int(period_s // ball_interval_s))
        if start_level is not None:
            self._check_level(start_level)
        self.population = population
        self.params = params
        self.n_periods = n_periods
        self.period_s = float(period_s)
        self.dt = float(dt)
        self.start_level = start_level
        self.ball_interval_s = float(ball_interval_s)
        self.in_band_bonus = float(in_band_bonus)
        self.noise = float(noise)

        lo, hi = self.levels
        self.action_space = Discrete(3)
        self.observation_space = Box(
            low=np.array([0, 0, -60, -40, -40, lo, -1], dtype=np.float32),
            high=np.array([1, 1, 120, 80, 60, hi, 1], dtype=np.float32),
        )
        self.reward_range = (-math.inf, self.in_band_bonus)
        self.np_random = np.random.default_rng()
        # Balls spawn half an interval into each slot, so none falls on a period edge.
        self._ball_steps = frozenset(
            min(self.steps_per_period - 1, round((k + 0.5) * self.steps_per_period / self.n_balls))
            for k in range(self.n_balls)
        )
        self.subject: VirtualSubject | None = None
        self.period = 0

    def _check_level(self, level: Any) -> int:
        lo, hi = self.levels
        if (
            isinstance(level, bool)
            or not isinstance(level, int | np.integer)
            or not (lo <= level <= hi)
        ):
            raise ValueError(f"level must be an integer in [{lo}, {hi}], got {level!r}")
        return int(level)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode with a new (or the fixed) subject.

        Parameters
        ----------
        seed : int, optional
            Reseeds the environment's generator (and, through it, the subject);
            None continues the current generator.
        options : dict, optional
            ``"params"``: a :class:`SubjectParams` for this episode;
            ``"start_level"``: the first period's difficulty.

        Returns
        -------
        obs : numpy.ndarray, shape (7,)
        info : dict
            ``"params"`` (the subject) and ``"latent"`` (its initial state).
        """
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        options = dict(options or {})
        unknown = set(options) - {"params", "start_level"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}")
        params = options.get("params", self.params)
        if params is None:
            params = sample_subject(self.population, self.np_random, levels=self.levels)
        elif not isinstance(params, SubjectParams):
            raise ValueError(f"params must be SubjectParams, got {type(params).__name__}")
        start = options.get("start_level", self.start_level)
        start = self.levels[0] if start is None else self._check_level(start)
        self.subject = VirtualSubject(params, levels=self.levels, dt=self.dt, noise=self.noise)
        latent = self.subject.reset(
            seed=int(self.np_random.integers(0, 2**63 - 1)), difficulty=start
        )
        self.period = 0
        obs = np.array([0, 0, 0, 0, 0, start, 0], dtype=np.float32)
        return obs, {"params": params, "latent": latent}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action``, play one period, observe.

        Returns
        -------
        obs : numpy.ndarray, shape (7,)
        reward : float
        terminated : bool
            Always False: the subject never reaches a terminal state.
        truncated : bool
            True once ``n_periods`` periods have been played.
        info : dict
            ``period``, ``difficulty``, ``challenge`` (mean, levels), ``in_band``,
            ``answer``, ``balls``, ``caught``, ``placed`` and ``latent`` (the
            subject at the period's end).

        Raises
        ------
        ValueError
            If ``action`` is not 0, 1 or 2.
        RuntimeError
            Before :meth:`reset` or after the episode is over.
        """
        if not self.action_space.contains(action):
            raise ValueError(f"action must be 0 (easier), 1 (same) or 2 (harder), got {action!r}")
        subject = self.subject
        if subject is None:
            raise RuntimeError("call reset() before step()")
        if self.period >= self.n_periods:
            raise RuntimeError("the episode is over; call reset()")
        lo, hi = self.levels
        level = min(hi, max(lo, round(subject.difficulty) + int(action) - 1))
        subject.set_difficulty(level)
        subject.set_resting(False)

        rng = self.np_random
        caught = placed = 0
        hr = scl = resp = challenge = 0.0
        for i in range(self.steps_per_period):
            if i in self._ball_steps and rng.random() < subject.p_catch:
                caught += 1
                placed += int(rng.random() < subject.p_place)
            subject.advance()
            latent = subject.latent()
            hr += latent.heart_rate_bpm
            scl += latent.scl_us
            resp += latent.resp_rate_bpm
            challenge += latent.challenge
        n = self.steps_per_period
        p = subject.params
        challenge /= n
        answer = subject.answer()
        obs = np.array(
            [
                caught / self.n_balls,
                placed / caught if caught else 0.0,
                hr / n - p.rest_hr_bpm + HR_NOISE_BPM * rng.standard_normal(),
                scl / n - p.rest_scl_us + SCL_NOISE_US * rng.standard_normal(),
                resp / n - p.rest_resp_bpm + RESP_NOISE_BPM * rng.standard_normal(),
                level,
                ANSWER_CODES[answer],
            ],
            dtype=np.float32,
        )
        obs = np.clip(obs, self.observation_space.low, self.observation_space.high)
        x = abs(challenge) / subject.unit
        in_band = x <= BAND
        reward = -x + (self.in_band_bonus if in_band else 0.0)
        self.period += 1
        info = {
            "period": self.period - 1,
            "difficulty": level,
            "challenge": challenge,
            "in_band": in_band,
            "answer": answer,
            "balls": self.n_balls,
            "caught": caught,
            "placed": placed,
            "latent": latent,
        }
        return obs, float(reward), False, self.period >= self.n_periods, info
