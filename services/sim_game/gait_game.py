"""The simulated gait game: a navigation task on a path, played by the walker in the Lokomat
(pure, no network).

:class:`GaitGame` is the gait station's counterpart of :class:`~services.sim_game.game.SimGame`
and speaks the same game protocol (v1, ``services/scenario_bridge/PROTOCOL.md``), so the
bridge, the experiment protocol and the recorder are reused unchanged. It simulates no
person of its own: the player is the walker in the gait robot (``services/gait``), whose
state arrives on ``sim/subject`` (:class:`~common.messages.SubjectLatent`) and is given to
:meth:`GaitGame.observe`. The walker walks on the belt; the game moves a path under it at
the belt speed; on the path lie **targets** (waypoints to walk through, on alternating
sides) and, after each, an **obstacle** to step over.

The path (``s``: metres walked, ``v``: the belt speed of the last latent, m/s)
-----------------------------------------------------------------------------
``s`` grows by ``v dt``: the path moves only while the walker walks. Standing
(``v < 0.1 km/h``), before the first latent, or with a latent older than ``stale_s``
(the gait service gone), the path stands still and nothing happens. In a task period,
targets come into view every ``spacing_m`` of the level (:data:`GAIT_TASKS`), so one
every ``spacing_m / v`` seconds; each is reached ``view_m = 0.5 spacing_m`` after it came
into view, and its obstacle lies ``gap_m = 0.4 spacing_m`` beyond it, so one target is in
play at a time. The first target of a task period comes into view after ``0.5
spacing_m`` of walking. No target comes into view outside a task period (before the
first ``StartPeriod``, during a rest, after ``EndPeriod`` or once the period's
``duration_s`` has run out; 0: until ``EndPeriod``); one in play when the period ends is
still walked to its end, so its frames may follow ``EndPeriod``.

Levels (:data:`GAIT_TASKS`; the belt and guidance are the Lokomat's at the level,
``common.gait_levels.GAIT_LEVELS``, which the gait service sets; "every": the spawn
interval at that belt, about one target every four steps at every level)
---------------------------------------------------------------------------------------
=====  =========  =========  ========  ==========  ========  ==========
level  spacing m  lateral m  height m  belt km/h   guidance  every
=====  =========  =========  ========  ==========  ========  ==========
1      1.40       0.100      0.04      1.00        1.0       5.0 s
2      1.55       0.125      0.05      1.33        0.9       4.2 s
3      1.70       0.150      0.06      1.67        0.8       3.7 s
4      1.85       0.175      0.07      2.00        0.7       3.3 s
5      2.00       0.200      0.08      2.33        0.6       3.1 s
6      2.15       0.225      0.09      2.67        0.5       2.9 s
7      2.30       0.250      0.10      3.00        0.4       2.8 s
=====  =========  =========  ========  ==========  ========  ==========

Protocol v1's trial frames, unchanged
-------------------------------------
=========================  =================================================================
the path                   the frame
=========================  =================================================================
a target comes into view   ``BallSpawned``: ``x`` its lateral offset, m (alternating sides,
                           ``± lateral_m`` of the level, ×0.8-1.2 at random), ``speed`` the
                           belt speed, m/s, ``level`` the game level
it is reached              ``BallCaught``: ``reaction_time_s`` the time from view to reach, s
it is not reached          ``BallMissed`` (no obstacle follows)
its obstacle, stepped      ``BallPlaced``: ``success`` cleared; ``error_m`` the clearance
over (reached targets)     shortfall, m: 0 when cleared, else uniform in ``(0, height_m]``
=========================  =================================================================

So the bridge's ``features/performance`` is the navigation task's: ``balls`` the targets,
``caught_pct`` the share reached, ``placed_of_caught_pct`` the share of obstacles cleared
(after a reached target), ``caught_placed_pct`` the share of targets reached and cleared.

Performance model (ours; ``x`` the walker's challenge in band units, ``F`` fatigue, ``I``
impairment, ``E`` effort, all from the latest latent, at the moment of reaching or of
stepping; ``σ`` the logistic function)
------------------------------------------------------------------------------------------
::

    p_reach = 0.97 (1 - 0.2 F) σ(-(x - 1.2) / 0.8)
    p_clear = 0.97 (1 - 0.2 F) σ(-(x - 1.0) / 0.8 - 2 I + 3 (E - 0.5))

``p_reach`` at ``x`` = -2, 0, +1, +3 (``F = 0``): 0.95, 0.79, 0.55, 0.09: an
over-challenged walker misses its waypoints. Reaching needs no effort of its own: a walker
the robot carries steps where the robot puts its feet, and reaches. Stepping over an obstacle
needs toe clearance beyond the robot's reference trajectory: the walker's own hip and knee
flexion. Full guidance does not clear obstacles by itself: a passive walker (``E = 0``)
at ``x = 0`` clears 43 % of them, an active one (``E = 0.66``, the walker's own effort
there) 82 %, and impairment (foot drop, a stiff knee) costs more still. The effort term
is small enough that along the walker's own levels (where effort rises with challenge)
clearing still falls with the level at every impairment from 0 to 0.8, as performance does
in the ball game (``common.band.PerformanceCurve`` reads both so).

The level's geometry (spacing, lateral offset, obstacle height) is what the game shows;
how well the walker does follows its own state, which the level's Lokomat setting (belt
speed, guidance: ``common.gait_levels``, set by the gait service) makes harder.

Answers
-------
``AskPreference`` is answered ``answer_delay_s`` (2 s) later from exactly the walker's
answer model: ``common.sim.subject.answer_distribution(recent_challenge, 1, answer_noise)``
of the latest latent, one uniform of the game's seeded generator (in the order of
``common.sim.subject.ANSWERS``), or :func:`~services.sim_game.game.binary_answer` when the
question offers no "same". Before any latent, or with those fields NaN (a walker from
before them), it answers from challenge 0 (noise 0.08, the walker's default) and counts
it (``counts["answers_without_latent"]``).

``SetAssistance`` is recorded (:attr:`GaitGame.assistance`) and changes nothing: at the
gait station the robot's guidance is the assistance, and it reaches the game through
the walker's state.
"""

