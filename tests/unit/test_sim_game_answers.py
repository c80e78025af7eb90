"""The simulated player's answer when the question leaves out "same" (``AskPreference.options``).

Kept apart from ``test_sim_game.py``, which must pass untouched: with all three options the
player draws exactly as before.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from common.game_protocol import Answer, AskPreference, SetDifficulty, StartPeriod
from common.sim.subject import SubjectParams
from services.sim_game.game import SimGame, binary_answer

BINARY = ["harder", "easier"]


def _player() -> SubjectParams:
    base = SubjectParams.sample("healthy", seed=11, levels=(1, 7))
    return msgspec.structs.replace(base, learning_rate_per_min=0.0, fatigue_rate_per_min=0.0)


def _asked(game: SimGame, options: list[str] | None, n: int, t: float = 0.0) -> list[str]:
    """``n`` answers at game time ``t``: the player's state, so its probabilities, stay put."""
    out: list[str] = []
    for k in range(n):
        frames = game.on_frame(AskPreference(period=k, options=options), t)  # type: ignore[arg-type]
        out += [f.answer for f in frames if isinstance(f, Answer)]
    assert len(out) == n
    return out


def _session(seed: int, options: list[str] | None) -> tuple[list[str], list[object]]:
    """Three task periods, each asked about; the answers and every other frame."""
    game = SimGame(seed=seed, params=_player(), answer_delay_s=1.0)
    answers: list[str] = []
    frames: list[object] = []
    t = 0.0
    for period, level in ((1, 2), (2, 5), (3, 7)):
        frames += game.on_frame(
            StartPeriod(period=period, kind="task", duration_s=40, level=level), t
        )
        t += 45.0
        frames += game.step(t)
        got = game.on_frame(AskPreference(period=period, options=options), t)  # type: ignore[arg-type]
        got += game.step(t + 1.5)
        answers += [f.answer for f in got if isinstance(f, Answer)]
        frames += [f for f in got if not isinstance(f, Answer)]
        t += 2.0
    assert len(answers) == 3
    return answers, frames


def test_share_of_harder_is_the_probability_conditioned_on_not_same() -> None:
    game = SimGame(seed=3, params=_player(), answer_delay_s=0.0)
    game.on_frame(SetDifficulty(level=5), 0.0)  # near the band: "same" is the likeliest answer
    probs = game.subject.answer_probabilities()
    p_h, p_e = probs["harder"], probs["easier"]
    want = p_h / (p_h + p_e)
    # the check only means something if "same" matters and the split is not all one way
    assert probs["same"] > 0.3 and 0.05 < want < 0.95 and abs(want - p_h) > 0.05
    n = 4000
    answers = _asked(game, BINARY, n)
    assert "same" not in answers
    share = answers.count("harder") / n
    sd = math.sqrt(want * (1.0 - want) / n)
    assert abs(share - want) < 4.0 * sd, (share, want, sd)
    # the player's probabilities did not move while it answered
    assert game.subject.answer_probabilities() == probs


def test_three_options_draw_exactly_as_before() -> None:
    """With "same" offered (absent, or listed in any order) the answers and the table that
    follows are those of a question without options, seed for seed."""
    for seed in range(4):
        before = _session(seed, None)
        assert _session(seed, ["harder", "same", "easier"]) == before
        assert _session(seed, ["easier", "harder", "same"]) == before


def _near_band(seed: int) -> list[str]:
    game = SimGame(seed=seed, params=_player(), answer_delay_s=0.0)
    game.on_frame(SetDifficulty(level=5), 0.0)
    return _asked(game, BINARY, 40)


def test_binary_answers_are_seeded_and_never_same() -> None:
    runs = {seed: _near_band(seed) for seed in range(3)}
    assert all(set(answers) == {"harder", "easier"} for answers in runs.values())
    assert _near_band(1) == runs[1]  # the game's own generator: reproducible
    assert len({tuple(answers) for answers in runs.values()}) == 3  # and seeded


def test_binary_answers_in_a_session_leave_the_table_alone() -> None:
    for seed in range(3):
        answers, frames = _session(seed, BINARY)
        assert "same" not in answers and _session(seed, BINARY) == (answers, frames)
        # one uniform per answer, as with three options: the balls are the same either way
        assert frames == _session(seed, None)[1]


def test_binary_answer_splits_by_the_odds() -> None:
    rng = np.random.default_rng(0)
    probs = {"harder": 0.1, "same": 0.6, "easier": 0.3}
    draws = [binary_answer(probs, rng) for _ in range(4000)]
    assert abs(draws.count("harder") / 4000 - 0.25) < 4.0 * math.sqrt(0.25 * 0.75 / 4000)
    # only "same" possible: no direction to prefer, both come up
    only_same = {"harder": 0.0, "same": 1.0, "easier": 0.0}
    assert {binary_answer(only_same, rng) for _ in range(50)} == {"harder", "easier"}
