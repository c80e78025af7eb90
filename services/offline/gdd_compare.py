"""The simulated population beside a real one: the GDD exergame study (Masi et al. 2025).

The real study (``tests/data/gdd_exergame/features_all.csv``; CC BY 4.0, Masi et al.,
Sensors 2025, 25, 6572) has 23 people who each played 4 levels of an exergame, in
order, each level progressively more demanding, one row of features per person and
level. This module puts a simulated cohort through the same design and describes
both the same way, so that where they differ can be measured rather than guessed.

Design of the simulated study (:func:`simulate_levels`): each virtual subject
(:class:`~common.sim.subject.SubjectParams` of a preset, ``healthy`` by default) rests
``rest_s`` (60 s), then plays the game's levels ``levels`` (4, 5, 6, 7 of the game's 1-7,
ascending, as the real levels were played: from about the healthy preset's mean skill,
4.7, to the top, so that each is more demanding than the last and none is boring; with
1, 3, 5, 7 the easiest level bores the subject and its skin conductance falls from
level 1 to 2, where the real one rises) for ``period_s`` (40 s; the real levels'
mean durations are 31-43 s) each, back to back, in a
:class:`~services.offline.station.SimStation` without the robot (the real study had
none; only the physiological family is compared). A level's features are the
``period`` window's absolute values, as the real table's are.

Matched features (:data:`FEATURES`): heart rate (real ``bpm`` from the wrist BVP, the
simulation's ``mean_hr_bpm`` from ECG), SDNN and RMSSD (``sdnn``/``rmssd`` vs
``sdnn_ms``/``rmssd_ms``) and the tonic skin conductance (real cvxEDA tonic mean
``CvxT_Mean`` vs ``scl_mean_us``). The real EDA was standardised per person by its
authors (its level means run from -0.5 to 1.3, whatever the person's µS), so the
skin-conductance level is compared only after the per-person z-score
(:func:`per_subject_z`) on both sides; its between-person spread cannot be compared.

For one feature with values ``v[s, k]`` (person ``s``, level ``k``), the two-way
decomposition ``v = mean + person_s + level_k + residual`` gives
(:func:`feature_stats`):

``level_range``  the largest minus the smallest level mean: the level effect
``spread``       SD over persons of the person means / ``level_range``
``noise``        residual SD (``sqrt(SS_res / ((S-1)(K-1)))``) / ``level_range``
``d_vs_first``   paired effect size (d_z) of level ``k`` against level 1:
                 mean of ``v[:, k] - v[:, 0]`` over its SD (``ddof=1``), k = 2..K
``d_step``       the same for consecutive levels

The paired effect sizes and the residual are unchanged by subtracting each
person's level-1 value, so they are "relative to the person's own level 1" by
construction; ``spread`` is on the absolute values (the real table's are absolute).

Classification (:func:`loso_accuracy`): the 4 levels as 4 classes,
leave-one-subject-out, the accuracy over all held-out rows (with 4 rows per person
this is the mean over subjects, as the paper reports). Classifiers in numpy: k nearest
neighbours (``knn``, Euclidean, k = 5, majority with ties to the lowest level, as
scikit-learn's ``KNeighborsClassifier``) and the state estimator's LDA voted pairwise
(``lda``). Scaling ``subject``: each person's rows z-scored over its own 4 levels (the
held-out person's too; it uses no labels); ``global``: z-scored with the training
folds' mean and SD. Features are a fixed set, the same on both sides; no selection.

The closer simulation (:class:`CloserSpec`, opt-in; nothing of the presets, the
family of models or ``SubjectParams``' defaults changes): wider resting heart rate
and HRV between people, weaker and person-varying heart-rate and HRV gains, varying
skin-conductance gain and habituation, larger arousal fluctuations, and a wrist-BVP
measurement error on heart rate and HRV. The figures, real against both simulations,
are in ``docs/validation/gdd_exergame.md``.

Pure: numpy and the offline station's cores; the CSV is read with the standard library.
scikit-learn stays a test-only reference (``tests/unit/test_gdd_compare.py``).
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial

import msgspec
import numpy as np

from common.sim.subject import SubjectParams

__all__ = [
    "FEATURES",
    "PAIR",
    "CloserSpec",
    "FeatureStats",
    "LevelTable",
    "closer_params",
    "feature_stats",
    "loso_accuracy",
    "per_subject_z",
    "read_real",
    "report",
    "simulate_levels",
]

#: matched name -> (real column in features_all.csv, simulated physio feature)
FEATURES: dict[str, tuple[str, str]] = {
    "hr": ("bpm", "mean_hr_bpm"),
    "sdnn": ("sdnn", "sdnn_ms"),
    "rmssd": ("rmssd", "rmssd_ms"),
    "scl": ("CvxT_Mean", "scl_mean_us"),
}
#: the fixed physiological pair: heart rate and tonic skin conductance
PAIR: tuple[str, str] = ("hr", "scl")
SIM_LEVELS: tuple[int, ...] = (4, 5, 6, 7)


@dataclass(frozen=True)
class LevelTable:
    """One value per person, level and feature: ``values`` (subjects, levels, features)."""

    subjects: tuple[str, ...]
    levels: tuple[int, ...]
    names: tuple[str, ...]
    values: np.ndarray
    info: dict[str, object] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        v = np.asarray(self.values, dtype=np.float64)
        shape = (len(self.subjects), len(self.levels), len(self.names))
        if v.shape != shape:
            raise ValueError(f"values must have shape {shape}, got {v.shape}")
        object.__setattr__(self, "values", v)

    def feature(self, name: str) -> np.ndarray:
        """(subjects, levels) of one feature."""
        return self.values[:, :, self.names.index(name)]

    def select(self, names: Sequence[str]) -> LevelTable:
        idx = [self.names.index(n) for n in names]
        return LevelTable(
            self.subjects, self.levels, tuple(names), self.values[:, :, idx], self.info
        )

    def complete(self) -> LevelTable:
        """Only the persons with every value finite."""
        keep = np.isfinite(self.values).all(axis=(1, 2))
        subjects = tuple(s for s, k in zip(self.subjects, keep, strict=True) if k)
        return LevelTable(subjects, self.levels, self.names, self.values[keep], self.info)


def read_real(
    path: str | os.PathLike[str], features: Sequence[str] = tuple(FEATURES)
) -> LevelTable:
    """The matched features of ``features_all.csv`` (``SubjectID``, ``LABEL`` 1-4)."""
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    subjects = tuple(dict.fromkeys(r["SubjectID"] for r in rows))
    levels = tuple(sorted({int(r["LABEL"]) for r in rows}))
    v = np.full((len(subjects), len(levels), len(features)), np.nan)
    for r in rows:
        s, k = subjects.index(r["SubjectID"]), levels.index(int(r["LABEL"]))
        for j, name in enumerate(features):
            cell = r[FEATURES[name][0]].strip()
            v[s, k, j] = float(cell) if cell else math.nan
    return LevelTable(subjects, levels, tuple(features), v, {"source": str(path)})


def per_subject_z(table: LevelTable) -> LevelTable:
    """Each person's values z-scored over its own levels (SD ``ddof=0``; a flat one -> 0)."""
    v = table.values
    mu = np.nanmean(v, axis=1, keepdims=True)
    sd = np.nanstd(v, axis=1, keepdims=True)
    z = np.divide(v - mu, sd, out=np.zeros_like(v), where=sd > 0)
    z[~np.isfinite(v)] = np.nan
    return LevelTable(table.subjects, table.levels, table.names, z, table.info)


