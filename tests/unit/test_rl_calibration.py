"""The subject's own performance target, learnt from the answers (TargetCalibration)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.sim.subject import SubjectParams
from services.rl_agent.calibration import TargetCalibration
from services.rl_agent.env import DifficultyEnv, EnvSettings


def test_update_rules_follow_the_table() -> None:
    c = TargetCalibration(target=0.65, gain=0.5, margin=0.1)
    assert c.target_ == 0.65 and c.normalise(0.65) == pytest.approx(0.65)
    assert c.update(0.45, "same") == pytest.approx(0.55)  # halfway to 0.45
    # "harder" at 0.70: the target lies below 0.70 - 0.1 = 0.6; 0.55 already does
    assert c.update(0.70, "harder") == pytest.approx(0.55)
    # "harder" at 0.50: towards 0.40
    assert c.update(0.50, "harder") == pytest.approx(0.475)
    # "easier" at 0.45: towards 0.55
    assert c.update(0.45, "easier") == pytest.approx(0.5125)
    # "easier" at 0.20: 0.5125 already lies above 0.30
    assert c.update(0.20, "easier") == pytest.approx(0.5125)
    assert c.n_updates_ == 5
    # a measured 0.5125 now reads as the nominal target
    assert c.normalise(0.5125) == pytest.approx(0.65)
    assert c.normalise(0.9) == 1.0 and c.normalise(0.0) == 0.0


def test_nothing_learnt_from_no_answer_or_no_performance() -> None:
    c = TargetCalibration()
    for perf, answer in ((0.3, None), (0.3, "maybe"), (math.nan, "same")):
        assert c.update(perf, answer) == 0.65
    assert c.n_updates_ == 0
    assert math.isnan(c.normalise(math.nan))


def test_bounds_and_reset() -> None:
    c = TargetCalibration(lo=0.2, hi=0.9, gain=1.0)
    assert c.update(0.0, "same") == 0.2
    assert c.update(1.0, "same") == 0.9
    assert c.reset().target_ == 0.65 and c.n_updates_ == 0


@pytest.mark.parametrize(
    "kw",
    [
        {"gain": 0.0},
        {"gain": 1.5},
        {"margin": -0.1},
        {"lo": 0.5, "hi": 0.4},
        {"target": 0.0},
        {"target": math.nan},
    ],
)
def test_bad_parameters(kw: dict) -> None:
    with pytest.raises(ValueError):
        TargetCalibration(**kw)


def _impaired(skill: float) -> SubjectParams:
    base = SubjectParams.sample("chronic_stroke", seed=4, levels=(1, 7))
    return base.__class__(
        **{
            **{f: getattr(base, f) for f in base.__struct_fields__},
            "skill": skill,
            "impairment": 0.6,
            "answer_noise": 0.05,
        }
    )


def test_env_learns_an_impaired_subjects_own_target() -> None:
    """Held at the level of its optimal challenge, an impaired subject answers mostly
    "same" while performing well below 0.65: the calibrated target comes down to what it
    performs there, and the rescaled performance reads near the nominal target."""
    params = _impaired(5.0)
    env = DifficultyEnv(
        params, EnvSettings(levels=(1, 7), interval_s=120.0, n_decisions=12, calibrate=True)
    )
    env.reset(seed=3)
    level = min(7, max(1, round(env.subject.capability)))
    env.reset(seed=3, options={"start_level": level})
    perfs, targets, answers, seen = [], [], [], []
    for _ in range(12):
        _, _, _, _, info = env.step(1)  # stay
        perfs.append(info["perf"])
        targets.append(info["target_subject"])
        answers.append(info["answer"])
        seen.append(info["perf_seen"])
    assert answers.count("same") >= 6
    mean_perf = float(np.mean(perfs[4:]))
    assert mean_perf < 0.55  # the nominal target is out of this person's reach here
    assert abs(float(np.mean(targets[6:])) - mean_perf) < 0.1 and targets[-1] < 0.55
    assert abs(float(np.mean(seen[4:])) - 0.65) < 0.12
    # without calibration the observation is the raw performance
    raw = DifficultyEnv(params, EnvSettings(levels=(1, 7), interval_s=120.0, n_decisions=3))
    raw.reset(seed=3, options={"start_level": level})
    _, _, _, _, info = raw.step(1)
    assert info["perf_seen"] == info["perf"] and info["answer"] is None
