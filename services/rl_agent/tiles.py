"""Tile coding with hashing (Sutton & Barto, 2nd ed., §9.5.4), and tabular states.

Pure numpy. A feature coder turns an observation into the indices of its active
binary features; the agent's value is linear in them, so a tabular problem is the
same agent with one "tiling" (:class:`TabularStates`).

Definitions
-----------
Box and clipping
    ``TileCoder(low, high, tiles_per_dim, …)`` covers the box ``[low, high]`` (one
    bound per dimension, ``high > low``). Observations outside the box are
    *clipped* to it first, so a point beyond an edge shares the edge tiles (the
    controller's variables can overshoot their nominal ranges; refusing them would
    stop the agent). NaN in an observation is a ValueError.
Tilings
    Tile width per dimension ``wᵢ = (highᵢ − lowᵢ) / tiles_per_dimᵢ``. There are
    ``n_tilings`` (``n``) tilings, each the uniform grid of width ``w`` displaced by
    ``t·(1, 3, 5, …)·w/n`` for tiling ``t = 0 … n−1`` (the book's asymmetric
    offsets: with the uniform displacement ``(1, 1, …)`` every tiling would be
    shifted along the diagonal only, and generalisation would be strongest along
    it). In units of ``w/n``, ``u = (x − low)·n/w``, and the tile coordinate in
    tiling ``t`` is ``cᵢ = ⌊(⌊uᵢ⌋ + (t(2i+1) mod n)) / n⌋`` ∈ ``0 … tiles_per_dimᵢ``
    (the displacement needs one tile more per dimension than the box).
Table and hashing
    The ``table_size`` features are split into ``n_tilings`` blocks of
    ``table_size // n_tilings`` (any remainder is unused); tiling ``t`` owns block
    ``t``, so the ``n_tilings`` active indices of a point are always distinct and
    the features are strictly binary. Within a block the tile is the cell number
    ``key = Σ cᵢ·strideᵢ`` of its coordinates. With ``hashing="auto"`` (default)
    and every tiling's grid (``n_cells = Π(tiles_per_dimᵢ + 1)`` tiles) fitting its
    block, the index is ``t·n_cells + key`` (no collisions, like the book's
    ``IHT`` before it fills; packed at the front of the table so that the agent's
    trace arithmetic, which stops at the highest index used, touches only
    ``n_tilings·n_cells`` features); otherwise (or with
    ``hashing="always"``) it is ``t·block + h(key·n + t, seed) mod block`` with
    ``h`` the splitmix64 finaliser: a fixed integer mixing, the same on every
    platform and run (Python's ``hash`` is salted per process for strings and
    would make saved weights meaningless). ``seed`` only changes the hashing.
``active(x)``
    The ``n_tilings`` active indices (``np.intp``, a new array), one per tiling,
    in tiling order and therefore ascending; ``n_features = table_size``.
``TabularStates(shape)``
    Discrete states, an int (or a tuple of ints indexing ``shape``) each; one
    active index, the C-order flat index. An index out of range is a ValueError
    (there is no box to clip to: it is a bug in the caller).
Spec
    ``spec()`` gives the JSON-able constructor parameters (with ``kind``),
    :func:`features_from_spec` rebuilds the coder; the agent's model file uses it.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from typing import Any, Literal, Protocol

import numpy as np

__all__ = ["Features", "TabularStates", "TileCoder", "features_from_spec"]

_MASK = 2**64 - 1
_GOLDEN = 0x9E3779B97F4A7C15
# keys (cell number · n_tilings + tiling) must stay exact in int64
_MAX_KEYS = 2**62


class Features(Protocol):
    """What the agent needs of a feature coder."""

    @property
    def n_features(self) -> int: ...

    @property
    def n_active(self) -> int: ...

    def active(self, x: Any) -> np.ndarray: ...

    def active_list(self, x: Any) -> list[int]: ...

    def spec(self) -> dict[str, Any]: ...


def _splitmix64(z: int) -> int:
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK
    return z ^ (z >> 31)


class TileCoder:
    """``n_tilings`` offset tilings over a box, hashed into ``table_size`` binary features."""

    def __init__(
        self,
        low: Sequence[float] | np.ndarray,
        high: Sequence[float] | np.ndarray,
        tiles_per_dim: int | Sequence[int],
        n_tilings: int = 8,
        table_size: int = 4096,
        seed: int = 0,
        hashing: Literal["auto", "always"] = "auto",
    ) -> None:
        lo = np.atleast_1d(np.asarray(low, dtype=np.float64))
        hi = np.atleast_1d(np.asarray(high, dtype=np.float64))
        if lo.ndim != 1 or lo.shape != hi.shape or len(lo) == 0:
            raise ValueError(
                f"low and high must be 1-D of the same length, got {lo.shape} and {hi.shape}"
            )
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            raise ValueError("low and high must be finite")
        if not (hi > lo).all():
            raise ValueError(f"high must exceed low in every dimension: {lo} vs {hi}")
        d = len(lo)
        tiles = np.broadcast_to(np.asarray(tiles_per_dim), (d,))
        if tiles.dtype.kind not in "iu" or (tiles < 1).any():
            raise ValueError(f"tiles_per_dim must be positive integers, got {tiles_per_dim!r}")
        if int(n_tilings) != n_tilings or n_tilings < 1:
            raise ValueError(f"n_tilings must be a positive integer, got {n_tilings!r}")
        if int(table_size) != table_size or table_size < n_tilings:
            raise ValueError(f"table_size must be an integer >= n_tilings, got {table_size!r}")
        if hashing not in ("auto", "always"):
            raise ValueError(f'hashing must be "auto" or "always", got {hashing!r}')
        if int(seed) != seed or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        n = int(n_tilings)
        self.low, self.high = lo, hi
        self.tiles_per_dim = tuple(int(t) for t in tiles)
        self.n_tilings = n
        self.table_size = int(table_size)
        self.seed = int(seed)
        self.hashing = hashing
        self.block = self.table_size // n
        cells_per_dim = [t + 1 for t in self.tiles_per_dim]
        n_cells = math.prod(cells_per_dim)
        if n_cells * n >= _MAX_KEYS:
            raise ValueError(f"{n_cells} tiles per tiling is too many to number exactly")
        self.n_cells = n_cells
        self.dense = hashing == "auto" and n_cells <= self.block
        # precomputed for active(): u = (x − low)·scale; per-tiling offsets in units of w/n
        self._scale = n * np.asarray(self.tiles_per_dim, dtype=np.float64) / (hi - lo)
        t = np.arange(n)
        self._offsets = (t[:, None] * (2 * np.arange(d) + 1)[None, :]) % n
        strides = np.ones(d, dtype=np.int64)
        for i in range(d - 2, -1, -1):
            strides[i] = strides[i + 1] * cells_per_dim[i + 1]
        self._strides = strides
        self._base = (t * (n_cells if self.dense else self.block)).astype(np.intp)
        self._salt = (self.seed * _GOLDEN) & _MASK
        # (q + off) // n = q // n + (q mod n + off) // n: the second term takes n values per
        # dimension, so it is tabulated once (for each residue, the cell-number parts of all
        # tilings) and active() is a few scalar operations and one list add per dimension, in
        # plain Python: on 8-element arrays numpy's per-call overhead dominates (the
        # vectorised definition took ~20 µs a call, this ~3 µs)
        r = np.arange(n)[:, None]
        tabs = [((r + self._offsets[:, i]) // n) * strides[i] for i in range(d)]
        if self.dense:
            tabs[0] = tabs[0] + self._base
        self._dims = [
            (float(lo[i]), float(hi[i]), float(self._scale[i]), int(strides[i]), tabs[i].tolist())
            for i in range(d)
        ]
        self._bases = self._base.tolist()

    @property
    def n_features(self) -> int:
        return self.table_size

    @property
    def n_active(self) -> int:
        return self.n_tilings

    @property
    def n_dims(self) -> int:
        return len(self.low)

    def active(self, x: Any) -> np.ndarray:
        """The ``n_tilings`` active feature indices of observation ``x`` (clipped to the box)."""
        return np.array(self.active_list(x), dtype=np.intp)

    def active_list(self, x: Any) -> list[int]:
        """:meth:`active` as a list of ints (the agent's hot path works on lists)."""
        xs = x.tolist() if isinstance(x, np.ndarray) else x
        if isinstance(xs, int | float):  # a bare number for a 1-D box
            xs = [xs]
        if not isinstance(xs, list | tuple) or len(xs) != len(self._dims):
            raise ValueError(f"observation must have {len(self._dims)} value(s), got {x!r}")
        n = self.n_tilings
        shift = 0
        idx: list[int] = []
        for xi, (lo, hi, scale, stride, tab) in zip(xs, self._dims, strict=True):
            try:
                q = math.floor((min(max(float(xi), lo), hi) - lo) * scale)
            except ValueError:  # floor(NaN); NaN passes min/max unchanged
                raise ValueError(f"observation contains NaN: {x!r}") from None
            shift += (q // n) * stride
            idx = tab[q % n] if not idx else list(map(operator.add, idx, tab[q % n]))
        if self.dense:
            return [k + shift for k in idx]
        salt, block = self._salt, self.block
        return [
            base + _splitmix64(((k + shift) * n + t) ^ salt) % block
            for t, (k, base) in enumerate(zip(idx, self._bases, strict=True))
        ]

    def spec(self) -> dict[str, Any]:
        return {
            "kind": "tiles",
            "low": self.low.tolist(),
            "high": self.high.tolist(),
            "tiles_per_dim": list(self.tiles_per_dim),
            "n_tilings": self.n_tilings,
            "table_size": self.table_size,
            "seed": self.seed,
            "hashing": self.hashing,
        }

    def __repr__(self) -> str:
        return (
            f"TileCoder(low={self.low.tolist()}, high={self.high.tolist()}, "
            f"tiles_per_dim={list(self.tiles_per_dim)}, n_tilings={self.n_tilings}, "
            f"table_size={self.table_size}, seed={self.seed}, hashing={self.hashing!r})"
        )


class TabularStates:
    """Discrete states of ``shape``: one active feature, the state's flat index."""

    def __init__(self, shape: int | Sequence[int]) -> None:
        dims = (shape,) if isinstance(shape, int | np.integer) else tuple(shape)
        if len(dims) == 0 or any(int(s) != s or s < 1 for s in dims):
            raise ValueError(f"shape must be positive integers, got {shape!r}")
        self.shape = tuple(int(s) for s in dims)
        self._n = math.prod(self.shape)

    @property
    def n_features(self) -> int:
        return self._n

    @property
    def n_active(self) -> int:
        return 1

    def active(self, x: Any) -> np.ndarray:
        """``[flat index]`` of state ``x`` (an int, or a tuple of ints for a multi-dim shape)."""
        idx = np.atleast_1d(np.asarray(x))
        if idx.dtype.kind == "f":
            if np.isnan(idx).any():
                raise ValueError(f"state contains NaN: {x!r}")
            if (idx != np.round(idx)).any():
                raise ValueError(f"state must be integers, got {x!r}")
            idx = idx.astype(np.int64)
        elif idx.dtype.kind not in "iu":
            raise ValueError(f"state must be integers, got {x!r}")
        if idx.shape != (len(self.shape),):
            raise ValueError(f"state must have {len(self.shape)} index(es), got {x!r}")
        if (idx < 0).any() or (idx >= np.asarray(self.shape)).any():
            raise ValueError(f"state {x!r} out of range for shape {self.shape}")
        return np.array([np.ravel_multi_index(tuple(idx), self.shape)], dtype=np.intp)

    def active_list(self, x: Any) -> list[int]:
        """:meth:`active` as a list of ints."""
        return self.active(x).tolist()

    def spec(self) -> dict[str, Any]:
        return {"kind": "tabular", "shape": list(self.shape)}

    def __repr__(self) -> str:
        return f"TabularStates(shape={self.shape})"


def features_from_spec(spec: dict[str, Any]) -> TileCoder | TabularStates:
    """Rebuild a coder from its :meth:`spec` (ValueError for an unknown ``kind``)."""
    params = dict(spec)
    kind = params.pop("kind", None)
    if kind == "tiles":
        return TileCoder(**params)
    if kind == "tabular":
        return TabularStates(**params)
    raise ValueError(f'unknown feature coder kind {kind!r}; expected "tiles" or "tabular"')
