"""The virtual subject shared by every simulated device (DESIGN §7).

Pure and seeded: numpy only, no zenoh, no asyncio.

- :mod:`common.sim.populations`: presets of how individuals vary.
- :mod:`common.sim.subject`: :class:`SubjectParams` (one individual) and
  :class:`VirtualSubject` (its latent state, stepped in simulated time).
- :mod:`common.sim.env`: :class:`SubjectEnv`, a gymnasium-style environment.
- :mod:`common.sim.publish`: :class:`SubjectPublisher`, clock-driven publication.
"""

from common.sim.env import Box, Discrete, SubjectEnv
from common.sim.populations import POPULATIONS, Dist, Population, get_population
from common.sim.publish import SubjectPublisher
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
    "Box",
    "Discrete",
    "Dist",
    "Population",
    "SubjectEnv",
    "SubjectParams",
    "SubjectPublisher",
    "SubjectState",
    "VirtualSubject",
    "get_population",
    "sample_subject",
]