from __future__ import annotations

import heapq
import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.gait_levels import GAIT_LEVEL_RANGE
from common.game_protocol import (
    Answer,
    BallCaught,
    BallMissed,
    BallPlaced,
    BallSpawned,
)
from common.messages import SubjectLatent
from common.sim.subject import ANSWERS, answer_distribution, check_levels
from services.sim_game.game import ANSWER_DELAY_S, GameFrame, binary_answer
from services.sim_game.protocol_game import ProtocolGame

__all__ = [
    "GAIT_GAME_NAME",
    "GAIT_TASKS",
    "GaitGame",
    "GaitTask",
    "gait_task",
    "p_clear",
    "p_reach",
]

log = logging.getLogger("mimics.sim_game")

GAIT_GAME_NAME = "mimics-gait-game"
MIN_WALK_KMH = 0.1  # below it the walker stands: the path does not move
STALE_S = 2.0  # game s: a latent older than this is no walker (the gait service gone)
VIEW_SHARE = 0.5  # a target comes into view this share of the spacing before it
GAP_SHARE = 0.4  # its obstacle lies this share of the spacing beyond it
FIRST_SHARE = 0.5  # walked into a task period before its first target comes into view
LATERAL_JITTER = 0.2
DEFAULT_ANSWER_NOISE = 0.08  # the walker's default (WalkerParams.answer_noise)


@dataclass(frozen=True, slots=True)
class GaitTask:
    """What a game level shows on the path: the spacing of the targets, their lateral offset
    and the obstacles' height (m)."""

    level: int
    spacing_m: float
    lateral_m: float
    height_m: float

    @property
    def view_m(self) -> float:
        """How far ahead a target comes into view, m."""
        return VIEW_SHARE * self.spacing_m

    @property
    def gap_m(self) -> float:
        """How far beyond its target an obstacle lies, m."""
        return GAP_SHARE * self.spacing_m


