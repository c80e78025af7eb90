"""GaitEffortEnv: the RL agent's gait task, raising the walker's effort in a safe heart-rate band.

The study's gait experiment sets the agent's goal as the patient's *effort*: the work the
patient contributes beyond the robot's guidance (issue 16). A gymnasium-style environment
(``reset(seed=)`` / ``step(action)`` → ``obs, reward, terminated, truncated, info``; the
spaces of :mod:`services.rl_agent.spaces`) over a gait robot with a virtual walker in it
(:class:`common.sim.walker.VirtualWalker`), faster than real time. Pure: numpy only.

Services never import each other (``tests/unit/test_layout.py``), so the robot and the
heart-rate model are given, not imported: ``make_robot(walker, seed)`` builds a robot with
the simulated Lokomat's interface (``command``, ``run``, ``setpoint``, ``info.channels``,
``walker``; ``services/gait/lokomat.py``) and ``fit_hr(t, hr, speed, power, seed)`` returns a
:class:`HrPredictor` (the study's model, ``services/state_estimator/hr_model.py``).
``services/offline/gait_effort.py`` composes the two (``make_gait_effort_env``).

A session
---------
1. **Warm-up** (the same for every policy, :data:`WARMUP`): 60 s standing, 120 s at
   1.0 km/h with full guidance, 120 s at 1.6 km/h full guidance, 120 s at 1.6 km/h with
   guidance 0.7; BWS 0.3 throughout. The heart-rate model is identified on it (speed and the
   patient's power, 1 Hz), and the band is set from the model's rest value.
2. **Decisions**: every ``decision_s`` (60 s) of walking the agent picks one of
   :data:`ACTIONS` (hold; guidance −/+ ``guidance_step``; speed −/+ ``speed_step``), sent
   through the robot's ``command()`` (its limits and step limits; its ramps then move the
   belt and the orthosis). ``n_decisions`` (25) decisions: a 32-minute session.

The robot runs at ``rate`` Hz (``LokomatSettings.rate``, 4 Hz by default in the composition:
its ramps are per tick, exact at any rate; the walker's fastest lag is 8 s); heart rate is read
once a second from the walker (the chest belt's reading, ``hr_noise_bpm`` of noise).

Measured effort (from the robot, never the walker's latent effort)
------------------------------------------------------------------
Over the decision's window the patient's mechanical power ``P_pat`` is the robot's
``power_w`` channel (cycle mean) and the robot's power ``P_rob`` is
``Σ_joints max(τ_int ω_ref, 0)``: the interaction torques times the reference joint
velocities, which the robot knows (its reference gait at the streamed phase and speed:
:data:`common.sim.walker.GAIT_TEMPLATE`). Two readings:

* ``share = P_pat / (P_pat + P_rob)``: the patient's share of the work;
* ``effort = P_pat / P_ref``: the patient's power relative to its power during the warm-up's
  last block (1.6 km/h, guidance 0.7: `REF_BLOCK`; a per-person scale: body mass and
  capability cancel).

The latent effort (``info["latent_effort"]``) is the ground truth for evaluation only.

Safe heart-rate band, from the heart-rate model
-----------------------------------------------
``lo = HR_rest``, ``hi = HR_rest + band_high·(HR_max − HR_rest)`` (Karvonen: a fraction of the
heart-rate reserve; ``band_high`` 0.3 by default, light-to-moderate intensity for the
virtual walkers, whose heart rate reaches 0.2–0.4 of the reserve on the Lokomat), ``HR_rest``
the identified model's rest value and ``HR_max = 208 − 0.7 age`` (Tanaka 2001; the age is
known). Before an action is applied the *shield* predicts where it takes the heart rate: the
model's steady state ``HR_rest + (K_v + K_fv) v′ + (K_p + K_fp) P′`` plus the current
residual (the measured heart rate over the window minus the model's, run online on the
measured inputs), with ``P′`` the patient's power the new setting would bring, from a
linear fit ``P ≈ β0 + β1 v + β2 g`` on this session's windows. An action whose predicted
steady state lies above ``hi − margin_bpm`` is not applied: the least-loading action
predicted safe is (hold first), or when none is, the one predicted lowest
(``info["shielded"]``).

Reward
------
``r = effort_weight·min(effort, 3) − out_penalty·(share of the window's seconds outside the
band) − shield_cost·shielded − change_cost·(an action other than hold)``.

Shared with the online task
---------------------------
The observation (:func:`effort_observation`), the action → setting map
(:func:`action_setpoint`), the band (:func:`hr_band`, :func:`tanaka_hr_max`), the shield's rule
(:func:`shield_action`, on whatever forecast it is given) and the reward (:func:`effort_reward`)
are pure functions that this environment and the service's online decider
(:mod:`services.rl_agent.effort_online`) both call, so a policy trained here reads the same
numbers at the station.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from common.sim.walker import GAIT_TEMPLATE, VirtualWalker, WalkerParams, stride_frequency_hz
from services.rl_agent.spaces import Box, Discrete

__all__ = [
    "ACTIONS",
    "GAIT_OBSERVATION_NAMES",
    "LOAD",
    "WARMUP",
    "GaitEffortEnv",
    "GaitEnvSettings",
    "HrPredictor",
    "action_setpoint",
    "effort_observation",
    "effort_reward",
    "hr_band",
    "measure_window",
    "shield_action",
    "tanaka_hr_max",
]

#: action index → (guidance steps, speed steps)
ACTIONS: tuple[tuple[str, int, int], ...] = (
    ("hold", 0, 0),
    ("guidance-", -1, 0),
    ("guidance+", 1, 0),
    ("speed-", 0, -1),
    ("speed+", 0, 1),
)
#: action index → +1 loading (less guidance, faster), -1 unloading, 0 hold
LOAD: tuple[int, ...] = (0, 1, -1, -1, 1)
#: the shield's replacements for an action forecast above the band, least loading first
SAFER: tuple[int, ...] = (0, 2, 3)  # hold, more guidance, slower
#: the warm-up blocks: (seconds, speed km/h, guidance)
WARMUP: tuple[tuple[float, float, float], ...] = (
    (60.0, 0.0, 1.0),
    (120.0, 1.0, 1.0),
    (120.0, 1.6, 1.0),
    (120.0, 1.6, 0.7),
)
REF_BLOCK = 3  # the warm-up block whose patient power is the effort's reference (1.6, 0.7)
GAIT_OBSERVATION_NAMES: tuple[str, ...] = (
    "effort", "share", "hr_in_band", "headroom", "speed", "guidance", "time",
)  # fmt: skip
_OBS_LOW = np.array([0.0, 0.0, -0.5, -0.5, 0.0, 0.0, 0.0])
_OBS_HIGH = np.array([3.0, 1.0, 1.5, 1.5, 1.0, 1.0, 1.0])


class HrPredictor(Protocol):
    """A heart-rate model identified on the warm-up (``fit_hr``'s result)."""

    hr_rest: float

    def step(self, dt: float, speed: float, power: float) -> float: ...

    def forecast(self, seconds: float, speed: float, power: float) -> float: ...


class Robot(Protocol):
    """The simulated Lokomat's interface, as far as the environment uses it."""

    walker: VirtualWalker

    def command(
        self, *, speed_kmh: float | None = None, guidance: float | None = None,
        bws: float | None = None,
    ) -> Any: ...  # fmt: skip

    def run(self, seconds: float) -> np.ndarray: ...

    @property
    def setpoint(self) -> Any: ...

    @property
    def info(self) -> Any: ...


@dataclass(frozen=True, slots=True)
class GaitEnvSettings:
    """The task's settings (see the module docstring)."""

    decision_s: float = 60.0
    n_decisions: int = 25
    guidance_step: float = 0.1
    speed_step: float = 0.2
    speed_min: float = 0.6  # the agent's own floor (the robot refuses above 3.2 km/h)
    speed_max: float = 3.2
    guidance_min: float = 0.0
    guidance_max: float = 1.0
    bws: float = 0.3
    band_high: float = 0.3
    margin_bpm: float = 2.0
    horizon_s: float = 180.0
    shield: bool = True
    hr_noise_bpm: float = 1.0
    effort_weight: float = 1.0
    out_penalty: float = 3.0
    shield_cost: float = 0.05
    change_cost: float = 0.02
    walker_noise: float = 1.0
    warmup: tuple[tuple[float, float, float], ...] = field(default=WARMUP)

    def __post_init__(self) -> None:
        if not (self.decision_s >= 5.0 and math.isfinite(self.decision_s)):
            raise ValueError(f"decision_s must be >= 5 s, got {self.decision_s!r}")
        if not (isinstance(self.n_decisions, int) and self.n_decisions >= 1):
            raise ValueError(f"n_decisions must be an int >= 1, got {self.n_decisions!r}")
        if not 0.0 < self.band_high <= 1.0:
            raise ValueError(f"band_high must lie in (0, 1], got {self.band_high!r}")
        if not 0.0 <= self.speed_min < self.speed_max:
            raise ValueError("speed_min must be >= 0 and below speed_max")
        if not 0.0 <= self.guidance_min < self.guidance_max <= 1.0:
            raise ValueError("guidance bounds must satisfy 0 <= min < max <= 1")
        if len(self.warmup) <= REF_BLOCK:
            raise ValueError(f"the warm-up needs at least {REF_BLOCK + 1} blocks")


def measure_window(rows: np.ndarray, channels: Sequence[str], walk_ratio: float
                   ) -> tuple[float, float]:  # fmt: skip
    """``(P_pat, P_rob)``, W: the patient's and the robot's mean positive power over ``rows``.

    ``P_pat`` is the ``power_w`` channel; ``P_rob`` the interaction torques times the reference
    joint velocities at the streamed phase (right leg; the left half a cycle on) and speed.
    """
    idx = {c: i for i, c in enumerate(channels)}
    if len(rows) == 0:
        return 0.0, 0.0
    p_pat = float(np.mean(rows[:, idx["power_w"]]))
    n = len(GAIT_TEMPLATE.dhip)
    f = np.array([stride_frequency_hz(v, walk_ratio) for v in rows[:, idx["speed_kmh"]]])
    p_rob = np.zeros(len(rows))
    for side, shift in (("r", 0.0), ("l", 0.5)):
        k = (((rows[:, idx["phase"]] + shift) % 1.0) * n).astype(int) % n
        for joint, der in (("hip", GAIT_TEMPLATE.dhip), ("knee", GAIT_TEMPLATE.dknee)):
            omega = np.deg2rad(der[k]) * f
            p_rob += np.maximum(rows[:, idx[f"torque_{joint}_{side}_nm"]] * omega, 0.0)
    return p_pat, float(np.mean(p_rob))


def tanaka_hr_max(age_years: float) -> float:
    """The age-predicted maximal heart rate, bpm: ``208 − 0.7·age`` (Tanaka et al. 2001)."""
    return 208.0 - 0.7 * float(age_years)


def hr_band(hr_rest: float, hr_max: float, band_high: float) -> tuple[float, float]:
    """The safe band ``(lo, hi)``, bpm: ``lo = HR_rest``, ``hi = lo + band_high·(HR_max − lo)``
    (Karvonen: a fraction of the heart-rate reserve)."""
    return float(hr_rest), float(hr_rest + band_high * (hr_max - hr_rest))


def action_setpoint(
    action: int, speed_kmh: float, guidance: float, settings: GaitEnvSettings
) -> tuple[float, float]:
    """``(speed_kmh, guidance)`` that ``action`` asks for from the setting ``(speed_kmh,
    guidance)``: one step of :data:`ACTIONS`, within the agent's own range."""
    s = settings
    _, dg, dv = ACTIONS[action]
    g = min(s.guidance_max, max(s.guidance_min, guidance + dg * s.guidance_step))
    v = min(s.speed_max, max(s.speed_min, speed_kmh + dv * s.speed_step))
    return round(v, 6), round(g, 6)


def shield_action(action: int, predicted_hr: Sequence[float], limit_bpm: float) -> int:
    """The action applied in place of ``action`` given each action's forecast heart rate.

    ``action`` itself when its forecast is at most ``limit_bpm`` (the band's top less the
    margin); else the least loading action forecast safe (:data:`SAFER`: hold, more guidance,
    slower), or, when none is, the one forecast lowest.
    """
    if predicted_hr[action] <= limit_bpm:
        return action
    for i in SAFER:
        if predicted_hr[i] <= limit_bpm:
            return i
    return min(range(len(predicted_hr)), key=predicted_hr.__getitem__)


def effort_observation(
    *,
    effort: float,
    share: float,
    hr_bpm: float,
    hr_hold_bpm: float,
    band: tuple[float, float],
    speed_kmh: float,
    guidance: float,
    progress: float,
    settings: GaitEnvSettings,
) -> np.ndarray:
    """The observation (:data:`GAIT_OBSERVATION_NAMES`, float32, clipped to its box).

    ``effort`` (patient power over the reference power), ``share`` (the patient's share of the
    work), the window's heart rate ``hr_bpm`` placed in the ``band`` (0 at its floor, 1 at its
    ceiling), the headroom left above the heart rate forecast when holding (``hr_hold_bpm``),
    the setting, and ``progress`` (decisions made / decisions in the session).
    """
    lo, hi = band
    span = max(hi - lo, 1.0)
    obs = np.array([
        effort, share, (hr_bpm - lo) / span, (hi - hr_hold_bpm) / span,
        speed_kmh / settings.speed_max, guidance, progress,
    ])  # fmt: skip
    return np.clip(obs, _OBS_LOW, _OBS_HIGH).astype(np.float32)


def effort_reward(
    effort: float, out_share: float, shielded: bool, changed: bool, settings: GaitEnvSettings
) -> float:
    """``effort_weight·min(effort, 3) − out_penalty·out_share − shield_cost·shielded −
    change_cost·changed`` (``out_share``: the share of the window outside the band)."""
    s = settings
    return float(
        s.effort_weight * min(effort, 3.0)
        - s.out_penalty * out_share
        - s.shield_cost * shielded
        - s.change_cost * changed
    )


class GaitEffortEnv:
    """The effort task on a population of virtual walkers (see the module docstring).

    Parameters
    ----------
    walkers : sequence of WalkerParams
        The population; each ``reset`` draws one from the environment's generator (or
        ``options={"walker": i}`` picks one).
    make_robot : callable
        ``make_robot(walker, seed)`` → a robot with the simulated Lokomat's interface.
    fit_hr : callable
        ``fit_hr(t, hr, speed, power, seed)`` → an :class:`HrPredictor`.
    settings : GaitEnvSettings, optional
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - gymnasium's convention

    def __init__(
        self,
        walkers: Sequence[WalkerParams],
        make_robot: Callable[[VirtualWalker, int], Robot],
        fit_hr: Callable[..., HrPredictor],
        settings: GaitEnvSettings | None = None,
    ) -> None:
        if not walkers:
            raise ValueError("walkers: give at least one WalkerParams")
        self.walkers = tuple(walkers)
        self.make_robot = make_robot
        self.fit_hr = fit_hr
        self.settings = settings if settings is not None else GaitEnvSettings()
        self.observation_space = Box(_OBS_LOW, _OBS_HIGH)
        self.action_space = Discrete(len(ACTIONS))
        self.reward_range = (
            -self.settings.out_penalty - self.settings.shield_cost - self.settings.change_cost,
            3.0 * self.settings.effort_weight,
        )
        self.np_random = np.random.default_rng()
        self._robot: Robot | None = None
        self._k = 0
        self._done = True

    # --- gymnasium API -----------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """A new session: a walker, the warm-up, the heart-rate model and its band.

        ``options``: ``walker`` (index into ``walkers``), ``guidance`` and ``speed_kmh`` (the
        setting after the warm-up; default the warm-up's last).
        """
        options = dict(options or {})
        unknown = sorted(set(options) - {"walker", "guidance", "speed_kmh"})
        if unknown:
            raise ValueError(f"reset: unknown option {unknown[0]!r}")
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        rng = self.np_random
        s = self.settings
        i = options.get("walker")
        if i is None:
            i = int(rng.integers(len(self.walkers)))
        if (
            isinstance(i, bool)
            or not isinstance(i, int | np.integer)
            or not (0 <= i < len(self.walkers))
        ):
            raise ValueError(f"reset: walker must be an index below {len(self.walkers)}, got {i!r}")
        params = self.walkers[int(i)]
        sub_seed = int(rng.integers(2**31))
        walker = VirtualWalker(params, noise=s.walker_noise)
        walker.reset(seed=sub_seed)
        robot = self.make_robot(walker, sub_seed)
        self._robot, self._params = robot, params
        self._channels = tuple(robot.info.channels)
        self._t = 0.0
        self._hist: list[tuple[float, float, float]] = []  # (speed, guidance, P_pat) windows
        # warm-up: the same for every policy
        t, hr, sp, pw = [], [], [], []
        p_blocks = []
        for secs, v, g in s.warmup:
            self._command_to(v, g)
            rows = []
            for _ in range(round(secs)):
                r = robot.run(1.0)
                rows.append(r)
                self._t += 1.0
                t.append(self._t)
                hr.append(self._read_hr())
                sp.append(float(np.mean(r[:, self._channels.index("speed_kmh")])))
                pw.append(float(np.mean(r[:, self._channels.index("power_w")])))
            allrows = np.concatenate(rows)
            # the block's last half: past the ramps
            p_pat, _ = measure_window(allrows[len(allrows) // 2 :], self._channels,
                                          params.walk_ratio)  # fmt: skip
            p_blocks.append(p_pat)
            if v > 0:
                self._hist.append((v, g, p_pat))
        self._p_ref = max(p_blocks[REF_BLOCK], 1e-6)
        self._hr_model = self.fit_hr(np.array(t), np.array(hr), np.array(sp), np.array(pw),
                                     sub_seed)  # fmt: skip
        # run the model over the warm-up so that its states are the session's
        self._hr_model_hr = math.nan
        for v, p in zip(sp, pw, strict=True):
            self._hr_model_hr = self._hr_model.step(1.0, v, p)
        self.band = hr_band(self._hr_model.hr_rest, tanaka_hr_max(params.age_years), s.band_high)
        self._resid = float(np.mean(hr[-30:])) - self._hr_model_hr
        v0 = float(options.get("speed_kmh", s.warmup[-1][1]))
        g0 = float(options.get("guidance", s.warmup[-1][2]))
        self._command_to(v0, g0)
        self._last = self._window(last_hr=hr[-60:], rows=np.concatenate(rows[-60:]))
        self._latent_mean = float(robot.walker.output.effort)
        self._k = 0
        self._done = False
        return self._obs(), self._info(action=0, applied=0, shielded=False)

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action`` (through the shield), walk ``decision_s``, observe, reward."""
        if self._robot is None:
            raise RuntimeError("step before reset")
        if self._done:
            raise RuntimeError("the session is over: reset first")
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an integer in 0..{len(ACTIONS) - 1}, got {action!r}")
        a = int(np.asarray(action).item())
        s, robot = self.settings, self._robot
        applied, shielded = a, False
        if s.shield:
            applied = self._shield(a)
            shielded = applied != a
        v, g = self._target(applied)
        robot.command(speed_kmh=v, guidance=g)
        rows, hrs, lat = [], [], []
        for _ in range(round(s.decision_s)):
            r = robot.run(1.0)
            rows.append(r)
            self._t += 1.0
            hrs.append(self._read_hr())
            lat.append(robot.walker.output.effort)
            self._hr_model_hr = self._hr_model.step(
                1.0,
                float(np.mean(r[:, self._channels.index("speed_kmh")])),
                float(np.mean(r[:, self._channels.index("power_w")])),
            )
        self._last = self._window(last_hr=hrs, rows=np.concatenate(rows))
        self._resid = float(np.mean(hrs[-15:])) - self._hr_model_hr
        self._latent_mean = float(np.mean(lat))
        w = self._last
        self._hist.append((robot.setpoint.speed_kmh, robot.setpoint.guidance, w["p_pat"]))
        reward = effort_reward(w["effort"], w["out_share"], shielded, applied != 0, s)
        self._k += 1
        truncated = self._k >= s.n_decisions
        self._done = truncated
        return self._obs(), float(reward), False, truncated, self._info(a, applied, shielded)

    # --- internals ---------------------------------------------------------------

    def _command_to(self, v: float, g: float) -> None:
        """Command ``(v, g)`` and the BWS, as several commands when the robot's step limit
        clips one (the operator's setting; the robot refuses values beyond its limits)."""
        robot = self._robot
        for _ in range(50):
            sp = robot.command(speed_kmh=v, guidance=g, bws=self.settings.bws)  # type: ignore[union-attr]
            if not sp.limited:
                return

    def _read_hr(self) -> float:
        hr = self._robot.walker.output.heart_rate_bpm  # type: ignore[union-attr]
        return float(hr + self.settings.hr_noise_bpm * self.np_random.standard_normal())

    def _window(self, last_hr: Sequence[float], rows: np.ndarray) -> dict[str, float]:
        p_pat, p_rob = measure_window(rows, self._channels, self._params.walk_ratio)
        lo, hi = getattr(self, "band", (-math.inf, math.inf))
        h = np.asarray(last_hr)
        return {
            "p_pat": p_pat,
            "p_rob": p_rob,
            "effort": p_pat / self._p_ref,
            "share": p_pat / (p_pat + p_rob) if p_pat + p_rob > 0 else 0.0,
            "hr": float(np.mean(h[-15:])),
            "out_share": float(np.mean((h < lo - self.settings.margin_bpm) | (h > hi))),
        }

    def _target(self, a: int) -> tuple[float, float]:
        sp = self._robot.setpoint  # type: ignore[union-attr]
        return action_setpoint(a, sp.speed_kmh, sp.guidance, self.settings)

    def _power_at(self, v: float, g: float) -> float:
        """The patient's power at ``(v, g)``: a ridge-regularised linear fit on this session."""
        h = np.array(self._hist[-12:])
        x = np.c_[np.ones(len(h)), h[:, 0], h[:, 1]]
        wts = np.linspace(0.5, 1.0, len(h))
        a = (x * wts[:, None]).T @ x + 1e-3 * np.eye(3)
        beta = np.linalg.solve(a, (x * wts[:, None]).T @ h[:, 2])
        return max(0.0, float(beta @ [1.0, v, g]))

    def predicted_hr(self, action: int) -> float:
        """The shield's predicted steady-state heart rate after ``action``, bpm."""
        v, g = self._target(action)
        horizon = self.settings.horizon_s
        return self._hr_model.forecast(horizon, v, self._power_at(v, g)) + self._resid

    def _shield(self, a: int) -> int:
        pred = [self.predicted_hr(i) for i in range(len(ACTIONS))]
        return shield_action(a, pred, self.band[1] - self.settings.margin_bpm)

    def _obs(self) -> np.ndarray:
        s, w, sp = self.settings, self._last, self._robot.setpoint  # type: ignore[union-attr]
        return effort_observation(
            effort=w["effort"], share=w["share"], hr_bpm=w["hr"], hr_hold_bpm=self.predicted_hr(0),
            band=self.band, speed_kmh=sp.speed_kmh, guidance=sp.guidance,
            progress=self._k / s.n_decisions, settings=s,
        )  # fmt: skip

    def _info(self, action: int, applied: int, shielded: bool) -> dict[str, Any]:
        out = self._robot.walker.output  # type: ignore[union-attr]
        sp = self._robot.setpoint  # type: ignore[union-attr]
        return {
            "action": ACTIONS[action][0],
            "applied": ACTIONS[applied][0],
            "shielded": shielded,
            "speed_kmh": sp.speed_kmh,
            "guidance": sp.guidance,
            "bws": sp.bws,
            "effort": self._last["effort"],
            "share": self._last["share"],
            "hr_bpm": self._last["hr"],
            "out_share": self._last["out_share"],
            "band": self.band,
            "latent_effort": self._latent_mean,  # the window's mean; ground truth only
            "latent": out,
            "walker": self._params.subject,
            "impairment": self._params.impairment,
        }
