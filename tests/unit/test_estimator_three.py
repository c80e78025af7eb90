"""Three-state estimation: 3-label datasets, 3-class LOSO tables and JSON, 3-class
models, the three-state verdict and ada learning "same"."""

from __future__ import annotations

import argparse
import io
import json
import math
from typing import Any

import numpy as np
import pytest

from services.offline.simulate_dataset import SimConfig, _draw_answer, simulate_dataset
from services.state_estimator import evaluate as ev
from services.state_estimator.ada import AdaController, signed_strength
from services.state_estimator.dataset import ALL_LABELS, LABELS, Dataset
from services.state_estimator.methods import load_model, make
from services.state_estimator.variables import ALL_NAMES, GROUPS
from services.state_estimator.verdict import (
    THREE_STATE_STRENGTH,
    is_three_state,
    state_of,
    verdict,
)

PERF = [ALL_NAMES.index(n) for n in GROUPS["performance"]]
SAME_SEED = 2  # a seed whose short simulation holds "same" answers
SIGN = {"easier": -1.0, "same": 0.0, "harder": 1.0}


def three_label_dataset(n_subjects: int = 5, periods: int = 9, separation: float = 4.0,
                        seed: int = 0) -> Dataset:  # fmt: skip
    """Answers easier / same / harder in turn; the three percentages of the performance
    group sit at −, 0, + ``separation`` SDs; everything else is noise."""
    rng = np.random.default_rng(seed)
    X, y, subject, period = [], [], [], []
    for i in range(n_subjects):
        for p in range(periods):
            label = ("easier", "same", "harder")[p % 3]
            x = rng.standard_normal(len(ALL_NAMES))
            x[PERF[0]], x[PERF[1]] = i, p
            x[PERF[2:]] += SIGN[label] * separation
            X.append(x), y.append(label), subject.append(f"s{i}"), period.append(p)
    n = len(y)
    return Dataset(
        np.array(X),
        ALL_NAMES,
        np.array(y),
        np.array(subject),
        np.array(["healthy"] * n),
        np.array(period),
        np.zeros(n),
        np.zeros(n),
    )


def _parsers() -> tuple[argparse.ArgumentParser, argparse.ArgumentParser]:
    train, evaluate = argparse.ArgumentParser(), argparse.ArgumentParser()
    ev.add_arguments(train, evaluate)
    return train, evaluate


# ---------------------------------------------------------------------- datasets


def test_a_three_label_dataset_saves_and_loads_and_a_bad_label_is_named(tmp_path: Any) -> None:
    ds = three_label_dataset(2, 3)
    assert ds.labels == ALL_LABELS and LABELS == ("easier", "harder")
    back = Dataset.load(ds.save(tmp_path / "d.npz"))
    np.testing.assert_array_equal(back.y, ds.y)
    assert back.labels == ("easier", "harder", "same")
    with pytest.raises(ValueError, match="labels must be easier, harder, same, got \\['maybe'\\]"):
        Dataset(ds.X, ds.names, ["maybe"] * 6, ds.subject, ds.population, ds.period,
                ds.difficulty, ds.challenge)  # fmt: skip


def test_answers_are_drawn_from_two_or_three_probabilities() -> None:
    probs = {"easier": 0.2, "same": 0.5, "harder": 0.3}
    # binary: P(harder | not same) = 0.3 / 0.5, the formula of the study's protocol
    assert _draw_answer(probs, 0.59, "binary") == "harder"
    assert _draw_answer(probs, 0.61, "binary") == "easier"
    # three: cumulative in the order easier, same, harder
    assert [_draw_answer(probs, u, "three") for u in (0.1, 0.3, 0.69, 0.71, 0.999)] == [
        "easier", "same", "same", "harder", "harder"]  # fmt: skip
    assert SimConfig(answers="ternary").answers == "three"
    assert SimConfig().answers == "binary"
    with pytest.raises(ValueError, match="answers must be binary or three"):
        SimConfig(answers="four")


def test_a_three_answer_simulation_has_same_and_same_holds_the_level() -> None:
    ds = simulate_dataset(2, "healthy", seed=SAME_SEED, workers=1, rest_s=10.0, period_s=10.0,
                          n_periods=4, answers="three")  # fmt: skip
    assert set(ds.y.tolist()) <= set(ALL_LABELS) and "same" in ds.y.tolist()
    assert ds.info["config"]["answers"] == "three"
    held = 0
    for s in ds.subjects():
        rows = ds.of_subject(s)
        for k in range(len(rows) - 1):
            step = int(rows.difficulty[k + 1] - rows.difficulty[k])
            if rows.y[k] == "same":
                assert step == 0
                held += 1
            else:
                assert step * (1 if rows.y[k] == "harder" else -1) >= 0
    assert held


# ---------------------------------------------------------------------- evaluation


