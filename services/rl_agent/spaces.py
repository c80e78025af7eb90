"""The RL agent's observation and action spaces: gymnasium's API without gymnasium.

gymnasium is not a runtime dependency (DESIGN §10), so the spaces are two tiny
classes with the attributes and the ``contains``/``sample`` methods the agent, the
environment (:mod:`services.rl_agent.env`) and the tests use.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Box", "Discrete"]


@dataclass(frozen=True)
class Box:
    """A box in R^n: ``low <= x <= high`` element-wise, like ``gymnasium.spaces.Box``."""

    low: np.ndarray
    high: np.ndarray
    dtype: type = np.float32
    shape: tuple[int, ...] = field(init=False)

    def __post_init__(self) -> None:
        low = np.asarray(self.low, dtype=self.dtype)
        high = np.asarray(self.high, dtype=self.dtype)
        if low.shape != high.shape or np.any(low > high):
            raise ValueError("Box: low and high must have one shape and low <= high")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        object.__setattr__(self, "shape", low.shape)

    def contains(self, x: Any) -> bool:
        """Whether ``x`` has the box's shape, is finite and lies within the bounds."""
        a = np.asarray(x)
        return bool(
            a.shape == self.shape
            and np.all(np.isfinite(a))
            and np.all(a >= self.low)
            and np.all(a <= self.high)
        )

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """A uniform draw inside the box."""
        return rng.uniform(self.low, self.high).astype(self.dtype)


@dataclass(frozen=True)
class Discrete:
    """The integers ``0 .. n-1``, like ``gymnasium.spaces.Discrete``."""

    n: int
    shape: tuple[int, ...] = ()
    dtype: type = np.int64

    def contains(self, x: Any) -> bool:
        """Whether ``x`` is an integer (not a bool) in ``0 .. n-1``."""
        if isinstance(x, np.ndarray) and x.shape == ():
            x = x.item()
        if isinstance(x, bool | np.bool_) or not isinstance(x, int | np.integer):
            return False
        return 0 <= int(x) < self.n

    def sample(self, rng: np.random.Generator) -> int:
        """A uniform draw."""
        return int(rng.integers(self.n))
