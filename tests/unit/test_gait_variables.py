"""The gait station's period row and its heart-rate residual (variables.py, hr_model.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common import messages as m
from services.state_estimator.cli_args import GAIT_GROUP_ORDER
from services.state_estimator.hr_model import HeartRateModel, HrParams, SessionHrModel
from services.state_estimator.variables import (
    ALL_NAMES,
    GAIT_GROUPS,
    GAIT_VARIABLES,
    HR_RESIDUAL,
    PHYSIO_REL_NAMES,
    PHYSIO_RESIDUAL_NAMES,
    gait_period_variables,
    is_gait,
)

PARAMS = HrParams(hr_rest=65.0, k_speed=3.0, k_accel=2.0, k_power=0.1, k_fatigue_speed=0.5,
                  k_fatigue_power=0.02, t_fatigue=1200.0)  # fmt: skip
WALK = {"speed_mean_kmh": 2.5, "power_pos_mean_w": 40.0}
STAND = {"speed_mean_kmh": 0.0, "power_pos_mean_w": 0.0}


def _hr(window: str, residual: float, period: int = 1) -> m.FeatureVector:
    return m.FeatureVector(family="hr_model", window=window, t_start_ns=0, t_end_ns=1,  # type: ignore[arg-type]
                           names=["hr_predicted_bpm", "hr_residual_bpm"],
                           values=[80.0, residual], valid=[True, math.isfinite(residual)],
                           period=period)  # fmt: skip


def test_the_gait_variables_and_groups() -> None:
    assert len(GAIT_VARIABLES) == 30 and GAIT_VARIABLES[21] == HR_RESIDUAL
    assert tuple(GAIT_GROUPS) == GAIT_GROUP_ORDER  # the CLI's choices, declared apart
    i = PHYSIO_REL_NAMES.index("d_mean_hr_bpm")
    assert PHYSIO_RESIDUAL_NAMES[i] == HR_RESIDUAL and len(PHYSIO_RESIDUAL_NAMES) == 20
    assert set(PHYSIO_RESIDUAL_NAMES) - {HR_RESIDUAL} == set(PHYSIO_REL_NAMES) - {"d_mean_hr_bpm"}
    assert GAIT_GROUPS["all"] == tuple(n for n in GAIT_VARIABLES if n != HR_RESIDUAL)
    assert HR_RESIDUAL in GAIT_GROUPS["all_residual"]
    assert "d_mean_hr_bpm" not in GAIT_GROUPS["all_residual"]
    for names in (GAIT_VARIABLES, GAIT_GROUPS["physio_residual"], ("level",)):
        assert is_gait(names)
    assert not is_gait(ALL_NAMES) and not is_gait(PHYSIO_REL_NAMES) and not is_gait(None)


def test_the_residual_is_the_periods_minus_the_rests_and_flagged_when_missing() -> None:
    row = gait_period_variables(None, None, None, 3, _hr("period", 7.5), _hr("rest", -1.0))
    assert row[HR_RESIDUAL] == 8.5 and row["level"] == 3.0 and row.is_valid(HR_RESIDUAL)
    no_rest = gait_period_variables(None, None, None, 3, _hr("period", 7.5), None)
    assert math.isnan(no_rest[HR_RESIDUAL]) and no_rest.flags_of(HR_RESIDUAL) == "rest:missing"
    bad = gait_period_variables(None, None, None, 3, _hr("period", math.nan), _hr("rest", 0.0))
    assert not bad.is_valid(HR_RESIDUAL) and bad.flags_of(HR_RESIDUAL).startswith("period:")
    with pytest.raises(ValueError, match="hr_model"):  # a physio vector where hr_model goes
        gait_period_variables(None, None, None, 3, m.FeatureVector(
            family="physio", window="period", t_start_ns=0, t_end_ns=1, names=[], values=[],
            valid=[]))  # fmt: skip


def test_a_session_takes_its_measured_resting_rate_and_carries_its_state() -> None:
    """The first rest's recorded heart rate is the baseline (the file's 65 not used), a
    later rest does not move it; an invalid input is flagged and not stepped; a new session
    goes back to the file's rate until its own rest."""
    s = SessionHrModel(PARAMS, ("speed", "power"))
    (pred, res), flags = s.window(kind="rest", hr=62.0, gait=STAND, duration_s=120.0)
    assert (pred, res, flags, s.rest_source) == (62.0, 0.0, ("", ""), "measured")
    want = HeartRateModel(PARAMS, hr_rest=62.0)
    want_rest = [want.step(1.0) for _ in range(120)]
    assert want_rest[-1] == 62.0
    (pred, res), _ = s.window(kind="task", hr=90.0, gait=WALK, duration_s=240.0)
    hr = [want.step(1.0, 2.5, 40.0) for _ in range(240)]
    assert pred == pytest.approx(np.mean(hr), abs=1e-9) and res == pytest.approx(90.0 - pred)
    (p2, r2), flags = s.window(kind="task", hr=90.0, gait={"speed_mean_kmh": 2.5},
                               duration_s=240.0)  # fmt: skip
    assert math.isnan(p2) and math.isnan(r2) and flags == ("invalid power_pos_mean_w",) * 2
    (p3, _), _ = s.window(kind="rest", hr=80.0, gait=STAND, duration_s=60.0)
    after = [want.step(1.0) for _ in range(60)]  # the invalid period did not step the model
    assert p3 == pytest.approx(np.mean(after), abs=1e-9) and s.model.hr_rest == 62.0
    (_, r4), flags = s.window(kind="task", hr=math.nan, gait=WALK, duration_s=60.0)
    assert math.isnan(r4) and flags == ("", "invalid mean_hr_bpm")
    s.reset()
    assert s.rest_source == "model" and s.model.hr_rest == 65.0
    (p5, _), _ = s.window(kind="task", hr=90.0, gait=STAND, duration_s=10.0)
    assert p5 == 65.0  # no rest yet in this session: the file's
    fv = s.vector(m.FeatureVector(family="physio", window="rest", t_start_ns=0,
                                  t_end_ns=10**9, names=["mean_hr_bpm"], values=[70.0],
                                  valid=[True]), STAND, window="rest", period=0,
                  t_start_ns=0, t_end_ns=30 * 10**9)  # fmt: skip
    assert fv.family == "hr_model" and fv.window == "rest" and s.rest_source == "measured"
    assert fv.values == [70.0, 0.0] and fv.valid == [True, True]


def test_packaged_models_are_named_wherever_the_project_is_installed() -> None:
    """``packaged:gait`` is the packaged gait model whatever the working directory; an
    unknown name is a one-line error naming the known ones."""
    import pytest

    from services.state_estimator.settings import DEFAULT_MODEL, GAIT_MODEL, model_file

    assert model_file("") == DEFAULT_MODEL and model_file("packaged:gait") == GAIT_MODEL
    assert GAIT_MODEL.is_file() and GAIT_MODEL.is_absolute()
    with pytest.raises(ValueError, match="default, gait"):
        model_file("packaged:lokomat")
