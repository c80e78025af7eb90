"""The scenario bridge's pure cores: the experiment session and the arbiter."""

from __future__ import annotations

import dataclasses
import itertools
import json

import pytest

from common.config import ConfigError, load
from services.scenario_bridge.arbitration import Arbiter, ArbitrationSettings, Decision
from services.scenario_bridge.service import BridgeSettings
from services.scenario_bridge.session import (
    AnswerRefused,
    AskAction,
    EndPeriodAction,
    EndSessionAction,
    ExperimentSession,
    SessionSettings,
    StartPeriodAction,
)

SHORT = SessionSettings(rest_s=10, n_periods=3, period_s=20, answer_timeout_s=5, seed=1)


def _run(
    session: ExperimentSession,
    answers: dict[int, tuple[str, float]],
    t0: float = 0.0,
    t_end: float = 1000.0,
    dt: float = 1.0,
    arbiter: Arbiter | None = None,
    asked: dict[int, float] | None = None,
) -> list[object]:
    """Step every ``dt``; answer period k ``delay`` s after its question; log actions."""
    log: list[object] = []
    t = t0
    asked = {} if asked is None else asked
    while t <= t_end and session.phase_ != "done":
        for a in session.step(t):
            log.append(a)
            if isinstance(a, AskAction):
                asked[a.period] = a.t_s
            if isinstance(a, EndPeriodAction) and a.kind == "task" and arbiter is not None:
                arbiter.period_ended(a.period, a.t_s)
        p = session.period_
        due = session.phase_ == "asking" and p in answers and t >= asked[p] + answers[p][1]
        if due and session.on_answer(p, answers[p][0], t):
            log.append(("answer", p, answers[p][0], session.proposed_level_))
            if arbiter is not None:
                d = arbiter.offer("protocol", session.proposed_level_, p, t)  # type: ignore[arg-type]
                if d is not None:
                    session.set_level(d.level)
                    log.append(d)
        if arbiter is not None and (d := arbiter.tick(t)) is not None:
            log.append(d)
        t += dt
    return log


# -- session ------------------------------------------------------------------------


def test_session_timeline() -> None:
    s = ExperimentSession(SHORT)
    assert s.phase_ == "idle" and s.period_ == -1
    log = _run(s, {1: ("harder", 2), 2: ("easier", 2), 3: ("same", 2)})
    actions = [a for a in log if not isinstance(a, tuple)]
    kinds = [(type(a).__name__, getattr(a, "period", None)) for a in actions]
    assert kinds == [
        ("StartPeriodAction", 0),
        ("EndPeriodAction", 0),
        ("StartPeriodAction", 1),
        ("EndPeriodAction", 1),
        ("AskAction", 1),
        ("StartPeriodAction", 2),
        ("EndPeriodAction", 2),
        ("AskAction", 2),
        ("StartPeriodAction", 3),
        ("EndPeriodAction", 3),
        ("AskAction", 3),
        ("EndSessionAction", None),
    ]
    a = actions
    assert a[0] == StartPeriodAction(0, "rest", 10.0, 4, 0.0)
    assert a[2] == StartPeriodAction(1, "task", 20.0, 4, 10.0)
    assert a[3] == EndPeriodAction(1, "task", 4, 30.0)
    assert a[4] == AskAction(1, 30.0)
    assert a[5].t_s == 32.0  # answered 2 s after the question
    assert a[-1] == EndSessionAction("completed", 76.0)
    assert s.phase_ == "done" and s.answers_ == ["harder", "easier", "same"]
    assert s.step(2000.0) == []


