"""The gait effort task's composition: the simulated Lokomat and the study's heart-rate model.

:class:`services.rl_agent.gait_env.GaitEffortEnv` is given its robot and its heart-rate
model (services never import each other); this module, a composition like the rest of
``services/offline/``, gives it :class:`services.gait.lokomat.SimulatedLokomat` and
:func:`services.state_estimator.hr_model.identify`, and draws the walker populations the
benchmark and the tests train and evaluate on; :func:`run_online_session` plays the effort
task as the station plays it online (:class:`~services.rl_agent.effort_online.EffortDecider`
on each task period's means), to check what the environment's policy does there.
"""

from __future__ import annotations

import argparse
from typing import Any

import msgspec
import numpy as np

from common.sim.walker import VirtualWalker, WalkerParams
from services.gait.lokomat import CHANNELS, LokomatSettings, SimulatedLokomat
from services.rl_agent.agent import LambdaAgent
from services.rl_agent.effort_online import EffortDecider
from services.rl_agent.gait_env import (
    GaitEffortEnv,
    GaitEnvSettings,
    hr_band,
    measure_window,
    tanaka_hr_max,
)
from services.state_estimator.hr_model import HeartRateModel, HrParams, identify, simulate

__all__ = [
    "FittedHr",
    "fit_hr",
    "make_gait_effort_env",
    "run_online_session",
    "walker_population",
]

#: where an online effort session starts walking (the environment's reference block and the
#: setting its decisions start from: its warm-up's last)
ONLINE_START: tuple[float, float] = (1.6, 0.7)

#: the Lokomat's tick for training: its ramps are per tick (exact at any rate), the walker's
#: fastest lag is 8 s; 4 Hz is 50x faster than the stream's 200 Hz
TRAIN_RATE_HZ = 4.0


class FittedHr:
    """The study's heart-rate model identified on a warm-up: run online (1 s steps) on the
    measured inputs, and forecast where holding new inputs takes the heart rate."""

    def __init__(self, params: HrParams, r2: float) -> None:
        self.params = params
        self.r2 = r2
        self.hr_rest = params.hr_rest
        self._model = HeartRateModel(params)
        self._speed: list[float] = []
        self._power: list[float] = []

    def step(self, dt: float, speed: float, power: float) -> float:
        if dt != 1.0:
            raise ValueError("FittedHr steps at 1 s (the warm-up's sampling)")
        self._speed.append(speed)
        self._power.append(power)
        return self._model.step(dt, speed, power)

    def forecast(self, seconds: float, speed: float, power: float) -> float:
        """The model's heart rate after the inputs so far, then ``speed`` and ``power`` held
        for ``seconds`` (:func:`~services.state_estimator.hr_model.simulate`, exact)."""
        n = max(1, round(seconds))
        v = np.r_[self._speed, np.full(n, speed)]
        p = np.r_[self._power, np.full(n, power)]
        return float(simulate(self.params, 1.0, speed=v, power=p)[-1])


def fit_hr(
    t: np.ndarray, hr: np.ndarray, speed: np.ndarray, power: np.ndarray, seed: int = 0,
    *, maxiter: int = 20, popsize: int = 6,
) -> FittedHr:  # fmt: skip
    """:func:`~services.state_estimator.hr_model.identify` on the warm-up (speed and power);
    a short global search (~0.2 s; the warm-up's few steps need no more)."""
    fit = identify(t, hr, speed=speed, power=power, seed=seed, maxiter=maxiter, popsize=popsize)
    return FittedHr(fit.params, fit.r2_identify)


def make_robot(walker: VirtualWalker, seed: int, rate: float = TRAIN_RATE_HZ) -> SimulatedLokomat:
    """The simulated Lokomat at ``rate`` Hz with ``walker`` in it, BWS 0.3 to start."""
    return SimulatedLokomat(walker, seed=seed, settings=LokomatSettings(rate=rate))


def walker_population(
    n: int, seed: int, impairment: tuple[float, float] = (0.3, 0.7),
    population: str = "chronic_stroke",
) -> list[WalkerParams]:  # fmt: skip
    """``n`` walkers of ``population`` (seeds ``seed, seed + 1, …``), each impairment drawn
    uniformly in ``impairment`` (the population's own draw sets the rest)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        p = WalkerParams.sample(population, seed=seed + i)
        imp = float(rng.uniform(*impairment))
        out.append(msgspec.structs.replace(p, impairment=imp, subject=f"w{seed + i}"))
    return out


def make_gait_effort_env(
    walkers: list[WalkerParams], settings: GaitEnvSettings | None = None,
    rate: float = TRAIN_RATE_HZ,
) -> GaitEffortEnv:  # fmt: skip
    """The effort task on ``walkers`` with the simulated Lokomat and the study's HR model."""
    return GaitEffortEnv(
        walkers, lambda w, s: make_robot(w, s, rate), fit_hr, settings or GaitEnvSettings()
    )


