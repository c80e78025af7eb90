"""Each service of a running station SIGKILLed in turn: how long until it is back, and what
the loop and the recording lost.

Run with ``.venv/bin/python tests/bench/faults.py [--scale 6] [--out FILE]`` (not part of
``make bench``: about 3 minutes).

One ``mimics up`` (the whole simulated loop, controller ada, the bridge keeping its session
in a state file, the recorder on) at ``--scale`` times real time. Once it runs, every
service is killed by pid in turn, the next once the previous is back. Per service:

- *token back*: wall seconds from the kill until its health token is up again (``up``'s
  supervisor restarts it after ``restart_backoff_s[0]``, 0.5 s);
- *data back*: until the first message on one of its keys stamped after the kill.

At the end, from the recordings (the recorder's own restart writes a second file): the
periods decided and held, and the sequence gaps per key (a killed publisher loses what it
had not sent; a restarted one starts its seq again, which is not a gap).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from common import messages as m  # noqa: E402
from common.bus import Bus  # noqa: E402
from common.config import ZenohSettings  # noqa: E402
from common.recording import read_records  # noqa: E402
from tests.bench.benchlib import free_port, table, write_json  # noqa: E402
from tests.support import python_env  # noqa: E402

#: the key whose first new message says the service works again
PROOF = {
    "acquisition": "raw/physio",
    "haptics": "raw/haptic",
    "state_estimator": None,  # publishes once a period: its token is the proof
    "rl_agent": None,
    "sim_game": "sim/subject",
    "recorder": None,
    "scenario_bridge": None,
}


async def run(args: argparse.Namespace) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="mimics-faults-"))
    router, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    prefix = "faults"
    sets = {
        "clock.scale": args.scale, "up.router": json.dumps(router),
        "up.record": json.dumps(str(tmp / "s.mcap")), "up.monitor": '""',
        "service.scenario_bridge.port": port,
        "service.scenario_bridge.controller": '"ada"',
        "service.scenario_bridge.deadline_s": 40, "service.state_estimator.deadline_s": 30,
        "service.scenario_bridge.end_when_done": "true",
        "service.scenario_bridge.state_file": json.dumps(str(tmp / "bridge.json")),
        "service.sim_game.url": json.dumps(f"ws://127.0.0.1:{port}"),
    }  # fmt: skip
    argv = [sys.executable, "-m", "services.cli", "up", "--prefix", prefix, "--duration", "3000"]
    for k, v in sets.items():
        argv += ["--set", f"{k}={v}"]
    up = subprocess.Popen(argv, env=python_env(), cwd=REPO, stderr=subprocess.PIPE, text=True)
    rows: list[dict[str, Any]] = []
    try:
        async with await Bus.open(ZenohSettings(connect=(router,), wait_for_router=True)) as bus:
            root = f"{prefix}/s1"
            watch = bus.watch_alive(f"{root}/health/*")
            alive: set[str] = set()
            deadline = time.monotonic() + 60
            while len(alive) < len(PROOF) and time.monotonic() < deadline:
                key, is_alive = await watch.next(60)
                (alive.add if is_alive else alive.discard)(key.rsplit("/", 1)[-1])
            await asyncio.sleep(3 * 6 / args.scale)  # into the rest baseline
            for service, proof in PROOF.items():
                stats = await bus.query(f"{root}/stats/{service}", m.ServiceStats, timeout=3)
                pid = stats[0].message.pid
                sub = bus.subscribe(f"{root}/{proof}", None) if proof else None
                killed_ns, t0 = time.time_ns(), time.monotonic()
                os.kill(pid, signal.SIGKILL)
                token_s = data_s = float("nan")
                async with asyncio.timeout(60):
                    while True:
                        key, is_alive = await watch.next(60)
                        if key.endswith(f"/{service}") and is_alive:
                            token_s = time.monotonic() - t0
                            break
                    if sub is not None:
                        while (await sub.next(60)).t_ns < killed_ns:
                            pass
                        data_s = time.monotonic() - t0
                rows.append({"service": service, "token_back_s": token_s, "data_back_s": data_s})
                print(f"  {service:<16} token back {token_s:5.2f} s, data back {data_s:5.2f} s",
                      flush=True)  # fmt: skip
                await asyncio.sleep(2.0)
        code = await asyncio.to_thread(up.wait, 1200)
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()
    err = up.stderr.read() if up.stderr else ""
    records = []
    for f in sorted(tmp.glob("s*.mcap")):
        got, _ = read_records(f)
        records += got
    applied = [ev for r in records if r.key.endswith("/game/events")
               if isinstance(ev := m.decode(r.payload), m.DifficultyApplied)]  # fmt: skip
    # per key, in the order received; command/difficulty has two publishers (the estimator
    # and the agent), whose seqs interleave, and a recording keeps no publisher id
    gaps: dict[str, int] = {}
    last: dict[str, int] = {}
    for r in sorted(records, key=lambda r: r.log_time_ns):
        rel = r.key.removeprefix(f"{prefix}/s1/")
        if rel == "command/difficulty":
            continue
        prev = last.get(rel)
        if prev is not None and r.sequence > prev + 1:
            gaps[rel] = gaps.get(rel, 0) + r.sequence - prev - 1
        last[rel] = r.sequence  # lower: the publisher restarted, its seq with it
    return {
        "config": vars(args), "up_exit": code, "kills": rows,
        "periods_decided": sorted({a.period for a in applied}),
        "held": sorted(a.period for a in applied if a.held),
        "seq_gaps": gaps, "recordings": [str(f) for f in sorted(tmp.glob("s*.mcap"))],
        "restarts_line": next((x for x in err.splitlines() if "restarts" in x), ""),
    }  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=6.0)
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    print(f"faults: every service of one station killed in turn, clock x{args.scale:g}")
    res = asyncio.run(run(args))
    print(table(["service", "token back (s)", "data back (s)"],
                [[r["service"], f"{r['token_back_s']:.2f}", f"{r['data_back_s']:.2f}"]
                 for r in res["kills"]]))  # fmt: skip
    print(f"up exited {res['up_exit']}; periods decided {res['periods_decided']}, held "
          f"{res['held']}; seq gaps in the recordings {res['seq_gaps'] or 'none'}")
    print(res["restarts_line"])
    if args.out:
        write_json(args.out, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