def test_a_paused_session_ends_its_period_asks_and_waits_for_resume() -> None:
    """Pause in a task period: it plays to its end and asks; answered or not, the next period
    waits until resume, then runs its full length; a pause in the rest holds the first task
    period the same way; the hold survives a snapshot; no pause without a session."""
    s = ExperimentSession(SHORT)
    with pytest.raises(ValueError, match="no session"):
        s.pause()
    s.step(0.0)
    s.step(12.0)  # period 1 runs (10..30)
    s.pause()
    assert s.step(40.0) == [EndPeriodAction(1, "task", 4, 30.0), AskAction(1, 30.0)]
    assert s.step(100.0) == [] and s.phase_ == "between" and s.answers_ == [None]  # timed out
    restored = ExperimentSession(SHORT)
    restored.restore(json.loads(json.dumps(s.snapshot())))
    assert restored.hold_ and restored.step(200.0) == []
    s.resume(120.0)
    assert s.step(121.0) == [StartPeriodAction(2, "task", 20.0, 4, 120.0)]
    assert s.step(139.0) == [] and s.remaining_s(139.0) == pytest.approx(1.0)  # full length

    r = ExperimentSession(SHORT)
    r.step(0.0)
    r.pause()  # during the rest
    assert r.step(50.0) == [EndPeriodAction(0, "rest", 4, 10.0)] and r.phase_ == "between"
    r.resume(60.0)
    assert r.step(60.0) == [StartPeriodAction(1, "task", 20.0, 4, 60.0)]
    r.resume(61.0)  # not paused: harmless
    assert r.period_ == 1 and r.phase_ == "task"


def test_session_late_step_catches_up_with_due_times() -> None:
    s = ExperimentSession(SHORT)
    s.step(0.0)
    # one step long after: rest end, period 1, its end and question, then the timeout
    out = s.step(36.0)
    assert out == [
        EndPeriodAction(0, "rest", 4, 10.0),
        StartPeriodAction(1, "task", 20.0, 4, 10.0),
        EndPeriodAction(1, "task", 4, 30.0),
        AskAction(1, 30.0),
        StartPeriodAction(2, "task", 20.0, 4, 35.0),
    ]
    assert s.answers_ == [None]


def test_session_without_rest_starts_with_task() -> None:
    s = ExperimentSession(SessionSettings(rest_s=0, n_periods=1, period_s=5, seed=0))
    assert s.step(0.0) == [StartPeriodAction(1, "task", 5.0, 4, 0.0)]


def test_timeout_without_answer() -> None:
    s = ExperimentSession(SHORT)
    log = _run(s, {2: ("harder", 1)})
    assert s.answers_ == [None, "harder", None]
    starts = [a for a in log if isinstance(a, StartPeriodAction)]
    # period 2 starts when period 1's question times out (30 + 5)
    assert starts[2] == StartPeriodAction(2, "task", 20.0, 4, 35.0)
    # period 2 answered at 56, period 3 from 56 to 76, its question times out at 81
    assert log[-1] == EndSessionAction("completed", 81.0)
    # a timed-out question makes no protocol proposal, and a late answer is ignored
    s2 = ExperimentSession(SHORT)
    s2.step(0.0)
    s2.step(30.0)
    assert s2.phase_ == "asking" and s2.proposed_level_ is None
    assert not s2.on_answer(1, "harder", 35.5)
    assert s2.proposed_level_ is None


def test_answers_that_are_not_awaited_are_ignored() -> None:
    s = ExperimentSession(SHORT)
    s.step(0.0)
    assert not s.on_answer(0, "harder", 1.0)  # nothing asked yet
    s.step(30.0)
    assert not s.on_answer(2, "harder", 31.0)  # another period
    assert s.on_answer(1, "harder", 31.0)
    assert not s.on_answer(1, "easier", 31.5)  # a second answer
    with pytest.raises(ValueError, match="answer must be one of"):
        s.on_answer(1, "maybe", 31.0)


@pytest.mark.parametrize("answer", ["harder", "easier", "same"])
def test_protocol_moves_one_or_two_levels_within_bounds(answer: str) -> None:
    moves: set[int] = set()
    for seed in range(300):
        settings = SessionSettings(
            rest_s=0, n_periods=6, period_s=1, answer_timeout_s=1, levels=(1, 7), seed=seed
        )
        s = ExperimentSession(settings)
        s.set_level(1 + seed % 7)  # start anywhere, bounds included
        t = 0.0
        s.step(t)
        while s.phase_ != "done":
            t += 1.0
            s.step(t)
            if s.phase_ == "asking":
                before = s.level_
                assert s.on_answer(s.period_, answer, t)
                after = s.proposed_level_
                assert after is not None and 1 <= after <= 7
                delta = after - before
                if answer == "harder":
                    assert delta in (1, 2) or (after == 7 and 0 <= delta <= 2)
                elif answer == "easier":
                    assert delta in (-1, -2) or (after == 1 and -2 <= delta <= 0)
                else:
                    assert delta != 0 or after in (1, 7)
                    assert abs(delta) <= 2
                moves.add(delta)
                s.set_level(after)
    expected = {"harder": {1, 2}, "easier": {-1, -2}, "same": {-2, -1, 1, 2}}[answer]
    assert expected <= moves  # every legal move happens over many seeds