def run_online_session(
    walker: WalkerParams,
    seed: int,
    *,
    agent: LambdaAgent | None = None,
    settings: GaitEnvSettings | None = None,
    n_periods: int = 6,
    period_s: float = 120.0,
    rest_s: float = 120.0,
    pause_s: float = 5.0,
    start: tuple[float, float] = ONLINE_START,
    load_rise_bpm: float = 3.0,
    hr_noise_bpm: float = 1.0,
    rate: float = TRAIN_RATE_HZ,
) -> dict[str, Any]:
    """One session as the gait station runs it online, ``agent`` deciding (None: hold).

    A standing rest of ``rest_s`` (its mean heart rate is the band's floor), the belt at
    ``start`` (speed, guidance; BWS 0.3), then ``n_periods`` task periods of ``period_s``
    with ``pause_s`` between them (the question); after each, the
    :class:`~services.rl_agent.effort_online.EffortDecider` sees the period's means as the
    service receives them (the patient's power, the share of the work, the setting, the
    heart rate read once a second with ``hr_noise_bpm`` of noise) and its setting goes
    through the Lokomat's ``command()``. ``HR_max`` is Tanaka's from the walker's age, as the
    environment's. Returns per task period ``latent`` (the walker's mean effort, ground
    truth), ``measured`` (power over the first period's), ``in_band`` (the share of its
    seconds inside the band, the environment's definition), ``shielded``, ``speed``,
    ``guidance``, ``hr``, and the session's ``band``.
    """
    s = settings or GaitEnvSettings()
    w = VirtualWalker(walker, noise=s.walker_noise)
    w.reset(seed=seed)
    robot = make_robot(w, seed, rate)
    rng = np.random.default_rng(seed + 1)
    hr_max = tanaka_hr_max(walker.age_years)
    decider = None
    if agent is not None:
        agent.learning = False
        decider = EffortDecider(agent, s, hr_max_bpm=hr_max, load_rise_bpm=load_rise_bpm)

    def walk(seconds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rows, hrs, lat = [], [], []
        for _ in range(round(seconds)):
            rows.append(robot.run(1.0))
            hrs.append(w.output.heart_rate_bpm + hr_noise_bpm * rng.standard_normal())
            lat.append(w.output.effort)
        return np.concatenate(rows), np.array(hrs), np.array(lat)

    def command(v: float, g: float) -> None:
        for _ in range(50):  # within the robot's step limits, as the gait service does
            if not robot.command(speed_kmh=v, guidance=g, bws=s.bws).limited:
                return

    robot.stop_belt()
    _, rest_hr, _ = walk(rest_s)
    band = hr_band(float(np.mean(rest_hr)), hr_max, s.band_high)
    if decider is not None:
        decider.rest(float(np.mean(rest_hr)))
    command(*start)
    keys = ("latent", "measured", "in_band", "shielded", "speed", "guidance", "hr")
    out: dict[str, Any] = {k: [] for k in keys}
    out.update(band=band, impairment=walker.impairment)
    p_ref = None
    ch = {c: i for i, c in enumerate(CHANNELS)}
    for k in range(1, n_periods + 1):
        rows, hrs, lat = walk(period_s)
        p_pat, p_rob = measure_window(rows, CHANNELS, walker.walk_ratio)
        p_ref = p_pat if p_ref is None else p_ref
        lo, hi = band
        out["latent"].append(float(np.mean(lat)))
        out["measured"].append(p_pat / p_ref)
        out["in_band"].append(float(np.mean((hrs >= lo - s.margin_bpm) & (hrs <= hi))))
        out["speed"].append(robot.setpoint.speed_kmh)
        out["guidance"].append(robot.setpoint.guidance)
        out["hr"].append(float(np.mean(hrs)))
        shielded = False
        if decider is not None:
            gait = {
                "speed_mean_kmh": float(np.mean(rows[:, ch["speed_kmh"]])),
                "guidance_mean": float(np.mean(rows[:, ch["guidance"]])),
                "power_pos_mean_w": p_pat,
                "effort_share": p_pat / (p_pat + p_rob) if p_pat + p_rob > 0 else 0.0,
            }
            move = decider.decide(
                k, gait, {"mean_hr_bpm": float(np.mean(hrs))}, n_periods=n_periods
            )
            shielded = move.shielded
            command(move.speed_kmh, move.guidance)
        out["shielded"].append(float(shielded))
        if k < n_periods:
            walk(pause_s)
    return out


# ------------------------------------------------------------ mimics rl-train --task effort

#: where the held-out walkers' seeds start (the training walkers' start at 1000 + 1000·seed)
HELD_OUT_SEED = 5000


def train_walker_seed(seed: int) -> int:
    """The first walker seed of ``rl-train --task effort --seed seed``'s training walkers."""
    return 1000 + 1000 * int(seed)


def evaluate_online(
    agent: LambdaAgent,
    walkers: list[WalkerParams],
    seed0: int,
    **session: Any,
) -> dict[str, Any]:
    """The agent against fixed guidance (hold at the start setting) on ``walkers``, each in
    one :func:`run_online_session` per policy with the same seed (``seed0 + i``).

    Returns the means over walkers of the latent and measured effort over each session's
    last half, the gain of rl over fixed (relative, latent), the share of seconds with the
    heart rate in the band (mean and worst period), and rl's share of shielded decisions.
    """
    rows: dict[str, list[dict[str, Any]]] = {"rl": [], "fixed": []}
    for i, w in enumerate(walkers):
        for name, ag in (("rl", agent), ("fixed", None)):
            r = run_online_session(w, seed0 + i, agent=ag, **session)
            half = len(r["latent"]) // 2
            rows[name].append({
                "latent": float(np.mean(r["latent"][half:])),
                "measured": float(np.mean(r["measured"][half:])),
                "in_band": float(np.mean(r["in_band"])),
                "worst_period": float(np.min(r["in_band"])),
                "shielded": float(np.mean(r["shielded"])),
                "speed": r["speed"][-1], "guidance": r["guidance"][-1],
            })  # fmt: skip
    out: dict[str, Any] = {}
    for name, rs in rows.items():
        out[name] = {k: float(np.mean([x[k] for x in rs])) for k in rs[0]}
        out[name]["worst_period"] = float(np.min([x["worst_period"] for x in rs]))
        out[name]["latent_per_walker"] = [round(x["latent"], 3) for x in rs]
    out["gain_latent"] = out["rl"]["latent"] / out["fixed"]["latent"] - 1.0
    out["gain_measured"] = out["rl"]["measured"] / out["fixed"]["measured"] - 1.0
    return out


def effort_train_main(args: argparse.Namespace, rl: Any = None) -> int:
    """``mimics rl-train --task effort``: train the effort agent, save it, print a summary.

    Trains :func:`~services.rl_agent.effort_task.make_effort_agent` (seed ``rl.seed``) with
    :func:`~services.rl_agent.effort_task.train_effort` on ``--subjects`` walkers of
    ``--population`` (seeds ``1000 + 1000·seed`` on, impairments uniform in
    ``--impairment``), one :class:`~services.rl_agent.gait_env.GaitEffortEnv` session per
    ``--sessions`` (the environment's: a 7-min warm-up, ``--decisions`` of 60 s), with the
    ``[service.rl_agent]`` band (``hr_band_high``, ``hr_margin_bpm``). With ``--evaluate N``
    the agent then plays N held-out walkers (seeds 5000 on, or past the training walkers'
    when they reach 5000) as the station does (:func:`evaluate_online`: ``decisions`` task
    periods of ``decision_s``), against fixed guidance. ValueError on bad input.
    """
    import json
    import sys
    import time

    from common.sim.populations import POPULATION_ALIASES
    from services.rl_agent.cli_args import EFFORT_SESSIONS, EFFORT_WALKERS
    from services.rl_agent.effort_task import make_effort_agent, train_effort
    from services.rl_agent.settings import RlSettings

    rl = RlSettings(task="effort") if rl is None else rl
    population = POPULATION_ALIASES[args.population or "chronic"]
    sessions = EFFORT_SESSIONS if args.sessions is None else args.sessions
    n_walkers = EFFORT_WALKERS if args.subjects is None else args.subjects
    checks = (("sessions", sessions, 1), ("subjects", n_walkers, 1),
              ("decisions", args.decisions, 1), ("evaluate", args.evaluate, 0))  # fmt: skip
    for name, v, least in checks:
        if v < least:
            raise ValueError(f"--{name} must be at least {least}, got {v}")
    first = train_walker_seed(args.seed)
    if first < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    impairment = tuple(args.impairment)
    walkers = walker_population(n_walkers, first, impairment, population)  # type: ignore[arg-type]
    settings = GaitEnvSettings(
        band_high=rl.hr_band_high, margin_bpm=rl.hr_margin_bpm, n_decisions=args.decisions
    )
    env = make_gait_effort_env(walkers, settings)
    agent = make_effort_agent(rl.seed)
    t0 = time.perf_counter()
    latent: list[float] = []
    in_band: list[float] = []

    def progress(i: int, res: dict[str, Any]) -> None:
        latent.append(float(np.mean(res["latent"])))
        in_band.append(float(np.mean(res["in_band"])))
        if (i + 1) % 10 == 0 or i + 1 == sessions:
            print(
                f"rl-train: {i + 1}/{sessions} sessions, latent effort {np.mean(latent[-10:]):.3f}"
                f", HR in band {100 * np.mean(in_band[-10:]):.1f} % (last 10; "
                f"{time.perf_counter() - t0:.0f} s)",
                file=sys.stderr,
                flush=True,
            )

    train_effort(env, agent, [args.seed * 100_000 + k for k in range(sessions)], progress)
    train_s = time.perf_counter() - t0
    try:
        agent.save(args.out)
    except OSError as exc:
        raise ValueError(f"cannot write {args.out}: {exc}") from None
    fifth = max(1, sessions // 5)
    summary: dict[str, Any] = {
        "task": "effort",
        "population": population,
        "walkers": n_walkers,
        "walker_seeds": [first, first + n_walkers - 1],
        "impairment": list(impairment),
        "sessions": sessions,
        "decisions": sessions * settings.n_decisions,
        "latent_effort_first": float(np.mean(latent[:fifth])),
        "latent_effort_last": float(np.mean(latent[-fifth:])),
        "in_band_last": float(np.mean(in_band[-fifth:])),
        "train_s": train_s,
        "out": str(args.out),
    }
    if args.evaluate:
        held0 = HELD_OUT_SEED if first + n_walkers <= HELD_OUT_SEED else first + n_walkers
        held = walker_population(args.evaluate, held0, impairment, population)  # type: ignore[arg-type]
        t1 = time.perf_counter()
        ev = evaluate_online(
            agent, held, 9000, settings=settings, n_periods=rl.decisions,
            period_s=rl.decision_s, load_rise_bpm=rl.load_rise_bpm,
        )  # fmt: skip
        summary["evaluation"] = {
            "walker_seeds": [held0, held0 + args.evaluate - 1],
            "periods": rl.decisions, "period_s": rl.decision_s,
            "wall_s": time.perf_counter() - t1, **ev,
        }  # fmt: skip
    if args.json:
        print(json.dumps(summary))
        return 0
    print(
        f"rl-train: effort agent, {sessions} sessions ({summary['decisions']} decisions of "
        f"{settings.decision_s:g} s) on {n_walkers} {population} walkers (seeds {first}-"
        f"{first + n_walkers - 1}, impairment {impairment[0]:g}-{impairment[1]:g}) in "
        f"{train_s:.0f} s; latent effort {summary['latent_effort_first']:.3f} (first fifth) -> "
        f"{summary['latent_effort_last']:.3f} (last fifth), HR in band "
        f"{100 * summary['in_band_last']:.1f} %; saved to {args.out}"
    )
    if args.evaluate:
        e = summary["evaluation"]
        print(
            f"held-out walkers (seeds {e['walker_seeds'][0]}-{e['walker_seeds'][1]}), "
            f"{e['periods']} task periods of {e['period_s']:g} s as the station plays them:\n"
            f"  rl    latent effort {e['rl']['latent']:.3f}, measured {e['rl']['measured']:.2f},"
            f" HR in band {100 * e['rl']['in_band']:.1f} % (worst period "
            f"{100 * e['rl']['worst_period']:.0f} %), shielded {100 * e['rl']['shielded']:.0f} %\n"
            f"  fixed latent effort {e['fixed']['latent']:.3f}, measured "
            f"{e['fixed']['measured']:.2f}, HR in band {100 * e['fixed']['in_band']:.1f} %\n"
            f"  rl over fixed guidance: latent {100 * e['gain_latent']:+.0f} %, measured "
            f"{100 * e['gain_measured']:+.0f} %"
        )
    print(
        f"use it: --set service.rl_agent.task='\"effort\"' "
        f"--set service.rl_agent.model_path='\"{args.out}\"'"
    )
    return 0
