"""The gait station's closed loop offline, full run: ``mimics evaluate-loop --station-type gait``.

Every held-out walker under fixed, protocol, ada and rl (and rl's fixed-guidance baseline),
with ada's model and rl's agent trained in the run on other walkers
(``services/offline/evaluate_loop_gait.py``). Prints the table, the wall time and the
machine's load, and writes the JSON. Nothing is asserted: the figures are recorded in
``services/scenario_bridge/README.md`` ("Closed-loop outcome, gait station").

    .venv/bin/python tests/bench/evaluate_loop_gait.py [--subjects 4] [--seed 0]
        [--workers 2] [--out bench-results/evaluate_loop_gait.json]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from benchlib import machine, write_json

from services.offline.evaluate_loop_gait import evaluate_loop_gait


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--subjects", type=int, default=4, help="evaluated walkers (4)")
    ap.add_argument("--seed", type=int, default=0, help="seed (0)")
    ap.add_argument("--workers", type=int, default=None, help="processes (all CPUs)")
    ap.add_argument("--ada-train", type=int, default=12, help="ada's training walkers (12)")
    ap.add_argument("--effort-train", type=int, default=100, help="rl's sessions (100)")
    ap.add_argument("--out", default="bench-results/evaluate_loop_gait.json")
    args = ap.parse_args()
    t0 = time.perf_counter()
    load0 = os.getloadavg()

    def progress(done: int, total: int, label: str, elapsed: float) -> None:
        print(f"{done}/{total} {label} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)

    res = evaluate_loop_gait(
        ("chronic",), args.subjects, workers=args.workers, progress=progress, seed=args.seed,
        ada_train=args.ada_train, effort_train=args.effort_train,
    )  # fmt: skip
    print(res.table())
    load1 = os.getloadavg()
    print(f"wall {res.wall_s:.0f} s, {res.workers} workers; load average {load0[0]:.1f} at the "
          f"start, {load1[0]:.1f} at the end (another job on the machine slows it)")  # fmt: skip
    doc = res.to_dict()
    doc["machine"] = machine(("numpy", "scipy", "msgspec"))
    write_json(args.out, doc)


if __name__ == "__main__":
    main()