def test_same_seed_same_proposals() -> None:
    def proposals(seed: int) -> list[int | None]:
        s = ExperimentSession(SessionSettings(rest_s=0, n_periods=4, period_s=1, seed=seed))
        out: list[int | None] = []
        for t in range(0, 40):
            s.step(float(t))
            if s.phase_ == "asking" and s.on_answer(s.period_, "same", float(t)):
                out.append(s.proposed_level_)
                s.set_level(s.proposed_level_)  # type: ignore[arg-type]
        return out

    assert proposals(3) == proposals(3)
    assert any(proposals(3) != proposals(k) for k in range(4, 10))


def test_resume_from_snapshot_reproduces_the_rest() -> None:
    answers = {1: ("harder", 2), 2: ("same", 1), 3: ("easier", 3)}
    settings = SessionSettings(rest_s=10, n_periods=3, period_s=20, answer_timeout_s=5)
    full = ExperimentSession(settings)  # seed left to chance: the snapshot carries it
    arb = Arbiter(ArbitrationSettings(deadline_s=10))
    log_full = _run(full, answers, arbiter=arb)

    for cut in (5.0, 31.0, 33.0, 40.0, 58.0):
        first = ExperimentSession(settings)
        first.restore(ExperimentSession(settings).snapshot() | {"seed": full.seed_})
        arb1 = Arbiter(ArbitrationSettings(deadline_s=10))
        asked: dict[int, float] = {}
        head = _run(first, answers, t_end=cut - 1.0, arbiter=arb1, asked=asked)
        snap = json.loads(json.dumps(first.snapshot()))  # plain data survives JSON
        resumed = ExperimentSession(settings)
        resumed.restore(snap)
        assert resumed.phase_ == first.phase_ and resumed.period_ == first.period_
        tail = _run(resumed, answers, t0=cut, arbiter=arb1, asked=asked)
        assert head + tail == log_full, cut
        assert resumed.answers_ == full.answers_


def test_restore_refuses_other_settings_and_garbage() -> None:
    s = ExperimentSession(SHORT)
    snap = s.snapshot()
    other = ExperimentSession(SessionSettings(rest_s=10, n_periods=4, period_s=20, seed=1))
    with pytest.raises(ValueError, match="settings"):
        other.restore(snap)
    with pytest.raises(ValueError, match="seed"):
        ExperimentSession(SessionSettings(**{**snap["settings"], "seed": 2})).restore(snap)
    with pytest.raises(ValueError, match="not a session snapshot"):
        s.restore({"version": 1})


def test_session_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="start_level"):
        SessionSettings(levels=(1, 3), start_level=4)
    with pytest.raises(ValueError, match="period_s"):
        SessionSettings(period_s=0)
    with pytest.raises(ValueError, match="n_periods"):
        SessionSettings(n_periods=0)
    with pytest.raises(ValueError, match="levels"):
        SessionSettings(levels=(5, 1))
    with pytest.raises(ValueError, match="level must be in"):
        ExperimentSession(SHORT).set_level(8)


def test_stop_closes_the_period() -> None:
    s = ExperimentSession(SHORT)
    s.step(0.0)
    s.step(12.0)
    assert s.remaining_s(12.0) == 18.0
    assert s.stop("operator", 12.0) == [
        EndPeriodAction(1, "task", 4, 12.0),
        EndSessionAction("operator", 12.0),
    ]
    assert s.phase_ == "done" and s.step(100.0) == [] and s.stop("again", 13.0) == []


# -- the question's options -----------------------------------------------------------

BINARY = SessionSettings(
    rest_s=0, n_periods=2, period_s=20, answer_timeout_s=5, seed=1,
    answer_options=("harder", "easier"),
)  # fmt: skip


