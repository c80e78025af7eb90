"""The closed loop through the live services: `mimics up` per person and controller, the
share of task periods in the person's band read from the recording.

Run with ``.venv/bin/python tests/bench/live_loop.py [--quick] [--out FILE]``.

Each session is one ``mimics up``: the scenario bridge (protocol v1 over a real
WebSocket), the simulated amplifier into the acquisition service, the estimator, the
RL agent and the simulated game whose player is drawn from a held-out model of the
family of simulated people (``common/sim/family.py``), on a station clock ``--scale``
times faster than real time. Binary answers (the study's harder/easier), no robot by
default (no haptic family; ``--haptics`` adds it). The full protocol: 120 s rest, six
120 s task periods (``--quick``: fewer people, the same protocol).

A period is in band when the mean latent challenge of the player over the period
(``sim/subject``, between the bridge's ``PeriodStart`` and ``PeriodEnd``) lies within
the player's own half-band (``SubjectLatent.band``). Reported per controller: the
share of periods 3-6 in band overall and per start level, and the mean share of the
worst tenth of sessions; ``fixed`` holds the start level.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from common import messages as m  # noqa: E402
from common.recording import read_records  # noqa: E402
from tests.bench.benchlib import write_json  # noqa: E402
from tests.support import free_port, python_env  # noqa: E402

SERVICES = ["scenario_bridge", "acquisition", "state_estimator", "rl_agent", "sim_game"]
FROM_PERIOD = 3


def session(
    model: str, population: str, seed: int, start: int, controller: str, args: argparse.Namespace
) -> dict[str, Any]:
    """One `mimics up` session; the periods' in-band truth from its recording."""
    with tempfile.TemporaryDirectory() as tmp:
        mcap = Path(tmp) / "s.mcap"
        port, router = free_port(), f"tcp/127.0.0.1:{free_port()}"
        services = [*SERVICES[:2], "haptics", *SERVICES[2:]] if args.haptics else SERVICES
        b = "service.scenario_bridge"
        sets = {
            "clock.scale": args.scale,
            "up.router": json.dumps(router),
            "up.record": json.dumps(str(mcap)),
            "up.monitor": '""',
            "up.services": json.dumps(services),
            f"{b}.port": port,
            f"{b}.start_level": start,
            f"{b}.fixed_level": start,
            f"{b}.deadline_s": 40,  # station seconds: a busy machine's second is `scale` of them
            f"{b}.answer_options": json.dumps(["harder", "easier"]),
            "service.state_estimator.deadline_s": 30,
            "service.sim_game.url": json.dumps(f"ws://127.0.0.1:{port}"),
            "service.sim_game.model": json.dumps(model),
            "service.sim_game.population": json.dumps(population),
            "service.sim_game.seed": seed,
        }
        if args.rl_model:
            sets["service.rl_agent.model_path"] = json.dumps(args.rl_model)
        if args.rl_task:  # the task the model was trained for (rl-train --set ...task)
            sets["service.rl_agent.task"] = json.dumps(args.rl_task)
        argv = [sys.executable, "-m", "services.cli", "up", "--controller", controller,
                "--duration", "3000"]  # fmt: skip
        for k, v in sets.items():
            argv += ["--set", f"{k}={v}"]
        t0 = time.perf_counter()
        out = subprocess.run(argv, capture_output=True, text=True, env=python_env(), cwd=REPO,
                             timeout=1200)  # fmt: skip
        wall = time.perf_counter() - t0
        if out.returncode != 0 or not mcap.exists():
            return {"error": out.stderr[-1500:], "wall_s": wall}
        records, _ = read_records(mcap)
    return {**_periods(records), "wall_s": wall}


def _periods(records: list[Any]) -> dict[str, Any]:
    starts: dict[int, int] = {}
    ends: dict[int, int] = {}
    levels: dict[int, int] = {}
    latents: list[m.SubjectLatent] = []
    applied: dict[int, str] = {}
    for r in records:
        if r.key.endswith("/sim/subject"):
            latents.append(m.decode(r.payload))
        elif r.key.endswith("/game/events"):
            ev = m.decode(r.payload)
            if isinstance(ev, m.PeriodStart) and ev.kind == "task":
                starts[ev.period], levels[ev.period] = ev.t_ns, ev.difficulty
            elif isinstance(ev, m.PeriodEnd) and ev.kind == "task":
                ends[ev.period] = ev.t_ns
            elif isinstance(ev, m.DifficultyApplied):
                applied[ev.period] = ev.source + (" held" if ev.held else "")
    t = np.array([x.t_ns for x in latents])
    challenge = np.array([x.challenge for x in latents])
    periods = []
    for k in sorted(starts):
        if k not in ends:
            continue
        inside = (t >= starts[k]) & (t <= ends[k])
        if not inside.any():
            continue
        mean = float(challenge[inside].mean())
        band = float(latents[int(np.argmax(inside))].band)
        periods.append({"period": k, "level": levels[k], "challenge": mean, "band": band,
                        "in_band": abs(mean) <= band, "applied": applied.get(k, "")})  # fmt: skip
    return {"periods": periods, "subject": latents[0].subject if latents else ""}


