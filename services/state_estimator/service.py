"""The state estimator shell: per period, the feature families → a verdict.

It owns no algorithm. For each task period (``PeriodStart`` … ``PeriodEnd`` on
``game/events``) it collects the physiological features of the period and of the
last rest (``features/physio``), the haptic variables of the period
(``features/haptic``) and the performance of the period — the game's, from the bridge
(``features/performance``), or else the robot's period aggregate of ``haptics/trial``
(``trial = -1``: catching and placing efficiency) — builds the 33 variables
(:func:`~services.state_estimator.variables.period_variables`), and classifies the
model's variables with the loaded model. A model of the gait station's variables
(:func:`~services.state_estimator.variables.is_gait`) gets the gait station's row
instead (:func:`~services.state_estimator.variables.gait_period_variables`): the level
played (``PeriodStart.difficulty``), the period's and the rest's ``features/physio``, the
period's ``features/gait`` and, when the model uses ``d_hr_residual_bpm``, the period's
and the rest's heart-rate residual (``features/hr_model``, computed here); it waits for
no haptic family, and an arm model waits for no gait. Either way:

- ``state/<name>``: a ``UserState``: ``too_easy`` (the model says the subject would
  answer "harder") or ``too_hard`` ("easier"), with the decision value, the weighted
  votes of a vote model, and ``difficulty_delta`` ±1 (0 when a vote is too close to
  call: :func:`~services.state_estimator.verdict.hold_or_step`); ``unknown`` with the reason when
  it cannot classify. A three-state model (trained on harder / same / easier) says
  ``too_hard``, ``suitable`` or ``too_easy`` instead (``classes`` in that order),
  ``suitable`` with ``difficulty_delta`` 0 (the level holds), the other two ±1; its
  decision is score(harder) − score(easier) (:mod:`~services.state_estimator.verdict`);
- ``state/compact``: the few numbers the RL agent observes, with the person's band
  estimate (``band_mean``, ``band_sd``, ``p_in_band``);
- ``command/difficulty`` (when ``controller = "ada"``): the next level;
- ``state/fuzzy`` (unless ``fuzzy = false``): a ``FuzzyState``, the period's arousal,
  valence and effort by Mamdani fuzzy inference (:mod:`~services.state_estimator.fuzzy`),
  once the physiology of the period, the rest baseline and the haptic family are in (or
  at the deadline, NaN where an input is missing). A failure there is logged and
  counted (``fuzzy_failed``), never fatal, and never delays the verdict;
- ``features/hr_model`` (when ``hr_model_path`` names a model of ``mimics hr-model fit
  --out``): per rest and task period, once its ``features/physio`` and ``features/gait``
  are in, the heart rate the model predicts from the period's mean speed and power
  (:class:`~services.state_estimator.hr_model.SessionHrModel`, the session's measured
  resting heart rate in place of the file's) and the residual, the recorded mean heart
  rate minus the predicted one (:meth:`StateEstimator._hr_arrived`).

It classifies as soon as every family the model needs has arrived, or at the deadline
(``deadline_s`` after ``PeriodEnd``) with what is there: a weighted-vote model votes
with the variables that are valid; a multivariate model needs all of its variables.
Then it waits for the person's answer to the period (``PreferenceAnswer``, at most
``answer_wait_s``) and the session's :class:`~services.state_estimator.ada.AdaController`
fuses verdict and answer into the person's band estimate, learns from the answer (an
adaptive model: KALDA, ADIM, or a vote of them, each voter from its own valid
variable) and chooses the next level. A period with neither a verdict nor an answer
gives no command. A new session (the rest period 0) starts a new person.
"""

from __future__ import annotations