def test_binary_question_refuses_same_and_stays_open() -> None:
    s = ExperimentSession(BINARY)
    s.step(0.0)
    ask = s.step(20.0)[-1]
    assert ask == AskAction(1, 20.0, ("harder", "easier"))  # the options go with the question
    refused = "'same' is not offered: the options are harder, easier"
    with pytest.raises(AnswerRefused, match=refused):
        s.on_answer(1, "same", 21.0)
    # nothing moved: still asking, no answer recorded, no proposal, no timeout restarted
    assert (s.phase_, s.answers_, s.proposed_level_) == ("asking", [], None)
    assert s.step(24.5) == []
    assert s.on_answer(1, "harder", 24.5)  # a valid answer before the timeout is taken
    assert s.answers_ == ["harder"] and s.proposed_level_ in (5, 6)
    # refused whatever the phase: the game offered what the question does not
    with pytest.raises(AnswerRefused):
        s.on_answer(1, "same", 24.5)
    assert isinstance(AnswerRefused("x"), ValueError)


def test_binary_question_times_out_like_any_other() -> None:
    s = ExperimentSession(BINARY)
    s.step(0.0)
    s.step(20.0)
    with pytest.raises(AnswerRefused):
        s.on_answer(1, "same", 21.0)
    assert s.step(25.0) == [StartPeriodAction(2, "task", 20.0, 4, 25.0)]
    assert s.answers_ == [None]


@pytest.mark.parametrize(
    "options", [("harder", "same", "easier"), ("easier", "harder", "same")]
)  # fmt: skip
def test_all_three_options_ask_as_before(options: tuple[str, ...]) -> None:
    s = ExperimentSession(
        SessionSettings(rest_s=0, n_periods=1, period_s=5, answer_options=options)
    )
    assert s.ask_options is None
    s.step(0.0)
    assert s.step(5.0)[-1] == AskAction(1, 5.0)  # no options: the frame an old game knows
    assert s.on_answer(1, "same", 6.0)


def test_answer_options_are_checked() -> None:
    assert SessionSettings(answer_options=["easier", "harder"]).answer_options == (  # type: ignore[arg-type]
        "easier", "harder")  # fmt: skip
    for bad, why in (
        (("harder",), "must contain 'harder' and 'easier'"),
        (("same", "easier"), "must contain 'harder' and 'easier'"),
        (("harder", "easier", "harder"), "must not repeat"),
        (("harder", "easier", "maybe"), "not among"),
        ("harder", "must be a list"),
    ):
        with pytest.raises(ValueError, match=f"answer_options.*{why}"):
            SessionSettings(answer_options=bad)  # type: ignore[arg-type]


def test_snapshot_keeps_the_options() -> None:
    s = ExperimentSession(BINARY)
    s.step(0.0)
    s.step(20.0)
    snap = json.loads(json.dumps(s.snapshot()))
    assert snap["settings"]["answer_options"] == ["harder", "easier"]
    resumed = ExperimentSession(BINARY)
    resumed.restore(snap)
    assert resumed.ask_options == ("harder", "easier") and resumed.phase_ == "asking"
    with pytest.raises(AnswerRefused):
        resumed.on_answer(1, "same", 21.0)
    with pytest.raises(ValueError, match="settings"):  # another question, another session
        three = dataclasses.replace(BINARY, answer_options=("harder", "same", "easier"))
        ExperimentSession(three).restore(snap)
    # a snapshot from before the setting offered all three
    old = ExperimentSession(SHORT).snapshot()
    del old["settings"]["answer_options"]
    fresh = ExperimentSession(SHORT)
    fresh.restore(old)
    assert fresh.settings.answer_options == ("harder", "same", "easier")


def test_bridge_setting_answer_options() -> None:
    def section(value: str) -> BridgeSettings:
        config = load(None, [f"service.scenario_bridge.answer_options={value}"])
        return config.section("scenario_bridge", BridgeSettings)

    assert BridgeSettings().answer_options == ("harder", "same", "easier")
    assert section('["harder", "easier"]').answer_options == ("harder", "easier")
    for value, why in (
        ('["harder", "same"]', "answer_options must contain 'harder' and 'easier'"),
        ('["harder", "easier", "easier"]', "answer_options must not repeat"),
        ('["harder", "easier", "maybe"]', r"answer_options\[2\]: invalid enum value 'maybe'"),
    ):
        with pytest.raises(ConfigError, match=f"service.scenario_bridge.*{why}") as exc:
            section(value)
        assert "\n" not in str(exc.value)  # one line


