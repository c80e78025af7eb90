"""``[service.rl_agent]``: the agent's settings, without the shell.

In a module of its own so that offline code (``mimics rl-train``, ``evaluate-loop``)
reads the same settings as the service without importing zenoh.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import msgspec

from common.ball_game import GAME_LEVELS
from common.band import PerformanceCurve
from services.rl_agent.env import EnvSettings
from services.rl_agent.gait_env import GaitEnvSettings, tanaka_hr_max
from services.rl_agent.policies import ONLINE_LEARNING, TASK_REWARDS

__all__ = ["RlSettings"]

_Weight = Annotated[float, msgspec.Meta(ge=0)]


class RlSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """``[service.rl_agent]``: the task, its targets, learning and persistence.

    The reward weights and ``calibrate`` default to the task's
    (:data:`~services.rl_agent.policies.TASK_REWARDS`): ``preference`` rewards the
    answer (1) and the performance rescaled to the subject's target (0.5),
    ``performance`` the raw performance, ``scl`` the SCL reference (set
    ``scl_weight``). ``effort`` is the gait station's task: the patient's effort in a safe
    heart-rate band, commanding the Lokomat's speed and guidance (``command/gait``) instead
    of the game's difficulty; its settings are the ``hr_*``, ``age_years``,
    ``load_rise_bpm`` and ``inputs_wait_s`` fields (:meth:`gait_env`), and of the others it
    reads ``decisions`` (until a session announces its periods), ``learning``, ``seed``,
    ``model_path``, ``save_path``.
    """

    task: Literal["band", "preference", "performance", "scl", "effort"] = "band"
    target: Annotated[float, msgspec.Meta(gt=0, le=1)] = 0.65  # caught-and-placed fraction
    band: Annotated[float, msgspec.Meta(gt=0, le=1)] = 0.2
    # the SCL reference above rest, µS: a constant, or [[t_s, value], …] steps in session time
    reference_us: float = 0.0
    reference_steps: list[tuple[float, float]] = []
    perf_weight: _Weight | None = None  # None: the task's
    scl_weight: _Weight | None = None
    answer_weight: _Weight | None = None  # the cost of an answer other than "same"
    # learn the subject's own performance target from their answers (None: the task's)
    calibrate: bool | None = None
    # after a state, wait this long for the subject's answer to that period (when the
    # answer is used); then decide without it
    answer_wait_s: Annotated[float, msgspec.Meta(ge=0, le=60)] = 8.0
    scl_scale_us: Annotated[float, msgspec.Meta(gt=0)] = 1.0
    levels: tuple[int, int] = GAME_LEVELS  # the game's levels
    decision_s: Annotated[float, msgspec.Meta(gt=0)] = 120.0  # a period: for the time input
    decisions: Annotated[int, msgspec.Meta(ge=1)] = 6  # per session: for the time input
    # learn online within a session (None: the task's, ONLINE_LEARNING: off for band,
    # whose person-specific part is its band estimate, on for the others)
    learning: bool | None = None
    seed: int = 0
    # an agent saved by `save`; loaded at start when given ("" with effort: the packaged one)
    model_path: str = ""
    save_path: str = ""  # saved here at stop when given
    # the band task's performance curve (`mimics fit-performance`); "" = the packaged one
    performance_curve: str = ""
    max_gap_s: Annotated[float, msgspec.Meta(gt=0)] = 900.0
    # -- the effort task (gait) --
    # the person's maximal heart rate; None: Tanaka's 208 - 0.7 age_years
    hr_max_bpm: Annotated[float, msgspec.Meta(gt=30, le=230)] | None = None
    age_years: Annotated[float, msgspec.Meta(ge=1, le=120)] = 60.0
    # the band's top: rest + hr_band_high (HR_max - rest); the shield's margin below it
    hr_band_high: Annotated[float, msgspec.Meta(gt=0, le=1)] = 0.3
    hr_margin_bpm: Annotated[float, msgspec.Meta(ge=0, le=30)] = 2.0
    # the shield's forecast rise of one loading step (speed+, guidance-): effort_online.py
    load_rise_bpm: Annotated[float, msgspec.Meta(ge=0, le=30)] = 3.0
    # the band's floor when a session has no rest period (None: no decision without a rest)
    rest_hr_bpm: Annotated[float, msgspec.Meta(ge=30, le=230)] | None = None
    # after a task period's end (or its first feature), how long its inputs may take
    inputs_wait_s: Annotated[float, msgspec.Meta(gt=0, le=60)] = 5.0

    def __post_init__(self) -> None:
        if self.task == "scl" and not self.scl_weight:
            raise ValueError('task = "scl" needs scl_weight > 0')
        if self.task == "effort" and self.hr_rest_above_max():
            raise ValueError(
                f"rest_hr_bpm {self.rest_hr_bpm} is not below HR_max {self.hr_max():.0f} bpm"
            )

    def hr_max(self) -> float:
        """The person's maximal heart rate (``hr_max_bpm``, or Tanaka's from ``age_years``)."""
        return tanaka_hr_max(self.age_years) if self.hr_max_bpm is None else self.hr_max_bpm

    def hr_rest_above_max(self) -> bool:
        return self.rest_hr_bpm is not None and self.rest_hr_bpm >= self.hr_max()

    def gait_env(self) -> GaitEnvSettings:
        """The effort task's settings (its steps, ranges and reward are the environment's)."""
        return GaitEnvSettings(
            band_high=self.hr_band_high,
            margin_bpm=self.hr_margin_bpm,
            n_decisions=self.decisions,
        )

    @property
    def learns(self) -> bool:
        """Whether the agent learns online (``learning``, or the task's default)."""
        return ONLINE_LEARNING[self.task] if self.learning is None else bool(self.learning)

    def env(self) -> EnvSettings:
        """The difficulty tasks' environment settings (ValueError for ``effort``)."""
        if self.task == "effort":
            raise ValueError('task = "effort" has no difficulty environment: see gait_env()')
        reference: float | tuple[tuple[float, float], ...] = (
            tuple(self.reference_steps) if self.reference_steps else self.reference_us
        )
        task = TASK_REWARDS[self.task]

        def pick(name: str) -> Any:
            v = getattr(self, name)
            return task[name] if v is None else v

        return EnvSettings(
            levels=self.levels,
            interval_s=self.decision_s,
            n_decisions=self.decisions,
            target=self.target,
            band=self.band,
            reference=reference,
            perf_weight=float(pick("perf_weight")),
            scl_weight=float(pick("scl_weight")),
            answer_weight=float(pick("answer_weight")),
            calibrate=bool(pick("calibrate")),
            scl_scale_us=self.scl_scale_us,
            feedback=task.get("feedback", "compact"),
            max_step=int(task.get("max_step", 1)),
            verdicts=bool(task.get("verdicts", False)),
            performance=(
                PerformanceCurve.load(self.performance_curve, tuple(self.levels))  # type: ignore[arg-type]
                if self.performance_curve
                else None
            ),
        )
