"""A family of simulated people: models that differ in structure, not only in parameters.

The population presets (:mod:`common.sim.populations`) say how individuals of one
model vary; every one of them is a *typical responder* whose heart rate, skin
conductance, breathing and skin temperature all move with arousal, whose band is
one reference level wide and whose answers are unbiased. Real people are not like
that: some do not respond in a signal at all, some respond the other way, skin
conductance habituates over a session, answers lean to one side, performance at a
level is not what the person feels. An estimator trained on one model, or an RL
prior drawn from it, is only tested by people drawn from *other* models.

A :class:`Model` changes the structural parameters of a drawn person
(:class:`~common.sim.subject.SubjectParams`: ``band``, the ``*_gain`` of each
signal, ``eda_habituation_per_min``, ``answer_bias``, ``answer_noise``,
``perf_shift``, learning and fatigue rates), with its own seeded draws.

======================  ===========================================================
model                   what differs from the reference
======================  ===========================================================
``reference``           nothing (the presets as they are)
``hr_nonresponder``     heart rate, HRV and breathing barely move (gains 0-0.25)
``eda_nonresponder``    skin conductance barely moves (gain 0-0.2)
``eda_habituating``     the skin-conductance response fades, 10-30 %/min of play
``inverted_temp``       skin temperature rises with arousal (gain -1.5 .. -0.5)
``flat``                no signal responds (every gain 0-0.2)
``biased_answers``      the answers lean to one side by 0.4-1.0 reference levels
``noisy_answers``       lapses and soft answers (noise 0.25-0.45)
``perf_mismatch``       performance as if 0.8-1.6 levels harder or easier than felt
``narrow_band``         a band of 0.5-0.8 reference levels
``wide_band``           a band of 1.3-1.8 reference levels
``fast_changing``       learns and tires three times faster
``mixed``               each of the above traits with probability 0.3, independently
======================  ===========================================================

:data:`TRAINING_MODELS` are the models the packaged estimator and the RL prior may
be trained on; :data:`HELD_OUT_MODELS` are never used for training or tuning and are
what the closed-loop evaluation reports on (``mimics evaluate-loop --family``).

Pure and seeded: numpy and msgspec.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import msgspec
import numpy as np

from common.sim.subject import SubjectParams, sample_subject

__all__ = [
    "HELD_OUT_MODELS",
    "MODELS",
    "TRAINING_MODELS",
    "Model",
    "get_model",
    "sample_person",
]

Change = dict[str, float]


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _sign(rng: np.random.Generator) -> float:
    return 1.0 if rng.random() < 0.5 else -1.0


def _hr_nonresponder(rng: np.random.Generator, p: SubjectParams) -> Change:
    g = _u(rng, 0.0, 0.25)
    return {"hr_gain": g, "hrv_gain": g, "resp_gain": _u(rng, 0.0, 0.25)}


def _eda_nonresponder(rng: np.random.Generator, p: SubjectParams) -> Change:
    return {"eda_gain": _u(rng, 0.0, 0.2)}


def _eda_habituating(rng: np.random.Generator, p: SubjectParams) -> Change:
    return {"eda_habituation_per_min": _u(rng, 0.1, 0.3)}


def _inverted_temp(rng: np.random.Generator, p: SubjectParams) -> Change:
    return {"temp_gain": _u(rng, -1.5, -0.5)}


def _flat(rng: np.random.Generator, p: SubjectParams) -> Change:
    names = ("hr_gain", "hrv_gain", "eda_gain", "resp_gain", "temp_gain")
    return {n: _u(rng, 0.0, 0.2) for n in names}


def _biased_answers(rng: np.random.Generator, p: SubjectParams) -> Change:
    return {"answer_bias": _sign(rng) * _u(rng, 0.4, 1.0)}


def _noisy_answers(rng: np.random.Generator, p: SubjectParams) -> Change:
    return {"answer_noise": _u(rng, 0.25, 0.45)}


def _perf_mismatch(rng: np.random.Generator, p: SubjectParams) -> Change:
    return {"perf_shift": _sign(rng) * _u(rng, 0.8, 1.6)}


def _narrow_band(rng: np.random.Generator, p: SubjectParams) -> Change:
    return {"band": _u(rng, 0.5, 0.8)}


def _wide_band(rng: np.random.Generator, p: SubjectParams) -> Change:
    return {"band": _u(rng, 1.3, 1.8)}


def _fast_changing(rng: np.random.Generator, p: SubjectParams) -> Change:
    return {
        "learning_rate_per_min": min(10.0, 3.0 * p.learning_rate_per_min),
        "fatigue_rate_per_min": min(10.0, 3.0 * p.fatigue_rate_per_min),
    }


_TRAITS: dict[str, Callable[[np.random.Generator, SubjectParams], Change]] = {
    "hr_nonresponder": _hr_nonresponder,
    "eda_nonresponder": _eda_nonresponder,
    "eda_habituating": _eda_habituating,
    "inverted_temp": _inverted_temp,
    "flat": _flat,
    "biased_answers": _biased_answers,
    "noisy_answers": _noisy_answers,
    "perf_mismatch": _perf_mismatch,
    "narrow_band": _narrow_band,
    "wide_band": _wide_band,
    "fast_changing": _fast_changing,
}


def _mixed(rng: np.random.Generator, p: SubjectParams) -> Change:
    change: Change = {}
    for name, trait in _TRAITS.items():  # a fixed order: one seed, one person
        # every trait draws, taken or not, so that one trait never shifts another's draws
        drawn = trait(rng, p)
        if rng.random() < 0.3 and not (name == "wide_band" and "band" in change):
            change.update(drawn)
    return change


@dataclass(frozen=True, slots=True)
class Model:
    """One member of the family: its name and how it changes a drawn person."""

    name: str
    change: Callable[[np.random.Generator, SubjectParams], Change]

    def apply(self, params: SubjectParams, rng: np.random.Generator) -> SubjectParams:
        """``params`` with this model's structure (drawn from ``rng``)."""
        return msgspec.structs.replace(params, model=self.name, **self.change(rng, params))


MODELS: dict[str, Model] = {
    "reference": Model("reference", lambda rng, p: {}),
    **{name: Model(name, fn) for name, fn in _TRAITS.items()},
    "mixed": Model("mixed", _mixed),
}
#: what the packaged estimator's training set and the RL prior may draw from
TRAINING_MODELS: tuple[str, ...] = (
    "reference", "hr_nonresponder", "eda_habituating", "noisy_answers", "wide_band",
)  # fmt: skip
#: never used for training or tuning: what the closed-loop evaluation reports on
HELD_OUT_MODELS: tuple[str, ...] = tuple(m for m in MODELS if m not in TRAINING_MODELS)


def get_model(name: str) -> Model:
    """The model called ``name`` (ValueError naming the known ones otherwise)."""
    try:
        return MODELS[name]
    except KeyError:
        raise ValueError(f"unknown model {name!r}; known: {', '.join(MODELS)}") from None


def sample_person(
    model: str,
    population: str,
    rng: np.random.Generator | int | None = None,
    *,
    levels: tuple[int, int] = (1, 10),
    subject: str | None = None,
) -> SubjectParams:
    """One person of ``population`` drawn from ``model``: the preset's draw, then the
    model's structure, both from ``rng`` (a seed gives the same person every time)."""
    m = get_model(model)
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)
    return m.apply(sample_subject(population, rng, levels=levels, subject=subject), rng)
