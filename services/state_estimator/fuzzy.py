"""Arousal, valence and effort of a period by Mamdani fuzzy inference (the study's §4.4).

Pure (numpy only). After Mandryk & Atkins (2007), three small fuzzy systems read a task
period's features relative to the person's own reference and give:

==========  ==========  ========================================================
output      range       inputs (relative to the person's reference)
==========  ==========  ========================================================
arousal     [0, 1]      skin conductance level change (%), breathing-rate change
valence     [-1, 1]     breathing-rate change, skin-temperature change
effort      [0, 1]      mean hand force change (%), mean hand speed change (%)
==========  ==========  ========================================================

Physiological inputs are relative to the latest rest period (the baseline the
estimator already keeps); the haptic inputs are relative to the session's first task
period with valid haptic features, since the robot records no rest. Every membership
function, rule and universe is in :data:`AROUSAL`, :data:`VALENCE` and :data:`EFFORT`
and in the README ("Fuzzy arousal, valence and effort").

Inference (Mamdani): the membership of each input in each of its terms (piecewise
linear, its breakpoints on the input's universe grid); a rule fires with the minimum of
its antecedents' memberships (AND = min); each output term is cut at the maximum firing
of the rules that conclude it (implication = min, aggregation = max); the crisp output
is the centroid of the aggregate on the output's universe grid. The aggregate is the
piecewise-linear function through the grid points and the points where each output
term crosses its cut level, and its centroid is exact for that function: this is what
scikit-fuzzy's ``ControlSystemSimulation`` computes, and a test checks that the two
agree to 1e-9 on random inputs (they do to ~5e-15). An input outside its universe counts
as the universe's edge (scikit-fuzzy's ``clip_to_bounds``).

Validity: an output needs every one of its inputs. An input that is missing (its family
did not arrive, no rest baseline, no robot so no haptic family), flagged invalid or not
finite makes that output NaN with its flag False; the other outputs are unaffected.
Nothing is guessed.

Why our own ~250 lines of numpy and not scikit-fuzzy: speed and weight. One online step
(the inputs and the three systems) took 0.14 ms against 21 ms for scikit-fuzzy 0.5's
``ControlSystemSimulation`` on the same universes, terms and rules, ~150x
(``tests/bench/fuzzy_step.py``, medians of 15 interleaved runs, 200 periods, on the
2-core VM under a load of ~4; the two agreed to 4e-15). Once a period that is nothing
either way, but scikit-fuzzy would be a product dependency that pulls networkx and
packaging without declaring them (0.5), builds a rule graph per system and runs Python
loops over the universe in its centroid, for what is a few interpolations and one
integral. scikit-fuzzy stays a test-only reference (pyproject's ``test`` extras).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from common.messages import FeatureVector

__all__ = [
    "AROUSAL",
    "EFFORT",
    "INPUT_NAMES",
    "OUTPUT_NAMES",
    "SYSTEMS",
    "VALENCE",
    "FuzzyEstimate",
    "FuzzyEstimator",
    "Mamdani",
    "Rule",
    "Term",
    "Variable",
    "fuzzy_inputs",
]


# -- the engine -------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Term:
    """A linguistic term: a piecewise-linear membership through ``(xp[i], fp[i])``.

    ``xp`` strictly increasing inside the variable's universe; ``fp`` in [0, 1]. Left of
    ``xp[0]`` the membership is ``fp[0]``, right of ``xp[-1]`` it is ``fp[-1]`` (so a
    shoulder is a term whose first or last value is 1).
    """

    name: str
    xp: tuple[float, ...]
    fp: tuple[float, ...]

    def __call__(self, x: np.ndarray | float) -> np.ndarray:
        return np.interp(x, self.xp, self.fp)

    def at(self, x: float) -> float:
        """The membership of one value (the same as ``self(x)``, without numpy)."""
        xp, fp = self.xp, self.fp
        if x <= xp[0]:
            return fp[0]
        for x0, x1, f0, f1 in zip(xp[:-1], xp[1:], fp[:-1], fp[1:], strict=True):
            if x <= x1:
                return f0 + (f1 - f0) * (x - x0) / (x1 - x0)
        return fp[-1]


@dataclass(frozen=True, slots=True)
class Variable:
    """A fuzzy variable: its universe ``lo..hi`` on a grid of ``step`` and its terms."""

    name: str
    unit: str
    lo: float
    hi: float
    step: float
    terms: tuple[Term, ...]
    grid: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (self.hi > self.lo and self.step > 0):
            raise ValueError(f"{self.name}: universe {self.lo}..{self.hi} step {self.step}")
        n = round((self.hi - self.lo) / self.step)
        if not math.isclose(self.lo + n * self.step, self.hi, abs_tol=1e-9 * self.step):
            raise ValueError(f"{self.name}: the step {self.step} does not divide the universe")
        grid = np.round(self.lo + self.step * np.arange(n + 1), 12)
        object.__setattr__(self, "grid", grid)
        names = [t.name for t in self.terms]
        if len(set(names)) != len(names) or not names:
            raise ValueError(f"{self.name}: terms must be named and unique, got {names}")
        for t in self.terms:
            xp, fp = np.asarray(t.xp, float), np.asarray(t.fp, float)
            if len(xp) != len(fp) or len(xp) < 2 or np.any(np.diff(xp) <= 0):
                raise ValueError(f"{self.name}.{t.name}: breakpoints must increase")
            if np.any((fp < 0) | (fp > 1)) or xp[0] < self.lo or xp[-1] > self.hi:
                raise ValueError(f"{self.name}.{t.name}: outside the universe or [0, 1]")
            k = (xp - self.lo) / self.step  # on the grid: its interpolation is the term itself
            if not np.allclose(k, np.round(k), rtol=0.0, atol=1e-6):
                raise ValueError(f"{self.name}.{t.name}: breakpoints off the grid {xp}")
        if np.any(self.memberships(self.grid).max(axis=0) <= 0):
            raise ValueError(f"{self.name}: the terms leave part of the universe uncovered")

    def index(self, term: str) -> int:
        for i, t in enumerate(self.terms):
            if t.name == term:
                return i
        raise ValueError(f"{self.name} has no term {term!r}; it has {[t.name for t in self.terms]}")

    def membership_values(self, x: float) -> list[float]:
        """Each term's membership of one value (clipped to the universe), in plain floats."""
        x = min(max(x, self.lo), self.hi)
        return [t.at(x) for t in self.terms]

    def memberships(self, x: np.ndarray | float) -> np.ndarray:
        """``(n_terms, ...)``: each term's membership of ``x`` (clipped to the universe)."""
        xc = np.clip(x, self.lo, self.hi)
        return np.stack([t(xc) for t in self.terms])


