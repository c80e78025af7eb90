"""The RL agent shell: ``state/compact`` in, a ``DifficultyCommand`` (``source = rl``) out;
with the gait station's ``task = "effort"``, a period's gait features in, a ``GaitCommand`` out.

It owns no algorithm. Each ``CompactState`` is one decision: the observation is built
with :func:`~services.rl_agent.env.observation_from_compact` (the same function the
training environment uses), the reward of the previous decision with
:func:`~services.rl_agent.env.reward_from`, the :class:`~services.rl_agent.agent.LambdaAgent`
learns from that transition and picks one level easier, the same, or one harder.

Only a few numbers go in and out, so it runs anywhere the router is reachable:
``mimics run rl_agent --connect tcp/HOST:7447``. Nothing arrives, nothing is sent:
when the state stream stops, the agent is silent and the bridge holds the difficulty.
A silence longer than ``max_gap_s`` ends the episode (no learning across it).
A state that cannot be observed (NaN, out of range, a missing name) is counted and
logged and gives neither learning nor a command. Only this station's
``state/compact`` is subscribed (the key carries the station), so another station's
states never reach it.

**The subject's answers.** With the default task, ``band``, the answer to the
preference question after each period (``PreferenceAnswer`` on ``game/events``, with
the ``options`` the question offered: without "same", the study's protocol, it is a
forced choice) updates the agent's own estimate of this person's band
(:class:`~services.rl_agent.env.BandFeedback`), which the agent observes and is
rewarded on (``2 P(in band) - 1`` at the level just played), so binary answers are
signal; the estimate also sizes the move (up to 2 levels). With ``preference`` the
answer is part of the observation and of the reward ("same" costs nothing, "harder"
or "easier" costs ``answer_weight``), and it calibrates the subject's own
performance target (:class:`~services.rl_agent.calibration.TargetCalibration`). A
period's state therefore waits for its answer, at most ``answer_wait_s`` (then it is
decided without one: counted as ``decided_without_answer``); an answer that comes
first waits for its state. A new session (the rest period 0's ``PeriodStart``, or a
``max_gap_s`` silence) or ``reset = weights`` forgets the subject: the band estimate,
the calibrated target. The bridge's deadline (20 s after the period's end) leaves
room for both.

**The effort task** (``task = "effort"``, the gait station: issue 16). The agent raises the
walker's effort in a safe heart-rate band by setting the Lokomat's belt speed and guidance
itself (``command/gait``, through the gait service's safety), not the game's difficulty: no
``command/difficulty`` is published and ``state/compact`` is not read. Each task period is one
decision (:class:`~services.rl_agent.effort_online.EffortDecider`): once the period's
``features/gait`` and ``features/physio`` are in (either order) and, when the estimator
publishes ``features/hr_model`` in this session, its heart-rate model's too, or
``inputs_wait_s`` after the period's end (or its first feature) with what is in (without
gait or physio: no command, counted as ``incomplete``). The rest period's
``features/physio`` gives the band's floor. A period that cannot be observed is counted as a
rejection on its features' key and logged. The rest period 0's ``PeriodStart`` (or a task
period starting again from the start) begins a new session: a new person.

``control/rl_agent`` (a zenoh query carrying a ``ControlRequest``) shows the statistics, a
policy snapshot and the calibrated ``target_subject`` (with ``effort``: the band, the reference
power, the setting, the shielded and incomplete counts), and takes ``learning = on|off``,
``reset = weights|traces``, ``save = PATH`` and ``load = PATH`` (an agent of the other kind,
difficulty or effort, is refused).
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from common import messages as m
from common.config import ConfigError
from common.service import Input, Output, Service
from services.rl_agent.agent import LambdaAgent
from services.rl_agent.decider import Decider
from services.rl_agent.effort_online import EffortDecider, Unobservable
from services.rl_agent.effort_task import EFFORT_MODEL, check_agent_task, make_effort_agent
from services.rl_agent.env import ALL_ANSWERS
from services.rl_agent.gait_env import ACTIONS as GAIT_ACTIONS
from services.rl_agent.policies import make_difficulty_agent
from services.rl_agent.settings import RlSettings

log = logging.getLogger("mimics.rl_agent")

ACTIONS = ("easier", "same", "harder")
_MAX_LOGS = 10


@dataclass
class _Pending:
    """A period's state waiting for its answer."""

    state: m.CompactState
    received: float  # monotonic


