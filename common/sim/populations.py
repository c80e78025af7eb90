"""Population presets for the virtual subject: how individuals vary.

Each preset gives, for every individual parameter, a normal distribution
(``mean``, ``sd``) clipped to a plausible range (``lo``, ``hi``). Draws are
independent; the correlations seen in real cohorts (age with resting heart
rate, impairment with fatigue) are left out on purpose so that the presets stay
easy to read and to change.

Reasoning and sources for the numbers (orders of magnitude, not a fit to one
cohort):

- **Skill** is given as a fraction of the game's level range (0 = lowest level,
  1 = highest) so that a preset serves any game; :func:`common.sim.subject.sample_subject`
  turns it into levels. Stroke survivors are older and often have attention and
  visuomotor deficits besides the paresis, hence lower skill.
- **Impairment** (0 = none, 1 = plegic arm) reads like 1 − FMA-UE/66: subacute
  upper-limb Fugl-Meyer scores around 25–40/66, chronic around 35–45/66 in
  rehabilitation-robot trials (e.g. Lo et al. 2010, NEJM; Klamroth-Marganska et
  al. 2014, Lancet Neurol).
- **Resting heart rate**: healthy adults about 70 ± 10 bpm (NHANES, Ostchega et
  al. 2011); higher after stroke, with reduced heart-rate variability and a
  sympathetic shift of LF/HF (Yperzeele et al. 2015, Front Neurol review;
  Dorrance & Fink 2015), more so in the subacute phase.
- **Skin conductance level**: tonic SCL between about 2 and 20 µS, a few µS
  typical at rest (Boucsein 2012, *Electrodermal Activity*); lower in older
  subjects and on the paretic side.
- **Breathing rate**: 12–20 breaths/min at rest in healthy adults; faster and
  shallower after stroke (respiratory muscle weakness; e.g. Pollock et al.
  2013, Cochrane review on respiratory training after stroke).
- **Finger skin temperature**: about 33 °C in a thermoneutral room; the paretic
  hand is often cooler (Naver et al. 1995, Stroke).
- **Arousal reactivity** multiplies how far arousal moves with challenge;
  autonomic responses are blunted after stroke.
- **Fatigue rate** (per minute of full effort): post-stroke fatigue affects
  about half of survivors (Cumming et al. 2016, Int J Stroke meta-analysis), so
  stroke presets tire about twice as fast.
- **Learning rate** (levels per minute of practice in the band): slow, and
  slower in the chronic phase where recovery has plateaued.
- **Answer noise**: the probability that a preference answer is a random one
  (and, scaled, the softness of the others); larger after stroke where
  aphasia and reduced self-awareness of deficits are common.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

__all__ = [
    "PARAMETER_NAMES",
    "POPULATIONS",
    "POPULATION_ALIASES",
    "Dist",
    "Population",
    "get_population",
    "resolve_population",
    "short_name",
]


@dataclass(frozen=True, slots=True)
class Dist:
    """A normal distribution clipped to ``[lo, hi]``.

    Parameters
    ----------
    mean, sd : float
        Mean and standard deviation before clipping (``sd`` >= 0).
    lo, hi : float
        The clip range, ``lo <= hi``; ``mean`` must lie inside it.
    """

    mean: float
    sd: float
    lo: float
    hi: float

    def __post_init__(self) -> None:
        if not (self.sd >= 0):
            raise ValueError(f"sd must be >= 0, got {self.sd}")
        if not (self.lo <= self.mean <= self.hi):
            raise ValueError(f"need lo <= mean <= hi, got {self.lo}, {self.mean}, {self.hi}")


#: The individual parameters every preset must describe, in the order they are drawn.
#: The order is part of reproducibility: the same seed gives the same individual only
#: as long as this order is kept.
PARAMETER_NAMES: tuple[str, ...] = (
    "skill_fraction",
    "impairment",
    "rest_hr_bpm",
    "rest_hrv_scale",
    "rest_lf_hf",
    "rest_scl_us",
    "rest_resp_bpm",
    "rest_skin_temp_c",
    "arousal_reactivity",
    "fatigue_rate_per_min",
    "learning_rate_per_min",
    "answer_noise",
)


@dataclass(frozen=True, slots=True)
class Population:
    """A named preset: one :class:`Dist` per name in :data:`PARAMETER_NAMES`."""

    name: str
    description: str
    dists: Mapping[str, Dist]

    def __post_init__(self) -> None:
        missing = set(PARAMETER_NAMES) - set(self.dists)
        extra = set(self.dists) - set(PARAMETER_NAMES)
        if missing or extra:
            raise ValueError(
                f"population {self.name!r}: missing {sorted(missing)}, unknown {sorted(extra)}"
            )


def _population(
    name: str, description: str, **dists: tuple[float, float, float, float]
) -> Population:
    return Population(
        name=name,
        description=description,
        dists=MappingProxyType({k: Dist(*v) for k, v in dists.items()}),
    )


#: The presets, by name. Each value is (mean, sd, lo, hi).
POPULATIONS: Mapping[str, Population] = MappingProxyType(
    {
        p.name: p
        for p in (
            _population(
                "healthy",
                "healthy adults, no motor impairment",
                skill_fraction=(0.62, 0.15, 0.20, 1.00),
                impairment=(0.02, 0.02, 0.00, 0.10),
                rest_hr_bpm=(70.0, 10.0, 50.0, 100.0),
                rest_hrv_scale=(1.00, 0.20, 0.50, 1.60),
                rest_lf_hf=(1.50, 0.40, 0.60, 3.00),
                rest_scl_us=(6.0, 3.0, 2.0, 20.0),
                rest_resp_bpm=(15.0, 2.5, 10.0, 22.0),
                rest_skin_temp_c=(33.0, 1.0, 29.5, 35.5),
                arousal_reactivity=(1.00, 0.25, 0.40, 1.80),
                fatigue_rate_per_min=(0.030, 0.010, 0.010, 0.060),
                learning_rate_per_min=(0.040, 0.015, 0.010, 0.080),
                answer_noise=(0.08, 0.04, 0.00, 0.20),
            ),
            _population(
                "subacute_stroke",
                "stroke survivors 1 week to 6 months after onset, upper-limb paresis",
                skill_fraction=(0.42, 0.15, 0.05, 0.85),
                impairment=(0.50, 0.18, 0.15, 0.90),
                rest_hr_bpm=(78.0, 11.0, 55.0, 110.0),
                rest_hrv_scale=(0.60, 0.15, 0.25, 1.10),
                rest_lf_hf=(2.00, 0.60, 0.80, 4.00),
                rest_scl_us=(5.0, 2.5, 2.0, 20.0),
                rest_resp_bpm=(18.0, 3.0, 12.0, 26.0),
                rest_skin_temp_c=(32.3, 1.2, 29.0, 35.5),
                arousal_reactivity=(0.85, 0.25, 0.30, 1.60),
                fatigue_rate_per_min=(0.060, 0.020, 0.020, 0.120),
                learning_rate_per_min=(0.030, 0.012, 0.005, 0.060),
                answer_noise=(0.15, 0.06, 0.02, 0.30),
            ),
            _population(
                "chronic_stroke",
                "stroke survivors more than 6 months after onset, upper-limb paresis",
                skill_fraction=(0.48, 0.15, 0.05, 0.90),
                impairment=(0.40, 0.18, 0.10, 0.85),
                rest_hr_bpm=(75.0, 10.0, 52.0, 105.0),
                rest_hrv_scale=(0.70, 0.18, 0.30, 1.20),
                rest_lf_hf=(1.80, 0.50, 0.70, 3.50),
                rest_scl_us=(5.0, 2.5, 2.0, 20.0),
                rest_resp_bpm=(17.0, 3.0, 11.0, 25.0),
                rest_skin_temp_c=(32.5, 1.2, 29.0, 35.5),
                arousal_reactivity=(0.85, 0.25, 0.30, 1.60),
                fatigue_rate_per_min=(0.050, 0.020, 0.015, 0.100),
                learning_rate_per_min=(0.020, 0.010, 0.003, 0.050),
                answer_noise=(0.12, 0.05, 0.01, 0.30),
            ),
        )
    }
)


def get_population(name: str) -> Population:
    """The preset called ``name``.

    Raises
    ------
    ValueError
        If there is no such preset.
    """
    try:
        return POPULATIONS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown population {name!r}; known: {', '.join(sorted(POPULATIONS))}"
        ) from None


#: the names a population goes by on the command line (and in datasets' file names)
POPULATION_ALIASES: dict[str, str] = {
    "healthy": "healthy",
    "subacute": "subacute_stroke",
    "chronic": "chronic_stroke",
    "subacute_stroke": "subacute_stroke",
    "chronic_stroke": "chronic_stroke",
}
_SHORT_NAMES = {"healthy": "healthy", "subacute_stroke": "subacute", "chronic_stroke": "chronic"}


def resolve_population(name: str) -> str:
    """The preset's name for ``name`` or one of its aliases (ValueError otherwise)."""
    try:
        return POPULATION_ALIASES[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown population {name!r}; use healthy, subacute or chronic"
        ) from None


def short_name(population: str) -> str:
    """``subacute_stroke`` -> ``subacute`` (subject names, table headers); others unchanged."""
    return _SHORT_NAMES.get(population, population)