#: the game levels 1..7 (:data:`common.gait_levels.GAIT_LEVEL_RANGE`): the spacing grows with
#: the level's belt speed (1.0 -> 3.0 km/h) so that a target comes every ~4 steps at every
#: level (5.0 s at level 1's belt, 2.8 s at level 7's), the offsets and obstacles grow
GAIT_TASKS: tuple[GaitTask, ...] = tuple(
    GaitTask(
        level=k + 1,
        spacing_m=round(1.4 + 0.15 * k, 4),
        lateral_m=round(0.1 + 0.025 * k, 4),
        height_m=round(0.04 + 0.01 * k, 4),
    )
    for k in range(GAIT_LEVEL_RANGE[1] - GAIT_LEVEL_RANGE[0] + 1)
)


def gait_task(level: int) -> GaitTask:
    """The path of ``level`` (clipped to :data:`~common.gait_levels.GAIT_LEVEL_RANGE`)."""
    lo, hi = GAIT_LEVEL_RANGE
    return GAIT_TASKS[min(hi, max(lo, int(level))) - lo]


def _sig(z: float) -> float:
    if z >= 0:
        return 1.0 / (1.0 + math.exp(-z))
    e = math.exp(z)
    return e / (1.0 + e)


def p_reach(challenge: float, fatigue: float) -> float:
    """Probability of reaching a target: ``0.97 (1 - 0.2 F) σ(-(x - 1.2) / 0.8)``."""
    return 0.97 * (1.0 - 0.2 * fatigue) * _sig(-(challenge - 1.2) / 0.8)


def p_clear(challenge: float, fatigue: float, impairment: float, effort: float) -> float:
    """Probability of clearing an obstacle:
    ``0.97 (1 - 0.2 F) σ(-(x - 1.0) / 0.8 - 2 I + 3 (E - 0.5))``."""
    z = -(challenge - 1.0) / 0.8 - 2.0 * impairment + 3.0 * (effort - 0.5)
    return 0.97 * (1.0 - 0.2 * fatigue) * _sig(z)


def _usable(latent: SubjectLatent) -> str:
    """Why ``latent`` cannot drive the path ("" if it can)."""
    v = latent.difficulty
    if not (math.isfinite(v) and v >= 0.0):
        return f"belt speed (difficulty) {v!r} km/h"
    for name in ("challenge", "effort", "fatigue", "impairment"):
        if not math.isfinite(getattr(latent, name)):
            return f"{name} {getattr(latent, name)!r}"
    return ""