import asyncio
import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from common import messages as m
from common.band import BandSettings, counts_of
from common.config import ConfigError
from common.service import Input, Output, Service
from services.state_estimator.ada import AdaController, ada_band
from services.state_estimator.fuzzy import INPUT_NAMES, FuzzyEstimator, fuzzy_inputs
from services.state_estimator.hr_model import SessionHrModel
from services.state_estimator.settings import EstimatorSettings, model_file
from services.state_estimator.variables import (
    ALL_NAMES,
    GAIT_NAMES,
    GAIT_VARIABLES,
    HAPTIC_NAMES,
    HR_RESIDUAL,
    PERFORMANCE_NAMES,
    PHYSIO_REL_NAMES,
    Performance,
    PeriodRow,
    gait_period_variables,
    is_gait,
    period_variables,
)
from services.state_estimator.verdict import (
    THREE_CLASSES,
    Verdict,
    check_answer_classes,
    is_three_state,
    is_vote,
    state_of,
    verdict,
)

log = logging.getLogger("mimics.state_estimator")

CLASSES = ["too_hard", "too_easy"]
COMPACT_NAMES = [
    "decision", "state", "difficulty", "caught_pct", "caught_placed_pct",
    "d_mean_hr_bpm", "d_scl_mean_us", "band_mean", "band_sd", "p_in_band", "balls",
    "strength",
]  # fmt: skip


FAMILIES = ("physio", "rest", "haptic", "performance", "gait", "hr_model")


def _families_of(names: list[str]) -> set[str]:
    """Which inputs a model of these variables waits for (``level``, ``difficulty`` and
    ``period`` come with PeriodStart; ``hr_model``: the period's and the rest's residual)."""
    need: set[str] = set()
    if any(n in PHYSIO_REL_NAMES for n in names):
        need |= {"physio", "rest"}
    if any(n in HAPTIC_NAMES for n in names):
        need.add("haptic")
    if any(n in PERFORMANCE_NAMES[2:] for n in names):
        need.add("performance")
    if any(n in GAIT_NAMES for n in names):
        need.add("gait")
    if HR_RESIDUAL in names:
        need.add("hr_model")
    return need


@dataclass(slots=True)
class _Period:
    """What has arrived for one period."""

    period: int
    difficulty: int
    ended_at: float | None = None  # monotonic time of PeriodEnd
    physio: m.FeatureVector | None = None
    haptic: m.FeatureVector | None = None
    aggregate: m.TrialParameters | None = None  # the robot's period aggregate
    game: m.FeatureVector | None = None  # the game's performance (the bridge), preferred
    gait: m.FeatureVector | None = None  # the gait station's features/gait, period window
    hr: m.FeatureVector | None = None  # its features/hr_model (computed here)
    done: bool = False  # classified (or found unknown)
    x: np.ndarray | None = field(default=None, repr=False)  # the model's row, NaN invalid
    row: PeriodRow | None = field(default=None, repr=False)
    verdict: Verdict | None = None
    classified_at: float | None = None  # monotonic
    answer: str | None = None
    options: tuple[str, ...] = ("harder", "same", "easier")
    decided: bool = False
    fuzzy_done: bool = False  # its FuzzyState published (or given up on)


def _counts(p: _Period) -> tuple[int, int, int] | None:
    """The period's ``(balls, caught, placed)`` from the game's performance, for the
    band estimate (None: no game performance; the robot's aggregate has no counts)."""
    return counts_of(p.game.as_dict()) if p.game is not None else None


