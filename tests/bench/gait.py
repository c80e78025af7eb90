"""The gait station's device: one tick of the simulated Lokomat, and a period's features.

Run with ``.venv/bin/python tests/bench/gait.py [--quick] [--out FILE]`` (``make bench``).

- **One tick** (``SimulatedLokomat.read``: the belt's ramps, the walker stepped, the gait
  cycle rendered, at 200 Hz) beside the simulated HapticMaster's tick
  (``SimulatedRobot.tick`` at 1 kHz, the arm station's device: the baseline), both with a
  subject in them, interleaved in rounds (the order rotates), medians. The share of real
  time is what one station second of ticks costs.
- **A period's features** (``gait_features`` of a 2-min window at 200 Hz, the gait
  service's work at each ``PeriodEnd``).

Nothing is asserted; figures are printed and written as JSON.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

import common  # noqa: E402,F401  (caps BLAS at one thread before numpy loads)

# isort: split
from tests.bench.benchlib import machine, median, table, write_json  # noqa: E402


def main() -> int:
    from common.sim.walker import VirtualWalker, WalkerParams
    from services.gait.lokomat import SimulatedLokomat
    from services.gait.variables import gait_features
    from services.haptics.devices.simulated import SimulatedRobot

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    rounds, n = (5, 2000) if args.quick else (11, 10000)

    walker = VirtualWalker(WalkerParams.sample("chronic_stroke", seed=3), noise=1.0)
    lokomat = SimulatedLokomat(walker, seed=3).start()
    lokomat.command(speed_kmh=0.5, guidance=0.8)
    robot = SimulatedRobot(seed=1).start()
    k = {"robot": 0}

    def lokomat_ticks() -> float:
        t0 = time.perf_counter_ns()
        lokomat.read(n)
        return (time.perf_counter_ns() - t0) / n / 1e3

    def robot_ticks() -> float:
        t0 = time.perf_counter_ns()
        for _ in range(n):
            k["robot"] += 1
            robot.tick(k["robot"])
        return (time.perf_counter_ns() - t0) / n / 1e3

    fns = {"SimulatedLokomat tick (200 Hz)": (lokomat_ticks, 200.0),
           "SimulatedRobot tick (1 kHz), the baseline": (robot_ticks, 1000.0)}  # fmt: skip
    us: dict[str, list[float]] = {f: [] for f in fns}
    for fn, _ in fns.values():  # warm-up
        fn()
    for r in range(rounds):
        order = list(fns)[r % len(fns):] + list(fns)[: r % len(fns)]
        for f in order:
            us[f].append(fns[f][0]())
    window = lokomat.run(120.0)
    feat_ms = []
    for _ in range(rounds):
        t0 = time.perf_counter_ns()
        gait_features(window, 200.0)
        feat_ms.append((time.perf_counter_ns() - t0) / 1e6)
    base = median(us["SimulatedRobot tick (1 kHz), the baseline"])
    rows: list[dict[str, Any]] = [
        {"case": f, "median_us": median(us[f]), "x_baseline": median(us[f]) / base,
         "share_of_real_time": median(us[f]) * rate / 1e6}
        for f, (_, rate) in fns.items()
    ]  # fmt: skip
    print(table(["case", "median per tick", "× baseline", "share of real time"],
                [[r["case"], f"{r['median_us']:.1f} µs", f"{r['x_baseline']:.2f}",
                  f"{100 * r['share_of_real_time']:.2f} %"] for r in rows]))  # fmt: skip
    print(f"gait_features of a 2-min window (24 000 rows): {median(feat_ms):.1f} ms")
    if args.out:
        doc = {"machine": machine(), "ticks": rows, "features_ms": median(feat_ms),
               "rounds": rounds, "n": n}  # fmt: skip
        write_json(args.out, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
