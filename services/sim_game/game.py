"""The simulated ball-catching game: a virtual player at a seeded table (pure, no network).

:class:`SimGame` is what a real game does between the WebSocket frames: balls roll
toward the player, the player catches them (or not) and places them in a basket
(or not), and answers "should it be harder or easier?" (or "same", when the
question offers it; without, :func:`binary_answer`). The player is a
:class:`~common.sim.subject.VirtualSubject`, so its catching and placing follow its
skill, the difficulty and its fatigue (``p_catch``, ``p_place``), and its answers
follow how challenged it has felt over the last minute (``VirtualSubject.answer``).
:meth:`SimGame.latent` is the same person for ``sim/subject``, so the simulated
amplifier and robot express the player of this game.

Levels
------
The game has 7 levels (:data:`common.ball_game.GAME_LEVELS`); what a level means at the
table (ball speed, size, lateral range, spawn interval) is
:func:`common.ball_game.level_spec`, the same for the live robot and the offline station.

Trial timeline (game seconds; table geometry of :class:`~common.ball_game.TaskGeometry`)
-----------------------------------------------------------------------------------------
``BallSpawned`` at ``(x, y_far = 0.60)``; the ball reaches the catch line
``y_catch = 0.20`` after ``0.40 / speed``; there it is caught with probability
``p_catch`` (drawn at that instant) → ``BallCaught`` (``reaction_time_s``: from
spawn to the start of the reach, ~0.35 s, longer with impairment and fatigue),
then after a carry of ~1.2-2 s ``BallPlaced`` (success with ``p_place``;
``error_m`` from the basket centre, under ``basket_radius = 0.06`` on success);
or, uncaught, ``BallMissed`` when the ball is past ``y_catch - catch_radius``.
The first ball comes 1 s after a task period starts; the next one ``spawn every``
after the previous spawn, never less than ``iti = 0.5`` s after the previous ball
is resolved. No ball spawns outside a task period (before the first
``StartPeriod``, during a rest, after ``EndPeriod`` or after the task period's
``duration_s`` has run out; ``duration_s = 0`` means until ``EndPeriod``); a ball
already rolling when the period ends still finishes (its frames may follow
``EndPeriod``).

Assistance
----------
``SetAssistance`` is recorded (:attr:`SimGame.assistance`). While any mode is
enabled the catch probability is raised by ``assistance_gain`` of what is left:
``p = p_catch + g (1 - p_catch)``, ``g = 0.1`` by default (0: neutral). Placing is
not changed.
"""

from __future__ import annotations

import heapq
import logging
import math
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np

from common.ball_game import GAME_LEVELS, LevelSpec, TaskGeometry, level_spec
from common.game_protocol import (
    Answer,
    BallCaught,
    BallMissed,
    BallPlaced,
    BallSpawned,
)
from common.messages import SubjectLatent
from common.sim.subject import SubjectParams, VirtualSubject, check_levels
from services.sim_game.protocol_game import ProtocolGame

__all__ = ["GAME_NAME", "SimGame", "binary_answer"]

log = logging.getLogger("mimics.sim_game")

GAME_NAME = "mimics-sim-game"
FIRST_SPAWN_S = 1.0
ITI_S = 0.5
ANSWER_DELAY_S = 2.0
REACTION_S = 0.35  # median reaction time of a rested, unimpaired player
STEP_S = 0.1  # the virtual subject's integration step

GameFrame = BallSpawned | BallCaught | BallPlaced | BallMissed | Answer


def binary_answer(
    probs: Mapping[str, float], rng: np.random.Generator
) -> Literal["harder", "easier"]:
    """The answer to a question without "same", from the answer probabilities ``probs``.

    "harder" with ``p_h / (p_h + p_e)``, else "easier": the probabilities conditioned on
    not "same", what re-drawing until not "same" gives and what
    ``services/offline/simulate_dataset.py`` draws for its datasets, from one uniform of
    ``rng``.
    """
    p_h, p_e = probs["harder"], probs["easier"]
    u = float(rng.random())
    if not p_h + p_e > 0.0:  # only "same" was possible: no direction to prefer
        return "harder" if u < 0.5 else "easier"
    return "harder" if u * (p_h + p_e) < p_h else "easier"


