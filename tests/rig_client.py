"""A client for the multi-host rig, run inside a host's namespace with an identity file.

``python -m tests.rig_client CONFIG.json5 watch KEY``: prints every message on ``KEY`` as
one JSON line (``{"type", "t_ns", ...}``) until killed.
``python -m tests.rig_client CONFIG.json5 alive KEY``: prints every liveliness change on
``KEY`` as one JSON line (``{"key", "alive", "wall_ns"}``, the receiver's clock) until killed.
``python -m tests.rig_client CONFIG.json5 forge KEY``: publishes forged messages on ``KEY``
(a ``PeriodEnd`` of period 99 on ``game/events``, a level-1 ``DifficultyCommand`` on
``command/difficulty``) once a second, printing ``sent``, until killed.
``python -m tests.rig_client CONFIG.json5 flood KEY SECONDS [RATE]``: publishes 2 kB of zeros
on ``KEY`` for ``SECONDS``, as fast as it can or at ``RATE`` puts a second, then prints
``{"puts": N}`` and exits.
``python -m tests.rig_client CONFIG.json5 subscribe KEY SECONDS``: subscribes to ``KEY``
for ``SECONDS``, then prints ``{"keys": [...]}`` (every key a sample came on) and exits.
"""

from __future__ import annotations

import asyncio
import json
import sys
import time

import msgspec

from common import messages as m
from common.bus import Bus
from common.config import ZenohSettings


async def main(config: str, action: str, key: str, *rest: str) -> None:
    async with await Bus.open(ZenohSettings(config_file=config)) as bus:
        if action == "watch":
            async for msg in bus.subscribe(key, None):
                line = {"type": type(msg).__name__, **msgspec.structs.asdict(msg)}
                print(json.dumps(line, default=str), flush=True)
        elif action == "alive":
            async for name, alive in bus.watch_alive(key):
                print(json.dumps({"key": name, "alive": alive, "wall_ns": time.time_ns()}),
                      flush=True)  # fmt: skip
        elif action == "flood":
            pub = bus.publisher(key, None, congestion="drop")
            await pub.wait_matched(10)
            junk, n, start = b"\x00" * 2000, 0, time.monotonic()
            until, rate = start + float(rest[0]), float(rest[1]) if len(rest) > 1 else 0.0
            while (now := time.monotonic()) < until:
                if rate and n > rate * (now - start):  # ahead of the rate: wait a batch
                    await asyncio.sleep(200 / rate)
                    continue
                for _ in range(200):
                    pub.put_bytes(junk)
                n += 200
                await asyncio.sleep(0)
            print(json.dumps({"puts": n}), flush=True)
        elif action == "subscribe":
            sub = bus.subscribe_raw(key)
            seen: set[str] = set()
            with_deadline = time.monotonic() + float(rest[0])
            while (left := with_deadline - time.monotonic()) > 0:
                try:
                    seen.add((await sub.next(left)).key)
                except TimeoutError:
                    break
            print(json.dumps({"keys": sorted(seen)}), flush=True)
        else:
            forged: m.Message = (
                m.PeriodEnd(period=99, kind="task", difficulty=1)
                if key.endswith("game/events")
                else m.DifficultyCommand(source="rl", level=1, period=-1, reason="forged")
            )
            pub = bus.publisher(key, type(forged), congestion="block")
            while True:
                pub.put(forged)
                print("sent", flush=True)
                await asyncio.sleep(1.0)


if __name__ == "__main__":
    asyncio.run(main(*sys.argv[1:]))