# -- arbitration --------------------------------------------------------------------


def _arb(**kw: object) -> Arbiter:
    return Arbiter(ArbitrationSettings(**kw))  # type: ignore[arg-type]


def test_non_active_sources_are_ignored_and_counted() -> None:
    a = _arb(active="ada")
    a.period_ended(1, 0.0)
    assert a.offer("protocol", 5, 1, 1.0) is None
    assert a.offer("rl", 5, 1, 1.0) is None
    assert a.offer("rl", 6, 1, 1.5) is None
    assert a.ignored_ == {"protocol": 1, "ada": 0, "rl": 2, "manual": 0}
    assert a.offer("ada", 5, 1, 2.0, "too easy") == Decision(5, 4, "ada", "too easy", False, 1)
    assert a.level_ == 5
    with pytest.raises(ValueError, match="command_source"):
        a.offer("fixed", 5, 1, 2.0)


def test_clipping_to_bounds_and_max_step() -> None:
    a = _arb(levels=(1, 7), start_level=6)
    a.period_ended(1, 0.0)
    d = a.offer("protocol", 12, 1, 1.0)
    assert d is not None and d.level == 7 and d.reason == "clipped from 12"
    a.period_ended(2, 10.0)
    d = a.offer("protocol", 1, 2, 11.0, "way too hard")
    assert d is not None and (d.level, d.previous) == (5, 7)  # at most 2 per decision
    assert d.reason == "way too hard (clipped from 1)"
    a.period_ended(3, 20.0)
    d = a.offer("protocol", 3, 3, 21.0)
    assert d is not None and d.level == 3 and d.reason == ""
    assert a.clipped_ == 2


def test_deadline_hold() -> None:
    a = _arb(active="rl", deadline_s=5.0)
    assert a.tick(100.0) is None  # no window open
    a.period_ended(1, 10.0)
    assert a.tick(15.0) is None
    held = a.tick(15.1)
    assert held == Decision(4, 4, "rl", "deadline: no command from rl", True, 1)
    assert a.tick(16.0) is None  # once
    assert a.offer("rl", 5, 1, 16.0) is None  # the hold was the period's decision
    assert a.rejected_["duplicate"] == 1
    # a command after the deadline but before the tick is late; tick still holds
    a.period_ended(2, 20.0)
    assert a.offer("rl", 5, 2, 26.0) is None and a.rejected_["late"] == 1
    assert a.tick(26.0) is not None and a.level_ == 4


def test_one_decision_per_period() -> None:
    a = _arb()
    a.period_ended(1, 0.0)
    assert a.offer("protocol", 5, 1, 1.0) is not None
    assert a.offer("protocol", 6, 1, 2.0) is None
    assert a.offer("protocol", 3, 1, 3.0) is None
    assert a.rejected_["duplicate"] == 2 and a.level_ == 5
    assert a.tick(100.0) is None  # decided: no hold either
    assert a.offer("protocol", 6, 2, 4.0) is None  # period 2 has not ended
    assert a.rejected_["no_window"] == 1
    a.period_ended(2, 10.0)
    assert a.offer("protocol", 6, 1, 11.0) is None  # an earlier period
    assert a.rejected_["no_window"] == 2
    assert a.offer("protocol", 6, 2, 11.0) is not None and a.level_ == 6
    assert a.offer("protocol", 6, -1, 12.0) is None  # only the operator goes without a period


