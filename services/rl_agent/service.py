"""The RL agent shell: ``state/compact`` in, a ``DifficultyCommand`` (``source = rl``) out.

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

``control/rl_agent`` (a zenoh query carrying a ``ControlRequest``) shows the statistics, a
policy snapshot and the calibrated ``target_subject``, and takes ``learning = on|off``,
``reset = weights|traces``, ``save = PATH`` and ``load = PATH``.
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
from services.rl_agent.env import ALL_ANSWERS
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


class RlAgent(Service):
    """Sarsa(λ) on the compact state → difficulty commands (see the module docstring)."""

    name = "rl_agent"
    Settings = RlSettings

    compact = Input("state/compact", m.CompactState, delivery="fifo")
    events = Input("game/events", m.GameEvent, delivery="fifo")
    command = Output("command/difficulty", m.DifficultyCommand)

    async def start(self) -> None:
        s: RlSettings = self.settings
        try:
            self.env_settings = s.env()
        except ValueError as exc:
            raise ConfigError(f"service.rl_agent: {exc}") from None
        self.decider = Decider(make_difficulty_agent(s.seed, task=s.task), self.env_settings)
        if s.model_path:
            self._load(s.model_path, at_start=True)
        self.agent.learning = s.learns
        self.t0: float | None = None  # monotonic time of the session's first state
        self.last_at: float | None = None
        self.decisions = self.rejected = self.episodes = 0
        self.reward_sum = 0.0
        self.rewards = 0
        self.last_reward = math.nan
        self.waits_for_answer = self.env_settings.asks and s.answer_wait_s > 0
        self.pending: dict[int, _Pending] = {}  # states waiting for their answer
        # answers that came before their state, with the options their question offered
        self.answers: dict[int, tuple[str, tuple[str, ...]]] = {}
        self.decided_without_answer = 0
        self.period = "none"  # the last period the bridge announced
        log.info(
            "rl agent: Sarsa(λ) for %s, target %.2f ± %.2f%s, learning %s",
            s.task,
            s.target,
            s.band,
            f", SCL weight {s.scl_weight:g}" if s.scl_weight else "",
            "on" if self.agent.learning else "off",
        )

    async def on_compact(self, cs: m.CompactState) -> None:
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
            for period, p in list(self.pending.items()):
                if now - p.received >= self.settings.answer_wait_s:
                    del self.pending[period]
                    self.decided_without_answer += 1
                    log.info("rl agent: period %d: no answer in time, deciding without", period)
                    self._decide(p.state, None)
            await asyncio.sleep(self.clock.real_s(0.2))

    @property
    def agent(self) -> LambdaAgent:
        return self.decider.agent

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
        return {
            "learning": "on" if self.agent.learning else "off",
            "decisions": str(self.decisions),
            "rejected": str(self.rejected),
            "episodes": str(self.episodes),
            "updates": str(st.get("updates", 0)),
            "mean_reward": f"{mean_r:.3f}",
            "last_reward": f"{self.last_reward:.3f}",
            "policy": self._policy_snapshot(),
            "target_subject": (
                "off"
                if self.decider.calibration is None
                else f"{self.decider.target_subject:.3f}"
            ),
            "band": self._band_summary(),
            "waiting": str(len(self.pending)),
            "period": self.period,
            "decided_without_answer": str(self.decided_without_answer),
            # what it follows: the session's once the bridge announced it, else the settings
            "session": "levels {}..{}, {} periods of {:g} s".format(
                *self.env_settings.levels,
                self.env_settings.n_decisions,
                self.env_settings.interval_s,
            ),
        }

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
            if value == "weights":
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
        if agent.features.n_features != self.agent.features.n_features:
            msg = f"{path} is an agent of another shape"
            if at_start:
                raise ConfigError(f"service.rl_agent: {msg}")
            raise ValueError(msg)
        agent.learning = bool(learning) if not at_start else self.settings.learns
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
