"""The assistance controller: which modes are on, one force per control tick, safety last.

Pure (numpy only). The control loop calls :meth:`AssistanceController.step` once per
robot tick with the robot's state row (channels of :mod:`services.haptics.channels`)
and a :class:`TaskContext` (where the target is, where the ball is, the transport's
reference line); it returns the force to command, already through the
:class:`~services.haptics.safety.ForceLimiter`.

Modes (switched by ``command/assistance``; any combination may be on):

``adaptive``
    :class:`~services.haptics.assistance.AdaptiveAssistance` toward the current target.
    A new target (the catch point when a ball is thrown, the basket once it is
    grasped, home after a placement) arms a *movement*; it starts at the hand's
    movement onset (speed above ``onset_speed``) or ``onset_timeout_s`` after the
    target appeared, whichever comes first, and succeeds when the hand comes within
    ``reach_radius_m`` of the target; a target that changes or disappears first ends
    it as unsuccessful. Successful movement times set the completion time, as the
    duration of the minimum-jerk course that would have crossed ``reach_radius_m`` at
    the same moment (the hand is declared arrived 2 cm early; taking that time as
    the course's end would make the reference run ~20 % ahead of every subject, and
    the stiffness would grow for all of them). Starting
    the minimum-jerk reference at onset rather than when the target appears keeps the
    reaction time (~0.2 s) out of the lag, so a subject who moves well but reacts
    like anyone else gets no support; a subject who does not start at all still gets
    it after the timeout.
``catching``
    :class:`~services.haptics.modes.CatchingAssist` toward the catch point while the
    ball rolls, growing as it approaches.
``tunnel``
    :class:`~services.haptics.modes.Tunnel` around the transport's reference line
    while the ball is carried.
``grasping``
    not a force: it changes what counts as holding the ball (a grasp-force threshold,
    or the ball sticking to the gripper). The controller only records it; the shell
    applies it to the task (simulated) or tells the game.

Movement intention (:mod:`services.haptics.intention`): every new sample also goes
through an :class:`~services.haptics.intention.IntentionFilter` whose candidates are
the task's (``TaskContext.candidates``: the baskets while a ball is carried); its
known input is the force actually commanded over the tick before the sample
(:meth:`AssistanceController.commanded` when the shell sent another one). The filter
scores what the patient drives, without the assistance's own push, so an assistance
that turned to a candidate cannot confirm its own aim. With ``follow_intention`` (the
default), once the filter has decided on a candidate the adaptive assistance of the
movement aims at it instead of the scripted target: a movement that starts after the
decision starts toward it, and one under way turns to it. A decided candidate is
followed until its probability falls below ``intention_release`` (hysteresis against
the filter's threshold, 0.9); then, without a decision, the assistance aims at the
scripted target again, until the filter decides on another candidate. At every turn
the reference starts again from the hand, at its speed toward the new aim, over the
completion time (:meth:`AdaptiveAssistance.start_trial` with ``hand_vel``), and the
stiffness is capped at what it was when the movement started: what it grew while the
hand lagged behind the abandoned aim (the patient heading elsewhere, or pushing
against it) is dropped. A movement that turned gives no completion time (its time
since the turn starts at the filter's decision, not at the patient's). Reaching any
candidate (or the aim) is the movement's success. With ``follow_intention=False``
the assistance always aims at the scripted target, as it did before the filter. Each
movement with candidates logs which one the hand reached first, what the filter had
decided then, and how long before (``Movement.intent_*``); a target that changes while
the hand is within ``place_radius_m`` of a candidate (the ball let go in a basket, as
the task counts a place) counts as reaching that one, though the movement's success
stays the reach radius.

The forces of the active modes add up; the sum is clamped, rate limited and faded out
on a stale or invalid robot stream by the limiter. A *frozen* stream (a row exactly
equal to the previous one: real sensors always carry noise) does not count as a new
sample, so it goes stale after the limiter's ``stale_timeout``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from services.haptics.assistance import AdaptiveAssistance, AssistanceSettings
from services.haptics.channels import POS, VEL
from services.haptics.intention import (
    NO_INTENTION,
    Intention,
    IntentionFilter,
    IntentionSettings,
)
from services.haptics.modes import CatchingAssist, Tunnel
from services.haptics.safety import ForceLimiter, LimiterSettings

__all__ = [
    "MODES",
    "MOVEMENTS",
    "AssistanceController",
    "ControllerSettings",
    "ControllerState",
    "Movement",
    "TaskContext",
]

MODES: tuple[str, ...] = ("adaptive", "catching", "tunnel", "grasping")
#: kinds of movement, each with its own stiffness and completion time
MOVEMENTS: tuple[str, ...] = ("reach", "transport", "return")


@dataclass(frozen=True, slots=True)
class TaskContext:
    """What the task says now: the target, the ball, the phase, the transport line."""

    target: tuple[float, float, float] | None = None
    ball: tuple[float, float, float] | None = None
    phase: str = "wait"  # "wait" | "rolling" | "caught" | "carrying"
    line: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    #: the targets the patient may be heading for (the baskets while carrying), in the
    #: table's order; the intention filter chooses among them
    candidates: tuple[tuple[float, float, float], ...] = ()
    load_kg: float = 0.0  # the load the robot renders (the carried ball)


@dataclass(frozen=True, slots=True)
class ControllerSettings:
    """Parameters of the controller and of the pieces it drives."""

    modes: tuple[str, ...] = ("adaptive",)
    reach_radius_m: float = 0.02
    onset_speed: float = 0.03  # m/s
    onset_timeout_s: float = 0.4
    target_moved_m: float = 0.002  # a target displaced further than this is a new one
    # never braking: a patient who outruns the reference needs no help, and resisting
    # them would be a force against the very movement being trained
    adaptive: AssistanceSettings = field(
        default_factory=lambda: AssistanceSettings(allow_braking=False)
    )
    limiter: LimiterSettings = field(default_factory=LimiterSettings)
    catching_stiffness: float = 300.0
    catching_damping: float = 10.0
    tunnel_radius_m: float = 0.02
    tunnel_stiffness: float = 500.0
    tunnel_damping: float = 20.0
    #: aim the adaptive assistance at the candidate the intention filter decided on
    #: (False: always at the scripted target, the behaviour before the filter)
    follow_intention: bool = True
    #: a followed candidate is let go once its probability falls below this (and the
    #: aim goes back to the scripted target); below the filter's decision threshold
    intention_release: float = 0.5
    #: a target that changes with the hand this near a candidate counts as having
    #: reached it (the task's place radius: ``TaskGeometry.basket_radius``), m
    place_radius_m: float = 0.06
    #: the intention filter's settings; None runs no filter (no intention reported)
    intention: IntentionSettings | None = field(default_factory=IntentionSettings)

    def __post_init__(self) -> None:
        unknown = [m for m in self.modes if m not in MODES]
        if unknown:
            raise ValueError(f"unknown assistance modes {unknown}; expected some of {MODES}")
        for name in ("reach_radius_m", "target_moved_m", "tunnel_radius_m", "place_radius_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        threshold = self.intention.threshold if self.intention is not None else 1.0
        if not 0 <= self.intention_release < threshold:
            raise ValueError(
                f"intention_release must lie in [0, {threshold}) (the filter's threshold), "
                f"got {self.intention_release!r}"
            )


@dataclass(frozen=True, slots=True)
class Movement:
    """One movement toward a target: how long it took and whether it got there."""

    kind: str  # "reach" | "transport" | "return"
    t_start: float  # s, movement onset
    duration: float  # s, to arrival within the radius, or to the target's change
    success: bool
    completion_time: float  # s, the completion time it was given (its reference's)
    assisted: bool
    # the movement intention, for movements with candidates (else the defaults):
    scripted: int = -1  # the scripted target's index among the candidates (-1: not one)
    reached: int = -1  # the candidate the hand reached first (reach or place radius)
    intent_target: int = -1  # the candidate decided on when it did (-1: undecided)
    intent_probability: float = math.nan  # the filter's top probability then
    intent_lead_s: float = math.nan  # s before reaching since the decision was that one
    intent_correct: bool | None = None  # intent_target == reached; None: none reached
    followed: bool = False  # the assistance turned to an intended target
    turns: int = 0  # times the assistance's aim changed on the way


@dataclass(frozen=True, slots=True)
class ControllerState:
    """A snapshot for ``haptics/assistance`` and the logs."""

    stiffness: float
    completion_time: float
    force: float
    force_max: float
    modes: tuple[str, ...]
    stale: bool
    fault: str
    movements: int
    successes: int
    intent_target: int = -1  # the candidate the intention filter has decided on, or -1
    intent_probability: float = math.nan  # its top probability (NaN: no candidates)


class AssistanceController:
    """Modes + limiter, one :meth:`step` per robot tick (see the module docstring).

    Parameters
    ----------
    settings : ControllerSettings, optional

    Attributes
    ----------
    modes_ : set of str
        The modes on now.
    params_ : dict of str to dict
        The last parameters given to each mode by :meth:`set_mode`.
    movements_, successes_ : int
        Movements started, and reached within the radius.
    movement_log_ : deque of Movement
        The last 1000 movements, assisted or not.
    intention : IntentionFilter
    intent_ : Intention
        The filter's output at the last new sample.
    """

    def __init__(self, settings: ControllerSettings | None = None) -> None:
        self.settings = settings
        s = self._s = settings or ControllerSettings()
        # one adaptive controller per kind of movement: a reach to the catch point, the
        # transport to the basket and the return home differ in length and in how hard
        # they are, and one completion time averaged over all three would fit none
        self.adaptives_ = {kind: AdaptiveAssistance(s.adaptive) for kind in MOVEMENTS}
        self.adaptive = self.adaptives_["reach"]
        self.limiter = ForceLimiter(s.limiter)
        self.catching = CatchingAssist(s.catching_stiffness, s.catching_damping)
        self.modes_: set[str] = set(s.modes)
        self.params_: dict[str, dict[str, float]] = {}
        self.movements_ = 0
        self.successes_ = 0
        self._target: tuple[float, float, float] | None = None
        self._moving = False  # a movement is under way (assisted or not)
        self._assisting = False  # ... and the adaptive assistance follows it
        self._armed_at: float | None = None  # a target waiting for the movement onset
        self._t0 = math.inf  # when the current movement started, s
        self._x0 = math.inf  # its initial distance, m
        self._tf0 = math.nan  # the completion time it was given
        self._kind = "reach"
        self.movement_log_: deque[Movement] = deque(maxlen=1000)
        self._ended: deque[Movement] = deque(maxlen=256)  # for drain_movements
        self.intention = IntentionFilter(s.intention) if s.intention is not None else None
        self.intent_: Intention = NO_INTENTION
        self._cands: tuple[tuple[float, float, float], ...] = ()
        self._aim: tuple[float, float, float] | None = None  # what the assistance aims at
        self._start_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._scripted = -1
        self._reached = -1
        self._followed = False
        self._turns = 0
        self._k_start = 0.0  # the stiffness when the movement started
        self._intent_at = (-1, math.nan, math.nan, None)  # target, p, lead, correct
        self._run_target = -1  # the candidate decided on since _run_t0 (-1: undecided)
        self._run_t0 = math.nan
        self._with_cands = False  # the current movement has candidates
        self._move_cands: tuple[tuple[float, float, float], ...] = ()  # ... these
        self._last_p = math.nan  # the top probability at the last sample with candidates
        self._ball_phase = "wait"
        self._tunnel: Tunnel | None = None
        self._tunnel_line: object = None
        self._last_raw = b""
        self._sample_t = -math.inf
        self._want = np.zeros(3)
        self._part = np.zeros(3)
        self._out = np.zeros(3)
        self._applied = [0.0, 0.0, 0.0]  # the force commanded over the last tick

    # -- commands ---------------------------------------------------------------

    def set_mode(self, mode: str, enabled: bool, params: dict[str, float] | None = None) -> None:
        """Switch ``mode`` on or off; ``params`` adjust it (kept for the shell to read).

        Raises ValueError for an unknown mode or a non-finite parameter.
        """
        if mode not in MODES:
            raise ValueError(f"unknown assistance mode {mode!r}; expected one of {MODES}")
        p = dict(params or {})
        bad = {k: v for k, v in p.items() if not math.isfinite(float(v))}
        if bad:
            raise ValueError(f"assistance parameters must be finite, got {bad}")
        if enabled:
            self.modes_.add(mode)
        else:
            self.modes_.discard(mode)
        if p:
            self.params_[mode] = p
        if mode == "adaptive" and not enabled and self._assisting:
            self._assisting = False  # the movement goes on unassisted; it adapts nothing

    def commanded(self, force: np.ndarray) -> None:
        """The force actually sent after the last :meth:`step`, when it is not the one
        returned (the shell sent a zero force after a failed tick): the intention filter
        takes it as the assistance over the next sample, and the limiter ramps from it."""
        f = [float(v) for v in np.asarray(force, dtype=float).reshape(3)]
        self._applied = f
        self.limiter.set_output(f)

    # -- the tick ---------------------------------------------------------------

    def step(self, t: float, row: np.ndarray, ctx: TaskContext) -> np.ndarray:
        """The force (N, robot frame, ``(3,)``) to command after the state ``row`` at ``t``.

        The returned array is reused by the next call: copy it to keep it.
        """
        pos, vel = row[POS], row[VEL]
        # the raw bytes: a frozen stream repeats them exactly (NaN included), and comparing
        # 80 bytes costs a fraction of np.array_equal at 1 kHz
        raw = row.tobytes()
        cands = ctx.candidates
        intention = self.intention
        if intention is None:
            cands = ()
        elif cands is not self._cands and cands != self._cands:
            self._cands = cands
            intention.set_targets(cands)
        if raw != self._last_raw:
            self._sample_t = t
            self._last_raw = raw
            if intention is not None:
                # a new sample: the assistance is the force commanded over the tick that
                # led to it
                vals = row.tolist()
                self.intent_ = intention.update(
                    t, vals[0:3], vals[6:9], assist=self._applied, load_kg=ctx.load_kg
                )
                self._follow_decision(t, vals)
        want = self._want
        want[:] = 0.0
        # a NaN or inf anywhere makes the sum non-finite (a finite overflow only errs safe)
        finite = math.isfinite(math.fsum(row[0:6].tolist()))
        self._track_movement(t, pos, vel, ctx, finite)
        if finite:
            if self._assisting:
                want += self.adaptive.step(t, pos, vel, out=self._part)
            if "catching" in self.modes_:
                want += self._catching(pos, vel, ctx)
            if "tunnel" in self.modes_:
                want += self._tunnel_force(pos, vel, ctx)
        out = self.limiter.step(t, want, pos, vel, sample_time=self._sample_t, out=self._out)
        self._applied = out.tolist()
        return out

    def _track_movement(
        self, t: float, pos: np.ndarray, vel: np.ndarray, ctx: TaskContext, finite: bool
    ) -> None:
        s = self._s
        target = ctx.target
        if target != self._target and not _near(target, self._target, s.target_moved_m):
            if self._moving:
                if self._with_cands and self._reached < 0 and finite:
                    self._placed(t, pos.tolist())
                self._end_movement(t, success=False)
            self._target = target
            self._armed_at = t if target is not None else None
            if self.intention is not None:
                self.intention.reset_evidence()  # a new movement: no intention yet
            self._run_target, self._run_t0 = -1, math.nan
        elif target is not None and target != self._target:
            if self._assisting and self._aim == self._target:
                self.adaptive.update_target(np.asarray(target, dtype=float))  # drifted a little
            if self._aim == self._target:
                self._aim = target
            self._target = target
        if self._armed_at is not None and target is not None and finite:
            onset = math.hypot(*vel.tolist()) > s.onset_speed
            if math.dist(pos.tolist(), target) < s.reach_radius_m:
                self._armed_at = None  # already there: no movement to make
            elif onset or t - self._armed_at >= s.onset_timeout_s:
                self._armed_at = None
                self._start_movement(t, pos, target, _movement_kind(ctx.phase))
        if not (self._moving and target is not None and finite and t > self._t0):
            return
        p = pos.tolist()
        r = s.reach_radius_m
        if self._reached < 0:
            for i, c in enumerate(self._cands):
                if math.dist(p, c) < r:
                    self._reach_candidate(t, i)
                    break
        aim = self._aim if self._aim is not None else target
        arrived = math.dist(p, aim) < r or (
            s.follow_intention and self._cands and self._reached >= 0
        )
        if arrived:
            self._end_movement(t, success=True)

    def _follow_decision(self, t: float, vals: list[float]) -> None:
        """Keep the current run of one decided candidate, and turn the aim: to a decided
        candidate, or back to the scripted target once the followed one has lapsed."""
        it = self.intent_
        cands = self._cands
        if not cands:
            return
        self._last_p = it.probability
        k = it.target if it.decided else -1
        if k != self._run_target:
            self._run_target, self._run_t0 = k, t
        if not (self._s.follow_intention and self._moving):
            return
        aim, target = self._aim, self._target
        if k >= 0:
            goal = cands[k]
        elif aim is not None and aim != target and aim in cands:
            # following a candidate that is no longer decided: hold it until it lapses
            j = cands.index(aim)
            if it.probabilities[j] >= self._s.intention_release:
                return
            goal = target
        else:
            return
        if goal is not None and goal != aim:
            self._turn(t, goal, vals)

    def _turn(self, t: float, goal: tuple[float, float, float], vals: list[float]) -> None:
        """Aim the movement under way at ``goal``: the reference starts again from the
        hand, and the stiffness grown against the old aim is dropped."""
        self._aim = goal
        self._followed = self._followed or goal != self._target
        self._turns += 1
        if not self._assisting:
            return
        a = self.adaptive
        a.cap_stiffness(self._k_start)
        pos, vel = vals[0:3], vals[3:6]
        if math.isfinite(math.fsum(pos + vel)):
            a.start_trial(t, np.asarray(pos), np.asarray(goal, dtype=float), np.asarray(vel))
        else:  # no hand to start from: re-plan on the same clock
            a.update_target(np.asarray(goal, dtype=float))

    def _placed(self, t: float, p: list[float]) -> None:
        """The target changed under way: a hand within the place radius of a candidate
        has let the ball go in it (the task's place), so that one counts as reached."""
        # the movement's candidates: the task's are gone with the place
        d, i = min((math.dist(p, c), i) for i, c in enumerate(self._move_cands))
        if d < self._s.place_radius_m:
            self._reach_candidate(t, i)

    def _reach_candidate(self, t: float, i: int) -> None:
        self._reached = i
        it = self.intent_
        if self._run_target == i:
            self._intent_at = (i, it.probability, t - self._run_t0, True)
        else:
            self._intent_at = (self._run_target, it.probability, math.nan, False)

    def _start_movement(
        self, t: float, pos: np.ndarray, target: tuple[float, float, float], kind: str
    ) -> None:
        self.movements_ += 1
        self._moving, self._t0, self._kind = True, t, kind
        cands = self._cands
        self._with_cands = bool(cands)
        self._move_cands = cands
        self._scripted = cands.index(target) if target in cands else -1
        self._reached, self._followed, self._turns = -1, False, 0
        self._intent_at = (-1, math.nan, math.nan, None)
        aim = target
        k = self._run_target
        if self._s.follow_intention and cands and k >= 0:
            aim = cands[k]  # decided before the onset: start toward it
            self._followed = aim != target
        self._aim = aim
        self._start_pos = (float(pos[0]), float(pos[1]), float(pos[2]))
        self._x0 = math.dist(self._start_pos, aim)
        self.adaptive = self.adaptives_[kind]
        self._tf0 = float(self.adaptive.completion_time_)
        self._k_start = float(self.adaptive.stiffness_)
        self._assisting = "adaptive" in self.modes_
        if self._assisting:
            self.adaptive.start_trial(t, pos, np.asarray(aim, dtype=float))

    def _end_movement(self, t: float, *, success: bool) -> None:
        self._moving = False
        self.successes_ += success
        if self._with_cands and self._reached < 0:  # none reached: what it thought last
            self._intent_at = (self._run_target, self._last_p, math.nan, None)
        target, prob, lead, correct = self._intent_at
        mv = Movement(
            self._kind, self._t0, t - self._t0, success, self._tf0, self._assisting,
            scripted=self._scripted, reached=self._reached, intent_target=target,
            intent_probability=prob, intent_lead_s=lead, intent_correct=correct,
            followed=self._followed, turns=self._turns,
        )  # fmt: skip
        self.movement_log_.append(mv)
        self._ended.append(mv)
        self._aim = None
        if not self._assisting:
            return
        self._assisting = False
        if success and not self._turns:
            tau = _time_at_fraction(self._s.reach_radius_m / self._x0)
            self.adaptive.end_trial(True, self._t0 + (t - self._t0) / tau)
        else:
            self.adaptive.end_trial(False, t)

    def _catching(self, pos: np.ndarray, vel: np.ndarray, ctx: TaskContext) -> np.ndarray:
        self._part[:] = 0.0
        rolling = ctx.phase == "rolling" and ctx.ball is not None and ctx.target is not None
        if rolling and self._ball_phase != "rolling":
            try:
                self.catching.start(ctx.target, ctx.ball)  # type: ignore[arg-type]
            except ValueError:
                rolling = False  # a ball thrown from the catch point: nothing to pull toward
        self._ball_phase = ctx.phase if rolling or ctx.phase != "rolling" else "wait"
        if rolling:
            return self.catching.force(pos, vel, ctx.ball)  # type: ignore[arg-type]
        return self._part

    def _tunnel_force(self, pos: np.ndarray, vel: np.ndarray, ctx: TaskContext) -> np.ndarray:
        self._part[:] = 0.0
        if ctx.phase != "carrying" or ctx.line is None:
            self._tunnel, self._tunnel_line = None, None
            return self._part
        if ctx.line != self._tunnel_line:
            s = self._s
            radius = float(self.params_.get("tunnel", {}).get("radius_m", s.tunnel_radius_m))
            self._tunnel = Tunnel(
                np.asarray(ctx.line, dtype=float), radius, s.tunnel_stiffness, s.tunnel_damping
            )
            self._tunnel_line = ctx.line
        assert self._tunnel is not None
        return self._tunnel.force(pos, vel)

    # -- reporting --------------------------------------------------------------

    def drain_movements(self) -> list[Movement]:
        """The movements ended since the last call (at most the last 256), oldest first."""
        out = list(self._ended)
        self._ended.clear()
        return out

    def state(self) -> ControllerState:
        lim = self.limiter
        it = self.intent_
        return ControllerState(
            stiffness=float(self.adaptive.stiffness_),
            completion_time=float(self.adaptive.completion_time_),
            force=float(np.linalg.norm(lim.output_)),
            force_max=float(self._s.limiter.max_force),
            modes=tuple(m for m in MODES if m in self.modes_),
            stale=bool(lim.stale_),
            fault=str(lim.reason_),
            movements=self.movements_,
            successes=self.successes_,
            intent_target=it.target if it.decided else -1,
            intent_probability=float(it.probability),
        )


def _near(
    a: tuple[float, float, float] | None, b: tuple[float, float, float] | None, tol: float
) -> bool:
    if a is None or b is None:
        return False
    return math.dist(a, b) <= tol


def _movement_kind(phase: str) -> str:
    if phase == "carrying":
        return "transport"
    return "return" if phase == "wait" else "reach"


def _time_at_fraction(q: float) -> float:
    """τ in (0, 1] where the minimum-jerk course has ``q`` of its distance left:
    1 − 6τ⁵ + 15τ⁴ − 10τ³ = q (monotone, so bisection is exact to 2⁻⁴⁰)."""
    if not q > 0:
        return 1.0
    if q >= 1:
        return 1e-6
    lo, hi = 0.0, 1.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        left = 1.0 - mid**3 * (10.0 - 15.0 * mid + 6.0 * mid * mid)
        lo, hi = (mid, hi) if left > q else (lo, mid)
    return 0.5 * (lo + hi)