class SimGame(ProtocolGame):
    """The simulated game and its virtual player, stepped in game time.

    Parameters
    ----------
    levels : tuple of int
        The game's ``(lowest, highest)`` level, default ``(1, 7)``.
    seed : int
        Seeds the table (spawn positions, carry times, errors, answers) and, when
        ``params`` is None, the drawn player.
    params : SubjectParams, optional
        The player; default drawn from ``population`` with ``seed``.
    population : str
        Preset to draw the player from when ``params`` is None.
    assistance_gain : float
        Share of the missing catch probability assistance makes up (0 = neutral).
    answer_delay_s : float
        How long the player takes to answer :class:`AskPreference`.
    noise : float
        The virtual subject's fluctuation scale (0: deterministic latent dynamics).

    The game's clock starts at 0 and only moves forward: :meth:`step` and
    :meth:`on_frame` take the current game time and return the frames produced up
    to then, in time order.
    """

    def __init__(
        self,
        levels: tuple[int, int] = GAME_LEVELS,
        seed: int = 0,
        params: SubjectParams | None = None,
        *,
        population: str = "healthy",
        assistance_gain: float = 0.1,
        answer_delay_s: float = ANSWER_DELAY_S,
        noise: float = 1.0,
        geometry: TaskGeometry | None = None,
    ) -> None:
        self.levels = check_levels(levels)
        if not (math.isfinite(assistance_gain) and 0.0 <= assistance_gain <= 1.0):
            raise ValueError(f"assistance_gain must lie in [0, 1], got {assistance_gain!r}")
        if not (math.isfinite(answer_delay_s) and answer_delay_s >= 0.0):
            raise ValueError(f"answer_delay_s must be >= 0, got {answer_delay_s!r}")
        self.seed = int(seed)
        self.rng = np.random.default_rng([self.seed, 0x5EED])
        if params is None:
            params = SubjectParams.sample(population, seed=self.seed, levels=self.levels)
        self.params = params
        self.subject = VirtualSubject(params, levels=self.levels, dt=STEP_S, noise=noise)
        self.subject.set_resting(True)  # nothing to play until a task period starts
        self.geometry = geometry if geometry is not None else TaskGeometry()
        self.assistance_gain = float(assistance_gain)
        self.answer_delay_s = float(answer_delay_s)

        self._init_session()
        self.balls = 0  # balls spawned so far (the next ball's id)
        self.counts = {"spawned": 0, "caught": 0, "missed": 0, "placed": 0, "placed_ok": 0}
        self._in_play = False  # a ball is rolling or being carried
        self._busy_until = -math.inf  # when the last ball was resolved
        self._next_spawn = math.inf
        self._queue: list[tuple[float, int, str, dict[str, Any]]] = []
        self._qseq = 0

    # -- public API -------------------------------------------------------------

    @property
    def spec(self) -> LevelSpec:
        return level_spec(self.level, self.levels)

    @property
    def assisted(self) -> bool:
        return any(enabled for enabled, _ in self.assistance.values())

    @property
    def p_catch(self) -> float:
        """Catch probability now, including assistance."""
        p = self.subject.p_catch
        if self.assisted:
            p += self.assistance_gain * (1.0 - p)
        return p

    def latent(self, seq: int = 0, t_ns: int = 0) -> SubjectLatent:
        """The player's latent state now, for ``sim/subject``."""
        return self.subject.latent(seq=seq, t_ns=t_ns)

    def step(self, t_s: float) -> list[GameFrame]:
        """Play to game time ``t_s``; the frames that happened since the last call."""
        out: list[GameFrame] = []
        if self.ended:
            return out
        while True:
            t_next = self._next_time()
            if t_next > t_s:
                break
            self._advance_to(t_next)
            out.extend(self._fire_next(t_next))
        self._advance_to(t_s)
        return out

    # -- internals --------------------------------------------------------------

    def _level_changed(self, level: int) -> None:
        self.subject.set_difficulty(level)

    def _start_task(self, t: float) -> None:
        self.subject.set_resting(False)
        self._next_spawn = t + FIRST_SPAWN_S

    def _stop_task(self) -> None:
        super()._stop_task()
        self._next_spawn = math.inf
        self.subject.set_resting(True)

    def _queue_answer(self, t: float, data: dict[str, Any]) -> None:
        self._push(t, "answer", data)

    def _end(self) -> None:
        self._queue.clear()

    def _push(self, t: float, kind: str, data: dict[str, Any]) -> None:
        heapq.heappush(self._queue, (t, self._qseq, kind, data))
        self._qseq += 1

    def _spawn_time(self) -> float:
        """When the next ball spawns (inf: none due, a ball is in play or no task runs)."""
        if not self.in_task or self._in_play:
            return math.inf
        t = max(self._next_spawn, self._busy_until + ITI_S)
        return t if t < self.task_end_s else math.inf  # the period runs out first

    def _next_time(self) -> float:
        t_queue = self._queue[0][0] if self._queue else math.inf
        return min(t_queue, self._spawn_time(), self.task_end_s if self.in_task else math.inf)

    def _advance_to(self, t_s: float) -> None:
        while self.t < t_s - 1e-9:
            dt = min(STEP_S, t_s - self.t)
            self.subject.advance(dt)
            self.t += dt
        self.t = max(self.t, t_s)

    def _fire_next(self, t: float) -> list[GameFrame]:
        """Fire whatever is due at ``t`` (one thing: the caller loops)."""
        if self._queue and self._queue[0][0] <= t:
            _, _, kind, data = heapq.heappop(self._queue)
            return self._handle(kind, data, t)
        if self._spawn_time() <= t:
            return [self._spawn(t)]
        # the task period's time is up (EndPeriod may follow from the bridge)
        self._stop_task()
        return []

    def _spawn(self, t: float) -> BallSpawned:
        spec, g = self.spec, self.geometry
        ball = self.balls
        self.balls += 1
        self.counts["spawned"] += 1
        x = float(self.rng.uniform(-spec.half_range_m, spec.half_range_m))
        roll = (g.y_far - g.y_catch) / spec.speed_m_s
        self._push(t + roll, "reach", {"ball": ball, "t_spawn": t, "speed": spec.speed_m_s})
        self._in_play = True
        self._next_spawn = t + spec.interval_s
        return BallSpawned(ball=ball, t=t, x=x, speed=spec.speed_m_s, level=spec.level)

    def _resolved(self, t: float) -> None:
        self._in_play = False
        self._busy_until = t

    def _handle(self, kind: str, data: dict[str, Any], t: float) -> list[GameFrame]:
        g, p = self.geometry, self.params
        if kind == "reach":  # the ball is at the catch line: caught or not
            ball, roll = data["ball"], t - data["t_spawn"]
            if self.rng.random() < self.p_catch:
                self.counts["caught"] += 1
                fatigue = self.subject.state.fatigue
                median = REACTION_S * (1.0 + 0.6 * p.impairment) * (1.0 + 0.3 * fatigue)
                rt = median * math.exp(0.2 * float(self.rng.standard_normal()))
                rt = min(rt, 0.9 * roll)
                carry = float(self.rng.uniform(1.2, 2.0)) * (1.0 + 0.5 * p.impairment)
                self._push(t + carry, "place", {"ball": ball})
                return [BallCaught(ball=ball, t=t, reaction_time_s=rt)]
            self._push(t + g.catch_radius / data["speed"], "miss", {"ball": ball})
            return []
        if kind == "miss":
            self.counts["missed"] += 1
            self._resolved(t)
            return [BallMissed(ball=data["ball"], t=t)]
        if kind == "place":
            ok = bool(self.rng.random() < self.subject.p_place)
            r = g.basket_radius
            if ok:
                err = min(abs(float(self.rng.normal(0.0, r / 2.5))), 0.95 * r)
            else:
                err = r + float(self.rng.exponential(0.05))
            self.counts["placed"] += 1
            self.counts["placed_ok"] += ok
            self._resolved(t)
            return [BallPlaced(ball=data["ball"], t=t, success=ok, error_m=err)]
        if kind == "answer":
            options = data["options"]
            if options is None or "same" in options:
                answer = self.subject.answer(self.rng)  # as before the options: same draws
            else:
                answer = binary_answer(self.subject.answer_probabilities(), self.rng)
            return [Answer(period=data["period"], answer=answer)]
        raise AssertionError(kind)