def test_fixed_mode() -> None:
    a = _arb(active="fixed", fixed_level=3, start_level=6)
    assert a.level_ == 3  # fixed from the start
    d = a.period_ended(1, 0.0)
    assert d == Decision(3, 3, "fixed", "fixed: level 3", True, 1)
    assert a.offer("protocol", 5, 1, 1.0) is None and a.offer("manual", 5, -1, 1.0) is None
    assert a.ignored_["protocol"] == 1 and a.ignored_["manual"] == 1
    assert a.tick(100.0) is None
    # switched to at run time: gets there by at most max_step per period
    b = _arb(fixed_level=1, start_level=7)
    b.period_ended(1, 0.0)
    d = b.set_active("fixed")
    assert d == Decision(5, 7, "fixed", "fixed: towards level 1", False, 1)
    assert b.period_ended(2, 10.0) == Decision(3, 5, "fixed", "fixed: towards level 1", False, 2)
    assert b.period_ended(3, 20.0) == Decision(1, 3, "fixed", "fixed: towards level 1", False, 3)
    assert b.period_ended(4, 30.0) == Decision(1, 1, "fixed", "fixed: level 1", True, 4)


def test_manual_mode() -> None:
    a = _arb(active="manual")
    a.period_ended(1, 0.0)
    assert a.offer("protocol", 5, 1, 1.0) is None
    d = a.offer("manual", 6, 1, 1.0, "operator")
    assert d == Decision(6, 4, "manual", "operator", False, 1)
    # the operator's override at any time, still clipped, not a period's decision
    d = a.offer("manual", 1, -1, 50.0)
    assert d is not None and (d.level, d.previous, d.period) == (4, 6, -1)
    a.period_ended(2, 60.0)
    assert a.offer("manual", 3, -1, 61.0) is not None
    assert a.offer("manual", 2, 2, 62.0) is not None and a.level_ == 2


def test_run_time_switch() -> None:
    a = _arb(active="protocol", deadline_s=10)
    a.period_ended(1, 0.0)
    assert a.offer("protocol", 5, 1, 1.0) is not None
    a.period_ended(2, 10.0)
    assert a.set_active("ada") is None  # the open window passes to ada
    assert a.offer("protocol", 6, 2, 11.0) is None and a.ignored_["protocol"] == 1
    d = a.offer("ada", 3, 2, 12.0, "stressed")
    assert d == Decision(3, 5, "ada", "stressed", False, 2)
    a.period_ended(3, 20.0)
    a.set_active("rl")
    assert a.tick(31.0) == Decision(3, 3, "rl", "deadline: no command from rl", True, 3)
    with pytest.raises(ValueError, match="source"):
        a.set_active("random")


def test_arbitration_settings_are_checked() -> None:
    with pytest.raises(ValueError, match="active"):
        ArbitrationSettings(active="auto")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="fixed_level"):
        ArbitrationSettings(levels=(1, 3), fixed_level=4, start_level=2)
    with pytest.raises(ValueError, match="max_step"):
        ArbitrationSettings(max_step=0)
    with pytest.raises(ValueError, match="deadline_s"):
        ArbitrationSettings(deadline_s=0)


def test_protocol_session_through_the_arbiter() -> None:
    # the shell's wiring: the protocol's proposal goes through the arbiter to the session
    s = ExperimentSession(SessionSettings(rest_s=5, n_periods=6, period_s=10, seed=7))
    a = Arbiter(ArbitrationSettings(deadline_s=20))
    log = _run(s, {k: ("harder", 1) for k in range(1, 7)}, arbiter=a)
    starts = [x.level for x in log if isinstance(x, StartPeriodAction)]
    assert starts[0] == starts[1] == 4
    assert all(1 <= b - c <= 2 or b == 7 for c, b in itertools.pairwise(starts[1:]))
    assert starts[-1] == 7 and a.level_ == s.level_


def test_wait_delays_the_next_period_between_periods_only() -> None:
    s = ExperimentSession(SHORT)
    s.step(0.0)
    s.step(30.0)  # rest, period 1 and its question
    assert s.phase_ == "asking"
    s.wait(31.0)  # not between periods: nothing changes
    assert s.on_answer(1, "harder", 32.0)
    s.wait(35.5)  # the shell awaits the decision until 35.5
    assert s.step(35.0) == []
    start = s.step(35.5)
    assert start == [StartPeriodAction(2, "task", 20.0, 4, 35.5)]
    assert s.step(55.4) == [] and s.step(55.5)[0] == EndPeriodAction(2, "task", 4, 55.5)
