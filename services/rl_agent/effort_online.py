"""The effort task online: one gait session's decisions from its period features (pure).

:class:`EffortDecider` is what the RL agent does at the gait station with one task period's
features (``features/gait``, ``features/physio`` and, when the estimator publishes it,
``features/hr_model``): observe the period as :class:`~.gait_env.GaitEffortEnv` observes a
window, reward the previous action, learn (or act greedily), keep the heart rate in its safe
band with the shield, and give the next setting of the belt speed and the guidance. The
observation, the action → setting map, the band, the shield's rule and the reward are the
environment's own functions (:mod:`services.rl_agent.gait_env`), so a policy trained there
reads the same numbers here. The shell (:mod:`services.rl_agent.service`) decides *when*
(the period's inputs in, or its deadline) and publishes the ``GaitCommand``.

What differs from the environment, and why
------------------------------------------
* **One decision per task period** (the bridge's, 2 min by default), not every 60 s: the
  observation is made of per-window normalised quantities (effort relative to a reference,
  share, heart rate in the band, setting, session progress), so its meaning does not depend
  on the window's length; ``services/rl_agent/README.md`` gives the policy's figures at both.
* **The reference power** (the effort's denominator) is the session's *first* task period's
  patient power (``power_pos_mean_w``): there is no warm-up block online. Start the session
  at the environment's reference setting (1.6 km/h, guidance 0.7: its warm-up's last block,
  where its decisions start) and the two references are the same setting.
* **The band**: ``lo`` is the session's measured resting heart rate (the rest period's
  ``mean_hr_bpm``; ``rest_hr_bpm`` when the session has no rest), ``hi = lo + band_high·
  (HR_max − lo)`` with ``HR_max`` given (a setting, or Tanaka's ``208 − 0.7·age``).
* **The forecast behind the shield and the headroom** is simpler than the environment's
  (which runs its identified heart-rate model 180 s ahead): holding keeps the period's heart
  rate plus half of its rise since the period before (the rest's, for the first task
  period), ``hr_hold = hr + ½·max(0, hr − hr_before, pred − pred_before)``, where the
  second rise is the load-predicted one (``hr_predicted_bpm``) when ``features/hr_model``
  is there for both periods: a heart rate still climbing after a step climbs on (a
  first-order response of ~1 min seen through 2-min means has about half of a step's rise
  to come), and whichever of the two says so counts. Each loading action (speed+,
  guidance−) adds ``load_rise_bpm`` to the forecast, each unloading one takes it off
  (:data:`~.gait_env.LOAD`). So a loading action is never applied once the period's heart
  rate is above the band's top less the margin less ``load_rise_bpm``, and above the limit
  the shield unloads (:func:`~.gait_env.shield_action`). ``load_rise_bpm`` is 3 bpm, not the
  ~1 bpm the environment's model forecasts for one step at steady state: the period means
  lag and the walker's heart rate drifts with fatigue. Chosen on training walkers (seeds
  1000-1011, 12 periods of 2 min, the policy of ``mimics rl-train --task effort``): 1, 2, 3,
  4 bpm with the rise carried gave 98.5, 99.2, 99.6, 99.8 % of the seconds in band and
  +54, +52, +52, +51 % of latent effort over fixed guidance; 3 bpm without carrying the
  rise 98.8 % (``services/rl_agent/README.md``).
* **Out of band** in the reward is the period's mean heart rate outside the band (1 or 0),
  the window's seconds not being available online.
* **The setting the action steps from** is the one this decider commanded last when the
  period's measured means agree with it (within 0.15 km/h and 0.06 of guidance); otherwise
  (the first period, another controller, an operator, a refusal) the period's measured means.

A period that cannot be observed (a name missing, a value not finite, the belt standing, no
resting heart rate yet) raises :class:`Unobservable` with the reason and changes nothing.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from services.rl_agent.agent import LambdaAgent
from services.rl_agent.decider import Episode
from services.rl_agent.gait_env import (
    ACTIONS,
    LOAD,
    GaitEnvSettings,
    action_setpoint,
    effort_observation,
    effort_reward,
    hr_band,
    shield_action,
)

__all__ = [
    "GAIT_INPUTS",
    "TREND_CARRY",
    "EffortDecider",
    "EffortMove",
    "Unobservable",
]

#: the ``features/gait`` variables the decider reads
GAIT_INPUTS: tuple[str, ...] = (
    "speed_mean_kmh", "guidance_mean", "power_pos_mean_w", "effort_share",
)  # fmt: skip
HR_NAME = "mean_hr_bpm"  # features/physio
PREDICTED_NAME = "hr_predicted_bpm"  # features/hr_model
#: the share of the last period's rise still to come (see the module docstring)
TREND_CARRY = 0.5
HR_RANGE = (30.0, 230.0)  # bpm: a plausible heart rate
SPEED_TOL_KMH = 0.15
GUIDANCE_TOL = 0.06


class Unobservable(ValueError):
    """A period the decider cannot observe; the message is the one-line reason, ``family``
    the features it is about (``gait``, ``physio``)."""

    def __init__(self, message: str, family: str = "gait") -> None:
        super().__init__(message)
        self.family = family


@dataclass(frozen=True, slots=True)
class EffortMove:
    """One task period's decision and what it was made from."""

    period: int
    action: int  # the agent's choice (index into ACTIONS)
    applied: int  # after the shield
    speed_kmh: float  # the setting to command
    guidance: float
    reward: float  # of the previous action; NaN on an episode's first decision
    new_episode: bool
    effort: float
    share: float
    hr_bpm: float
    hr_hold_bpm: float  # the heart rate forecast when holding
    band: tuple[float, float]
    reference_w: float
    obs: np.ndarray

    @property
    def shielded(self) -> bool:
        return self.applied != self.action

    @property
    def reason(self) -> str:
        """``rl: <action>`` with what it came from, e.g. ``rl: speed+ (effort 1.12, HR 95 in
        68-98 bpm; reward +1.08)``, or ``rl: hold (shielded speed+: …)``."""
        what = ACTIONS[self.applied][0]
        if self.shielded:
            what += f" (shielded {ACTIONS[self.action][0]})"
        lo, hi = self.band
        extra = "" if math.isnan(self.reward) else f"; reward {self.reward:+.2f}"
        return (
            f"rl: {what} (effort {self.effort:.2f}, HR {self.hr_bpm:.0f} in "
            f"{lo:.0f}-{hi:.0f} bpm{extra})"
        )