@dataclass
class _EffortPeriod:
    """A task period's features (effort task), gathered until they are in or its deadline."""

    since: float  # monotonic: its PeriodEnd or its first feature, whichever came first
    gait: m.FeatureVector | None = None
    physio: m.FeatureVector | None = None
    hr_model: m.FeatureVector | None = None


class RlAgent(Service):
    """Sarsa(λ) on the compact state → difficulty commands (see the module docstring)."""

    name = "rl_agent"
    Settings = RlSettings

    compact = Input("state/compact", m.CompactState, delivery="fifo")
    events = Input("game/events", m.GameEvent, delivery="fifo")
    # the effort task's (gait station): a task period's gait and physio features, the rest's
    # heart rate, and the load-predicted heart rate when the estimator publishes it
    gait = Input("features/gait", m.FeatureVector, delivery="fifo")
    physio = Input("features/physio", m.FeatureVector, delivery="fifo")
    hr_model = Input("features/hr_model", m.FeatureVector, delivery="fifo")
    command = Output("command/difficulty", m.DifficultyCommand)
    gait_command = Output("command/gait", m.GaitCommand)  # the effort task's

    async def start(self) -> None:
        s: RlSettings = self.settings
        self.effort: EffortDecider | None = None
        self.effort_pending: dict[int, _EffortPeriod] = {}  # the effort task's periods
        if s.task == "effort":
            self._start_effort()
        else:
            try:
                self.env_settings = s.env()
            except ValueError as exc:
                raise ConfigError(f"service.rl_agent: {exc}") from None
            self.decider = Decider(make_difficulty_agent(s.seed, task=s.task), self.env_settings)
        model = s.model_path or (str(EFFORT_MODEL) if self.effort is not None else "")
        if model:  # the effort task's default is the packaged agent: an untrained one wanders
            self._load(model, at_start=True)
        self.agent.learning = s.learns
        self.t0: float | None = None  # monotonic time of the session's first state
        self.last_at: float | None = None
        self.decisions = self.rejected = self.episodes = 0
        self.reward_sum = 0.0
        self.rewards = 0
        self.last_reward = math.nan
        self.waits_for_answer = (
            self.effort is None and self.env_settings.asks and s.answer_wait_s > 0
        )
        self.pending: dict[int, _Pending] = {}  # states waiting for their answer
        # answers that came before their state, with the options their question offered
        self.answers: dict[int, tuple[str, tuple[str, ...]]] = {}
        self.decided_without_answer = 0
        self.period = "none"  # the last period the bridge announced
        if self.effort is not None:
            log.info(
                "rl agent: Sarsa(λ) for effort (gait speed and guidance), HR band rest + "
                "%.2f (HR_max %.0f - rest), margin %g bpm, learning %s",
                s.hr_band_high, s.hr_max(), s.hr_margin_bpm, "on" if self.agent.learning else "off",
            )  # fmt: skip
            return
        log.info(
            "rl agent: Sarsa(λ) for %s, target %.2f ± %.2f%s, learning %s",
            s.task,
            s.target,
            s.band,
            f", SCL weight {s.scl_weight:g}" if s.scl_weight else "",
            "on" if self.agent.learning else "off",
        )

    async def on_compact(self, cs: m.CompactState) -> None:
        if self.effort is not None:  # the effort task reads the period's features instead
            return
        now = self.clock.monotonic()
        if self.t0 is None:
            self.t0 = now
        if self.last_at is not None and now - self.last_at > self.settings.max_gap_s:
            # a long silence: a new session and person, no learning across it; its clock
            # (time input, reference schedule) starts again
            self._new_session()
            self.t0 = now
        if not self.decider.observable(cs.names, cs.values):
            self.rejected += 1
            self.bus.count_rejected(self.keys.state_compact(), "not observable (NaN/range)")
            if self.rejected <= _MAX_LOGS:
                log.warning(
                    "rl agent: period %d not observable, no decision: %s",
                    cs.period,
                    dict(zip(cs.names, cs.values, strict=True)),
                )
            return
        self.last_at = now
        answered = self.answers.pop(cs.period, None)
        if answered is not None:
            self._decide(cs, *answered)
        elif not self.waits_for_answer:
            self._decide(cs, None)
        else:
            self.pending[cs.period] = _Pending(cs, now)

    async def on_events(self, event: m.GameEvent) -> None:
        if self.effort is not None:
            self._effort_event(event)
            return
        if isinstance(event, m.PeriodStart):
            self.period = f"{event.period} {event.kind}"
            if event.kind == "rest" and event.period == 0 and self.last_at is not None:
                # the bridge starts a session with its rest: a new person, a new clock
                self._new_session()
                self.t0 = self.last_at = None
                log.info("rl agent: a new session: the subject is forgotten")
            self._follow(event)
            return
        if not isinstance(event, m.PreferenceAnswer) or not self.env_settings.asks:
            return
        # no options: the question offered all three
        options = tuple(event.options) if event.options else ALL_ANSWERS
        if event.answer not in options:  # the bridge refuses these: a foreign publisher
            self.bus.count_rejected(self.keys.game_events(), "answer not among its options")
            log.warning("rl agent: period %d: answer %r not among %s: ignored",
                        event.period, event.answer, options)  # fmt: skip
            return
        p = self.pending.pop(event.period, None)
        if p is not None:
            self._decide(p.state, event.answer, options)
            return
        self.answers[event.period] = (event.answer, options)
        for old in [k for k in self.answers if k < event.period - 10]:
            del self.answers[old]  # answers whose state never came

    def _new_session(self) -> None:
        """A new person: the traces, the band estimate, the calibrated target and any
        state or answer of the last session are dropped."""
        self.decider.new_session(forget_subject=True)
        self.answers.clear()
        self.pending.clear()

    def _follow(self, start: m.PeriodStart) -> None:
        """The session the bridge announces sets the levels and the time input's scale
        (its task periods' length and number), not settings that must agree by hand."""
        if start.kind != "task":
            return
        s = self.env_settings
        levels = start.levels or s.levels
        n = start.n_periods or s.n_decisions
        try:
            follow = replace(s, levels=levels, interval_s=float(start.duration_s), n_decisions=n)
        except ValueError as exc:  # e.g. periods shorter than a ball: keep what works
            log.warning("rl agent: cannot follow the session (%s): keeping %s", exc, s.levels)
            return
        if follow == s:
            return
        log.info(
            "rl agent: following the session: levels %d..%d, %d periods of %g s "
            "(settings: %d..%d, %d of %g s)",
            *levels, n, start.duration_s, *self.settings.levels, self.settings.decisions,
            self.settings.decision_s,
        )  # fmt: skip
        self.env_settings = self.decider.settings = follow

    async def run(self) -> None:
        while True:  # states whose answer did not come in time
            now = self.clock.monotonic()
            for period, ep in list(self.effort_pending.items()):
                if now - ep.since >= self.settings.inputs_wait_s:
                    self._effort_try(period, expired=True)
            for period, p in list(self.pending.items()):
                if now - p.received >= self.settings.answer_wait_s:
                    del self.pending[period]
                    self.decided_without_answer += 1
                    log.info("rl agent: period %d: no answer in time, deciding without", period)
                    self._decide(p.state, None)
            await asyncio.sleep(self.clock.real_s(0.2))

    @property
    def agent(self) -> LambdaAgent:
        return self.effort.agent if self.effort is not None else self.decider.agent

    # -- the effort task (gait) ----------------------------------------------------------

    def _start_effort(self) -> None:
        s: RlSettings = self.settings
        try:
            self.gait_settings = s.gait_env()
            self.effort = EffortDecider(
                make_effort_agent(s.seed), self.gait_settings, hr_max_bpm=s.hr_max(),
                load_rise_bpm=s.load_rise_bpm, rest_hr_bpm=s.rest_hr_bpm,
            )  # fmt: skip
        except ValueError as exc:
            raise ConfigError(f"service.rl_agent: {exc}") from None
        self.effort_done: set[int] = set()  # this session's periods decided or given up
        self.n_periods = s.decisions  # until the session announces its own
        self.expect_hr_model = False  # features/hr_model seen this session: wait for it
        self.shielded = self.incomplete = self.without_hr_model = 0
        self.last_move = ""

    def _effort_event(self, event: m.GameEvent) -> None:
        """Periods: a new session (its rest, or a task period again from the start), the
        session's number of task periods, and a task period's end (its deadline starts)."""
        assert self.effort is not None
        if isinstance(event, m.PeriodStart):
            self.period = f"{event.period} {event.kind}"
            again = event.kind == "task" and any(k >= event.period for k in self.effort_done)
            if (event.kind == "rest" and event.period == 0) or again:
                self._effort_new_session()
            if event.kind == "task" and event.n_periods:
                self.n_periods = event.n_periods
        elif (
            isinstance(event, m.PeriodEnd)
            and event.kind == "task"
            and event.period not in self.effort_done
        ):
            self.effort_pending.setdefault(event.period, _EffortPeriod(self.clock.monotonic()))

    def _effort_new_session(self) -> None:
        assert self.effort is not None
        if self.effort_done or self.effort.rest_hr_ is not None:
            log.info("rl agent: a new session: the walker is forgotten")
        self.effort.new_session()
        self.effort_pending.clear()
        self.effort_done.clear()
        self.expect_hr_model = False
        self.n_periods = self.settings.decisions

    async def on_gait(self, fv: m.FeatureVector) -> None:
        if self.effort is not None and fv.window == "period":
            self._effort_arrived(fv.period, "gait", fv)

    async def on_physio(self, fv: m.FeatureVector) -> None:
        if self.effort is None:
            return
        if fv.window == "rest":
            try:
                self.effort.rest(fv.as_dict(valid_only=False).get("mean_hr_bpm", math.nan))
            except Unobservable as exc:
                self._effort_rejected(fv.period, exc)
            else:
                lo, hi = self.effort.band or (math.nan, math.nan)
                log.info("rl agent: resting heart rate %.1f bpm: band %.0f-%.0f bpm", lo, lo, hi)
        elif fv.window == "period":
            self._effort_arrived(fv.period, "physio", fv)

    async def on_hr_model(self, fv: m.FeatureVector) -> None:
        if self.effort is None:
            return
        self.expect_hr_model = True
        if fv.window == "rest":
            self.effort.predicted(fv.as_dict(valid_only=False).get("hr_predicted_bpm", math.nan))
        elif fv.window == "period":
            self._effort_arrived(fv.period, "hr_model", fv)

    def _effort_arrived(self, period: int, family: str, fv: m.FeatureVector) -> None:
        if period in self.effort_done:  # late: the period is decided (or given up)
            return
        p = self.effort_pending.setdefault(period, _EffortPeriod(self.clock.monotonic()))
        setattr(p, family, fv)
        while len(self.effort_pending) > 10:  # bounded: periods whose end never comes
            del self.effort_pending[min(self.effort_pending)]
        self._effort_try(period, expired=False)

    def _effort_try(self, period: int, *, expired: bool) -> None:
        """Decide ``period`` once its gait and physio features are in (and its heart-rate
        model's, when the estimator publishes them), or at its deadline with what is in."""
        p = self.effort_pending[period]
        ready = p.gait is not None and p.physio is not None
        if ready and (p.hr_model is not None or not self.expect_hr_model or expired):
            del self.effort_pending[period]
            self.effort_done.add(period)
            if p.hr_model is None and self.expect_hr_model:
                self.without_hr_model += 1
            self._effort_decide(period, p)
        elif expired:
            del self.effort_pending[period]
            self.effort_done.add(period)
            self.incomplete += 1
            missing = [f for f in ("gait", "physio") if getattr(p, f) is None]
            log.warning(
                "rl agent: period %d: no features/%s within %g s: no command",
                period, " nor features/".join(missing), self.settings.inputs_wait_s,
            )  # fmt: skip

    def _effort_decide(self, period: int, p: _EffortPeriod) -> None:
        assert self.effort is not None and p.gait is not None and p.physio is not None
        try:
            move = self.effort.decide(
                period,
                p.gait.as_dict(valid_only=False),
                p.physio.as_dict(valid_only=False),
                None if p.hr_model is None else p.hr_model.as_dict(valid_only=False),
                n_periods=self.n_periods,
            )
        except Unobservable as exc:
            self._effort_rejected(period, exc)
            return
        if move.new_episode:
            self.episodes += 1
        else:
            self.reward_sum += move.reward
            self.rewards += 1
            self.last_reward = move.reward
        self.shielded += move.shielded
        self.last_move = move.reason
        # only the setpoint the action changes: the other one stays as the robot has it (the
        # period's measured mean, which the step is taken from, lags a ramp: after a standing
        # rest the first period's mean speed is below the belt's)
        _, dg, dv = GAIT_ACTIONS[move.applied]
        self.gait_command.put(
            m.GaitCommand(
                source="rl", speed_kmh=move.speed_kmh if dv else math.nan,
                guidance=move.guidance if dg else math.nan, period=period, reason=move.reason,
            )
        )  # fmt: skip
        self.decisions += 1
        log.info("rl agent: period %d: %.2f km/h, guidance %.2f: %s",
                 period, move.speed_kmh, move.guidance, move.reason)  # fmt: skip

    def _effort_rejected(self, period: int, exc: Unobservable) -> None:
        self.rejected += 1
        self.bus.count_rejected(self.keys.features(exc.family), str(exc))
        if self.rejected <= _MAX_LOGS:
            log.warning("rl agent: period %d not observable, no command: %s", period, exc)

    def _decide(
        self, cs: m.CompactState, answer: str | None, options: Sequence[str] = ALL_ANSWERS
    ) -> None:
        """The decider's move for the period, as a command."""
        now = self.clock.monotonic()
        t_session = now - (self.t0 if self.t0 is not None else now)
        move = self.decider.decide(
            cs.names, cs.values, answer=answer, t_session_s=t_session, options=options
        )
        if move is None:  # checked on arrival (the state and the answer's options)
            return
        if answer is not None and self.decider.calibration is not None:
            log.info(
                "rl agent: period %d answered %s at %.0f %%: subject's target %.2f -> %.2f",
                cs.period,
                answer,
                100 * move.perf,
                move.target_before,
                move.target_after,
            )
        self.last_reward = move.reward
        if answer is not None and self.decider.feedback is not None:
            log.info(
                "rl agent: period %d answered %s: band %.2f ± %.2f",
                cs.period,
                answer,
                move.band_mean,
                move.band_sd,
            )
        if move.new_episode:
            self.episodes += 1
        else:
            self.reward_sum += move.reward
            self.rewards += 1
        self.command.put(
            m.DifficultyCommand(
                source="rl",
                level=move.level,
                period=cs.period,
                reason=f"rl: {ACTIONS[move.action]}"
                + ("" if math.isnan(move.reward) else f" (reward {move.reward:+.2f})"),
            )
        )
        self.decisions += 1

    # -- control --------------------------------------------------------------------

    def control_get(self) -> dict[str, str]:
        st = self.agent.stats()
        mean_r = self.reward_sum / self.rewards if self.rewards else math.nan
        common = {
            "task": self.settings.task,
            "learning": "on" if self.agent.learning else "off",
            "decisions": str(self.decisions),
            "rejected": str(self.rejected),
            "episodes": str(self.episodes),
            "updates": str(st.get("updates", 0)),
            "mean_reward": f"{mean_r:.3f}",
            "last_reward": f"{self.last_reward:.3f}",
            "period": self.period,
        }
        if self.effort is not None:
            return {**common, **self._effort_figures()}
        return {
            **common,
            "policy": self._policy_snapshot(),
            "target_subject": (
                "off" if self.decider.calibration is None else f"{self.decider.target_subject:.3f}"
            ),
            "band": self._band_summary(),
            "waiting": str(len(self.pending)),
            "decided_without_answer": str(self.decided_without_answer),
            # what it follows: the session's once the bridge announced it, else the settings
            "session": "levels {}..{}, {} periods of {:g} s".format(
                *self.env_settings.levels,
                self.env_settings.n_decisions,
                self.env_settings.interval_s,
            ),
        }

    def _effort_figures(self) -> dict[str, str]:
        e = self.effort
        assert e is not None
        band, sp = e.band, e.setpoint_
        shown = "none" if band is None else f"{band[0]:.1f}-{band[1]:.1f} bpm"
        return {
            "band": f"{shown} (HR_max {e.hr_max_bpm:.0f})",
            "reference_w": "none" if e.reference_w_ is None else f"{e.reference_w_:.2f}",
            "setpoint": "none" if sp is None else f"{sp[0]:.2f} km/h, guidance {sp[1]:.2f}",
            "shielded": str(self.shielded),
            "incomplete": str(self.incomplete),
            "decided_without_hr_model": str(self.without_hr_model),
            "waiting": str(len(self.effort_pending)),
            "session": f"{e.decisions_} of {self.n_periods} task periods",
            "last": self.last_move,
            "policy": self._effort_policy_snapshot(),
        }

    def _effort_policy_snapshot(self) -> str:
        """The greedy action at a few efforts: share 0.9, heart rate mid-band with as much
        headroom, 1.6 km/h, guidance 0.7, mid session."""
        out = []
        for x in (0.8, 1.0, 1.2, 1.5, 2.0):
            obs = np.array([x, 0.9, 0.5, 0.5, 0.5, 0.7, 0.5], dtype=np.float32)
            out.append(f"{x:.1f}:{GAIT_ACTIONS[int(self.agent.act(obs, greedy=True))][0]}")
        return " ".join(out)

    def _band_summary(self) -> str:
        fb = self.decider.feedback
        if fb is None:
            return "off"
        e = fb.estimate
        return f"mean {e.mean_:.2f} sd {e.sd_:.2f}, {fb.periods} periods"

    def _policy_snapshot(self) -> str:
        """The greedy choice at a few performances (SCL on reference, mid level, mid
        session), or with the band feedback at a few levels relative to the band."""
        if self.decider.feedback is not None:
            points = [(x, _band_obs(x)) for x in (0.2, 0.4, 0.5, 0.6, 0.8)]
        else:
            points = [(x, _obs(x)) for x in (0.2, 0.4, self.settings.target, 0.85, 1.0)]
        out = []
        for x, obs in points:
            action = self.agent.act(obs, greedy=True)
            out.append(f"{x:.2f}:{ACTIONS[int(action)]}")
        return " ".join(out)

    def control_set(self, name: str, value: str) -> None:
        if name == "learning":
            if value not in ("on", "off"):
                raise ValueError("learning must be on or off")
            self.agent.learning = value == "on"
        elif name == "reset":
            if value == "weights" and self.effort is not None:
                # the session's measurements (band, reference, setting) are the person's, kept
                learning = self.agent.learning
                self.effort.agent = make_effort_agent(self.settings.seed)
                self.agent.learning = learning
            elif value == "weights":
                learning = self.agent.learning
                self.decider.agent = make_difficulty_agent(
                    self.settings.seed, task=self.settings.task
                )
                self.agent.learning = learning
                self.decider.new_session(forget_subject=True)
                self.answers.clear()
            elif value == "traces":
                self.agent.reset_traces()
            else:
                raise ValueError("reset must be weights or traces")
        elif name == "save":
            self._save(value)
        elif name == "load":
            self._load(value, at_start=False)
        else:
            raise ValueError(f"rl_agent has no runtime setting {name!r}")

    def _save(self, path: str) -> None:
        try:
            self.agent.save(path)
        except OSError as exc:
            raise ValueError(f"cannot save to {path}: {exc}") from None
        log.info("rl agent: saved to %s", path)

    def _load(self, path: str, *, at_start: bool) -> None:
        learning = self.agent.learning
        try:
            agent = LambdaAgent.load(path)
        except (OSError, ValueError, KeyError) as exc:
            if at_start:
                raise ConfigError(f"service.rl_agent: model {path}: {exc}") from None
            raise ValueError(f"cannot load {path}: {exc}") from None
        try:  # a difficulty agent for the effort task, or the other way round
            check_agent_task(agent, self.settings.task, path)
            if agent.features.n_features != self.agent.features.n_features:
                raise ValueError(f"{path} is an agent of another shape")
        except ValueError as exc:
            if at_start:
                raise ConfigError(f"service.rl_agent: {exc}") from None
            raise
        agent.learning = bool(learning) if not at_start else self.settings.learns
        if self.effort is not None:
            self.effort.agent = agent  # the next period starts an episode
        else:
            self.decider.agent = agent  # the next state starts an episode
        log.info("rl agent: loaded %s", path)

    async def stop(self) -> None:
        if self.settings.save_path:
            try:
                self._save(self.settings.save_path)
            except ValueError as exc:
                log.error("rl agent: %s", exc)


def _obs(perf: float) -> np.ndarray:
    return np.array([perf, 0.0, 0.5, 0.5, 0.5], dtype=np.float32)


def _band_obs(band_level: float) -> np.ndarray:
    # half the SD of a new person's estimate, a middling P(in band), mid session, no answer
    return np.array([band_level, 0.5, 0.5, 0.5, 0.5], dtype=np.float32)
