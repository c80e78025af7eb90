"""Effort-driven RL on the virtual walker (issue 16): the agent against fixed guidance.

Trains the effort task's Sarsa(λ) (``services/rl_agent/effort_task.py``) on a population of
virtual walkers, then evaluates it greedily on held-out walkers (other seeds; impairments
inside and outside the training range) against fixed settings: guidance 0.7 (the warm-up's
last, the clinic's usual) and full guidance, both at 1.6 km/h, BWS 0.3, no shield. Prints
the mean latent effort (ground truth) and the measured effort (patient power relative to the
warm-up's) over the session's last half, and the share of seconds with HR in the band.

    .venv/bin/python tests/bench/effort_rl.py [--train 150] [--quick]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from services.offline.gait_effort import make_gait_effort_env, walker_population
from services.rl_agent.effort_task import make_effort_agent, run_session, train_effort
from services.rl_agent.gait_env import GaitEnvSettings


def evaluate(walkers, agent, seed0: int) -> dict[str, dict[str, float]]:
    rl_env = make_gait_effort_env(walkers)
    fixed_env = make_gait_effort_env(walkers, GaitEnvSettings(shield=False))
    rows = {}
    for name, env, agent_, opts in (
        ("rl", rl_env, agent, {}),
        ("fixed g0.7", fixed_env, None, {}),
        ("fixed g1.0", fixed_env, None, {"guidance": 1.0}),
    ):
        lat, meas, band, worst, shield = [], [], [], [], []
        for i in range(len(walkers)):
            r = run_session(env, seed0 + i, agent=agent_, options={**opts, "walker": i})
            half = len(r["latent"]) // 2
            lat.append(np.mean(r["latent"][half:]))
            meas.append(np.mean(r["measured"][half:]))
            band.append(np.mean(r["in_band"]))
            worst.append(min(r["in_band"]))
            shield.append(np.mean(r["shielded"]))
        rows[name] = {
            "latent": float(np.mean(lat)), "latent_min": float(np.min(lat)),
            "measured": float(np.mean(meas)), "in_band": float(np.mean(band)),
            "worst_window": float(np.min(worst)), "shielded": float(np.mean(shield)),
            "per_walker": [round(x, 3) for x in lat],
        }  # fmt: skip
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--train", type=int, default=150, help="training sessions")
    ap.add_argument("--seed", type=int, default=0, help="agent seed")
    ap.add_argument("--quick", action="store_true", help="30 training sessions, 4 walkers each")
    args = ap.parse_args()
    n_train, n_eval = (30, 4) if args.quick else (args.train, 12)
    train = walker_population(30, 1000, impairment=(0.3, 0.7))
    sets = {
        "training walkers (seeds 1000-, I 0.3-0.7)": (train[:n_eval], 7000),
        "held-out, I 0.3-0.7 (seeds 5000-)": (walker_population(n_eval, 5000), 9000),
        "held-out, I 0.1-0.3 and 0.7-0.85 (seeds 6000-)": (
            walker_population(n_eval // 2, 6000, impairment=(0.1, 0.3))
            + walker_population(n_eval - n_eval // 2, 6100, impairment=(0.7, 0.85)),
            9500,
        ),
    }
    env = make_gait_effort_env(train)
    agent = make_effort_agent(args.seed)
    t0 = time.perf_counter()
    train_effort(env, agent, range(n_train))
    dt = time.perf_counter() - t0
    print(f"trained {n_train} sessions (25 decisions of 60 s after a 7-min warm-up) in {dt:.0f} s "
          f"({dt / n_train:.2f} s per 32-min session)")  # fmt: skip
    print("| walkers | n | policy | latent effort, last half (min) | measured | HR in band "
          "(worst window) | shielded |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for label, (walkers, seed0) in sets.items():
        for name, r in evaluate(walkers, agent, seed0).items():
            lat = f"{r['latent']:.3f} ({r['latent_min']:.3f})"
            band = f"{100 * r['in_band']:.1f} % ({100 * r['worst_window']:.0f} %)"
            print(f"| {label} | {len(walkers)} | {name} | {lat} | {r['measured']:.2f} | {band} "
                  f"| {100 * r['shielded']:.0f} % |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
