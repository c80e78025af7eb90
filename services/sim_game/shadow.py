"""The shadow subject: a virtual subject that follows a person's game (pure, numpy only).

When a person plays (``mimics up --game browser``) there is no simulated player, yet the
simulated amplifier (acquisition ``source = "sim"``) needs a ``SubjectLatent`` to
express. :class:`ShadowSubject` plays no game: it follows the session on ``game/events``
and drives a :class:`~common.sim.subject.VirtualSubject` from what the person does in
the game, the only thing the station knows of them, so the amplifier's heart rate, skin
conductance and breathing rise when the person struggles, settle when the game is easy,
and rest in rests.

Periods and level
-----------------
``PeriodStart`` ``task`` makes the subject play (at the period's level), ``rest`` rest;
``PeriodEnd`` rests it too (the question between periods is not play). The level is the
period's, then whatever ``DifficultyApplied`` says. A ``Spawn`` of a later period than
the last one seen joins that period as a task (the shadow started after its
``PeriodStart``); a ``PeriodStart`` of a period already seen is a new session (a new
person): the estimate starts again. Levels announced by the session (``level_min``,
``level_max``) that differ from the subject's rebuild it on them. Levels outside them are
clipped.

The estimate
------------
The station's only evidence of the person is each ball's outcome. The shadow keeps a
running estimate ``θ`` of the person's capability (game levels: the level they are
optimally challenged at, as ``VirtualSubject.capability``), ``u = (hi - lo) / 9`` the
level unit, and reads every outcome through the subject model's own performance curves,
``p_catch(x)`` and, for a caught ball, ``p_place(x)`` (``VirtualSubject.p_catch``,
``.p_place``: ``A σ(-(x - 1.5) / 0.8)``, ``A = 0.98 (1 - 0.15 I)(1 - 0.2 F)``) of the
challenge ``x = (d - θ) / u`` at the ball's level ``d``. After each outcome ``y`` (1
caught / placed on target, 0 missed / not), an Elo step, the stochastic gradient of the
outcome's log-likelihood under the curve::

    x = clip((d - θ) / u, X_MIN, X_MAX)
    θ ← θ + K u (y - p(x))                                      K = 0.5
    θ ← clip(θ, d - X_MAX u, d - X_MIN u)                       X_MIN = -4, X_MAX = 3

At a fixed level its fixed point is where the expected step vanishes, ``p(x) = `` the
person's catch rate (catches alone): the curve inverted at their recent catch rate,
``x = 1.5 - 0.8 logit(rate / A)``; places move it the same way on the place curve. Its
memory is about ``1 / (K p'(x))`` balls, some six near the catch curve's middle (the
smoothing); it forgets, so it follows a person who tires or learns. Each miss at
``x = 0`` raises ``x`` by about 0.4 (``K p``), each catch lowers it by ``K (1 - p)``,
0.08, and a ball placed on target by 0.13 more: a person who misses everything reaches
``x ≈ 1.9`` in six balls and the bound 3 in about twenty, one who catches and places
everything ``x ≈ -1.2`` in ten and -1.8 in twenty. The descent is slower since the
curves are flat below the band (``p`` near ``A`` whatever ``x``): catching every ball
says "at or below the band", not how far below. The bounds are the range over which every
physiological target of the model rises strictly with the challenge: above 3 the model's
effort collapses (giving up), and a person who misses every ball is read as struggling
(the station cannot tell giving up from struggling); below -4 it is merely bored. The
clip on ``θ`` keeps the estimate from winding up, so a run of misses at the top does not
take as many catches to undo. Before the first task period ``θ`` is unset; the first
task's level sets it (``x = 0``: the protocol's starting level suits them, the only prior
the station has).

The subject
-----------
Each step of ``STEP_S`` sets the subject's skill so that its capability is ``θ``
(clipped to the bounds at the current level: its challenge is ``d - θ``, within
``[X_MIN u, X_MAX u]``) and lets its own dynamics do the rest: arousal (tau 20 s), effort
(8 s), valence, fatigue and recovery, and the physiology of ``VirtualSubject.latent``.
Its skill's own learning is overridden (the person's learning shows in their catches);
its impairment, resting physiology and reactivity are a person drawn from the
population (the station knows none of them), its fatigue the model's own.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from common import messages as m
from common.sim.subject import SubjectParams, VirtualSubject, check_levels

__all__ = ["ESTIMATE_GAIN", "STEP_S", "X_MAX", "X_MIN", "ShadowSubject"]

log = logging.getLogger("mimics.sim_game")

ESTIMATE_GAIN = 0.5  # K: levels (in units u) per unit of surprise
X_MIN, X_MAX = -4.0, 3.0  # the challenge's bounds, reference levels (challenge / u)
STEP_S = 0.1  # the virtual subject's integration step, as the simulated game's
MAX_BALLS = 256  # balls remembered (spawned, not yet resolved)


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class ShadowSubject:
    """A virtual subject whose challenge follows a person's results in the game.

    Parameters
    ----------
    params : SubjectParams
        The stand-in person (resting physiology, reactivity, impairment).
    levels : tuple of int
        The game's ``(lowest, highest)`` level, until a session announces its own.
    gain : float
        ``K``, the estimate's step (> 0; see the module docstring).
    noise : float
        The subject's fluctuation scale (0: deterministic dynamics).

    Feed it :meth:`on_event` with ``game/events`` and :meth:`step` with the station's
    time; :meth:`latent` is the message for ``sim/subject``. The same events at the
    same times give the same latents (the subject's generator is seeded by ``params``).
    """

    def __init__(
        self,
        params: SubjectParams,
        levels: tuple[int, int],
        *,
        gain: float = ESTIMATE_GAIN,
        noise: float = 1.0,
    ) -> None:
        if not (math.isfinite(gain) and gain > 0.0):
            raise ValueError(f"gain must be a positive number, got {gain!r}")
        self.params = params
        self.gain = float(gain)
        self.noise = float(noise)
        self.t = 0.0
        self.counts = {"spawned": 0, "caught": 0, "missed": 0, "placed": 0, "placed_ok": 0,
                       "ignored": 0}  # fmt: skip
        self._build(check_levels(levels))

    def _build(self, levels: tuple[int, int]) -> None:
        self.levels = levels
        self.subject = VirtualSubject(self.params, levels=levels, dt=STEP_S, noise=self.noise)
        self.subject.set_resting(True)  # nothing is played until a task period starts
        self.unit = self.subject.unit
        self.level = levels[0]
        self.period = -1
        self.in_task = False
        self.estimate: float | None = None  # θ, levels; None before the first task
        self._balls: dict[int, tuple[int, bool]] = {}  # ball -> (its level, caught)

    # -- what is known of the person --------------------------------------------

    @property
    def challenge(self) -> float:
        """The challenge the subject is given now, levels (0 before any task)."""
        if self.estimate is None:
            return 0.0
        return self._bounded(self.level, self.estimate)

    def _bounded(self, level: float, theta: float) -> float:
        u = self.unit
        return _clip(level - theta, X_MIN * u, X_MAX * u)

    def _clip_level(self, level: int) -> int:
        lo, hi = self.levels
        if not lo <= level <= hi:
            log.warning("shadow: level %d outside %d..%d: clipped", level, lo, hi)
        return int(_clip(level, lo, hi))

    def _update(self, level: int, outcome: bool, curve: str) -> None:
        """One Elo step of θ from one outcome read through the model's ``curve``."""
        if self.estimate is None:
            self.estimate = float(level)
        x = self._bounded(level, self.estimate)
        p = self._predict(level, x, curve)
        u = self.unit
        theta = self.estimate + self.gain * u * (float(outcome) - p)
        self.estimate = _clip(theta, level - X_MAX * u, level - X_MIN * u)

    def _predict(self, level: int, challenge: float, curve: str) -> float:
        """The subject model's own ``p_catch`` or ``p_place`` at ``challenge`` (levels)."""
        s = self.subject
        saved = s.state.difficulty, s.state.skill
        s.state.difficulty = float(level)
        s.state.skill += level - challenge - s.capability  # capability = level - challenge
        try:
            return s.p_catch if curve == "catch" else s.p_place
        finally:
            s.state.difficulty, s.state.skill = saved

    # -- the session --------------------------------------------------------------

    def on_event(self, event: Any) -> None:
        """Take one ``game/events`` message (others are ignored)."""
        if isinstance(event, m.PeriodStart):
            announced = event.levels
            if event.period <= self.period or (announced and announced != self.levels):
                # a new session (the bridge never starts a period twice): a new person,
                # or the same on other levels; nothing is known of them
                self._build(announced or self.levels)
            self.period = event.period
            self.level = self._clip_level(event.difficulty)
            self._set_task(event.kind == "task")
        elif isinstance(event, m.PeriodEnd):
            self._set_task(False)
        elif isinstance(event, m.DifficultyApplied):
            self.level = self._clip_level(event.level)
        elif isinstance(event, m.Spawn):
            self.counts["spawned"] += 1
            level = self._clip_level(event.difficulty)
            if event.period > self.period:  # its PeriodStart came before we listened
                self.period, self.level = event.period, level
                self._set_task(True)
            self._balls[event.ball] = (level, False)
            while len(self._balls) > MAX_BALLS:
                del self._balls[next(iter(self._balls))]
        elif isinstance(event, m.Catch):
            ball = self._balls.get(event.ball)
            if ball is None or ball[1]:
                self.counts["ignored"] += 1  # not spawned (as far as we know) or caught twice
                return
            self.counts["caught"] += 1
            self._balls[event.ball] = (ball[0], True)
            self._update(ball[0], True, "catch")
        elif isinstance(event, m.Miss):
            ball = self._balls.pop(event.ball, None)
            if ball is None or ball[1]:
                self.counts["ignored"] += 1
                return
            self.counts["missed"] += 1
            self._update(ball[0], False, "catch")
        elif isinstance(event, m.Place):
            ball = self._balls.pop(event.ball, None)
            if ball is None or not ball[1]:
                self.counts["ignored"] += 1
                return
            self.counts["placed"] += 1
            self.counts["placed_ok"] += event.success
            self._update(ball[0], event.success, "place")

    def _set_task(self, task: bool) -> None:
        self.in_task = task
        self.subject.set_resting(not task)
        if task and self.estimate is None:
            self.estimate = float(self.level)  # the prior: the starting level suits them

    # -- time ---------------------------------------------------------------------------

    def step(self, t: float) -> None:
        """Advance the subject to station time ``t`` (s; earlier times do nothing)."""
        s = self.subject
        while self.t < t - 1e-9:
            s.set_difficulty(self.level)
            if self.estimate is not None:
                s.state.skill += self.level - self.challenge - s.capability
            dt = min(STEP_S, t - self.t)
            s.advance(dt)
            self.t += dt

    def latent(self, seq: int = 0, t_ns: int = 0) -> m.SubjectLatent:
        """The subject now, for ``sim/subject``: its challenge is ``level - θ`` (bounded)."""
        s = self.subject
        s.set_difficulty(self.level)
        if self.estimate is not None:
            s.state.skill += self.level - self.challenge - s.capability
        return s.latent(seq=seq, t_ns=t_ns)