# ---------------------------------------------------------------------- description


@dataclass(frozen=True)
class FeatureStats:
    """One feature's between-person spread, level effect sizes and noise (module docstring)."""

    name: str
    n_subjects: int
    level_means: tuple[float, ...]
    level_range: float
    person_sd: float
    residual_sd: float
    spread: float
    noise: float
    d_vs_first: tuple[float, ...]  # levels 2..K against level 1
    d_step: tuple[float, ...]  # level k+1 against level k


def _d_z(diff: np.ndarray) -> float:
    sd = float(np.std(diff, ddof=1))
    return float(np.mean(diff)) / sd if sd > 0 else math.nan


def feature_stats(table: LevelTable) -> list[FeatureStats]:
    """:class:`FeatureStats` of every feature, over the persons with all its levels."""
    out = []
    for name in table.names:
        v = table.feature(name)
        v = v[np.isfinite(v).all(axis=1)]
        n_s, n_k = v.shape
        lm = v.mean(axis=0)
        pm = v.mean(axis=1)
        resid = v - pm[:, None] - lm[None, :] + v.mean()
        res_sd = math.sqrt(float(np.sum(resid**2)) / ((n_s - 1) * (n_k - 1)))
        rng = float(lm.max() - lm.min())
        person_sd = float(np.std(pm, ddof=1))
        out.append(
            FeatureStats(
                name=name,
                n_subjects=n_s,
                level_means=tuple(float(x) for x in lm),
                level_range=rng,
                person_sd=person_sd,
                residual_sd=res_sd,
                spread=person_sd / rng if rng > 0 else math.nan,
                noise=res_sd / rng if rng > 0 else math.nan,
                d_vs_first=tuple(_d_z(v[:, k] - v[:, 0]) for k in range(1, n_k)),
                d_step=tuple(_d_z(v[:, k] - v[:, k - 1]) for k in range(1, n_k)),
            )
        )
    return out