def _share(sessions: list[dict[str, Any]]) -> tuple[float, float]:
    shares = sorted(
        float(np.mean([p["in_band"] for p in s["periods"] if p["period"] >= FROM_PERIOD]))
        for s in sessions
        if any(p["period"] >= FROM_PERIOD for p in s.get("periods", []))
    )
    late = [p["in_band"] for s in sessions for p in s.get("periods", [])
            if p["period"] >= FROM_PERIOD]  # fmt: skip
    worst = shares[: max(1, len(shares) // 10)]
    return (float(np.mean(late)) if late else float("nan"),
            float(np.mean(worst)) if worst else float("nan"))  # fmt: skip


def main() -> int:
    from common.sim.family import HELD_OUT_MODELS
    from common.sim.populations import POPULATION_ALIASES

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 people per start level")
    ap.add_argument("--people", type=int, default=None, help="people per start level (6)")
    ap.add_argument("--starts", default="2,4,6")
    ap.add_argument("--controllers", default="fixed,ada,rl")
    ap.add_argument("--models", default=",".join(HELD_OUT_MODELS))
    ap.add_argument("--populations", default="healthy,subacute,chronic")
    ap.add_argument("--scale", type=float, default=4.0)
    ap.add_argument("--haptics", action="store_true", help="with the robot (the haptic family)")
    ap.add_argument("--rl-model", default="", help="an agent from `mimics rl-train` for rl")
    ap.add_argument("--rl-task", default="", help="the rl agent's task (default: the service's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=1, help="sessions run side by side")
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    n = args.people or (2 if args.quick else 6)
    models = args.models.split(",")
    pops = [POPULATION_ALIASES[p] for p in args.populations.split(",")]
    starts = [int(x) for x in args.starts.split(",")]
    controllers = args.controllers.split(",")
    rng = np.random.default_rng(args.seed)
    # the models in turn over all the people, so that one person per start level still
    # meets as many models as there are people
    slots = [s for s in starts for _ in range(n)]
    people = [
        (models[j % len(models)], pops[int(rng.integers(len(pops)))], int(rng.integers(2**31)), s)
        for j, s in enumerate(slots)
    ]  # fmt: skip
    haptics = "with" if args.haptics else "without"
    print(f"live loop: {len(people)} people x {len(controllers)} controllers, clock "
          f"x{args.scale:g}, {haptics} haptics, {args.jobs} at a time", flush=True)  # fmt: skip
    t0 = time.perf_counter()
    jobs = [(i, person, c) for i, person in enumerate(people) for c in controllers]

    def run(job: tuple[int, tuple[str, str, int, int], str]) -> dict[str, Any]:
        i, (model, pop, seed, start), c = job
        res = session(model, pop, seed, start, c, args)
        res.update(model=model, population=pop, seed=seed, start=start, controller=c)
        late = [p["in_band"] for p in res.get("periods", []) if p["period"] >= FROM_PERIOD]
        error = res.get("error", "")[-200:]
        said = f"{np.mean(late):.2f} in band" if late else f"error {error}"
        print(f"  {i + 1}/{len(people)} {c:<8} {model:<17} {pop:<16} from {start}: {said}"
              f" ({res['wall_s']:.0f} s, total {time.perf_counter() - t0:.0f} s)",
              flush=True)  # fmt: skip
        return res

    # each session is its own `mimics up` (own router, ports and recording), so sessions
    # can run side by side; a session at x6 takes about 0.4 of a core
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        done = list(pool.map(run, jobs))
    results: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for res in done:  # in the order of the people, whatever order the sessions ended in
        results[res["controller"]].append(res)
    table: dict[str, Any] = {}
    print(f"\nshare of periods {FROM_PERIOD}-6 in band (worst decile), per start level")
    for c in controllers:
        share, worst = _share(results[c])
        by_start = {s: _share([r for r in results[c] if r["start"] == s])[0] for s in starts}
        table[c] = {"in_band_from_3": share, "worst_decile": worst, "by_start": by_start}
        print(f"  {c:<8} {100 * share:5.1f} % ({100 * worst:5.1f} %)   "
              + "  ".join(f"from {s}: {100 * v:5.1f} %" for s, v in by_start.items()))  # fmt: skip
    if args.out:
        write_json(args.out, {"config": vars(args), "summary": table, "sessions": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
