"""Sarsa(λ) and Watkins's Q(λ) with binary features and eligibility traces.

Python and numpy (Sutton & Barto, 2nd ed., chapter 12: §12.7 Sarsa(λ) with binary
features and linear function approximation, §12.10 Watkins's Q(λ)).

Definitions
-----------
Values
    ``q(s, a) = Σ_{i ∈ F(s)} w[a, i]``: linear in the binary features ``F(s)``
    given by the feature coder (:mod:`services.rl_agent.tiles`), one weight row
    per action. Every weight starts at ``initial_q / n_active`` so that every
    ``q(s, a)`` starts at ``initial_q`` (optimistic when above the returns:
    it makes even a greedy agent explore).
Step size
    ``alpha`` is the step size *per active feature*: with ``n`` tilings pass
    ``α/n`` (the book's "α = 0.5/8"); a step moves ``q(S, A)`` by about
    ``n·alpha·δ``, i.e. ``alpha·n`` is the fraction of the error corrected.
Update (``step``, one transition ``S, A → R, S'``; the book's pseudocode)
    ``δ = R − q(S, A)`` (with the current weights); the traces of ``F(S)`` in
    row ``A`` become 1 (``trace="replacing"``) or grow by 1 (``"accumulating"``).
    At a terminal ``S'``: ``w ← w + alpha·δ·z`` and the episode ends. Otherwise
    ``A'`` is chosen by the behaviour policy from ``q(S', ·)`` (weights before
    this update), ``δ += γ·q(S', A')`` (Sarsa) or ``δ += γ·max_a q(S', a)`` (Q),
    ``w ← w + alpha·δ·z``, then ``z ← γλz`` — except for Q(λ) after a non-greedy
    ``A'`` (``q(S', A') < max_a q(S', a)``; ties count as greedy), when ``z ← 0``:
    the greedy target policy would not have taken ``A'``, so earlier actions get
    no credit for what follows.
Policies
    ``"egreedy"``: with probability ``epsilon`` an action uniformly at random
    (greedy ones included), else a greedy one (greedy: within ``TIE_TOLERANCE``
    ``= 1e-9·max(1, |max q|)`` of the best value, which absorbs the rounding of
    the implementation, see the class). ``"softmax"``:
    ``π(a) ∝ exp((q(a) − max q)/temperature)``. Ties among greedy actions are
    broken uniformly by the agent's seeded generator, so a run is reproducible
    from its seed (with ``epsilon = 0`` and equal weights the first moves are
    random, not always action 0).
Learning flag
    With ``learning = False`` ``start``/``step`` only choose actions (traces,
    weights and δ statistics untouched; the step and episode counts still move).
Observations
    Whatever the feature coder takes; NaN is a ValueError and a tile coder clips
    values outside its box to the box (see :mod:`services.rl_agent.tiles`).
Model file (``save`` / ``load``)
    One ``.npz`` (compressed) written and read with ``allow_pickle=False``: ``weights``
    (``n_actions × n_features`` float64), optionally ``traces`` with the episode
    in progress, and ``__header__``, a JSON string with ``format``
    (``"mimics.rl_agent.agent"``), ``version`` (``FORMAT_VERSION``), the settings,
    ``n_actions``, the feature coder's spec, the generator state and the counters.
    Without traces a loaded agent continues with ``start``. ``save`` first folds the
    scaled representation (see the class; no change in real arithmetic), so a loaded
    agent gives bit for bit the same ``q`` and actions as the saved one.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from operator import itemgetter
from pathlib import Path
from typing import Any, Literal

import numpy as np

from services.rl_agent.tiles import Features, features_from_spec

__all__ = [
    "FORMAT_VERSION",
    "TIE_TOLERANCE",
    "AgentSettings",
    "LambdaAgent",
    "softmax_probabilities",
]

FORMAT = "mimics.rl_agent.agent"
FORMAT_VERSION = 1


@dataclass(frozen=True, slots=True)
class AgentSettings:
    """How the agent learns and acts (see the module docstring for the definitions)."""

    algorithm: Literal["sarsa", "q"] = "sarsa"
    trace: Literal["replacing", "accumulating"] = "replacing"
    lam: float = 0.9
    alpha: float = 0.1  # per active feature: α / n_tilings
    gamma: float = 0.99
    policy: Literal["egreedy", "softmax"] = "egreedy"
    epsilon: float = 0.1
    temperature: float = 1.0
    initial_q: float = 0.0

    def __post_init__(self) -> None:
        if self.algorithm not in ("sarsa", "q"):
            raise ValueError(f'algorithm must be "sarsa" or "q", got {self.algorithm!r}')
        if self.trace not in ("replacing", "accumulating"):
            raise ValueError(f'trace must be "replacing" or "accumulating", got {self.trace!r}')
        if self.policy not in ("egreedy", "softmax"):
            raise ValueError(f'policy must be "egreedy" or "softmax", got {self.policy!r}')
        if not 0.0 <= self.lam <= 1.0:
            raise ValueError(f"lam must be in [0, 1], got {self.lam!r}")
        if not (math.isfinite(self.alpha) and self.alpha > 0.0):
            raise ValueError(f"alpha must be a positive number, got {self.alpha!r}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma!r}")
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {self.epsilon!r}")
        if not (math.isfinite(self.temperature) and self.temperature > 0.0):
            raise ValueError(f"temperature must be a positive number, got {self.temperature!r}")
        if not math.isfinite(self.initial_q):
            raise ValueError(f"initial_q must be finite, got {self.initial_q!r}")


def softmax_probabilities(q: np.ndarray, temperature: float) -> np.ndarray:
    """``exp((q − max q)/temperature)`` normalised (subtracting the max avoids overflow)."""
    e = np.exp((np.asarray(q, dtype=np.float64) - np.max(q)) / temperature)
    return e / e.sum()


# the traces are stored scaled (see LambdaAgent); the scale is folded back into them (an
# O(support) pass) once it falls below this, so that stored values stay below 1/_RENORM and
# the cancellation in u + S·y costs at most ~3 of the 16 digits
_RENORM = 1e-3
# actions whose values are within this (relative to max(1, |max q|)) of the best count as
# tied: the scaled representation rounds differently from the dense form (~1e-15 relative,
# up to ~1e-12 after the cancellation above), and without a tolerance that noise would
# decide exact ties (equal initial values, untouched actions) and Q(λ)'s trace cuts
TIE_TOLERANCE = 1e-9


class LambdaAgent:
    """Sarsa(λ) / Watkins's Q(λ) over ``n_actions`` actions and a binary feature coder.

    ``weights`` and ``traces`` are ``(n_actions, n_features)`` arrays (copies; assign
    ``weights`` to replace them).

    Implementation: per step only the ``n_active`` features of ``S`` and ``S'`` are
    touched, in plain Python (on arrays this small numpy's per-call overhead dominates:
    the dense update of every trace and weight cost ~100 µs a step). Exactly as the
    dense form in real arithmetic: the traces are kept as ``z = c·y`` and the weights
    as ``w = u + S·y`` with scalars ``c`` and ``S``; ``z ← γλz`` is ``c ← γλc``,
    ``w ← w + αδz`` is ``S ← S + αδc``, and setting a trace changes ``y`` there and
    moves the difference into ``u`` so that ``w`` is unchanged. Zeroing the traces or
    renormalising ``c`` folds ``S·y`` into ``u`` over the features whose trace is
    non-zero (the support), not the whole table.
    """

    def __init__(
        self,
        n_actions: int,
        features: Features,
        settings: AgentSettings | None = None,
        seed: int = 0,
    ) -> None:
        if int(n_actions) != n_actions or n_actions < 1:
            raise ValueError(f"n_actions must be a positive integer, got {n_actions!r}")
        self.n_actions = int(n_actions)
        self.features = features
        self.settings = settings if settings is not None else AgentSettings()
        self.seed = seed
        self.learning = True
        s = self.settings
        self._nf = int(features.n_features)
        # one list per action: itemgetter(*F) then reads a row's n_active values in C
        self._u = [[s.initial_q / features.n_active] * self._nf for _ in range(self.n_actions)]
        self._y = [[0.0] * self._nf for _ in range(self.n_actions)]
        self._S = 0.0
        self._c = 1.0
        self._support: list[set[int]] = [set() for _ in range(self.n_actions)]
        self._rng = np.random.default_rng(seed)
        self._active = getattr(features, "active_list", None) or (
            lambda x: features.active(x).tolist()
        )
        self._features_now: list[int] | None = None
        self._action: int | None = None
        self.steps = 0
        self.episodes = 0
        self.updates = 0
        self._abs_delta_sum = 0.0
        # hot-path constants
        self._alpha = s.alpha
        self._gamma = s.gamma
        self._decay = s.gamma * s.lam
        self._replacing = s.trace == "replacing"
        self._sarsa = s.algorithm == "sarsa"
        self._softmax = s.policy == "softmax"
        self._epsilon = s.epsilon
        self._temperature = s.temperature

    # -- arrays -----------------------------------------------------------------------

    @property
    def weights(self) -> np.ndarray:
        """``w``, shape ``(n_actions, n_features)`` (a copy)."""
        return np.asarray(self._u) + self._S * np.asarray(self._y)

    @weights.setter
    def weights(self, value: np.ndarray) -> None:
        w = np.asarray(value, dtype=np.float64)
        if w.shape != (self.n_actions, self._nf):
            raise ValueError(f"weights must have shape {(self.n_actions, self._nf)}, got {w.shape}")
        if not np.isfinite(w).all():
            raise ValueError("weights must be finite")
        self._fold(self._c)
        self._u = w.tolist()

    @property
    def traces(self) -> np.ndarray:
        """``z``, shape ``(n_actions, n_features)`` (a copy)."""
        return self._c * np.asarray(self._y)

    def _fold(self, scale: float) -> None:
        """Fold ``S·y`` into ``u`` on the support, then ``y ← scale·y``; ``S = 0``, ``c = 1``."""
        S = self._S
        for ua, ya, support in zip(self._u, self._y, self._support, strict=True):
            if scale == 0.0:
                for i in support:
                    ua[i] += S * ya[i]
                    ya[i] = 0.0
                support.clear()
            else:
                for i in support:
                    ua[i] += S * ya[i]
                    ya[i] *= scale
        self._S = 0.0
        self._c = 1.0

    # -- acting -----------------------------------------------------------------------

    def _q_list(self, f: list[int]) -> list[float]:
        S = self._S
        if len(f) == 1:
            i = f[0]
            return [ua[i] + S * ya[i] for ua, ya in zip(self._u, self._y, strict=True)]
        get = itemgetter(*f)
        if S == 0.0:
            return [sum(get(ua)) for ua in self._u]
        return [sum(get(ua)) + S * sum(get(ya)) for ua, ya in zip(self._u, self._y, strict=True)]

    def _greedy(self, q: list[float]) -> int:
        m = max(q)
        floor = m - TIE_TOLERANCE * max(1.0, abs(m))
        best = [a for a, v in enumerate(q) if v >= floor]
        if len(best) == 1:
            return best[0]
        return best[min(int(self._rng.random() * len(best)), len(best) - 1)]

    def _choose(self, q: list[float], greedy: bool = False) -> int:
        if greedy:
            return self._greedy(q)
        if self._softmax:
            m = max(q)
            e = [math.exp((v - m) / self._temperature) for v in q]
            u = self._rng.random() * sum(e)
            acc = 0.0
            for a, ea in enumerate(e):
                acc += ea
                if u < acc:
                    return a
            return self.n_actions - 1
        if self._epsilon > 0.0 and self._rng.random() < self._epsilon:
            return min(int(self._rng.random() * self.n_actions), self.n_actions - 1)
        return self._greedy(q)

    def q(self, obs: Any) -> np.ndarray:
        """``q(obs, a)`` for every action, shape ``(n_actions,)``."""
        return np.asarray(self._q_list(self._active(obs)))

    def act(self, obs: Any, greedy: bool = False) -> int:
        """An action for ``obs`` from the behaviour policy (or greedy); no learning, no episode."""
        return self._choose(self._q_list(self._active(obs)), greedy)

    def probabilities(self, obs: Any) -> np.ndarray:
        """The behaviour policy's action probabilities at ``obs`` (greedy ties share)."""
        q = self.q(obs)
        if self._softmax:
            return softmax_probabilities(q, self._temperature)
        m = float(q.max())
        best = q >= m - TIE_TOLERANCE * max(1.0, abs(m))
        return self._epsilon / self.n_actions + (1.0 - self._epsilon) * best / best.sum()

    # -- learning ---------------------------------------------------------------------

    def reset_traces(self) -> None:
        """Zero the eligibility traces (done by ``start``)."""
        self._fold(0.0)

    def start(self, obs: Any) -> int:
        """Begin an episode at ``obs`` (traces zeroed) and return the first action."""
        f = self._active(obs)
        self.reset_traces()
        a = self._choose(self._q_list(f))
        self._features_now, self._action = f, a
        self.episodes += 1
        return a

    def step(self, reward: float, obs: Any, done: bool = False) -> int | None:
        """Learn from ``S, A → reward, obs`` and return the next action (None when ``done``)."""
        f, a = self._features_now, self._action
        if f is None or a is None:
            raise ValueError("step() without an episode in progress: call start() first")
        reward = float(reward)
        if not math.isfinite(reward):
            raise ValueError(f"reward must be finite, got {reward!r}")
        self.steps += 1
        if not self.learning:
            if done:
                self._features_now = self._action = None
                return None
            f2 = self._active(obs)
            a2 = self._choose(self._q_list(f2))
            self._features_now, self._action = f2, a2
            return a2
        ua, ya, S, c = self._u[a], self._y[a], self._S, self._c
        delta = reward - (sum([ua[i] for i in f]) + S * sum([ya[i] for i in f]))
        inv = 1.0 / c
        replacing = self._replacing
        for i in f:
            yi = ya[i]
            yn = inv if replacing else yi + inv  # z = 1, or z + 1 = c·(y + 1/c)
            ua[i] += S * (yi - yn)
            ya[i] = yn
        self._support[a].update(f)
        if done:
            self._S = S + self._alpha * delta * c
            self._count(delta)
            self._features_now = self._action = None
            return None
        f2 = self._active(obs)
        q2 = self._q_list(f2)
        a2 = self._choose(q2)
        q2a = q2[a2]
        if self._sarsa:
            delta += self._gamma * q2a
            cut = False
        else:
            qmax = max(q2)
            delta += self._gamma * qmax
            cut = q2a < qmax - TIE_TOLERANCE * max(1.0, abs(qmax))
        self._S = S + self._alpha * delta * c
        self._count(delta)
        c *= self._decay
        if cut or c == 0.0:
            self._fold(0.0)
        elif c < _RENORM:
            self._fold(c)
        else:
            self._c = c
        self._features_now, self._action = f2, a2
        return a2

    def _count(self, delta: float) -> None:
        self.updates += 1
        self._abs_delta_sum += abs(delta)

    def stats(self) -> dict[str, Any]:
        """``steps`` (transitions), ``episodes`` (started), ``updates`` (learning steps),
        ``mean_abs_delta`` (mean |δ| over the updates; None before any)."""
        return {
            "steps": self.steps,
            "episodes": self.episodes,
            "updates": self.updates,
            "mean_abs_delta": self._abs_delta_sum / self.updates if self.updates else None,
        }

    # -- persistence ------------------------------------------------------------------

    def save(self, path: str | Path, *, traces: bool = False) -> None:
        """Write the agent to ``path`` (npz, no pickle); ``traces=True`` keeps the episode."""
        in_episode = traces and self._action is not None
        # fold the scaled form first (no change in real arithmetic): the arrays written are
        # then the agent's exact state, and a loaded agent computes bit for bit the same
        self._fold(self._c)
        header: dict[str, Any] = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "n_actions": self.n_actions,
            "settings": asdict(self.settings),
            "features": self.features.spec(),
            "seed": self.seed if isinstance(self.seed, int) else None,
            "rng": self._rng.bit_generator.state,
            "learning": self.learning,
            "counters": {
                "steps": self.steps,
                "episodes": self.episodes,
                "updates": self.updates,
                "abs_delta_sum": self._abs_delta_sum,
            },
            "episode": (
                {"features": list(self._features_now or ()), "action": self._action}
                if in_episode
                else None
            ),
        }
        arrays = {"weights": self.weights}
        if in_episode:
            arrays["traces"] = self.traces
        with open(path, "wb") as fh:  # compressed: a large table is mostly initial values
            np.savez_compressed(fh, __header__=np.array(json.dumps(header)), **arrays)

    @classmethod
    def load(cls, path: str | Path) -> LambdaAgent:
        """Read an agent written by :meth:`save`; ValueError for a wrong format or version."""
        with np.load(path, allow_pickle=False) as npz:
            if "__header__" not in npz.files:
                raise ValueError(f"{path} is not an RL agent file (no header)")
            header = json.loads(str(npz["__header__"][()]))
            if header.get("format") != FORMAT:
                raise ValueError(f"{path} is not an RL agent file: {header.get('format')!r}")
            if header.get("version") != FORMAT_VERSION:
                raise ValueError(
                    f"{path} has agent format version {header.get('version')!r}; "
                    f"this code reads version {FORMAT_VERSION}"
                )
            weights = np.array(npz["weights"], dtype=np.float64)
            traces = np.array(npz["traces"], dtype=np.float64) if "traces" in npz.files else None
        features = features_from_spec(header["features"])
        agent = cls(
            header["n_actions"],
            features,
            AgentSettings(**header["settings"]),
            seed=header["seed"] if header["seed"] is not None else 0,
        )
        agent.weights = weights
        agent._rng.bit_generator.state = header["rng"]
        agent.learning = bool(header["learning"])
        c = header["counters"]
        agent.steps, agent.episodes, agent.updates = c["steps"], c["episodes"], c["updates"]
        agent._abs_delta_sum = float(c["abs_delta_sum"])
        episode = header.get("episode")
        if episode is not None and traces is not None:
            if traces.shape != weights.shape:
                raise ValueError(
                    f"{path}: traces of shape {traces.shape}, expected {weights.shape}"
                )
            agent._y = traces.tolist()
            agent._support = [set(np.flatnonzero(row).tolist()) for row in traces]
            agent._features_now = [int(k) for k in episode["features"]]
            agent._action = int(episode["action"])
        return agent
