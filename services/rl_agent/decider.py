"""One session's difficulty decisions from compact states (pure; the service's core).

:class:`Decider` is what the RL agent does with one period's state and answer, in the
service (:class:`~services.rl_agent.service.RlAgent`) and in ``mimics evaluate-loop``
alike. With the compact feedback (tasks ``preference``, ``performance``, ``scl``):
calibrate the subject's own performance target with the answer, rescale the
performance, build the observation, reward the previous action, learn (or only act
when learning is off) and choose the next move, one level. With the band feedback
(task ``band``): blur the session's band estimate (:class:`~services.rl_agent.env.BandFeedback`)
by its drift and update it with the answer (given with the options the question
offered), observe it, reward the previous action with ``2 P(in band) - 1`` at the
level just played, learn or act, and size the move by the estimate. The environment
does the same, so what is learnt there transfers. The shell only moves data: it
decides *when* (state and answer in, or the wait over) and publishes the command.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from common.band import counts_of
from services.rl_agent.agent import LambdaAgent
from services.rl_agent.calibration import TargetCalibration
from services.rl_agent.env import (
    ALL_ANSWERS,
    BandFeedback,
    EnvSettings,
    observation_from_band,
    observation_from_compact,
    reference_at,
    reward_from,
)

__all__ = ["Decider", "Episode", "Move"]


@dataclass(frozen=True, slots=True)
class Move:
    """A decision: ``action`` (0 easier, 1 same, 2 harder) and what it was made from."""

    action: int
    reward: float  # of the previous action; NaN on an episode's first decision
    new_episode: bool
    perf: float  # the caught-and-placed fraction measured (before rescaling)
    target_before: float  # the subject's calibrated target before this answer (NaN: off)
    target_after: float
    level: int  # the next level: the move from the level played, within the levels
    band_mean: float = math.nan  # the band estimate after the answer (NaN: compact feedback)
    band_sd: float = math.nan


class Episode:
    """Where an agent is in its episode: start one, or reward the previous action and learn
    (or only act, greedy, when its learning is off). Shared by the difficulty and the effort
    deciders, so that both start, learn and switch learning the same way."""

    def __init__(self) -> None:
        self.in_episode = False
        self.learning_episode = False  # the episode was started by agent.start (it can learn)

    def advance(
        self, agent: LambdaAgent, obs: np.ndarray, reward_of: Callable[[], float]
    ) -> tuple[int, float, bool]:
        """Start an episode or reward the previous action, learn or only act: the action,
        the reward (NaN on an episode's first decision) and whether an episode started."""
        reward = math.nan
        new_episode = not self.in_episode or (agent.learning and not self.learning_episode)
        if new_episode:  # the first state, after a gap, or learning just switched on
            action = agent.start(obs) if agent.learning else agent.act(obs, greedy=True)
            self.in_episode, self.learning_episode = True, agent.learning
        else:
            reward = float(reward_of())
            if agent.learning:
                action = agent.step(reward, obs)
            else:
                action = agent.act(obs, greedy=True)
                self.learning_episode = False  # its trace history is stale now
        return int(action), reward, new_episode


class Decider:
    """Decisions of one agent over sessions of ``settings`` (see the module docstring).

    Parameters
    ----------
    agent : LambdaAgent
        Its ``learning`` flag says whether decisions learn (``start``/``step``) or only
        act greedily. Replace it with :attr:`agent`; the next decision starts an episode.
    settings : EnvSettings
        Reward, reference, levels and, with ``calibrate``, the subject's own target;
        ``feedback = "band"``: the band estimate instead.
    """

    def __init__(self, agent: LambdaAgent, settings: EnvSettings) -> None:
        self._settings = settings
        self.calibration = TargetCalibration(settings.target) if settings.calibrate else None
        self.feedback = BandFeedback(settings) if settings.feedback == "band" else None
        self._agent = agent
        self.episode = Episode()
        self.prev_ref = 0.0

    @property
    def settings(self) -> EnvSettings:
        return self._settings

    @settings.setter
    def settings(self, settings: EnvSettings) -> None:
        """The session's settings (the service follows what the bridge announces): other
        levels are another grid, so the band estimate starts again; another period
        length or count only rescales the time input."""
        old, self._settings = self._settings, settings
        if self.feedback is not None:
            if settings.levels != old.levels or settings.max_step != old.max_step:
                self.feedback = BandFeedback(settings)
            else:
                self.feedback.settings = settings

    @property
    def in_episode(self) -> bool:
        return self.episode.in_episode

    @in_episode.setter
    def in_episode(self, value: bool) -> None:
        self.episode.in_episode = value

    @property
    def agent(self) -> LambdaAgent:
        return self._agent

    @agent.setter
    def agent(self, agent: LambdaAgent) -> None:
        self._agent = agent
        self.in_episode = False

    @property
    def target_subject(self) -> float:
        """The calibrated target (NaN without calibration)."""
        return math.nan if self.calibration is None else self.calibration.target_

    def new_session(self, *, forget_subject: bool = False) -> None:
        """The next decision starts an episode (traces zeroed) and the band estimate
        starts again; optionally a new person (the calibrated target forgotten)."""
        self.in_episode = False
        self._agent.reset_traces()
        if self.feedback is not None:
            self.feedback.reset()
        if forget_subject and self.calibration is not None:
            self.calibration.reset()

    def observable(self, names: Sequence[str], values: Sequence[float]) -> bool:
        """Whether a state can be observed at all (what the service checks on arrival)."""
        if self.feedback is not None:
            probe = observation_from_band(names, values, feedback=self.feedback, t_session_s=0.0)
        else:
            probe = observation_from_compact(
                names, values, reference=0.0, t_session_s=0.0, settings=self.settings
            )
        return probe is not None

    def decide(
        self,
        names: Sequence[str],
        values: Sequence[float],
        *,
        answer: str | None,
        t_session_s: float,
        options: Sequence[str] = ALL_ANSWERS,
    ) -> Move | None:
        """The move after one period's state (``names``/``values``) and its ``answer``
        (one of ``options``, the answers the question offered).

        None when the state is not observable (nothing learnt, nothing changed).
        """
        if self.feedback is not None:
            return self._decide_band(names, values, answer, t_session_s, tuple(options))
        s = self.settings
        ref = reference_at(s.reference, t_session_s)
        names, values = list(names), [float(v) for v in values]
        perf = math.nan
        before = after = self.target_subject
        if "caught_placed_pct" in names:
            i = names.index("caught_placed_pct")
            perf = values[i] / 100.0
            if self.calibration is not None and math.isfinite(perf) and 0.0 <= perf <= 1.0:
                after = self.calibration.update(perf, answer)
                values[i] = 100.0 * self.calibration.normalise(perf)
        obs = observation_from_compact(
            names, values, reference=ref, t_session_s=t_session_s, settings=s, answer=answer
        )
        if obs is None:
            return None
        d_scl = values[names.index("d_scl_mean_us")]
        action, reward, new_episode = self._learn(
            obs, lambda: reward_from(float(obs[0]), d_scl, self.prev_ref, s, answer)
        )
        self.prev_ref = ref
        lo, hi = s.levels
        played = round(values[names.index("difficulty")])
        level = int(min(hi, max(lo, played + action - 1)))
        return Move(action, reward, new_episode, perf, before, after, level)

    def _decide_band(
        self,
        names: Sequence[str],
        values: Sequence[float],
        answer: str | None,
        t_session_s: float,
        options: tuple[str, ...],
    ) -> Move | None:
        fb = self.feedback
        assert fb is not None
        # checked before the estimate moves: a state that cannot be observed changes nothing
        probe = observation_from_band(
            names, values, feedback=fb, t_session_s=t_session_s, answer=answer, options=options
        )
        if probe is None:
            return None
        row = dict(zip(names, values, strict=True))
        played = float(row["difficulty"])
        perf = float(row.get("caught_placed_pct", math.nan)) / 100.0
        counts = counts_of(row)
        # the estimator's verdict (its soft vote per unit weight; absent or NaN: none)
        fb.observe(played, answer, options, counts, row.get("strength"))
        obs = fb.vector(played, float(t_session_s), answer)
        action, reward, new_episode = self._learn(obs, lambda: fb.reward(played))
        level = fb.next_level(round(played), action)
        e = fb.estimate
        nan = math.nan
        return Move(action, reward, new_episode, perf, nan, nan, level, e.mean_, e.sd_)

    def _learn(self, obs: np.ndarray, reward_of: Callable[[], float]) -> tuple[int, float, bool]:
        """Start an episode or reward the previous action, learn or only act: the action."""
        return self.episode.advance(self._agent, obs, reward_of)
