"""Pre-training a difficulty agent on a population of virtual subjects (``mimics rl-train``).

Six decisions are too few for an agent to learn a person from scratch, so the agent
the station runs can start from a *population prior*: sessions of
:class:`~services.rl_agent.env.DifficultyEnv` with other subjects drawn from the same
population (``subjects`` of them, taken in turn), never the person it will meet.
The subjects come from a *family* of simulated people
(:func:`common.sim.family.sample_person`): subject ``i`` is drawn from
``models[i % len(models)]``, by default :data:`~common.sim.family.TRAINING_MODELS`
(never the held-out models, on which the closed loop is evaluated), so that the
prior is not that of one model of a person. Sessions may start from several levels
(``start_levels``, taken in turn for each subject), as the protocol's sessions do.
``mimics evaluate-loop`` pre-trains its ``rl`` agents this way; ``mimics rl-train``
does it once and saves the agent for the service (``[service.rl_agent] model_path``).

The settings are the service's (:class:`~services.rl_agent.service.RlSettings`:
task, reward, levels, decision interval and number of decisions), so the saved agent
observes and is rewarded as it will be online.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import msgspec
import numpy as np

from common.sim.family import TRAINING_MODELS, sample_person
from common.sim.populations import POPULATION_ALIASES
from services.rl_agent.agent import LambdaAgent
from services.rl_agent.cli_args import PRIOR_SESSIONS, add_rl_train_arguments
from services.rl_agent.env import DifficultyEnv, EnvSettings
from services.rl_agent.policies import make_difficulty_agent

__all__ = ["add_rl_train_arguments", "pretrain_agent", "rl_train_main"]

Progress = Callable[[int, int, float], None]


def pretrain_agent(
    population: str,
    settings: EnvSettings,
    *,
    task: str = "band",
    sessions: int = PRIOR_SESSIONS,
    subjects: int = 20,
    seed: int | np.random.SeedSequence = 0,
    agent_seed: int = 0,
    progress: Progress | None = None,
    models: Sequence[str] = TRAINING_MODELS,
    start_levels: Sequence[int] | None = None,
) -> tuple[LambdaAgent, dict[str, Any]]:
    """A ``task`` agent trained on ``sessions`` sessions of ``subjects`` drawn from ``population``.

    ``seed`` (an int or a SeedSequence) draws the subjects and seeds the sessions;
    subject ``i`` is of ``models[i % len(models)]`` (members of
    :mod:`common.sim.family`); session ``k`` plays subject ``k % subjects`` from
    ``start_levels[(k // subjects) % len(start_levels)]`` (None: the settings' start
    level). ``progress(done, total, in_band)`` is called every 10 sessions with the
    share of decisions in the optimal-challenge band so far. Returns the agent
    (learning on) and a summary: sessions, decisions, the in-band share over the first
    and the last fifth of the sessions, and the mean reward of each.
    """
    for name, v in (("sessions", sessions), ("subjects", subjects)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0 or (name == "subjects" and v < 1):
            raise ValueError(f"{name} must be a positive integer, got {v!r}")
    models = tuple(models)
    if not models:
        raise ValueError("models must name at least one member of the family")
    starts: tuple[int | None, ...] = (None,) if start_levels is None else tuple(start_levels)
    lo, hi = settings.levels
    if not starts or any(k is not None and not lo <= int(k) <= hi for k in starts):
        raise ValueError(f"start_levels must lie in {lo}..{hi}, got {start_levels!r}")
    root = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(int(seed))
    agent = make_difficulty_agent(agent_seed, task=task)  # type: ignore[arg-type]
    envs = [
        DifficultyEnv(
            sample_person(
                models[i % len(models)],
                population,
                int(s.generate_state(1)[0]),
                levels=settings.levels,
            ),
            settings,
        )
        for i, s in enumerate(root.spawn(subjects))
    ]
    in_band: list[list[bool]] = []
    rewards: list[list[float]] = []
    for k in range(sessions):
        env = envs[k % len(envs)]
        start = starts[(k // len(envs)) % len(starts)]
        options = None if start is None else {"start_level": int(start)}
        obs, _ = env.reset(seed=int(root.generate_state(1)[0]) + k, options=options)
        action = agent.start(obs)
        done = False
        inb, rew = [], []
        while not done:
            obs, reward, _, done, info = env.step(int(action))
            inb.append(env.subject.in_band(info["challenge"]))  # type: ignore[union-attr]
            rew.append(float(reward))
            action = agent.step(reward, obs, done=done)
        in_band.append(inb)
        rewards.append(rew)
        if progress is not None and ((k + 1) % 10 == 0 or k + 1 == sessions):
            progress(k + 1, sessions, float(np.mean([x for s in in_band for x in s])))
    fifth = max(1, sessions // 5)

    def share(rows: list[list[Any]]) -> float | None:
        flat = [x for r in rows for x in r]
        return float(np.mean(flat)) if flat else None

    summary = {
        "population": population,
        "task": task,
        "models": list(models),
        "answer_options": list(settings.answer_options),
        "sessions": sessions,
        "subjects": subjects,
        "decisions": sum(len(r) for r in rewards),
        "in_band_first": share(in_band[:fifth]),
        "in_band_last": share(in_band[-fifth:]),
        "mean_reward_first": share(rewards[:fifth]),
        "mean_reward_last": share(rewards[-fifth:]),
    }
    return agent, summary


# ---------------------------------------------------------------------- command line


def rl_train_main(args: argparse.Namespace, rl: Any = None) -> int:
    """``mimics rl-train``: pre-train, save, print the summary; ValueError on bad input.

    ``rl`` is the station's ``[service.rl_agent]`` (an ``RlSettings``; ``services.cli``
    reads it from ``--config``/``--set service.rl_agent.KEY=VALUE``); default the defaults.
    ``--task`` (default ``rl.task``) picks a difficulty task; the effort task trains on walkers
    in the simulated Lokomat, composed offline (``services.offline.gait_effort:
    effort_train_main``, which ``services.cli`` calls for it): here it is a ValueError.
    """
    from services.rl_agent.settings import RlSettings

    if rl is None:
        rl = RlSettings()
    task = getattr(args, "task", None) or rl.task
    if task == "effort":  # its walkers and robot are composed in services/offline
        raise ValueError("the effort task trains with services.offline.gait_effort")
    if task != rl.task:
        rl = RlSettings(**{**msgspec.structs.asdict(rl), "task": task})
    if args.population is None:
        raise ValueError(f"--population is required for the {task} task")
    population = POPULATION_ALIASES[args.population]
    answers = getattr(args, "answers", "ternary")
    options = ("harder", "easier") if answers == "binary" else ("harder", "same", "easier")
    env = replace(rl.env(), start_level=None, answer_options=options)
    t0 = time.perf_counter()

    def progress(done: int, total: int, in_band: float) -> None:
        print(
            f"rl-train: {done}/{total} sessions, {100 * in_band:.0f} % of decisions in band "
            f"({time.perf_counter() - t0:.1f} s)",
            file=sys.stderr,
            flush=True,
        )

    agent, summary = pretrain_agent(
        population,
        env,
        task=rl.task,
        sessions=PRIOR_SESSIONS if args.sessions is None else args.sessions,
        subjects=20 if args.subjects is None else args.subjects,
        seed=args.seed,
        agent_seed=rl.seed,
        progress=progress,
        models=getattr(args, "models", None) or TRAINING_MODELS,
        start_levels=getattr(args, "start_levels", None),
    )
    try:
        agent.save(args.out)
    except OSError as exc:
        raise ValueError(f"cannot write {args.out}: {exc}") from None
    summary.update(out=str(args.out), wall_s=time.perf_counter() - t0)
    if args.json:
        print(json.dumps(summary))
    else:

        def pct(v: float | None) -> str:
            return "-" if v is None else f"{100 * v:.0f} %"

        print(
            f"rl-train: {rl.task} agent, {summary['sessions']} sessions "
            f"({summary['decisions']} decisions) on {summary['subjects']} {population} subjects "
            f"of {', '.join(summary['models'])}, {answers} answers; "
            f"in band {pct(summary['in_band_first'])} (first fifth) -> "
            f"{pct(summary['in_band_last'])} (last fifth); saved to {args.out}\n"
            f'use it: --set service.rl_agent.model_path="{args.out}"'
        )
    return 0