class StateEstimator(Service):
    """Features of a period → too easy / too hard, and the ada controller's command."""

    name = "state_estimator"
    Settings = EstimatorSettings

    physio = Input("features/physio", m.FeatureVector, delivery="fifo")
    haptic = Input("features/haptic", m.FeatureVector, delivery="fifo")
    trials = Input("haptics/trial", m.TrialParameters, delivery="fifo")
    performance = Input("features/performance", m.FeatureVector, delivery="fifo")
    events = Input("game/events", m.GameEvent, delivery="fifo")
    # a gait model's family, and the heart-rate model's inputs (hr_model_path)
    gait = Input("features/gait", m.FeatureVector, delivery="fifo")
    state = Output("state/{estimator}", m.UserState)
    compact = Output("state/compact", m.CompactState)
    command = Output("command/difficulty", m.DifficultyCommand)
    fuzzy = Output("state/fuzzy", m.FuzzyState)
    hr_features = Output("features/hr_model", m.FeatureVector)

    async def start(self) -> None:
        from services.state_estimator.methods import load_model

        s: EstimatorSettings = self.settings
        self.levels: tuple[int, int] = tuple(s.levels)  # type: ignore[assignment]
        self.early: dict[int, dict[str, Any]] = {}  # families that came before their period
        try:
            path = model_file(s.model_path)
            loaded = load_model(path)
        except (OSError, ValueError, KeyError) as exc:
            raise ConfigError(
                f"service.state_estimator: model_path {s.model_path or '(default)'}: {exc}"
            ) from None
        if not loaded.variables:
            raise ConfigError(f"service.state_estimator: model {path} names no variables")
        try:
            check_answer_classes(loaded.estimator)
        except ValueError as exc:
            raise ConfigError(f"service.state_estimator: model {path}: {exc}") from None
        try:  # ada's model, reading the balls on the lab's curve when it has one
            self.band: BandSettings = ada_band(s.performance_curve, tuple(s.levels))  # type: ignore[arg-type]
        except ValueError as exc:
            raise ConfigError(f"service.state_estimator: {exc}") from None
        self.model = loaded.estimator
        self.meta: dict[str, Any] = dict(loaded.meta)
        self.names: list[str] = list(loaded.variables)
        self.method = str(self.meta.get("method", type(self.model).__name__.lower()))
        self.vote = is_vote(self.model)
        self.three = is_three_state(self.model)
        self.classes = list(THREE_CLASSES) if self.three else list(CLASSES)
        self.estimator_name = s.estimator
        self.state_key = self.keys.state(s.estimator)
        self.adaptive = hasattr(self.model, "partial_fit")
        self.needs = _families_of(self.names)
        self.gait_station = is_gait(self.names)  # the gait station's rows, not the arm's
        row_names = GAIT_VARIABLES if self.gait_station else ALL_NAMES
        unknown = [n for n in self.names if n not in row_names]
        if unknown:
            raise ConfigError(
                f"service.state_estimator: model {path}: variables {unknown[:4]} are not "
                f"{'a gait' if self.gait_station else 'an arm'} station's"
            )
        if HR_RESIDUAL in self.names and not s.hr_model_path:
            raise ConfigError(
                f"service.state_estimator: model {path} uses {HR_RESIDUAL}: set hr_model_path "
                "(a heart-rate model of this person, `mimics hr-model fit --out`)"
            )
        self.periods: dict[int, _Period] = {}
        self.rest: m.FeatureVector | None = None
        self.classified = self.unknown = self.learned = 0
        self.ada: AdaController | None = None  # this session's (this person's)
        self.decided = 0
        self.fuzzy_estimator = FuzzyEstimator() if s.fuzzy else None
        self.haptic_ref: m.FeatureVector | None = None  # this session's effort reference
        self.fuzzy_published = self.fuzzy_failed = 0
        self.hr_model: SessionHrModel | None = None
        self.hr_pending: dict[tuple[str, int], dict[str, m.FeatureVector]] = {}
        self.hr_published = self.hr_failed = 0
        self.rest_hr: m.FeatureVector | None = None  # the rest baseline's features/hr_model
        if s.hr_model_path:
            from services.state_estimator import hr_model as hm
            from services.state_estimator.hr_model_cli import load_model as load_hr_model

            try:
                params, inputs = hm.read_model_document(load_hr_model(s.hr_model_path))
            except ValueError as exc:  # the message names the file
                raise ConfigError(f"service.state_estimator: hr_model_path: {exc}") from None
            self.hr_model = SessionHrModel(params, inputs)
        # the fuzzy state's effort needs the robot's haptic family: none at the gait station
        self.fuzzy_needs = ("physio", "rest") if self.gait_station else ("physio", "rest", "haptic")
        log.info(
            "state estimator: %s (%s, %d variables%s%s) from %s, publishing %s",
            self.method,
            ("three states" if self.three else "weighted vote" if self.vote else "multivariate"),
            len(self.names),
            ", adaptive" if self.adaptive and s.adapt else "",
            ", the gait station's" if self.gait_station else "",
            path,
            self.state_key,
        )

    # -- inputs -----------------------------------------------------------------

    async def on_events(self, event: m.GameEvent) -> None:
        if isinstance(event, m.PeriodStart):
            self._follow(event)
            if self.ada is None or (event.kind == "rest" and event.period == 0):
                self._new_session(event)
            if event.kind == "task":
                p = self.periods[event.period] = _Period(event.period, event.difficulty)
                for family, msg in self.early.pop(event.period, {}).items():
                    setattr(p, family, msg)
                for old in [p for p in self.periods if p < event.period - 10]:
                    del self.periods[old]  # bounded: answers come within a period or two
        elif isinstance(event, m.PeriodEnd):
            p = self.periods.get(event.period)
            if p is not None and p.ended_at is None:
                p.ended_at = self.clock.monotonic()
                self._try(p)
        elif isinstance(event, m.PreferenceAnswer):
            p = self.periods.get(event.period)
            if p is not None and not p.decided:
                p.answer = event.answer
                if event.options:
                    p.options = tuple(event.options)
                self._maybe_decide(p)

    def _new_session(self, start: m.PeriodStart) -> None:
        """A new session is a new person: a fresh copy of the model and band estimate."""
        s: EstimatorSettings = self.settings
        self.ada = AdaController(
            self.model,
            self.levels,
            adapt=s.adapt,
            start=start.difficulty,
            max_step=s.max_step,
            band=self.band,
        )
        self.learned = 0
        self.haptic_ref = None  # a new person moves their own way
        if self.hr_model is not None:  # a new person starts at rest
            self.hr_model.reset()
            self.hr_pending.clear()
        self.rest_hr = None
        log.info("state estimator: a new session from level %d", start.difficulty)

    def _follow(self, start: m.PeriodStart) -> None:
        """The running session's levels, when the bridge announces them, bound commands."""
        levels = start.levels
        if levels is not None and levels != self.levels:
            log.info("state estimator: following the session's levels %d..%d (settings: %d..%d)",
                     *levels, *self.levels)  # fmt: skip
            self.levels = levels

    async def on_physio(self, fv: m.FeatureVector) -> None:
        self._hr_arrived("physio", fv)
        if fv.window == "rest":
            self.rest = fv
        elif fv.window == "period":
            self._arrived(fv.period, "physio", fv)

    async def on_gait(self, fv: m.FeatureVector) -> None:
        self._hr_arrived("gait", fv)
        if fv.window == "period":
            self._arrived(fv.period, "gait", fv)

    async def on_haptic(self, fv: m.FeatureVector) -> None:
        if fv.window == "period":
            self._arrived(fv.period, "haptic", fv)

    async def on_performance(self, fv: m.FeatureVector) -> None:
        if fv.window == "period":
            self._arrived(fv.period, "game", fv)

    async def on_trials(self, tp: m.TrialParameters) -> None:
        if tp.trial == -1:
            self._arrived(tp.period, "aggregate", tp)

    def _arrived(self, period: int, family: str, msg: Any) -> None:
        """A period's family; one that overtook its PeriodStart (another key, another
        route) waits for it, so no family is lost to the order of arrival."""
        p = self.periods.get(period)
        if p is None:
            early = self.early.setdefault(period, {})
            early[family] = msg
            for old in [k for k in self.early if k < period - 10]:
                del self.early[old]
            return
        setattr(p, family, msg)
        self._try(p)

    async def run(self) -> None:
        s: EstimatorSettings = self.settings
        while True:  # deadlines, and answers that did not come
            now = self.clock.monotonic()
            for p in list(self.periods.values()):
                due = p.ended_at is not None and now - p.ended_at >= s.deadline_s
                if not p.done and due:
                    self._classify(p, at_deadline=True)
                waited = p.classified_at is not None and now - p.classified_at >= s.answer_wait_s
                if p.done and not p.decided and waited:
                    self._decide(p)
                if due and not p.fuzzy_done:
                    self._try_fuzzy(p, at_deadline=True)
            await asyncio.sleep(self.clock.real_s(0.2))

    # -- the verdict ----------------------------------------------------------------

    def _try(self, p: _Period) -> None:
        if p.ended_at is None:
            return
        if not p.done and not self._missing(p):
            self._classify(p, at_deadline=False)
        self._try_fuzzy(p, at_deadline=False)  # after the verdict: it never delays it

    # -- arousal, valence and effort (fuzzy.py) -------------------------------------------

    def _try_fuzzy(self, p: _Period, *, at_deadline: bool) -> None:
        """Publish the period's FuzzyState once its inputs are in, or at the deadline."""
        if self.fuzzy_estimator is None or p.fuzzy_done:
            return
        have = {"physio": p.physio, "rest": self.rest, "haptic": p.haptic}
        missing = [f for f in self.fuzzy_needs if have[f] is None]
        if missing and not at_deadline:
            return
        p.fuzzy_done = True
        try:
            self._publish_fuzzy(p, missing)
        except Exception:  # never fatal: the verdict and the command go on without it
            self.fuzzy_failed += 1
            log.exception("state estimator: period %d: fuzzy inference failed", p.period)

    def _publish_fuzzy(self, p: _Period, missing: list[str]) -> None:
        assert self.fuzzy_estimator is not None
        if self.haptic_ref is None and p.haptic is not None:
            ref = fuzzy_inputs(None, None, p.haptic, p.haptic)
            if math.isfinite(ref["force_change_pct"]) and math.isfinite(ref["speed_change_pct"]):
                self.haptic_ref = p.haptic  # the session's first period the robot measured
        x = fuzzy_inputs(p.physio, self.rest, p.haptic, self.haptic_ref)
        e = self.fuzzy_estimator.estimate(x)
        values = [x[n] for n in INPUT_NAMES]
        valid = [math.isfinite(v) for v in values]
        bad = [n for n, ok in zip(INPUT_NAMES, valid, strict=True) if not ok]
        reason = "; ".join(
            part for part in (
                "missing " + ",".join(missing) if missing else "",
                "invalid " + ",".join(bad) if bad else "",
            ) if part
        )  # fmt: skip
        ok = e.valid
        self.fuzzy.put(
            m.FuzzyState(
                period=p.period,
                arousal=e.arousal, valence=e.valence, effort=e.effort,
                arousal_valid=ok[0], valence_valid=ok[1], effort_valid=ok[2],
                names=list(INPUT_NAMES), values=values, valid=valid, reason=reason,
            )
        )  # fmt: skip
        self.fuzzy_published += 1

    # -- the heart-rate model (hr_model.py) ------------------------------------------------

    def _hr_arrived(self, family: str, fv: m.FeatureVector) -> None:
        """A rest or task period's physio or gait features; both in: its prediction and
        residual (the model stepped through the period with its mean speed and power held
        over the gait window's duration, the state carried over; an invalid input is
        published invalid and not stepped), published on ``features/hr_model`` and kept as
        the rest's or the period's residual for a gait model's ``d_hr_residual_bpm``."""
        if self.hr_model is None or fv.window not in ("rest", "period"):
            return
        key = (fv.window, fv.period)
        got = self.hr_pending.setdefault(key, {})
        got[family] = fv
        if len(got) < 2:
            while len(self.hr_pending) > 20:  # bounded: a family that never comes
                del self.hr_pending[next(iter(self.hr_pending))]
            return
        del self.hr_pending[key]
        try:
            gait = got["gait"]
            out = self.hr_model.vector(
                got["physio"], gait.as_dict(), window=gait.window, period=gait.period,
                t_start_ns=gait.t_start_ns, t_end_ns=gait.t_end_ns,
            )  # fmt: skip
        except Exception:  # never fatal: the verdict and the command go on without it
            self.hr_failed += 1
            log.exception("state estimator: %s %d: heart-rate model failed", *key)
            return
        self.hr_features.put(out)
        self.hr_published += 1
        if out.window == "rest":
            self.rest_hr = out  # the baseline, as the latest rest's physio is
        else:
            self._arrived(out.period, "hr", out)

    def _missing(self, p: _Period) -> list[str]:
        """The families the model needs that have not arrived for ``p``."""
        have = {
            "physio": p.physio, "rest": self.rest, "haptic": p.haptic,
            "performance": p.game or p.aggregate, "gait": p.gait,
            "hr_model": p.hr if self.rest_hr is not None else None,
        }  # fmt: skip
        return [f for f in FAMILIES if f in self.needs and have[f] is None]

    def _row(self, p: _Period) -> PeriodRow:
        if self.gait_station:
            return gait_period_variables(p.physio, self.rest, p.gait, p.difficulty, p.hr,
                                         self.rest_hr)  # fmt: skip
        perf = None
        if p.game is not None:
            g = p.game.as_dict()
            perf = Performance(
                difficulty=p.difficulty,
                period=p.period,
                caught_pct=g.get("caught_pct", math.nan),
                placed_of_caught_pct=g.get("placed_of_caught_pct", math.nan),
                caught_placed_pct=g.get("caught_placed_pct", math.nan),
            )
        elif p.aggregate is not None:
            agg = dict(zip(p.aggregate.names, p.aggregate.values, strict=True))
            perf = Performance.from_efficiencies(
                difficulty=p.difficulty,
                period=p.period,
                catching_efficiency=agg.get("catching_efficiency", math.nan),
                placing_efficiency=agg.get("placing_efficiency", math.nan),
            )
        return period_variables(p.physio, self.rest, p.haptic, perf)

    def _classify(self, p: _Period, *, at_deadline: bool) -> None:
        p.done = True
        p.classified_at = self.clock.monotonic()
        row = p.row = self._row(p)
        idx = [row.names.index(n) for n in self.names]
        x = row.values[idx]
        ok = row.valid[idx] & np.isfinite(x)
        missing = self._missing(p)
        v = None
        reason = ""
        try:
            if ok.all():
                v = verdict(self.model, x)
            elif self.vote and ok.any():
                v = verdict(self.model, x, ok)  # vote with the valid variables
            else:
                bad = [n for n, good in zip(self.names, ok, strict=True) if not good]
                reason = "invalid: " + ",".join(bad[:8]) + ("…" if len(bad) > 8 else "")
        except ValueError as exc:  # the model refused the row: say so, never guess
            reason = f"model refused the row: {exc}"
        if missing:
            reason = ("missing " + ",".join(missing) + "; " + reason).rstrip("; ")
        p.x = np.where(ok, x, np.nan)
        if v is None or not v.decided:
            reason = reason or "undecided (no variable voted)"
            self._publish_unknown(p, reason)
            self._maybe_decide(p)  # the answer alone may still move the level
            return
        if at_deadline and missing:
            log.info(
                "state estimator: period %d classified at the deadline without %s",
                p.period,
                ",".join(missing),
            )
        decision, votes, delta = v.decision, v.votes, v.delta
        label = state_of(v)
        names = self.names if self.vote else []
        vote_values = [float(v) for v in votes] if self.vote else []
        self.state.put(
            m.UserState(
                estimator=self.estimator_name,
                period=p.period,
                label=label,
                classes=list(self.classes),
                difficulty_delta=delta,
                confidence=v.confidence,
                decision=float(decision),
                votes=vote_values,
                vote_names=list(names) if vote_values else [],
                reason=reason,
                **self._adapted(),
            )
        )
        self.classified += 1
        p.verdict = v
        self._maybe_decide(p)

    def _adapted(self) -> dict[str, Any]:
        """How far this session's model has adapted to the person (for UserState)."""
        ada = self.ada
        if ada is None:
            return {}
        return {"updates": ada.updates, "answered": ada.band.compared_, "agreement": ada.agreement}

    # -- the decision -------------------------------------------------------------------

    def _maybe_decide(self, p: _Period) -> None:
        """Decide once the period is classified and its answer is in (or not coming)."""
        if p.decided or not p.done:
            return
        if p.answer is None and self.settings.answer_wait_s > 0:
            return  # the run loop decides without it after answer_wait_s
        self._decide(p)

    def _decide(self, p: _Period) -> None:
        p.decided = True
        if self.ada is None:
            self._new_session(m.PeriodStart(period=p.period, kind="task",
                                            difficulty=p.difficulty, duration_s=0.0))  # fmt: skip
        ada = self.ada
        assert ada is not None
        v = p.verdict
        if v is None and p.answer is None:
            log.info("state estimator: period %d: no verdict and no answer: no decision", p.period)
            return
        counts = _counts(p)
        move = ada.period(p.difficulty, v, p.answer, p.x, p.options, counts)
        self.learned = ada.updates
        self.decided += 1
        if p.row is not None:
            balls = float(counts[0]) if counts else math.nan
            self._publish_compact(p, p.row, v, move, balls)
        if self.settings.controller != "ada":
            return
        lo, hi = self.levels
        level = int(min(hi, max(lo, move.level)))
        said = "no verdict" if v is None else (
            f"{state_of(v).replace('_', ' ')} ({move.strength:+.2f})"
        )  # fmt: skip
        self.command.put(
            m.DifficultyCommand(
                source="ada",
                level=level,
                period=p.period,
                reason=f"{self.estimator_name}: {said}, answer {p.answer or 'none'}; band "
                f"{move.band_mean:.1f} ± {move.band_sd:.1f}, P(in band) {move.p_in_band:.2f}",
            )
        )

    def _publish_unknown(self, p: _Period, reason: str) -> None:
        self.unknown += 1
        log.warning("state estimator: period %d unknown: %s", p.period, reason)
        self.state.put(
            m.UserState(
                estimator=self.estimator_name,
                period=p.period,
                label="unknown",
                classes=[*self.classes, "unknown"],
                reason=reason,
            )
        )

    def _publish_compact(
        self, p: _Period, row: PeriodRow, v: Verdict | None, move: Any, balls: float
    ) -> None:
        decision = v.decision if v is not None else math.nan
        delta = v.delta if v is not None else 0

        def named(name: str) -> float:  # a gait row has no balls
            return row[name] if name in row.names else math.nan

        values = [
            float(decision), float(delta), float(p.difficulty),
            named("caught_pct"), named("caught_placed_pct"),
            named("d_mean_hr_bpm"), named("d_scl_mean_us"),
            move.band_mean, move.band_sd, move.p_in_band, balls, move.strength,
        ]  # fmt: skip
        self.compact.put(m.CompactState(period=p.period, names=list(COMPACT_NAMES), values=values))

    def control_get(self) -> dict[str, str]:
        return {
            "model": self.method + ("-vote" if self.vote else ""),
            "variables": str(len(self.names)),
            "classified": str(self.classified),
            "unknown": str(self.unknown),
            "learned": str(self.learned),
            "levels": f"{self.levels[0]}..{self.levels[1]}",  # the session's, once announced
            "fuzzy": str(self.fuzzy_published) if self.fuzzy_estimator is not None else "off",
            "fuzzy_failed": str(self.fuzzy_failed),
            "hr_model": str(self.hr_published) if self.hr_model is not None else "off",
            "hr_model_failed": str(self.hr_failed),
            # whose resting heart rate the model's baseline is: this session's rest or the file's
            "hr_rest": self.hr_model.rest_source if self.hr_model is not None else "off",
            "station": "gait" if self.gait_station else "arm",
            **self._session_figures(),
        }

    def _session_figures(self) -> dict[str, str]:
        ada = self.ada
        if ada is None:
            return {}
        agreement = ada.agreement
        return {
            "updates": str(ada.updates),
            "voter_updates": str(ada.voter_updates),
            "answered": str(ada.band.compared_),
            "agreement": "-" if math.isnan(agreement) else f"{agreement:.2f}",
            "reliability": f"{ada.band.reliability_:.2f}",
            "verdict_gain": f"{ada.band.verdict_gain_:.2f}",
            "band": f"{ada.band.mean_:.2f} ± {ada.band.sd_:.2f}",
            "decided": str(self.decided),
        }