class GaitGame(ProtocolGame):
    """The gait game on the walker's latents, stepped in game time.

    Parameters
    ----------
    levels : tuple of int
        The game's ``(lowest, highest)`` level, within :data:`GAIT_LEVEL_RANGE` (default
        all of it): the gait service sets the Lokomat of a level by the same table.
    seed : int
        Seeds the game's draws (lateral offsets, reached, cleared, shortfalls, answers).
    answer_delay_s : float
        How long the walker takes to answer :class:`AskPreference`, s.
    stale_s : float
        A latent older than this (game s) no longer moves the path.

    The game's clock starts at 0 and only moves forward: :meth:`step` and :meth:`on_frame`
    take the current game time and return the frames produced up to then, in time order;
    :meth:`observe` takes the walker's state from the game's current time on.
    """

    name = GAIT_GAME_NAME

    def __init__(
        self,
        levels: tuple[int, int] = GAIT_LEVEL_RANGE,
        seed: int = 0,
        *,
        answer_delay_s: float = ANSWER_DELAY_S,
        stale_s: float = STALE_S,
    ) -> None:
        self.levels = check_levels(levels)
        lo, hi = GAIT_LEVEL_RANGE
        if not lo <= self.levels[0] < self.levels[1] <= hi:
            raise ValueError(f"gait game levels must lie within {lo}..{hi}, got {levels}")
        if not (math.isfinite(answer_delay_s) and answer_delay_s >= 0.0):
            raise ValueError(f"answer_delay_s must be >= 0, got {answer_delay_s!r}")
        if not (math.isfinite(stale_s) and stale_s > 0.0):
            raise ValueError(f"stale_s must be > 0, got {stale_s!r}")
        self.seed = int(seed)
        self.rng = np.random.default_rng([self.seed, 0x6A17])
        self.answer_delay_s = float(answer_delay_s)
        self.stale_s = float(stale_s)

        self._init_session()
        self.s = 0.0  # metres walked on the path (in any period)
        self.latent: SubjectLatent | None = None  # the walker's last usable state
        self.balls = 0  # targets so far (the next one's id)
        self.counts = {
            "targets": 0, "reached": 0, "missed": 0, "obstacles": 0, "cleared": 0,
            "answers": 0, "answers_without_latent": 0, "latents": 0, "latents_rejected": 0,
        }  # fmt: skip
        self._latent_t = -math.inf  # game time of the last usable latent
        self._warned_model = False
        self._side = 1.0
        # the target in play: None, "approach" (in view) or "obstacle" (reached)
        self._phase: str | None = None
        self._ball = -1
        self._t_view = 0.0
        self._at_m = math.inf  # where its next event is on the path
        self._gap_m = 0.0
        self._height_m = 0.0
        self._next_view_m = math.inf  # where the next target comes into view
        self._queue: list[tuple[float, int, dict[str, Any]]] = []  # answers due
        self._qseq = 0

    # -- public API -------------------------------------------------------------

    @property
    def spec(self) -> GaitTask:
        """The path of the level in force."""
        return gait_task(self.level)

    def belt_m_s(self, t_s: float | None = None) -> float:
        """The belt speed the path moves at, m/s, at game time ``t_s`` (default now):
        0 while standing, before any latent and once the last is stale."""
        t = self.t if t_s is None else t_s
        if self.latent is None or t >= self._latent_t + self.stale_s:
            return 0.0
        v = self.latent.difficulty
        return v / 3.6 if v >= MIN_WALK_KMH else 0.0

    @property
    def walking(self) -> bool:
        return self.belt_m_s() > 0.0

    def observe(self, latent: SubjectLatent) -> bool:
        """Take the walker's state (``sim/subject``) from the game's current time on; False,
        logged and counted, for one that cannot drive the path (its speed or state not
        finite)."""
        why = _usable(latent)
        if why:
            self.counts["latents_rejected"] += 1
            log.warning("sim/subject from %r refused: %s", latent.subject, why)
            return False
        if latent.model != "walker" and not self._warned_model:
            self._warned_model = True
            log.warning("sim/subject model %r is not the gait robot's walker: its difficulty "
                        "is read as the belt speed, km/h", latent.model)  # fmt: skip
        self.latent = latent
        self._latent_t = self.t
        self.counts["latents"] += 1
        return True

    def step(self, t_s: float) -> list[GameFrame]:
        """Walk the path to game time ``t_s``; the frames that happened since the last call."""
        out: list[GameFrame] = []
        if self.ended:
            return out
        while True:
            t_next, kind = self._next_event()
            if t_next > t_s:
                break
            self._advance_to(t_next)
            out.extend(self._fire(kind, t_next))
        self._advance_to(t_s)
        return out

    def answer_probabilities(self) -> tuple[dict[str, float], bool]:
        """The walker's answer probabilities now, and whether they come from its latent
        (False: no latent yet, or without ``recent_challenge``: challenge 0)."""
        lat = self.latent
        x = math.nan if lat is None else lat.recent_challenge
        noise = math.nan if lat is None else lat.answer_noise
        known = math.isfinite(x) and math.isfinite(noise) and 0.0 <= noise <= 1.0
        if not math.isfinite(x):
            x = 0.0
        if not (math.isfinite(noise) and 0.0 <= noise <= 1.0):
            noise = DEFAULT_ANSWER_NOISE
        return answer_distribution(x, 1.0, noise), known

    # -- internals --------------------------------------------------------------

    def _start_task(self, t: float) -> None:
        if self._phase is None:  # else the one in play sets where the next comes
            self._next_view_m = self.s + FIRST_SHARE * self.spec.spacing_m

    def _stop_task(self) -> None:
        super()._stop_task()
        self._next_view_m = math.inf

    def _queue_answer(self, t: float, data: dict[str, Any]) -> None:
        heapq.heappush(self._queue, (t, self._qseq, data))
        self._qseq += 1

    def _end(self) -> None:
        self._phase = None
        self._queue.clear()

    def _next_path_m(self) -> float:
        """Where on the path the next thing happens (inf: nothing to walk to)."""
        if self._phase is not None:
            return self._at_m
        return self._next_view_m if self.in_task else math.inf

    def _next_event(self) -> tuple[float, str]:
        """When the next thing happens and what: an answer due, the latent going stale,
        the task period's time up, or the next point of the path reached (in that order
        at the same instant: a stale walker walks no further)."""
        t_queue = self._queue[0][0] if self._queue else math.inf
        t_stale = self._latent_t + self.stale_s if self.walking else math.inf
        t_end = self.task_end_s if self.in_task else math.inf
        v = self.belt_m_s()
        ahead = self._next_path_m() - self.s
        t_path = self.t + max(0.0, ahead) / v if v > 0.0 and math.isfinite(ahead) else math.inf
        due = min((t_queue, 0, "answer"), (t_stale, 1, "stale"), (t_end, 2, "end"),
                  (t_path, 3, "path"))  # fmt: skip
        return due[0], due[2]

    def _advance_to(self, t_s: float) -> None:
        if t_s > self.t:
            # one speed over the whole interval: _next_event stops at staleness
            self.s += self.belt_m_s() * (t_s - self.t)
            self.t = t_s

    def _fire(self, kind: str, t: float) -> list[GameFrame]:
        if kind == "answer":
            _, _, data = heapq.heappop(self._queue)
            return [self._answer(data)]
        if kind == "path":
            self.s = max(self.s, self._next_path_m())  # not a rounding error short of it
            return self._on_path(t)
        if kind == "end":
            self._stop_task()  # the period's time is up (EndPeriod may follow)
        else:
            log.warning("no sim/subject for %.1f game s: the walker stands", self.stale_s)
        return []

    def _on_path(self, t: float) -> list[GameFrame]:
        lat = self.latent
        assert lat is not None  # the path moves only with a latent
        if self._phase is None:  # a target comes into view
            spec = self.spec
            ball = self.balls
            self.balls += 1
            self.counts["targets"] += 1
            jitter = float(self.rng.uniform(1.0 - LATERAL_JITTER, 1.0 + LATERAL_JITTER))
            x = self._side * spec.lateral_m * jitter
            self._side = -self._side
            self._phase, self._ball, self._t_view = "approach", ball, t
            start = self._next_view_m
            self._at_m = start + spec.view_m
            self._next_view_m = start + spec.spacing_m
            self._gap_m, self._height_m = spec.gap_m, spec.height_m
            return [BallSpawned(ball=ball, t=t, x=x, speed=self.belt_m_s(), level=spec.level)]
        ball = self._ball
        if self._phase == "approach":
            if self.rng.random() < p_reach(lat.challenge, lat.fatigue):
                self.counts["reached"] += 1
                self._phase = "obstacle"
                self._at_m += self._gap_m
                return [BallCaught(ball=ball, t=t, reaction_time_s=t - self._t_view)]
            self.counts["missed"] += 1
            self._phase = None
            return [BallMissed(ball=ball, t=t)]
        # the obstacle, stepped over or not
        ok = bool(self.rng.random() < p_clear(lat.challenge, lat.fatigue, lat.impairment,
                                               lat.effort))  # fmt: skip
        shortfall = 0.0 if ok else self._height_m * (1.0 - float(self.rng.random()))
        self.counts["obstacles"] += 1
        self.counts["cleared"] += ok
        self._phase = None
        return [BallPlaced(ball=ball, t=t, success=ok, error_m=shortfall)]

    def _answer(self, data: dict[str, Any]) -> Answer:
        probs, known = self.answer_probabilities()
        self.counts["answers"] += 1
        self.counts["answers_without_latent"] += not known
        options = data["options"]
        if options is None or "same" in options:
            u = float(self.rng.random())
            acc, answer = 0.0, ANSWERS[-1]
            for a in ANSWERS:
                acc += probs[a]
                if u < acc:
                    answer = a
                    break
        else:
            answer = binary_answer(probs, self.rng)
        return Answer(period=data["period"], answer=answer)