def test_three_class_loso_tables_and_json_pairwise_and_ovr(tmp_path: Any) -> None:
    ds = three_label_dataset()
    ds.save(tmp_path / "dataset.npz")
    _, parser = _parsers()
    for how in ("pairwise", "ovr"):
        out, err = io.StringIO(), io.StringIO()
        args = parser.parse_args(
            [
                str(tmp_path),
                "--methods",
                "lda,kalda",
                "--groups",
                "performance,haptics",
                "--no-progress",
                "--multiclass",
                how,
            ]
        )
        assert ev.evaluate_main(args, out=out, err=err) == 0
        text = out.getvalue()
        assert f"3 classes (easier, harder, same), {how} over the binary" in text
        assert "chance 33.3 % balanced" in text and "recall of 'same', median" in text
        assert "best balanced accuracy" in text and "majority class" in text
        assert text.count("| LDA |") == 2 and "% / " in text  # accuracy / balanced
        out = io.StringIO()
        args = parser.parse_args([str(tmp_path), "--json", "--methods", "lda,kalda",
                                  "--groups", "performance", "--multiclass", how])  # fmt: skip
        assert ev.evaluate_main(args, out=out, err=err) == 0
        data = json.loads(out.getvalue())
        assert data["classes"] == ["easier", "harder", "same"] and data["multiclass"] == how
        for c in data["configurations"]:
            assert c["error"] is None and c["n"] == 45, c
            conf = c["confusion"]
            assert set(conf) == set(ALL_LABELS)
            assert sum(sum(row.values()) for row in conf.values()) == 45
            assert all(sum(conf[t].values()) == 15 for t in ALL_LABELS)
            # one-vs-rest asks a linear classifier to cut the middle class off both others:
            # worse than pairwise, still well above chance here
            floor = 0.8 if how == "pairwise" else 0.5
            assert c["accuracy"] > floor and c["balanced_accuracy"] > floor, c
            assert c["recall"]["same"] == conf["same"]["same"] / 15
            assert c["adaptive"] == (c["method"] == "kalda")


def test_the_adaptive_update_goes_through_the_wrapper() -> None:
    ds = three_label_dataset(4, 6, separation=1.0)
    updated = ev.leave_one_subject_out(ds, "kalda", group="performance")
    frozen = ev.leave_one_subject_out(ds, "kalda", group="performance", adaptive_update=False)
    assert updated.adaptive and updated.n == frozen.n == 24
    assert updated.confusion != frozen.confusion or updated.correct != frozen.correct


def test_a_binary_evaluation_reports_no_classes_and_the_same_tables() -> None:
    ds = three_label_dataset()
    binary = ds.rows(ds.y != "same")
    result = ev.evaluate(binary, ["lda"], ["performance"], [False])
    assert "classes" not in result.info
    text = ev.render_tables(result)
    assert "balanced" not in text and "% / " not in text
    s = result.scores[0]
    assert set(s.confusion) == {"easier", "harder"}


# ---------------------------------------------------------------------- models


def test_train_saves_a_three_class_model_that_loads_and_adapts(tmp_path: Any) -> None:
    ds = three_label_dataset()
    ds.save(tmp_path / "dataset.npz")
    parser, _ = _parsers()
    for how, cls in (("pairwise", "Pairwise"), ("ovr", "OneVsRest")):
        path = tmp_path / f"{how}.npz"
        args = parser.parse_args(
            [
                str(tmp_path),
                "--method",
                "kalda",
                "--vote",
                "--group",
                "performance",
                "--out",
                str(path),
                "--multiclass",
                how,
            ]
        )
        out = io.StringIO()
        assert ev.train_main(args, out=out) == 0
        assert f"3 classes {how}" in out.getvalue()
        loaded = load_model(path)
        est = loaded.estimator
        assert type(est).__name__ == cls and is_three_state(est)
        assert loaded.meta["classes"] == ["easier", "harder", "same"]
        assert loaded.meta["multiclass"] == how
        X = ds.select("performance").X
        assert np.mean(est.predict(X) == ds.y) > 0.9
        est.partial_fit(X[:3], ds.y[:3])  # KALDA adapts through the wrapper


# ---------------------------------------------------------------------- the verdict


def test_the_three_state_verdict_holds_on_same_and_steps_otherwise() -> None:
    ds = three_label_dataset()
    X = ds.select("performance").X
    for how in ("pairwise", "ovr"):
        model = make("lda", n_classes=3, multiclass=how).fit(X, ds.y)
        for k, (label, state, delta) in enumerate((("easier", "too_hard", -1),
                                                   ("same", "suitable", 0),
                                                   ("harder", "too_easy", 1))):  # fmt: skip
            v = verdict(model, X[k])
            assert (v.label, state_of(v), v.delta) == (label, state, delta), (how, v)
            assert v.decided and len(v.scores) == 3
            scores = dict(zip(model.classes_.tolist(), v.scores, strict=True))
            assert v.decision == pytest.approx(scores["harder"] - scores["easier"])
            assert signed_strength(v) == pytest.approx(delta * THREE_STATE_STRENGTH)
    # a binary model's verdict is as it was: no label, no scores
    binary = ds.rows(ds.y != "same")
    model = make("lda").fit(binary.select("performance").X, binary.y)
    v = verdict(model, X[2])
    assert v.label == "" and v.scores == () and v.delta == 1 and state_of(v) == "too_easy"
    assert math.isnan(v.confidence)


def test_ada_learns_same_with_a_three_state_model_only() -> None:
    ds = three_label_dataset()
    X = ds.select("performance").X
    three = AdaController(make("kalda", n_classes=3).fit(X, ds.y), (1, 7))
    assert three.learn(X[1], "same") and three.updates == 1
    binary = ds.rows(ds.y != "same")
    two = AdaController(make("kalda").fit(binary.select("performance").X, binary.y), (1, 7))
    assert not two.learn(X[1], "same") and two.updates == 0
    assert two.learn(X[0], "easier")
    move = three.period(4, three.classify(X[1]), "same", X[1])
    assert move.strength == 0.0 and move.learned
