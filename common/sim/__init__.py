"""The virtual subject shared by every simulated device (DESIGN §7).

Pure and seeded: numpy only, no zenoh, no asyncio.

- :mod:`common.sim.populations`: presets of how individuals vary.
- :mod:`common.sim.subject`: :class:`SubjectParams` (one individual) and
  :class:`VirtualSubject` (its latent state, stepped in simulated time).
"""

from common.sim.populations import POPULATIONS, Dist, Population, get_population
from common.sim.subject import (
    Answer,
    SubjectParams,
    SubjectState,
    VirtualSubject,
    sample_subject,
)

__all__ = [
    "POPULATIONS",
    "Answer",
    "Dist",
    "Population",
    "SubjectParams",
    "SubjectState",
    "VirtualSubject",
    "get_population",
    "sample_subject",
]
