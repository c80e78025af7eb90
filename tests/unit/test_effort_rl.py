"""The effort task (issue 16): measured effort, the HR band's shield, and a tiny training run.

The full measurement (100 training sessions, 12 held-out walkers per set) is
``tests/bench/effort_rl.py``; the figures are in ``services/rl_agent/README.md``
("Effort-driven RL"). Here: short sessions (8-12 decisions) and 4 training sessions, floors
well below what the benchmark measures.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.offline.gait_effort import make_gait_effort_env, walker_population
from services.rl_agent.effort_task import make_effort_agent, run_session, train_effort
from services.rl_agent.gait_env import GaitEnvSettings

SHORT = GaitEnvSettings(n_decisions=8)


def test_measured_effort_follows_the_latent_effort() -> None:
    """Less guidance: the patient's measured power and share rise, as its latent effort does."""
    settings = GaitEnvSettings(n_decisions=2, shield=False)
    env = make_gait_effort_env(walker_population(1, 77), settings)
    by_g = {}
    for g in (1.0, 0.4):
        r = run_session(env, 3, options={"walker": 0, "guidance": g})
        by_g[g] = (r["latent"][-1], r["measured"][-1], r["share"][-1])
    assert all(lo < hi for lo, hi in zip(by_g[1.0], by_g[0.4], strict=True)), by_g


def test_the_shield_keeps_a_pushing_policy_in_the_band() -> None:
    """Always "speed+" then "guidance−": unshielded the HR leaves the band, shielded it does not."""
    walkers = walker_population(1, 31, impairment=(0.75, 0.75))

    def push(obs: np.ndarray, info: dict) -> int:
        return 4 if info["speed_kmh"] < 3.0 else 1

    out = {}
    for shield in (False, True):
        env = make_gait_effort_env(walkers, GaitEnvSettings(n_decisions=12, shield=shield))
        r = run_session(env, 5, policy=push, options={"walker": 0})
        out[shield] = (np.mean(r["in_band"]), np.mean(r["shielded"]))
    assert out[False][0] < 0.9, out
    assert out[True][0] >= 0.99 and out[True][1] > 0, out


def test_a_tiny_training_run_raises_effort_over_full_guidance_within_the_band() -> None:
    """4 training sessions of 8 decisions; on 2 held-out walkers the greedy agent's latent
    effort in the last half beats full guidance by 30 %, HR in the band ≥ 99 % of the time."""
    env = make_gait_effort_env(walker_population(6, 1000), SHORT)
    agent = train_effort(env, make_effort_agent(0), range(4))
    held = walker_population(2, 5000)
    rl_env = make_gait_effort_env(held, SHORT)
    fixed_env = make_gait_effort_env(held, GaitEnvSettings(n_decisions=8, shield=False))
    rl, full, band = [], [], []
    for i in range(2):
        r = run_session(rl_env, 900 + i, agent=agent, options={"walker": i})
        f = run_session(fixed_env, 900 + i, options={"walker": i, "guidance": 1.0})
        rl.append(np.mean(r["latent"][4:]))
        full.append(np.mean(f["latent"][4:]))
        band.append(np.mean(r["in_band"]))
    assert np.mean(rl) > 1.3 * np.mean(full), (rl, full)
    assert min(band) >= 0.99, band


def test_settings_are_checked() -> None:
    with pytest.raises(ValueError):
        GaitEnvSettings(band_high=0.0)
    with pytest.raises(ValueError):
        GaitEnvSettings(n_decisions=0)
