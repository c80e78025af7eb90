"""The lab's router: TLS, client certificates and access control against plain TCP.

Run with ``make bench`` or ``.venv/bin/python tests/bench/lab.py [--quick] [--out FILE]``.

Two routers run side by side, each a ``mimics router`` process on 127.0.0.1: one plain
TCP, one from ``mimics lab init`` (TLS only, mutual TLS, default-deny access control, the
priority rules). Through each, in interleaved rounds:

- *throughput*: the acquisition's identity publishes ``raw/physio`` sample chunks (16 × 4
  float32, ~330 B) as fast as it can, the recorder's identity receives them; messages a
  second until the last arrives;
- *round trip*: the loop's two hops, each through the router: the estimator's identity
  publishes a ``DifficultyCommand`` on ``command/difficulty``, the bridge's answers with a
  ``DifficultyApplied`` on ``game/events`` (the path of period end → difficulty applied
  minus the services' work); median and 99th percentile.

Both ends are sessions of this one process (their links go through the router all the
same), so the figures compare the two routers under the same load; they are not the
machine's best. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from benchlib import free_port, machine, make_lab, median, start_router, table, write_json

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from common import messages as m  # noqa: E402
from common.bus import Bus  # noqa: E402
from common.config import ZenohSettings  # noqa: E402

PREFIX = "mimics"


def _sessions(kind: str, lab: Path, tcp: str) -> dict[str, ZenohSettings]:
    roles = ("acquisition", "recorder", "state_estimator", "scenario_bridge")
    if kind == "tcp":
        return {r: ZenohSettings(connect=(tcp,)) for r in roles}
    return {r: ZenohSettings(config_file=str(lab / "bed1" / f"{r}.json5")) for r in roles}


async def throughput(s: dict[str, ZenohSettings], n: int) -> float:
    src, dst = await Bus.open(s["acquisition"]), await Bus.open(s["recorder"])
    try:
        sub = dst.subscribe(f"{PREFIX}/bed1/raw/physio", m.SampleChunk)
        pub = src.publisher(f"{PREFIX}/bed1/raw/physio", m.SampleChunk, congestion="block")
        assert await pub.wait_matched(10)
        data = m.NDArray.from_numpy(np.zeros((16, 4), np.float32))
        chunk = m.SampleChunk(device="physio", t0_ns=1, rate=256.0, first_sample=0, data=data)

        async def receive() -> None:
            got = 0
            async for batch in sub.batches():
                got += len(batch)
                if got >= n:
                    return

        t0 = time.perf_counter()
        task = asyncio.create_task(receive())
        for i in range(n):
            pub.put(chunk)
            if i % 500 == 0:
                await asyncio.sleep(0)
        await asyncio.wait_for(task, 60)
        return n / (time.perf_counter() - t0)
    finally:
        await src.close()
        await dst.close()


async def round_trips(s: dict[str, ZenohSettings], n: int) -> list[float]:
    est, bridge = await Bus.open(s["state_estimator"]), await Bus.open(s["scenario_bridge"])
    try:
        cmds = bridge.subscribe(f"{PREFIX}/bed1/command/difficulty", m.DifficultyCommand)
        events = est.subscribe(f"{PREFIX}/bed1/game/events", m.GameEvent)
        ping = est.publisher(f"{PREFIX}/bed1/command/difficulty", m.DifficultyCommand,
                             congestion="block")  # fmt: skip
        pong = bridge.publisher(f"{PREFIX}/bed1/game/events", m.GameEvent, congestion="block")
        assert await ping.wait_matched(10) and await pong.wait_matched(10)

        async def answer() -> None:
            async for cmd in cmds:
                pong.put(m.DifficultyApplied(period=cmd.period, level=cmd.level,
                                             previous=cmd.level, source="ada"))  # fmt: skip

        task = asyncio.create_task(answer())
        rtts = []
        for i in range(n):
            t0 = time.perf_counter()
            ping.put(m.DifficultyCommand(source="ada", level=4, period=i))
            while (await events.next(10)).period != i:
                pass
            rtts.append((time.perf_counter() - t0) * 1e3)
        task.cancel()
        return rtts[max(1, n // 20) :]  # the first few warm the links up
    finally:
        await est.close()
        await bridge.close()


async def run(args: argparse.Namespace) -> dict[str, Any]:
    port_tls, port_tcp = free_port(), free_port()
    tcp = f"tcp/127.0.0.1:{port_tcp}"
    lab = make_lab(Path(tempfile.mkdtemp(prefix="mimics-lab-bench-")), port_tls)
    tls_config = str(lab / "router" / "router.json5")
    routers = [start_router("--listen", tcp), start_router("--zenoh-config", tls_config)]
    n_tp, n_rt, rounds = (5000, 200, 2) if args.quick else (30000, 1000, 5)
    res: dict[str, dict[str, list[float]]] = {k: {"tp": [], "rt": []} for k in ("tcp", "tls")}
    try:
        for r in range(rounds):
            for kind in ("tcp", "tls") if r % 2 == 0 else ("tls", "tcp"):
                s = _sessions(kind, lab, tcp)
                res[kind]["tp"].append(await throughput(s, n_tp))
                res[kind]["rt"] += await round_trips(s, n_rt)
                print(f"  round {r + 1}/{rounds} {kind}: {res[kind]['tp'][-1]:,.0f} msg/s",
                      flush=True)  # fmt: skip
    finally:
        for proc in routers:
            proc.terminate()
            proc.wait(10)
    summary = {
        kind: {
            "throughput_msg_s": median(v["tp"]),
            "rtt_median_ms": median(v["rt"]),
            "rtt_p99_ms": float(np.percentile(v["rt"], 99)),
        }
        for kind, v in res.items()
    }
    return {"machine": machine(), "config": vars(args), "summary": summary, "raw": res}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default="bench-results/lab.json")
    args = ap.parse_args()
    print("lab router: plain TCP against TLS + client certificates + access control")
    res = asyncio.run(run(args))
    s = res["summary"]
    print(table(["router", "throughput (msg/s)", "round trip median (ms)", "p99 (ms)"], [
        [k, f"{v['throughput_msg_s']:,.0f}", f"{v['rtt_median_ms']:.2f}", f"{v['rtt_p99_ms']:.2f}"]
        for k, v in s.items()]))  # fmt: skip
    tls, tcp = s["tls"], s["tcp"]
    print(f"TLS + ACL / TCP: throughput x{tls['throughput_msg_s'] / tcp['throughput_msg_s']:.2f}, "
          f"round trip x{tls['rtt_median_ms'] / tcp['rtt_median_ms']:.2f}")  # fmt: skip
    write_json(args.out, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