# ---------------------------------------------------------------------- classification


class _KNN:
    """k nearest neighbours (Euclidean), majority vote, a tie to the lowest class."""

    def __init__(self, k: int = 5) -> None:
        self.k = k

    def fit(self, X: np.ndarray, y: np.ndarray) -> _KNN:
        self.X, self.y = X, y
        self.classes_ = np.unique(y)
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        d = ((X[:, None, :] - self.X[None, :, :]) ** 2).sum(axis=2)
        near = np.argsort(d, axis=1, kind="stable")[:, : self.k]
        votes = (self.y[near][:, :, None] == self.classes_[None, None, :]).sum(axis=1)
        return self.classes_[np.argmax(votes, axis=1)]


def _classifier(name: str, k: int) -> object:
    if name == "knn":
        return _KNN(k)
    if name == "lda":
        from services.state_estimator.lda import LDA
        from services.state_estimator.multiclass import Pairwise

        return Pairwise(partial(LDA))
    raise ValueError(f"unknown classifier {name!r}; use knn or lda")


def loso_accuracy(
    table: LevelTable,
    features: Sequence[str] = PAIR,
    *,
    classifier: str = "knn",
    scaling: str = "subject",
    k: int = 5,
    always_z: Sequence[str] = ("scl",),
) -> float:
    """Leave-one-subject-out accuracy of the levels as classes (module docstring).

    ``always_z`` are z-scored per person whatever ``scaling`` (the real skin
    conductance was standardised per person by its authors, so the simulated one is
    too). Persons with a missing value in ``features`` are left out.
    """
    if scaling not in ("subject", "global"):
        raise ValueError(f"scaling must be subject or global, got {scaling!r}")
    t = table.select(features).complete()
    if scaling == "subject":
        t = per_subject_z(t)
    else:
        idx = [i for i, n in enumerate(t.names) if n in always_z]
        z = per_subject_z(t).values
        t.values[:, :, idx] = z[:, :, idx]
    n_s, n_k, n_f = t.values.shape
    if n_s < 2:
        raise ValueError("need at least two complete subjects")
    X = t.values.reshape(n_s * n_k, n_f)
    y = np.tile(np.asarray(t.levels), n_s)
    group = np.repeat(np.arange(n_s), n_k)
    correct = 0
    for s in range(n_s):
        train, test = group != s, group == s
        Xtr, Xte = X[train], X[test]
        if scaling == "global":
            mu, sd = Xtr.mean(axis=0), Xtr.std(axis=0)
            sd[sd == 0] = 1.0
            Xtr, Xte = (Xtr - mu) / sd, (Xte - mu) / sd
        model = _classifier(classifier, k)
        model.fit(Xtr, y[train])  # type: ignore[attr-defined]
        correct += int(np.sum(model.predict(Xte) == y[test]))  # type: ignore[attr-defined]
    return correct / len(y)


# ---------------------------------------------------------------------- simulation


