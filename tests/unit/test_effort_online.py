"""The effort task online (rl_agent/effort_online.py): a period's features in, a setting out.

The decider's core without the network: the observation built from a period's gait and physio
features with the environment's own function, the reference power taken from the session's
first task period, the shield refusing a loading action near the top of the band (and
unloading above it), the heart-rate model's trend, the reward of the previous action, and
the task's agent files kept apart from the difficulty tasks'.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from services.rl_agent.effort_online import TREND_CARRY, EffortDecider, Unobservable
from services.rl_agent.effort_task import check_agent_task, make_effort_agent
from services.rl_agent.gait_env import ACTIONS, GaitEnvSettings, effort_observation, hr_band
from services.rl_agent.policies import make_difficulty_agent
from services.rl_agent.settings import RlSettings

SETTINGS = GaitEnvSettings()
HR_MAX = 166.0  # Tanaka at 60
REST = 70.0
LO, HI = hr_band(REST, HR_MAX, SETTINGS.band_high)  # 70, 98.8
NAMES = [a[0] for a in ACTIONS]


def _make(prefers: str):  # type: ignore[no-untyped-def]
    agent = make_effort_agent(0, epsilon=0.0)
    w = agent.weights
    w[NAMES.index(prefers)] += 1.0
    agent.weights = w
    agent.learning = False
    return agent


_greedy = functools.cache(_make)  # not learning: acting changes nothing, so one will do


def _agent(prefers: str, *, learning: bool = False):  # type: ignore[no-untyped-def]
    """An effort agent whose greedy action is ``prefers`` everywhere."""
    if not learning:
        return _greedy(prefers)
    agent = _make(prefers)
    agent.learning = True
    return agent


def _gait(power: float = 12.0, *, speed: float = 1.6, guidance: float = 0.7, share: float = 0.9):
    return {
        "speed_mean_kmh": speed, "guidance_mean": guidance, "bws_mean": 0.3,
        "power_pos_mean_w": power, "effort_share": share,
    }  # fmt: skip


def _decider(prefers: str = "speed+", **kw) -> EffortDecider:  # type: ignore[no-untyped-def]
    d = EffortDecider(_agent(prefers, learning=kw.pop("learning", False)), SETTINGS,
                      hr_max_bpm=HR_MAX, **kw)  # fmt: skip
    d.rest(REST)
    return d


def test_the_observation_is_the_environments_from_the_periods_features() -> None:
    """Effort over the first period's power, share, HR in the band, headroom above the HR
    forecast when holding (the period's plus half its rise from the rest's), the setting
    and the session's progress: effort_observation on those numbers."""
    d = _decider()
    first = d.decide(1, _gait(12.0), {"mean_hr_bpm": 80.0}, n_periods=6)
    hold = 80.0 + TREND_CARRY * (80.0 - REST)
    want = effort_observation(
        effort=1.0, share=0.9, hr_bpm=80.0, hr_hold_bpm=hold, band=(LO, HI), speed_kmh=1.6,
        guidance=0.7, progress=0.0, settings=SETTINGS,
    )  # fmt: skip
    np.testing.assert_array_equal(first.obs, want)
    assert first.hr_hold_bpm == 85.0
    assert math.isclose(first.obs[2], (80.0 - LO) / (HI - LO), rel_tol=1e-6)
    assert math.isclose(first.obs[3], (HI - 85.0) / (HI - LO), rel_tol=1e-6)
    assert (first.speed_kmh, first.guidance) == (1.8, 0.7)  # speed+ from 1.6 km/h
    assert first.reference_w == 12.0 and math.isnan(first.reward) and first.new_episode
    # the next period: effort relative to the first period's power, one period of six done
    second = d.decide(2, _gait(18.0, speed=1.79), {"mean_hr_bpm": 82.0}, n_periods=6)
    assert math.isclose(second.effort, 1.5) and second.reference_w == 12.0
    assert math.isclose(second.obs[0], 1.5) and math.isclose(second.obs[6], 1 / 6, rel_tol=1e-6)
    # it stepped from what it commanded (1.8, the measured mean 1.79 agrees), not the mean
    assert second.speed_kmh == 2.0