@dataclass(frozen=True, slots=True)
class Rule:
    """``IF input_0 IS when[0] AND input_1 IS when[1] … THEN output IS then``."""

    when: tuple[str, ...]
    then: str


class Mamdani:
    """One Mamdani system: inputs, one output, a complete table of AND rules.

    Parameters
    ----------
    inputs : sequence of Variable
    output : Variable
    rules : sequence of Rule
        One rule for every combination of input terms (checked), so that some rule
        fires wherever the inputs are.
    """

    def __init__(self, inputs: Sequence[Variable], output: Variable, rules: Sequence[Rule]):
        self.inputs = tuple(inputs)
        self.output = output
        self.rules = tuple(rules)
        idx = []
        for r in self.rules:
            if len(r.when) != len(self.inputs):
                raise ValueError(f"rule {r} needs one term per input")
            idx.append([v.index(t) for v, t in zip(self.inputs, r.when, strict=True)])
        self._when = np.asarray(idx, dtype=np.intp)  # (n_rules, n_inputs)
        self._then = np.asarray([output.index(r.then) for r in self.rules], dtype=np.intp)
        combos = {tuple(row) for row in self._when.tolist()}
        n_combos = math.prod(len(v.terms) for v in self.inputs)
        if len(combos) != len(self.rules) or len(combos) != n_combos:
            raise ValueError(f"the rules must cover each of the {n_combos} combinations once")
        self._rules = tuple(zip(map(tuple, idx), self._then.tolist(), strict=True))
        self._grid = output.grid
        self._mf = output.memberships(output.grid)  # (n_terms, n_grid)
        g = self._grid
        self._w1 = 2 * g[:-1] + g[1:]  # the moment's weights of a segment's two ends
        self._w2 = g[:-1] + 2 * g[1:]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.inputs)

    def cuts(self, x: Sequence[float]) -> list[float]:
        """Each output term's cut level: the largest firing of the rules concluding it."""
        mu = [v.membership_values(float(xi)) for v, xi in zip(self.inputs, x, strict=True)]
        cut = [0.0] * len(self.output.terms)
        for when, then in self._rules:
            f = 1.0
            for m, t in zip(mu, when):  # noqa: B905 (checked in __init__)
                if m[t] < f:
                    f = m[t]
            if f > cut[then]:
                cut[then] = f
        return cut

    def __call__(self, x: Sequence[float]) -> float:
        """The crisp output for the inputs ``x`` (NaN if any is not finite)."""
        if len(x) != len(self.inputs):
            raise ValueError(f"expected {len(self.inputs)} inputs, got {len(x)}")
        if not all(math.isfinite(float(v)) for v in x):
            return math.nan
        return self.defuzzify(self.cuts(x))

    def defuzzify(self, cut: Sequence[float]) -> float:
        """The centroid of the output terms, each cut at ``cut`` and aggregated by max.

        The aggregate is piecewise linear between the grid points and the points where
        a term crosses its cut (scikit-fuzzy's nodes); its area and moment are summed
        over the grid's segments at once, then the few segments holding such a crossing
        are replaced by their pieces.
        """
        out, grid, step = self.output, self._grid, self.output.step
        c = np.asarray(cut, dtype=float)
        y = np.minimum(c[:, None], self._mf).max(axis=0)
        area = step * (float(y.sum()) - 0.5 * float(y[0] + y[-1]))
        # ∫ x y dx over a segment (x1, x2): h/6 (y1 (2 x1 + x2) + y2 (x1 + 2 x2))
        moment = step / 6.0 * float(self._w1 @ y[:-1] + self._w2 @ y[1:])
        pieces: dict[int, list[float]] = {}
        for ck, t in zip(cut, out.terms, strict=True):
            if ck <= 0.0:
                continue
            for x0, x1, f0, f1 in zip(t.xp[:-1], t.xp[1:], t.fp[:-1], t.fp[1:], strict=True):
                if min(f0, f1) < ck < max(f0, f1):
                    xc = x0 + (ck - f0) * (x1 - x0) / (f1 - f0)
                    i = min(max(int((xc - out.lo) // step), 0), len(grid) - 2)
                    if grid[i] < xc < grid[i + 1]:
                        pieces.setdefault(i, []).append(xc)
        for i, xs in pieces.items():
            a, b = float(grid[i]), float(grid[i + 1])
            ya, yb = float(y[i]), float(y[i + 1])
            area -= step * (ya + yb) / 2.0
            moment -= step * (ya * (2 * a + b) + yb * (a + 2 * b)) / 6.0
            nodes = [a, *sorted(xs), b]
            vals = [ya, *(max(min(ck, t.at(x)) for ck, t in zip(cut, out.terms, strict=True))
                          for x in nodes[1:-1]), yb]  # fmt: skip
            for x1, x2, y1, y2 in zip(nodes[:-1], nodes[1:], vals[:-1], vals[1:], strict=True):
                h = x2 - x1
                area += h * (y1 + y2) / 2.0
                moment += h * (y1 * (2 * x1 + x2) + y2 * (x1 + 2 * x2)) / 6.0
        if area <= 1e-12 * (out.hi - out.lo):
            return math.nan  # no rule fired (cannot happen with covering terms)
        return moment / area


# -- the three systems ------------------------------------------------------------------


def _three(a: float, b: float, c: float, names: tuple[str, str, str]) -> tuple[Term, ...]:
    """Three terms: a left shoulder to ``b``, a triangle ``a, b, c``, a right shoulder."""
    return (
        Term(names[0], (a, b), (1.0, 0.0)),
        Term(names[1], (a, b, c), (0.0, 1.0, 0.0)),
        Term(names[2], (b, c), (0.0, 1.0)),
    )


def _table(inputs: tuple[Variable, Variable], table: Sequence[Sequence[str]]) -> tuple[Rule, ...]:
    """Rules from a table: row = the first input's term, column = the second's."""
    a, b = inputs
    return tuple(
        Rule((ta.name, tb.name), table[i][j])
        for i, ta in enumerate(a.terms)
        for j, tb in enumerate(b.terms)
    )


LEVELS = ("low", "medium", "high")

SCL = Variable("scl_change_pct", "%", -50.0, 150.0, 1.0,
               _three(0.0, 20.0, 50.0, LEVELS))  # fmt: skip
RESP = Variable("resp_change_bpm", "1/min", -10.0, 15.0, 0.1,
                _three(0.0, 3.0, 6.0, LEVELS))  # fmt: skip
TEMP = Variable("temp_change_c", "degC", -2.0, 2.0, 0.01,
                _three(-0.3, 0.0, 0.3, ("falls", "steady", "rises")))  # fmt: skip
FORCE = Variable("force_change_pct", "%", -100.0, 200.0, 1.0,
                 _three(-20.0, 0.0, 20.0, ("less", "same", "more")))  # fmt: skip
SPEED = Variable("speed_change_pct", "%", -100.0, 200.0, 1.0,
                 _three(-20.0, 0.0, 20.0, ("less", "same", "more")))  # fmt: skip

UNIT_OUT = (
    Term("low", (0.0, 0.5), (1.0, 0.0)),
    Term("medium", (0.0, 0.5, 1.0), (0.0, 1.0, 0.0)),
    Term("high", (0.5, 1.0), (0.0, 1.0)),
)
AROUSAL_OUT = Variable("arousal", "", 0.0, 1.0, 0.01, UNIT_OUT)
EFFORT_OUT = Variable("effort", "", 0.0, 1.0, 0.01, UNIT_OUT)
VALENCE_OUT = Variable("valence", "", -1.0, 1.0, 0.01, (
    Term("negative", (-1.0, 0.0), (1.0, 0.0)),
    Term("neutral", (-1.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
    Term("positive", (0.0, 1.0), (0.0, 1.0)),
))  # fmt: skip

#: arousal rises with either input; neither alone makes it high (rows: SCL low..high)
AROUSAL = Mamdani((SCL, RESP), AROUSAL_OUT, _table((SCL, RESP), (
    ("low", "low", "medium"),
    ("low", "medium", "high"),
    ("medium", "high", "high"),
)))  # fmt: skip
#: engagement without strain is positive, strain negative (rows: breathing low..high,
#: columns: temperature falls, steady, rises)
VALENCE = Mamdani((RESP, TEMP), VALENCE_OUT, _table((RESP, TEMP), (
    ("negative", "neutral", "neutral"),
    ("neutral", "positive", "positive"),
    ("negative", "negative", "neutral"),
)))  # fmt: skip
#: effort rises with force and with speed (rows: force less..more)
EFFORT = Mamdani((FORCE, SPEED), EFFORT_OUT, _table((FORCE, SPEED), (
    ("low", "low", "medium"),
    ("low", "medium", "high"),
    ("medium", "high", "high"),
)))  # fmt: skip

SYSTEMS: Mapping[str, Mamdani] = {"arousal": AROUSAL, "valence": VALENCE, "effort": EFFORT}
OUTPUT_NAMES: tuple[str, ...] = tuple(SYSTEMS)
INPUT_NAMES: tuple[str, ...] = (
    "scl_change_pct", "resp_change_bpm", "temp_change_c", "force_change_pct",
    "speed_change_pct",
)  # fmt: skip


# -- from a period's features to the inputs, and the estimate ----------------------------


def _value(fv: FeatureVector | None, name: str) -> float:
    """A valid, finite feature of ``fv`` or NaN (missing vector, name, flag or value)."""
    if fv is None:
        return math.nan
    try:
        i = fv.names.index(name)
    except ValueError:
        return math.nan
    v = float(fv.values[i])
    return v if fv.valid[i] and math.isfinite(v) else math.nan


def _pct(value: float, ref: float) -> float:
    return 100.0 * (value - ref) / ref if ref > 0 else math.nan


def fuzzy_inputs(
    physio: FeatureVector | None,
    rest: FeatureVector | None,
    haptic: FeatureVector | None,
    haptic_ref: FeatureVector | None,
) -> dict[str, float]:
    """The five inputs of a period, :data:`INPUT_NAMES` (NaN where not available).

    Parameters
    ----------
    physio, rest : FeatureVector or None
        ``physio`` features of the task period and of the rest baseline.
    haptic, haptic_ref : FeatureVector or None
        ``haptic`` features of the period and of the person's reference period.

    Returns
    -------
    dict
        ``scl_change_pct`` = 100 (SCL − SCL_rest) / SCL_rest (``scl_mean_us``);
        ``resp_change_bpm`` = breathing rate − its rest value (``resp_rate_mean_bpm``);
        ``temp_change_c`` = skin temperature − its rest value (``temp_mean_c``);
        ``force_change_pct``, ``speed_change_pct`` = 100 (x − x_ref) / x_ref of
        ``force_mean_n`` and ``velocity_mean_ms``.
    """
    force, speed = _value(haptic, "force_mean_n"), _value(haptic, "velocity_mean_ms")
    return {
        "scl_change_pct": _pct(_value(physio, "scl_mean_us"), _value(rest, "scl_mean_us")),
        "resp_change_bpm": _value(physio, "resp_rate_mean_bpm")
        - _value(rest, "resp_rate_mean_bpm"),
        "temp_change_c": _value(physio, "temp_mean_c") - _value(rest, "temp_mean_c"),
        "force_change_pct": _pct(force, _value(haptic_ref, "force_mean_n")),
        "speed_change_pct": _pct(speed, _value(haptic_ref, "velocity_mean_ms")),
    }


@dataclass(frozen=True, slots=True)
class FuzzyEstimate:
    """Arousal [0, 1], valence [-1, 1] and effort [0, 1] of a period (NaN: invalid)."""

    arousal: float
    valence: float
    effort: float
    inputs: dict[str, float]

    @property
    def valid(self) -> tuple[bool, bool, bool]:
        return (
            math.isfinite(self.arousal),
            math.isfinite(self.valence),
            math.isfinite(self.effort),
        )


class FuzzyEstimator:
    """The three systems applied to a period's inputs (stateless; see the module docstring)."""

    systems: Mapping[str, Mamdani] = SYSTEMS

    def estimate(self, inputs: Mapping[str, float]) -> FuzzyEstimate:
        """The estimate for ``inputs`` (a mapping with :data:`INPUT_NAMES`; NaN = missing)."""
        out = {}
        for name, system in self.systems.items():
            x = [float(inputs.get(n, math.nan)) for n in system.names]
            out[name] = system(x)
        return FuzzyEstimate(inputs=dict(inputs), **out)