@dataclass(frozen=True)
class CloserSpec:
    """What :func:`closer_params` and the wrist measurement change (fitted to nothing:
    set from the real cohort's figures, see ``docs/validation/gdd_exergame.md``).

    The person (``SubjectParams``, the preset's draw kept):

    ``rest_hr_sd``       resting heart rate SD, bpm: the drawn deviation from the
                         preset's mean is rescaled to it (same ranking of people)
    ``rest_hrv_log_sd``  resting HRV scale made lognormal around the preset's mean
                         with this log-SD (the drawn deviation, rescaled)
    ``hr_gain`` ...      (mean, SD) of a per-person normal draw, clipped to [-5, 5]
    ``eda_habituation``  (low, high) of a per-person uniform draw of the skin
                         conductance's habituation rate, per minute of play
    ``noise``            scales the subject's slow arousal fluctuations (1 = default)

    The measurement (``wrist``; the real heart rate came from a wrist BVP during arm
    movement, the simulation's from an ECG): per window, heart rate plus a normal
    error of ``hr_error_bpm``, SDNN and RMSSD times a lognormal error of log-SD
    ``hrv_error_log_sd``. ``wrist=False`` keeps the person's changes alone.
    """

    rest_hr_sd: float = 14.0
    rest_hrv_log_sd: float = 0.45
    hr_gain: tuple[float, float] = (0.35, 0.3)
    hrv_gain: tuple[float, float] = (0.1, 0.3)
    eda_gain: tuple[float, float] = (1.0, 0.4)
    eda_habituation: tuple[float, float] = (0.0, 0.3)
    noise: float = 3.0
    wrist: bool = True
    hr_error_bpm: float = 6.5
    hrv_error_log_sd: float = 0.3


def closer_params(
    params: SubjectParams, rng: np.random.Generator, spec: CloserSpec | None = None
) -> SubjectParams:
    """``params`` with the between-person spread and gains of ``spec`` (gains drawn from
    ``rng``). The preset's draw is kept: resting values are rescaled deviations of it, so
    the same seed gives the same people, spread wider."""
    from common.sim.populations import get_population

    c = spec if spec is not None else CloserSpec()
    dists = get_population(params.population).dists

    def z(name: str) -> float:
        d = dists[name]
        return (getattr(params, name) - d.mean) / d.sd if d.sd > 0 else 0.0

    def gain(mean_sd: tuple[float, float]) -> float:
        return float(np.clip(mean_sd[0] + mean_sd[1] * rng.standard_normal(), -5.0, 5.0))

    hr = dists["rest_hr_bpm"].mean + c.rest_hr_sd * z("rest_hr_bpm")
    hrv = dists["rest_hrv_scale"].mean * math.exp(c.rest_hrv_log_sd * z("rest_hrv_scale"))
    return msgspec.structs.replace(
        params,
        model="gdd_closer",
        rest_hr_bpm=float(np.clip(hr, 40.0, 130.0)),
        rest_hrv_scale=float(np.clip(hrv, 0.1, 5.0)),
        hr_gain=gain(c.hr_gain),
        hrv_gain=gain(c.hrv_gain),
        eda_gain=gain(c.eda_gain),
        eda_habituation_per_min=float(rng.uniform(*c.eda_habituation)),
    )


def _wrist(
    values: np.ndarray, names: Sequence[str], rng: np.random.Generator, c: CloserSpec
) -> None:
    """The wrist-BVP measurement error of :class:`CloserSpec`, in place on one window."""
    # drawn whether or not a value is finite, so one window's draws never shift another's
    e_hr, e_sdnn, e_rmssd = rng.standard_normal(3)
    values[names.index("hr")] += c.hr_error_bpm * e_hr
    values[names.index("sdnn")] *= math.exp(c.hrv_error_log_sd * e_sdnn)
    values[names.index("rmssd")] *= math.exp(c.hrv_error_log_sd * e_rmssd)


