"""A client for the multi-host rig, run inside a host's namespace with an identity file.

``python -m tests.rig_client CONFIG.json5 watch KEY``: prints every message on ``KEY`` as
one JSON line (``{"type", "t_ns", ...}``) until killed.
``python -m tests.rig_client CONFIG.json5 forge KEY``: publishes forged messages on ``KEY``
(a ``PeriodEnd`` of period 99 on ``game/events``, a level-1 ``DifficultyCommand`` on
``command/difficulty``) once a second, printing ``sent``, until killed.
"""

from __future__ import annotations

import asyncio
import json
import sys

import msgspec

from common import messages as m
from common.bus import Bus
from common.config import ZenohSettings


async def main(config: str, action: str, key: str) -> None:
    async with await Bus.open(ZenohSettings(config_file=config)) as bus:
        if action == "watch":
            async for msg in bus.subscribe(key, None):
                line = {"type": type(msg).__name__, **msgspec.structs.asdict(msg)}
                print(json.dumps(line, default=str), flush=True)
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
    asyncio.run(main(*sys.argv[1:4]))
