"""`mimics up`: one station's services as child processes, watched until they stop.

Order matters for "record everything": the embedded router comes first, then the
recorder and the monitor (and `up` waits for their health tokens), then the
station's services. Stopping goes the other way: producers get SIGTERM first, and
the recorder and monitor last, so they see every message and finalise their files.
A child that crashes is started again after a backoff (``[up] restart``,
``restart_backoff_s``, ``max_restarts``; the recorder and the monitor then write a new
file, ``NAME.restartN.mcap``); one that exits 0 on its own (its session is over), exits 2
(a configuration error), may not be restarted or has run out of restarts stops the whole
station, and `up` exits 1 (2 for the configuration error). SIGTERM, not SIGINT: a
service handles both alike once running, and one still importing dies of SIGTERM
quietly, where SIGINT raised KeyboardInterrupt tracebacks ("Fatal Python error")
mid-import.
Ctrl-C before every service is running exits 130 (interrupted); once running, it is
the way to stop and exits 0.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgspec

from common.bus import AliveWatch, Bus, BusUnavailable
from common.config import StationConfig, ZenohSettings, identity_file
from common.service import PARENT_ENV

GRACE_S = 5.0
HEALTH_TIMEOUT_S = 20.0


@dataclass
class Child:
    name: str
    argv: list[str]
    proc: asyncio.subprocess.Process | None = None
    code: int | None = None
    killed: bool = False
    exited_early: bool = False
    waiter: asyncio.Task[int] | None = field(default=None, repr=False)
    restarts: int = 0
    # the recorder and the monitor write a new file when started again, never the old one
    output: str = ""


def numbered(path: str, n: int) -> str:
    """``rec.mcap`` for the first run, ``rec.restart1.mcap`` after the first restart, …"""
    if n == 0:
        return path
    p = Path(path)
    return str(p.with_name(f"{p.stem}.restart{n}{p.suffix}"))


def expand(pattern: str, station: str) -> str:
    return pattern.format(station=station, time=time.strftime("%Y%m%d-%H%M%S"))


def _forwarded_flags(args: argparse.Namespace, connect: tuple[str, ...]) -> list[str]:
    flags: list[str] = []
    if args.config:
        flags += ["--config", args.config]
    for o in args.overrides:
        flags += ["--set", o]
    if args.prefix:
        flags += ["--prefix", args.prefix]
    if args.station:
        flags += ["--station", args.station]
    for c in connect:
        flags += ["--connect", c]
    if args.mode:
        flags += ["--mode", args.mode]
    if args.verbose:
        flags.append("-v")
    return flags


def plan(
    config: StationConfig, args: argparse.Namespace
) -> tuple[list[Child], list[Child], dict[str, str]]:
    """(observers, producers, files): the recorder/monitor and the station's services."""
    if config.up.identities:  # each joins as its identity says, unless zenoh.connect is set
        connect = config.zenoh.connect
    else:
        connect = config.zenoh.connect or ((config.up.router,) if config.up.router else ())
    flags = _forwarded_flags(args, connect)
    base = [sys.executable, "-m", "services.cli"]

    def own(name: str) -> list[str]:
        path = identity_file(config, name)
        if not path:
            return flags
        out = [*flags, "--set", f"zenoh.config_file={json.dumps(path)}"]
        if name == "recorder" and "keys" not in config.service.get("recorder", {}):
            # an identity reads its own station only: a subscription on {prefix}/** (the
            # recorder's default) would be refused by the router and record nothing
            out += ["--set", 'service.recorder.keys="{prefix}/{station}/**"']
        return out

    observers: list[Child] = []
    files: dict[str, str] = {}
    if config.up.record:
        files["recording"] = expand(config.up.record, config.station)
        observers.append(
            Child("recorder", [*base, "record", files["recording"], *own("recorder")],
                  output=files["recording"])
        )  # fmt: skip
    if config.up.monitor:
        files["monitor"] = expand(config.up.monitor, config.station)
        observers.append(
            Child("monitor", [*base, "monitor", "--save", files["monitor"], *own("monitor")],
                  output=files["monitor"])
        )  # fmt: skip
    def argv(name: str) -> list[str]:
        out = [*base, "run", name, *own(name)]
        bridge = config.service.get("scenario_bridge", {})
        if name == "sim_game" and "url" not in config.service.get("sim_game", {}) and bridge:
            # the simulated game plays the station's bridge, wherever its port was moved
            host = str(bridge.get("host", "127.0.0.1")).replace("0.0.0.0", "127.0.0.1")
            port = int(bridge.get("port", 8765))
            if port:  # 0: a free port the bridge picks, which nobody can know here
                out += ["--set", f'service.sim_game.url="ws://{host}:{port}"']
        return out

    producers = [Child(n, argv(n)) for n in config.up.services]
    for path in files.values():
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    return observers, producers, files