def _finite(row: Mapping[str, float], names: tuple[str, ...], family: str) -> dict[str, float]:
    out = {}
    for n in names:
        v = row.get(n)
        if v is None:
            raise Unobservable(f"features/{family} has no {n}", family)
        v = float(v)
        if not math.isfinite(v):
            raise Unobservable(f"features/{family} {n} is not finite ({v})", family)
        out[n] = v
    return out


class EffortDecider:
    """The effort task's decisions over sessions at the gait station (module docstring).

    Parameters
    ----------
    agent : LambdaAgent
        Five actions over the seven observations (``effort_task.make_effort_agent``); its
        ``learning`` flag says whether decisions learn or only act greedily.
    settings : GaitEnvSettings
        The environment's steps and ranges, band fraction, margin and reward weights.
    hr_max_bpm : float
        The person's maximal heart rate.
    load_rise_bpm : float
        The forecast rise of one loading step (and fall of one unloading step).
    rest_hr_bpm : float, optional
        The band's floor when a session has no rest period.
    """

    def __init__(
        self,
        agent: LambdaAgent,
        settings: GaitEnvSettings,
        *,
        hr_max_bpm: float,
        load_rise_bpm: float = 3.0,
        rest_hr_bpm: float | None = None,
    ) -> None:
        if not (math.isfinite(hr_max_bpm) and HR_RANGE[0] < hr_max_bpm <= HR_RANGE[1]):
            raise ValueError(f"hr_max_bpm must lie in {HR_RANGE} bpm, got {hr_max_bpm!r}")
        if not (math.isfinite(load_rise_bpm) and load_rise_bpm >= 0):
            raise ValueError(f"load_rise_bpm must be >= 0, got {load_rise_bpm!r}")
        self._agent = agent
        self.settings = settings
        self.hr_max_bpm = float(hr_max_bpm)
        self.load_rise_bpm = float(load_rise_bpm)
        self.rest_hr_bpm = rest_hr_bpm
        self.new_session()

    @property
    def agent(self) -> LambdaAgent:
        return self._agent

    @agent.setter
    def agent(self, agent: LambdaAgent) -> None:
        """Another agent: the next decision starts an episode."""
        self._agent = agent
        self.episode = Episode()

    def new_session(self) -> None:
        """A new person: the resting heart rate, the reference power, the setting, the last
        heart rates (measured, load-predicted) and the episode are forgotten (traces zeroed)."""
        self.episode = Episode()
        self._agent.reset_traces()
        self.rest_hr_: float | None = None
        self.reference_w_: float | None = None
        self.setpoint_: tuple[float, float] | None = None
        self.last_hr_: float | None = None  # the last period's heart rate (the rest's first)
        self.predicted_: float | None = None  # the last period's load-predicted heart rate
        self.decisions_ = 0  # in this session
        self._prev_shielded = self._prev_changed = False

    # -- inputs ------------------------------------------------------------------------

    def rest(self, hr_bpm: float) -> None:
        """The rest period's mean heart rate: the band's floor for this session."""
        hr = float(hr_bpm)
        if not (math.isfinite(hr) and HR_RANGE[0] <= hr <= HR_RANGE[1]):
            raise Unobservable(f"resting heart rate {hr} bpm is not a heart rate", "physio")
        if hr >= self.hr_max_bpm:
            raise Unobservable(
                f"resting heart rate {hr:.0f} bpm is not below HR_max {self.hr_max_bpm:.0f}",
                "physio",
            )
        self.rest_hr_ = self.last_hr_ = hr

    def predicted(self, hr_predicted_bpm: float) -> None:
        """A period's load-predicted heart rate (``features/hr_model``; NaN: none)."""
        v = float(hr_predicted_bpm)
        self.predicted_ = v if math.isfinite(v) else None

    @property
    def band(self) -> tuple[float, float] | None:
        """This session's band, or None before its resting heart rate."""
        rest = self.rest_hr_ if self.rest_hr_ is not None else self.rest_hr_bpm
        if rest is None:
            return None
        return hr_band(rest, self.hr_max_bpm, self.settings.band_high)

    # -- the decision --------------------------------------------------------------------

    def decide(
        self,
        period: int,
        gait: Mapping[str, float],
        physio: Mapping[str, float],
        hr_model: Mapping[str, float] | None = None,
        *,
        n_periods: int,
    ) -> EffortMove:
        """The next setting after task period ``period``, from its features (name → value).

        ``n_periods``: the session's task periods (the time input's scale). Raises
        :class:`Unobservable` (nothing changed) when the period cannot be observed.
        """
        s = self.settings
        g = _finite(gait, GAIT_INPUTS, "gait")
        hr = _finite(physio, (HR_NAME,), "physio")[HR_NAME]
        if not HR_RANGE[0] <= hr <= HR_RANGE[1]:
            raise Unobservable(f"features/physio {HR_NAME} {hr} bpm is not a heart rate", "physio")
        if g["speed_mean_kmh"] <= 0.0:
            raise Unobservable("the belt stood still (speed_mean_kmh 0)")
        power = g["power_pos_mean_w"]
        if power < 0.0 or (self.reference_w_ is None and power <= 0.0):
            raise Unobservable(f"power_pos_mean_w {power} W cannot be a reference")
        band = self.band
        if band is None:
            raise Unobservable(
                "no resting heart rate yet (the session's rest, or rest_hr_bpm)", "physio"
            )
        predicted = math.nan
        if hr_model is not None:
            predicted = float(hr_model.get(PREDICTED_NAME, math.nan))
        # checked: from here on the period is observed
        if self.reference_w_ is None:
            self.reference_w_ = power
        lo, hi = band
        effort = power / self.reference_w_
        base = self._base(g["speed_mean_kmh"], g["guidance_mean"])
        rises = [0.0]
        if self.last_hr_ is not None:
            rises.append(hr - self.last_hr_)
        if math.isfinite(predicted) and self.predicted_ is not None:
            rises.append(predicted - self.predicted_)
        hr_hold = hr + TREND_CARRY * max(rises)
        self.last_hr_ = hr
        self.predicted(predicted)
        obs = effort_observation(
            effort=effort, share=g["effort_share"], hr_bpm=hr, hr_hold_bpm=hr_hold, band=band,
            speed_kmh=base[0], guidance=base[1],
            progress=self.decisions_ / max(1, int(n_periods)), settings=s,
        )  # fmt: skip
        out = float(hr > hi or hr < lo - s.margin_bpm)
        shielded, changed = self._prev_shielded, self._prev_changed
        action, reward, new_episode = self.episode.advance(
            self._agent, obs, lambda: effort_reward(effort, out, shielded, changed, s)
        )
        applied = action
        if s.shield:
            forecast = [hr_hold + self.load_rise_bpm * LOAD[a] for a in range(len(ACTIONS))]
            applied = shield_action(action, forecast, hi - s.margin_bpm)
        speed, guidance = action_setpoint(applied, *base, s)
        self.setpoint_ = (speed, guidance)
        self.decisions_ += 1
        self._prev_shielded, self._prev_changed = applied != action, applied != 0
        return EffortMove(
            period=period, action=action, applied=applied, speed_kmh=speed, guidance=guidance,
            reward=reward, new_episode=new_episode, effort=effort, share=g["effort_share"],
            hr_bpm=hr, hr_hold_bpm=hr_hold, band=band, reference_w=self.reference_w_, obs=obs,
        )  # fmt: skip

    def _base(self, speed: float, guidance: float) -> tuple[float, float]:
        """The setting the action steps from: the last commanded one when the period's
        means show it applied, else the means (module docstring)."""
        sp = self.setpoint_
        applied = sp is not None and abs(sp[0] - speed) <= SPEED_TOL_KMH
        if sp is not None and applied and abs(sp[1] - guidance) <= GUIDANCE_TOL:
            return sp
        return round(speed, 2), round(guidance, 2)
