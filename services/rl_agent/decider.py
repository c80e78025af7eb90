"""One session's difficulty decisions from compact states (pure; the service's core).

:class:`Decider` is what the RL agent does with one period's state and answer, in the
service (:class:`~services.rl_agent.service.RlAgent`) and in ``mimics evaluate-loop``
alike: calibrate the subject's own performance target with the answer, rescale the
performance, build the observation, reward the previous action, learn (or only act
when learning is off) and choose the next move. The shell only moves data: it
decides *when* (state and answer in, or the wait over) and publishes the command.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from services.rl_agent.agent import LambdaAgent
from services.rl_agent.calibration import TargetCalibration
from services.rl_agent.env import EnvSettings, observation_from_compact, reference_at, reward_from

__all__ = ["Decider", "Move"]


@dataclass(frozen=True, slots=True)
class Move:
    """A decision: ``action`` (0 easier, 1 same, 2 harder) and what it was made from."""

    action: int
    reward: float  # of the previous action; NaN on an episode's first decision
    new_episode: bool
    perf: float  # the caught-and-placed fraction measured (before rescaling)
    target_before: float  # the subject's calibrated target before this answer (NaN: off)
    target_after: float


class Decider:
    """Decisions of one agent over sessions of ``settings`` (see the module docstring).

    Parameters
    ----------
    agent : LambdaAgent
        Its ``learning`` flag says whether decisions learn (``start``/``step``) or only
        act greedily. Replace it with :attr:`agent`; the next decision starts an episode.
    settings : EnvSettings
        Reward, reference, levels and, with ``calibrate``, the subject's own target.
    """

    def __init__(self, agent: LambdaAgent, settings: EnvSettings) -> None:
        self.settings = settings
        self.calibration = TargetCalibration(settings.target) if settings.calibrate else None
        self._agent = agent
        self.in_episode = False
        self.learning_episode = False  # the episode was started by agent.start (it can learn)
        self.prev_ref = 0.0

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
        """The next decision starts an episode (traces zeroed); optionally a new person."""
        self.in_episode = False
        self._agent.reset_traces()
        if forget_subject and self.calibration is not None:
            self.calibration.reset()

    def observable(self, names: Sequence[str], values: Sequence[float]) -> bool:
        """Whether a state can be observed at all (what the service checks on arrival)."""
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
    ) -> Move | None:
        """The move after one period's state (``names``/``values``) and its ``answer``.

        None when the state is not observable (nothing learnt, nothing changed).
        """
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
        agent = self._agent
        reward = math.nan
        new_episode = not self.in_episode or (agent.learning and not self.learning_episode)
        if new_episode:  # the first state, after a gap, or learning just switched on
            action = agent.start(obs) if agent.learning else agent.act(obs, greedy=True)
            self.in_episode, self.learning_episode = True, agent.learning
        else:
            d_scl = values[names.index("d_scl_mean_us")]
            reward = reward_from(float(obs[0]), d_scl, self.prev_ref, s, answer)
            if agent.learning:
                action = agent.step(reward, obs)
            else:
                action = agent.act(obs, greedy=True)
                self.learning_episode = False  # its trace history is stale now
        self.prev_ref = ref
        return Move(int(action), reward, new_episode, perf, before, after)