def say(text: str) -> None:
    print(f"up: {text}", file=sys.stderr, flush=True)


async def _start(child: Child) -> None:
    # own session: a terminal's Ctrl-C reaches only `up`, which then stops the children
    # in order; the parent pid lets a child stop itself if `up` dies without doing so
    env = {**os.environ, PARENT_ENV: str(os.getpid())}
    child.proc = await asyncio.create_subprocess_exec(*child.argv, env=env, start_new_session=True)
    child.waiter = asyncio.create_task(child.proc.wait(), name=child.name)


async def _wait_alive(
    watch: AliveWatch,
    children: list[Child],
    config: StationConfig,
    alive: set[str],
    stop: asyncio.Event,
) -> None:
    """Until every child's health token is up, a child has exited, a stop, or the timeout."""
    keys = config.keys()
    wanted = {keys.health(c.name) for c in children}
    deadline = time.monotonic() + HEALTH_TIMEOUT_S
    while not wanted <= alive:
        if stop.is_set():
            return
        if any(c.proc is not None and c.proc.returncode is not None for c in children):
            return  # the main loop reports it
        left = deadline - time.monotonic()
        if left <= 0:
            missing = sorted(k.rsplit("/", 1)[-1] for k in wanted - alive)
            say(f"still waiting for {', '.join(missing)} after {HEALTH_TIMEOUT_S:.0f} s")
            return
        with contextlib.suppress(TimeoutError):
            key, is_alive = await watch.next(min(left, 0.5))
            (alive.add if is_alive else alive.discard)(key)


async def _report_health(watch: AliveWatch, alive: set[str]) -> None:
    """After start-up, say when a service's health token goes or comes back."""
    seen = set(alive)
    async for key, is_alive in watch:
        name = key.rsplit("/", 1)[-1]
        if is_alive and key not in alive:
            say(f"{name} is alive again" if key in seen else f"{name} joined the station")
            seen.add(key)
        elif not is_alive and key in alive:
            say(f"{name} lost its health token (crashed, stopping, or cut off from the router)")
        (alive.add if is_alive else alive.discard)(key)


async def _stop(children: list[Child]) -> None:
    running = [c for c in children if c.proc is not None and c.proc.returncode is None]
    for c in running:
        with contextlib.suppress(ProcessLookupError):
            c.proc.send_signal(signal.SIGTERM)  # type: ignore[union-attr]
    if running:
        _, pending = await asyncio.wait([c.waiter for c in running], timeout=GRACE_S)  # type: ignore[misc]
        for c in running:
            if c.waiter in pending:
                say(f"{c.name} did not stop within {GRACE_S:.0f} s: killing pid {c.proc.pid}")  # type: ignore[union-attr]
                c.killed = True
                with contextlib.suppress(ProcessLookupError):
                    c.proc.kill()  # type: ignore[union-attr]
                await c.waiter  # type: ignore[misc]
    for c in children:
        if c.proc is not None:
            c.code = c.proc.returncode


async def _up(config: StationConfig, args: argparse.Namespace, duration: float | None) -> int:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    embed = bool(config.up.router) and not config.zenoh.connect
    if embed and config.up.router_config:  # a lab's router: TLS and access control
        settings = ZenohSettings(mode="router", config_file=config.up.router_config)
    elif embed:
        settings = ZenohSettings(mode="router", listen=(config.up.router,))
    elif config.up.identities:
        settings = msgspec.structs.replace(config.zenoh, config_file=identity_file(config, "up"))
    else:
        settings = config.zenoh
    try:
        bus = await Bus.open(settings)
    except BusUnavailable as exc:  # the port is taken, typically
        say(str(exc))
        if embed:
            say(
                "another `mimics up` or a zenohd may be running; stop it, or choose another "
                "port with --set up.router=tcp/127.0.0.1:7448"
            )
        return 1
    if embed:
        where = (
            f"the endpoints of {config.up.router_config}"
            if config.up.router_config
            else config.up.router
        )
        say(f"router listening on {where} (station {config.prefix}/{config.station})")
    observers, producers, files = plan(config, args)
    everyone = observers + producers
    alive: set[str] = set()
    health: asyncio.Task[None] | None = None
    interrupted = False
    try:
        watch = bus.watch_alive(config.keys().health_all())
        await _start_in_order(watch, observers, producers, config, alive, stop)
        started = [c for c in everyone if c.waiter is not None]
        interrupted = stop.is_set()
        failed = [c for c in started if c.proc is not None and c.proc.returncode is not None]
        if not interrupted and not failed:  # a failed start is reported by _run_until
            names = ", ".join(c.name for c in started) or "nothing"
            say(f"running: {names}" + (f" for {duration:g} s" if duration else "; Ctrl-C stops"))
        health = asyncio.create_task(_report_health(watch, alive))
        if not interrupted:
            wall_s = config.station_clock().real_s(duration or 0.0) or None
            await _supervise(started, stop, wall_s, config)
    finally:
        if health is not None:
            health.cancel()
        await _stop(producers)
        await _stop(observers)
        await bus.close()
    code = _summary(everyone, files)
    if interrupted:
        say("interrupted during start-up")
        return 130
    return code