def simulate_levels(
    n_subjects: int,
    *,
    seed: int = 0,
    population: str = "healthy",
    levels: Sequence[int] = SIM_LEVELS,
    rest_s: float = 60.0,
    period_s: float = 40.0,
    closer: CloserSpec | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> LevelTable:
    """Virtual subjects through the real study's design (module docstring), in this process.

    ``closer`` None draws the preset's people as they are (the default simulation);
    a :class:`CloserSpec` passes each through :func:`closer_params`. Person ``i``'s
    randomness comes from ``SeedSequence(seed, spawn_key=(i,))`` either way, so the
    closer cohort is the default one with the spec's traits added.
    """
    from common.ball_game import GAME_LEVELS
    from common.features import PHYSIO_NAMES
    from services.offline.station import SimStation, StationSettings
    from services.sim_game.game import SimGame

    if isinstance(n_subjects, bool) or not isinstance(n_subjects, int) or n_subjects < 2:
        raise ValueError(f"n_subjects must be an integer >= 2, got {n_subjects!r}")
    names = tuple(FEATURES)
    cols = [PHYSIO_NAMES.index(FEATURES[n][1]) for n in names]
    v = np.full((n_subjects, len(levels), len(names)), np.nan)
    subjects = []
    for i in range(n_subjects):
        ss_params, ss_amp, ss_game, ss_closer, ss_wrist = np.random.SeedSequence(
            int(seed), spawn_key=(i,)
        ).spawn(5)
        wrist_rng = np.random.default_rng(ss_wrist)
        name = f"gdd-{seed}-{i:03d}"
        params = SubjectParams.sample(
            population, seed=int(ss_params.generate_state(1)[0]), levels=GAME_LEVELS, subject=name
        )
        noise = 1.0
        if closer is not None:
            params = closer_params(params, np.random.default_rng(ss_closer), closer)
            noise = closer.noise
        game = SimGame(
            GAME_LEVELS,
            seed=int(ss_game.generate_state(1)[0]),
            params=params,
            answer_delay_s=0.0,
            noise=noise,
        )
        station = SimStation(
            game,
            horizon_s=rest_s + len(levels) * period_s,
            seeds=(int(ss_amp.generate_state(1)[0]), 0),
            settings=StationSettings(robot=False),
        )
        station.rest(0, rest_s)
        for k, level in enumerate(levels):
            m = station.task(k + 1, int(level), period_s)
            values = np.asarray(m.physio.values, dtype=np.float64)
            v[i, k] = values[cols]
            if closer is not None and closer.wrist:
                _wrist(v[i, k], names, wrist_rng, closer)
        subjects.append(name)
        if progress is not None:
            progress(i + 1, n_subjects)
    info = {
        "source": "simulate_levels",
        "seed": seed,
        "population": population,
        "levels": list(levels),
        "rest_s": rest_s,
        "period_s": period_s,
        "closer": None if closer is None else closer.__dict__,
    }
    return LevelTable(tuple(subjects), tuple(range(1, len(levels) + 1)), names, v, info)


# ---------------------------------------------------------------------- report


def _describe(table: LevelTable) -> dict[str, FeatureStats]:
    """Heart rate and HRV as measured, skin conductance after the per-person z-score."""
    raw = {s.name: s for s in feature_stats(table.select(("hr", "sdnn", "rmssd")))}
    raw["scl (z)"] = feature_stats(per_subject_z(table.select(("scl",))))[0]
    return raw


def _loso(table: LevelTable) -> dict[str, float]:
    out = {}
    for feats, label in ((PAIR, "hr+scl"), (tuple(FEATURES), "all 4")):
        for clf in ("knn", "lda"):
            for scaling in ("subject", "global"):
                key = f"{clf} {label} ({scaling})"
                out[key] = loso_accuracy(table, feats, classifier=clf, scaling=scaling)
    return out


def report(tables: dict[str, LevelTable]) -> str:
    """A markdown table of every description and LOSO figure, one column per table."""
    heads = list(tables)
    desc = {h: _describe(t) for h, t in tables.items()}
    loso = {h: _loso(t) for h, t in tables.items()}
    lines = ["| figure | " + " | ".join(heads) + " |", "|---" * (len(heads) + 1) + "|"]

    def row(label: str, cells: list[str]) -> None:
        lines.append(f"| {label} | " + " | ".join(cells) + " |")

    row("subjects", [str(len(t.complete().subjects)) for t in tables.values()])
    for feat in desc[heads[0]]:
        st = [desc[h][feat] for h in heads]
        row(f"{feat}: level means", [" / ".join(f"{x:.3g}" for x in s.level_means) for s in st])
        if feat != "scl (z)":
            row(f"{feat}: spread (person SD / level range)", [f"{s.spread:.2f}" for s in st])
        row(f"{feat}: d_z vs level 1 (2, 3, 4)", [_fmt(s.d_vs_first) for s in st])
        row(f"{feat}: d_z per step (1-2, 2-3, 3-4)", [_fmt(s.d_step) for s in st])
        row(f"{feat}: noise (residual SD / level range)", [f"{s.noise:.2f}" for s in st])
    for key in loso[heads[0]]:
        row(f"LOSO {key}", [f"{loso[h][key]:.2f}" for h in heads])
    return "\n".join(lines)


def _fmt(xs: Sequence[float]) -> str:
    return ", ".join(f"{x:+.2f}" for x in xs)