def test_the_reference_is_the_first_observable_period_and_bad_periods_change_nothing() -> None:
    d = _decider()
    with pytest.raises(Unobservable, match="mean_hr_bpm is not finite"):
        d.decide(1, _gait(10.0), {"mean_hr_bpm": math.nan}, n_periods=6)
    with pytest.raises(Unobservable, match="effort_share"):
        d.decide(1, {**_gait(10.0), "effort_share": math.nan}, {"mean_hr_bpm": 80.0}, n_periods=6)
    with pytest.raises(Unobservable, match="stood still"):
        d.decide(1, _gait(10.0, speed=0.0), {"mean_hr_bpm": 80.0}, n_periods=6)
    assert d.reference_w_ is None and d.decisions_ == 0 and d.setpoint_ is None
    move = d.decide(2, _gait(14.0), {"mean_hr_bpm": 80.0}, n_periods=6)
    assert move.reference_w == 14.0 and move.effort == 1.0
    d.new_session()  # a new person: no band until the new rest
    with pytest.raises(Unobservable, match="no resting heart rate"):
        d.decide(1, _gait(14.0), {"mean_hr_bpm": 80.0}, n_periods=6)
    with pytest.raises(Unobservable, match="not below HR_max"):
        d.rest(170.0)


def _steady(prefers: str, hr: float):  # type: ignore[no-untyped-def]
    """The move after a second period at the first's heart rate ``hr`` (no rise to carry)."""
    d = _decider(prefers, load_rise_bpm=3.0)
    first = d.decide(1, _gait(), {"mean_hr_bpm": hr}, n_periods=6)  # the setting commanded:
    setting = _gait(speed=first.speed_kmh, guidance=first.guidance)  # applied
    return d.decide(2, setting, {"mean_hr_bpm": hr}, n_periods=6)


def test_the_shield_refuses_loading_near_the_top_of_the_band_and_unloads_above_it() -> None:
    """Speed+ is forecast one loading step (3 bpm) above the held HR: refused once that
    passes the top less the margin (2 bpm), held instead; above the limit, guidance+."""
    limit = HI - SETTINGS.margin_bpm
    ok = _steady("speed+", limit - 3.5)
    assert ok.applied == ok.action == NAMES.index("speed+") and not ok.shielded
    near = _steady("speed+", limit - 2.5)
    assert near.action == NAMES.index("speed+") and near.applied == NAMES.index("hold")
    assert near.shielded  # held: the setting it stepped from (observed) stays
    assert math.isclose(near.speed_kmh, near.obs[4] * SETTINGS.speed_max, rel_tol=1e-6)
    assert math.isclose(near.guidance, near.obs[5], rel_tol=1e-6)
    assert "shielded speed+" in near.reason
    above = _steady("speed+", limit + 0.5)
    assert above.applied == NAMES.index("guidance+")
    assert math.isclose(above.guidance, above.obs[5] + SETTINGS.guidance_step, rel_tol=1e-6)
    # less guidance is loading too; more guidance is never refused below the limit
    assert _steady("guidance-", limit - 2.5).applied == NAMES.index("hold")
    up = _steady("guidance+", limit - 0.5)
    assert up.applied == up.action
    # a heart rate still rising: half its rise is carried, the same HR is shielded
    d = _decider(load_rise_bpm=3.0)
    d.decide(1, _gait(), {"mean_hr_bpm": limit - 8.0}, n_periods=6)
    rising = d.decide(2, _gait(speed=1.7), {"mean_hr_bpm": limit - 3.5}, n_periods=6)
    assert rising.hr_hold_bpm == limit - 3.5 + TREND_CARRY * 4.5 and rising.shielded


def test_the_heart_rate_models_rise_is_carried_into_the_forecast() -> None:
    """With features/hr_model, a load-predicted rise larger than the measured one is carried
    instead: a steady measured HR at limit - 4 bpm whose prediction rose 6 bpm is shielded."""
    limit = HI - SETTINGS.margin_bpm
    hr = limit - 4.0
    d = _decider(load_rise_bpm=3.0)
    d.decide(1, _gait(), {"mean_hr_bpm": hr}, {"hr_predicted_bpm": 80.0}, n_periods=6)
    move = d.decide(2, _gait(speed=1.7), {"mean_hr_bpm": hr}, {"hr_predicted_bpm": 86.0},
                    n_periods=6)  # fmt: skip
    assert move.hr_hold_bpm == hr + TREND_CARRY * 6.0 and move.shielded
    # a falling prediction adds nothing; without the model the steady HR passes
    again = d.decide(3, _gait(speed=1.7), {"mean_hr_bpm": hr}, {"hr_predicted_bpm": 84.0},
                     n_periods=6)  # fmt: skip
    assert again.hr_hold_bpm == hr and not again.shielded
    assert not _steady("speed+", hr).shielded


def test_the_previous_action_is_rewarded_with_the_environments_reward() -> None:
    """Learning on: the second period rewards the first action with effort - change cost
    (HR in the band); a period above the band costs the out-of-band penalty."""
    d = _decider(learning=True)
    d.decide(1, _gait(10.0), {"mean_hr_bpm": 80.0}, n_periods=6)
    move = d.decide(2, _gait(12.0, speed=1.8), {"mean_hr_bpm": 85.0}, n_periods=6)
    assert math.isclose(move.reward, 1.2 - SETTINGS.change_cost)
    assert d.agent.stats()["updates"] == 1
    hot = d.decide(3, _gait(12.0, speed=2.0), {"mean_hr_bpm": HI + 1.0}, n_periods=6)
    assert math.isclose(hot.reward, 1.2 - SETTINGS.out_penalty - SETTINGS.change_cost)