async def _start_in_order(
    watch: AliveWatch,
    observers: list[Child],
    producers: list[Child],
    config: StationConfig,
    alive: set[str],
    stop: asyncio.Event,
) -> None:
    """The recorder and monitor first (alive before anything publishes), then the rest."""
    for c in observers:
        await _start(c)
    await _wait_alive(watch, observers, config, alive, stop)
    if not stop.is_set():
        for c in producers:
            await _start(c)
        await _wait_alive(watch, observers + producers, config, alive, stop)


async def _supervise(
    children: list[Child], stop: asyncio.Event, wall_s: float | None, config: StationConfig
) -> None:
    """Until a stop, the duration (wall seconds: the station's, scaled) or a child's exit
    that ends the station; a child that crashes is started again (``[up] restart``)."""
    up = config.up
    stopper = asyncio.create_task(stop.wait())
    timer = asyncio.create_task(asyncio.sleep(wall_s if wall_s else 1e9))
    try:
        while True:
            waiters = {c.waiter: c for c in children if c.waiter is not None}
            done, _ = await asyncio.wait(
                {stopper, timer, *waiters}, return_when=asyncio.FIRST_COMPLETED
            )
            if stopper in done or timer in done:
                return
            for t in done:
                c = waiters[t]
                code = t.result()
                policy = up.restart_per_service.get(c.name, up.restart)
                crashed = code not in (0, 2)
                if not crashed or policy == "never" or c.restarts >= up.max_restarts:
                    c.exited_early = True
                    why = "" if not crashed or policy == "never" else (
                        f" after {c.restarts} restarts (up.max_restarts)")  # fmt: skip
                    say(f"{c.name} exited on its own with code {code}{why}: stopping the station")
                    return
                delay = up.restart_backoff_s[min(c.restarts, len(up.restart_backoff_s) - 1)]
                c.restarts += 1
                say(f"{c.name} exited with code {code}: starting it again in {delay:g} s "
                    f"(restart {c.restarts} of at most {up.max_restarts})")  # fmt: skip
                await asyncio.wait({stopper, timer}, timeout=delay)
                if stop.is_set() or timer.done():
                    return
                if c.output:
                    new = numbered(c.output, c.restarts)
                    c.argv = [new if a == numbered(c.output, c.restarts - 1) else a
                              for a in c.argv]  # fmt: skip
                    say(f"{c.name} writes on to {new}")
                await _start(c)
    finally:
        stopper.cancel()
        timer.cancel()


def _summary(everyone: list[Child], files: dict[str, str]) -> int:
    """Say how every child ended and where the files are; the exit code of `up`."""
    code = 0
    for c in everyone:
        # a child we stopped may die of the signal (or end by KeyboardInterrupt, 130) if
        # it came before its handlers were installed: that is still a clean stop
        clean = (0,) if c.exited_early else (0, 130, -signal.SIGINT, -signal.SIGTERM)
        if c.killed or (c.code is not None and c.code not in clean):
            code = code or 1
        if c.exited_early and c.code == 2:  # a configuration error: its exit code, as alone
            code = 2
    summary = {c.name: c.code for c in everyone}
    say(f"stopped; exit codes {json.dumps(summary)}")
    restarted = {c.name: c.restarts for c in everyone if c.restarts}
    if restarted:
        say(f"restarts {json.dumps(restarted)}")
    outputs = {c.output: c.restarts for c in everyone if c.output}
    for what, path in files.items():
        for n in range(outputs.get(path, 0) + 1):
            part = numbered(path, n)
            if Path(part).exists():
                say(f"{what}: {part} ({Path(part).stat().st_size / 1e6:.2f} MB)")
    if "monitor" in files:
        say(f"view it with: rerun {files['monitor']}")
    return code


def up(config: StationConfig, args: argparse.Namespace, *, duration: float | None) -> int:
    with contextlib.suppress(KeyboardInterrupt):
        return asyncio.run(_up(config, args, duration))
    return 130