def test_another_controllers_setting_is_read_from_the_measured_means() -> None:
    d = _decider()
    d.decide(1, _gait(), {"mean_hr_bpm": 80.0}, n_periods=6)  # commands 1.8 km/h
    move = d.decide(2, _gait(speed=1.0, guidance=1.0), {"mean_hr_bpm": 80.0}, n_periods=6)
    assert (move.speed_kmh, move.guidance) == (1.2, 1.0)


def test_agent_files_of_the_other_kind_are_refused_naming_the_file() -> None:
    with pytest.raises(ValueError, match=r"^band\.npz is a difficulty agent"):
        check_agent_task(make_difficulty_agent(0, task="band"), "effort", "band.npz")
    with pytest.raises(ValueError, match=r"^effort\.npz is an effort agent"):
        check_agent_task(make_effort_agent(0), "band", "effort.npz")
    check_agent_task(make_effort_agent(0), "effort", "ok.npz")


def test_the_effort_settings() -> None:
    s = RlSettings(task="effort", age_years=50.0)
    assert s.hr_max() == 208.0 - 35.0 and not s.learns
    assert RlSettings(task="effort", hr_max_bpm=180.0).hr_max() == 180.0
    assert s.gait_env().band_high == 0.3 and s.gait_env().margin_bpm == 2.0
    with pytest.raises(ValueError, match="no difficulty environment"):
        s.env()
    with pytest.raises(ValueError, match="rest_hr_bpm"):
        RlSettings(task="effort", rest_hr_bpm=170.0)


def test_rl_train_effort_saves_an_agent_the_effort_task_loads(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    """`mimics rl-train --task effort` (1 short session, 1 held-out walker): a summary with
    the training and held-out walkers' seeds, and an effort agent file; the difficulty
    path refuses the effort task and needs a population."""
    import argparse
    import json

    from services.offline.gait_effort import effort_train_main
    from services.rl_agent.agent import LambdaAgent
    from services.rl_agent.pretrain import add_rl_train_arguments, rl_train_main

    out = tmp_path / "effort.npz"
    parser = add_rl_train_arguments(argparse.ArgumentParser())
    args = parser.parse_args(["--task", "effort", "-o", str(out), "--sessions", "1",
                              "--subjects", "2", "--decisions", "2", "--evaluate", "1",
                              "--json"])  # fmt: skip
    assert effort_train_main(args, RlSettings(task="effort", decisions=2)) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["task"] == "effort" and summary["population"] == "chronic_stroke"
    assert summary["decisions"] == 2 and summary["walker_seeds"] == [1000, 1001]
    ev = summary["evaluation"]
    assert ev["walker_seeds"] == [5000, 5000] and ev["periods"] == 2
    assert 0.0 <= ev["rl"]["in_band"] <= 1.0 and math.isfinite(ev["gain_latent"])
    check_agent_task(LambdaAgent.load(out), "effort", str(out))
    with pytest.raises(ValueError, match="effort task trains with"):
        rl_train_main(args, RlSettings(task="effort"))
    band = parser.parse_args(["--task", "band", "-o", str(tmp_path / "b.npz")])
    with pytest.raises(ValueError, match="--population is required"):
        rl_train_main(band)
    with pytest.raises(ValueError, match="--sessions must be at least 1"):
        effort_train_main(parser.parse_args(["--task", "effort", "-o", "x", "--sessions", "0"]))


def test_the_packaged_effort_agent_loads_harder_low_in_the_band_and_not_at_its_top() -> None:
    """services/rl_agent/models/effort.npz (the service's default for the effort task): an
    effort agent whose greedy action loads (speed+ or guidance−) with the heart rate low in
    the band, and does not at its top."""
    from services.rl_agent.agent import LambdaAgent
    from services.rl_agent.effort_task import EFFORT_MODEL
    from services.rl_agent.gait_env import LOAD

    agent = LambdaAgent.load(EFFORT_MODEL)
    check_agent_task(agent, "effort", str(EFFORT_MODEL))

    def greedy(hr_in_band: float) -> int:
        obs = np.array([1.0, 0.9, hr_in_band, 0.95 - hr_in_band, 0.5, 0.7, 0.2], np.float32)
        return agent.act(obs, greedy=True)

    assert LOAD[greedy(0.2)] > 0 and LOAD[greedy(0.95)] <= 0
