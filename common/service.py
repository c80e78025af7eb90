"""Service lifecycle: start, run until SIGINT/SIGTERM, stop cleanly (DESIGN §5, §10).

A service reads like its wiring. It declares its ports at class level::

    class Recorder(Service):
        name = "recorder"
        Settings = RecorderSettings
        everything = Input("**", None, raw=True)            # calls on_everything_batch
        events = Output("game/events", GameEvent)           # self.events.put(msg)

        async def on_everything_batch(self, samples: list[RawSample]) -> None: ...

Keys are relative to ``<prefix>/<station>/`` and are checked against the key table
when the class is defined, so a typo fails at import, not silently on the wire.
``{field}`` in a key is filled from the service's settings. An input calls
``on_<port>(msg)`` for each message, or ``on_<port>_batch(list)`` when defined.

The runtime (:func:`run_service`) opens the bus, declares a ``health/<name>``
token, serves ``stats/<name>`` and ``control/<name>``, logs one line of figures
every ``up.stats_interval_s``, and on a signal (or when ``run`` returns) stops
within 2 s, always closing the session. An exception in a handler is logged and
counted; the service carries on.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import os
import signal
import socket
import sys
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import msgspec

from common import messages as m
from common.bus import (
    Bus,
    BusUnavailable,
    Congestion,
    Delivery,
    IncomingQuery,
    Publisher,
    Subscription,
)
from common.clock import StationClock
from common.config import ConfigError, StationConfig, joined, load, with_zenoh
from common.keys import lookup

log = logging.getLogger("mimics.service")

STOP_TIMEOUT_S = 2.0
PARENT_ENV = "MIMICS_PARENT_PID"  # set by `mimics up` for its children


class NoSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """For services without settings of their own."""


def _check_relative(key: str, type_: Any, raw: bool) -> None:
    if "*" in key:
        if not raw and type_ is not None:
            raise ValueError(f"wildcard key {key!r} needs type None (any message) or raw=True")
        return
    probe = key
    while "{" in probe:  # a placeholder stands for any valid name
        start = probe.index("{")
        end = probe.index("}", start)
        probe = probe[:start] + "x" + probe[end + 1 :]
    row = lookup(probe)
    if not raw and type_ is not None and row.message is not None:
        declared = set(getattr(row.message, "__args__", (row.message,)))
        wanted = set(getattr(type_, "__args__", (type_,)))
        if not wanted <= declared:
            raise ValueError(
                f"key {key!r} carries {m._type_name(row.message)}, not {m._type_name(type_)}"
            )


@dataclass(frozen=True)
class Input:
    """A subscription: relative key, message type (class or union), delivery."""

    key: str
    type: Any
    delivery: Delivery = "fifo"
    maxlen: int = 256
    raw: bool = False
    absolute: bool = False  # raw inputs only: the key is not under <prefix>/<station>/
    name: str = ""

    def __post_init__(self) -> None:
        # checked here, not in __set_name__, where Python 3.11 would wrap the ValueError
        if self.absolute and not self.raw:
            raise ValueError(f"input {self.key!r}: absolute keys are only for raw inputs")
        if not self.absolute:
            _check_relative(self.key, self.type, self.raw)

    def __set_name__(self, owner: type, name: str) -> None:
        object.__setattr__(self, "name", name)

    def __get__(self, obj: Any, owner: type | None = None) -> Any:
        if obj is None:
            return self
        return obj._subscriptions[self.name]


@dataclass(frozen=True)
class Output:
    """A publisher: relative key, message type; congestion from the key table if unset."""

    key: str
    type: Any
    congestion: Congestion | None = None
    name: str = ""

    def __post_init__(self) -> None:
        _check_relative(self.key, self.type, False)

    def __set_name__(self, owner: type, name: str) -> None:
        object.__setattr__(self, "name", name)

    def resolved_congestion(self) -> Congestion:
        if self.congestion is not None:
            return self.congestion
        probe = self.key.replace("{", "").replace("}", "")
        return "drop" if lookup(probe).delivery == "stream" else "block"

    def __get__(self, obj: Any, owner: type | None = None) -> Any:
        if obj is None:
            return self
        return obj._publishers[self.name]


class Service:
    """Base of every service. Subclasses set ``name``, ``Settings`` and their ports."""

    name: ClassVar[str] = "service"
    Settings: ClassVar[type[msgspec.Struct]] = NoSettings
    inputs: ClassVar[dict[str, Input]] = {}
    outputs: ClassVar[dict[str, Output]] = {}
    # queryables and queries beyond every service's control/<name> and stats/<name>, as
    # relative key expressions: what `mimics lab init` grants the service's identity
    serves: ClassVar[tuple[str, ...]] = ()
    asks: ClassVar[tuple[str, ...]] = ()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.inputs = {k: v for k, v in vars(cls).items() if isinstance(v, Input)}
        cls.outputs = {k: v for k, v in vars(cls).items() if isinstance(v, Output)}
        for base in cls.__mro__[1:]:
            for k, v in getattr(base, "inputs", {}).items():
                cls.inputs.setdefault(k, v)
            for k, v in getattr(base, "outputs", {}).items():
                cls.outputs.setdefault(k, v)

    def __init__(self, settings: Any, config: StationConfig, bus: Bus) -> None:
        self.settings = settings
        self.config = config
        self.bus = bus
        self.keys = config.keys()
        #: the station's clock: every duration in the settings is on it (common.clock)
        self.clock: StationClock = config.station_clock()
        self.instance = self.name
        self._publishers: dict[str, Publisher] = {}
        self._subscriptions: dict[str, Subscription[Any]] = {}
        self.handler_errors = 0

    # -- hooks for subclasses ----------------------------------------------

    @classmethod
    def real_time_only(cls, settings: Any, config: StationConfig) -> str:
        """Why this service cannot run on a scaled clock with these settings ("" if it can).

        A real device or a real game runs at the speed of the world; only a station
        whose every device is simulated may run faster (``[clock] scale``).
        """
        return ""

    async def start(self) -> None:
        """After the ports exist, before inputs are dispatched."""

    async def run(self) -> None:
        """The service's own activity; returning ends the service (exit 0)."""
        await asyncio.Event().wait()

    async def stop(self) -> None:
        """Finish work (flush files); called once, with the bus still open."""

    def control_get(self) -> dict[str, str]:
        """Runtime settings shown on ``control/<name>``."""
        return {}

    def control_set(self, name: str, value: str) -> None:
        """Change a runtime setting; raise ``ValueError`` to refuse."""
        raise ValueError(f"{self.name} has no runtime setting {name!r}")

    # -- wiring ---------------------------------------------------------------

    def full_key(self, relative: str, *, absolute: bool = False) -> str:
        """``<prefix>/<station>/<relative>`` with ``{field}`` filled from the settings."""
        fields = {
            f: getattr(self.settings, f) for f in getattr(self.settings, "__struct_fields__", ())
        }
        fields.setdefault("prefix", self.keys.prefix)
        fields.setdefault("station", self.keys.station)
        key = relative.format(**fields)
        return key if absolute else f"{self.keys.root}/{key}"

    def _wire(self) -> None:
        for name, out in self.outputs.items():
            self._publishers[name] = self.bus.publisher(
                self.full_key(out.key), out.type, congestion=out.resolved_congestion()
            )
        for name, inp in self.inputs.items():
            if not hasattr(self, f"on_{name}_batch") and not hasattr(self, f"on_{name}"):
                raise TypeError(f"{type(self).__name__} declares input {name!r} but no on_{name}")
            key = self.full_key(inp.key, absolute=inp.absolute)
            if inp.raw:
                sub = self.bus.subscribe_raw(key, delivery=inp.delivery, maxlen=inp.maxlen)
            else:
                sub = self.bus.subscribe(key, inp.type, delivery=inp.delivery, maxlen=inp.maxlen)
            self._subscriptions[name] = sub

    async def _dispatch(self, name: str) -> None:
        sub = self._subscriptions[name]
        batch_handler = getattr(self, f"on_{name}_batch", None)
        handler = getattr(self, f"on_{name}", None)
        async for batch in sub.batches():
            if batch_handler is not None:
                await self._guard(batch_handler, batch, name)
            else:
                for msg in batch:
                    await self._guard(handler, msg, name)

    async def _guard(self, fn: Any, arg: Any, name: str) -> None:
        try:
            await fn(arg)
        except asyncio.CancelledError:
            raise
        except Exception:
            self.handler_errors += 1
            log.exception("%s: handler for %s failed; carrying on", self.instance, name)

    def stats(self) -> m.ServiceStats:
        return m.ServiceStats(
            service=self.instance,
            pid=os.getpid(),
            host=socket.gethostname(),
            started_ns=self._started_ns,
            keys=self.bus.key_stats(),
        )

    async def _serve_stats(self, _q: IncomingQuery) -> m.Message:
        return self.stats()

    async def _serve_control(self, q: IncomingQuery) -> m.Message:
        errors: list[str] = []
        if q.payload:
            try:
                req = m.decode(q.payload, m.ControlRequest)
            except m.MessageRejected as exc:
                return m.ControlReply(service=self.instance, ok=False, error=str(exc))
            for k, v in req.set.items():
                try:
                    self.control_set(k, v)
                    log.info("%s: control %s = %s", self.instance, k, v)
                except ValueError as exc:
                    errors.append(str(exc))
        return m.ControlReply(
            service=self.instance,
            ok=not errors,
            settings=self.control_get(),
            error="; ".join(errors),
        )

    def stats_line(self) -> str:
        parts = []
        for s in self.bus.key_stats():
            rel = s.key.removeprefix(self.keys.root + "/")
            figures = (("rej", s.rejected), ("gaps", s.gaps), ("drop", s.dropped))
            extra = "".join(f" {n} {v}" for n, v in figures if v)
            parts.append(f"{s.direction} {rel} {s.messages}{extra}")
        if self.handler_errors:
            parts.append(f"handler errors {self.handler_errors}")
        return f"{self.instance}: " + (" | ".join(parts) if parts else "no traffic")


def check_clock(cls: type[Service], settings: Any, config: StationConfig) -> None:
    """ConfigError (one line) when the station's clock is scaled but ``cls`` needs real time."""
    if config.clock.scale == 1.0:
        return
    config.station_clock()  # an epoch is needed
    why = cls.real_time_only(settings, config)
    if why:
        raise ConfigError(
            f"{config.source}: clock.scale = {config.clock.scale:g}: {cls.name} runs in real "
            f"time only ({why})"
        )


async def _orphan_watch(parent_pid: int, stop: asyncio.Event) -> None:
    """Stop when the parent that started us (``mimics up``) is gone, so no child outlives it."""
    while os.getppid() == parent_pid:
        await asyncio.sleep(0.5)
    log.warning("parent process %d is gone: stopping", parent_pid)
    stop.set()


async def _stats_logger(service: Service, interval_s: float) -> None:
    while True:
        await asyncio.sleep(interval_s)
        log.info("%s", service.stats_line())


async def run_service(
    cls: type[Service],
    config: StationConfig,
    *,
    stop: asyncio.Event | None = None,
    instance: str | None = None,
    install_signals: bool = True,
) -> int:
    """Run one service until a signal, ``stop`` is set, or its ``run`` returns.

    Returns the process exit code: 0 on a clean stop, 1 if ``run`` or ``start`` raised.
    """
    settings = config.section(cls.name, cls.Settings)
    try:
        check_clock(cls, settings, config)
    except ConfigError as exc:
        log.error("%s: %s", instance or cls.name, exc)
        return 2
    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    if install_signals:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
    try:
        return await _run_with_signals(cls, settings, config, stop, instance)
    finally:
        if install_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)


async def _run_with_signals(
    cls: type[Service],
    settings: Any,
    config: StationConfig,
    stop: asyncio.Event,
    instance: str | None,
) -> int:
    loop = asyncio.get_running_loop()
    name = instance or cls.name
    config = joined(config)
    try:
        bus = await Bus.open(config.zenoh, stop=stop)
    except BusUnavailable as exc:
        if stop.is_set():
            return 0
        log.error("%s: %s", name, exc)
        if config.zenoh.mode == "client" and not str(exc).endswith("?"):
            log.error("%s: is `mimics up` or a router running there? (or give --connect)", name)
        return 1
    code = 0
    tasks: list[asyncio.Task[Any]] = []
    service: Service | None = None
    try:
        service = cls(settings, config, bus)
        service.instance = name
        bus.time_ns = service.clock.time_ns
        service._started_ns = time.time_ns()
        service._wire()
        bus.serve(service.keys.stats(name), service._serve_stats)
        bus.serve(service.keys.control(name), service._serve_control)
        await service.start()
        tasks = [
            loop.create_task(service._dispatch(port), name=f"input {port}")
            for port in service.inputs
        ]
        tasks.append(loop.create_task(_stats_logger(service, config.up.stats_interval_s)))
        parent = os.environ.get(PARENT_ENV)
        if parent and parent.isdigit():
            tasks.append(loop.create_task(_orphan_watch(int(parent), stop)))
        bus.token(service.keys.health(name))
        log.info("%s: running (zenoh %s, %s)", name, config.zenoh.mode, bus.zid)
        runner = loop.create_task(service.run(), name="run")
        stopper = loop.create_task(stop.wait(), name="stop")
        tasks += [runner, stopper]
        done, _ = await asyncio.wait(set(tasks), return_when=asyncio.FIRST_COMPLETED)
        for t in done:
            if t is not stopper and not t.cancelled() and t.exception() is not None:
                log.error("%s: %s failed", name, t.get_name(), exc_info=t.exception())
                code = 1
    except ConfigError as exc:  # a setting only checkable at start (e.g. no sink): one line
        log.error("%s: %s", name, exc)
        code = 2
    except Exception:
        log.exception("%s: failed to start", name)
        code = 1
    finally:
        code = await _shutdown(service, bus, tasks, name) or code
        log.info("%s: stopped", name)
    return code


async def _shutdown(
    service: Service | None, bus: Bus, tasks: list[asyncio.Task[Any]], name: str
) -> int:
    """Cancel the tasks, let the service finish, close the bus: within STOP_TIMEOUT_S
    in all (the session is closed even when the rest overruns). Returns 1 on trouble."""
    code = 0
    deadline = time.monotonic() + STOP_TIMEOUT_S
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    if service is not None:
        try:
            await asyncio.wait_for(service.stop(), max(0.1, deadline - time.monotonic()))
        except TimeoutError:
            log.error("%s: stop took longer than %.0f s", name, STOP_TIMEOUT_S)
            code = 1
        except Exception:
            log.exception("%s: stop failed", name)
            code = 1
    await bus.close()
    return code


# ---------------------------------------------------------------------------
# Command-line plumbing shared by `python -m services.<name>` and `mimics`
# ---------------------------------------------------------------------------


def add_common_flags(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("station and network")
    g.add_argument("--config", metavar="FILE", help="station TOML file (default: built-in)")
    g.add_argument(
        "--set",
        metavar="SECTION.KEY=VALUE",
        action="append",
        default=[],
        dest="overrides",
        help="override a config field (repeatable)",
    )
    g.add_argument(
        "--connect",
        metavar="ENDPOINT",
        action="append",
        default=[],
        help="zenoh endpoint to connect to, e.g. tcp/10.0.0.2:7447 (repeatable)",
    )
    g.add_argument(
        "--listen",
        metavar="ENDPOINT",
        action="append",
        default=[],
        help="zenoh endpoint to listen on (repeatable)",
    )
    g.add_argument("--mode", choices=["peer", "client"], help="zenoh mode")
    g.add_argument("--prefix", help="key prefix (default mimics)")
    g.add_argument("--station", help="station id (default s1)")
    g.add_argument("-v", "--verbose", action="store_true", help="debug logging")


def config_from_args(args: argparse.Namespace) -> StationConfig:
    """The station config with the common flags applied (raises ConfigError)."""
    overrides = list(args.overrides)
    if args.prefix:
        overrides.append(f'prefix="{args.prefix}"')
    if args.station:
        overrides.append(f'station="{args.station}"')
    config = load(args.config, overrides)
    changes: dict[str, Any] = {}
    if args.connect:
        changes["connect"] = tuple(args.connect)
    if args.listen:
        changes["listen"] = tuple(args.listen)
    if args.mode:
        changes["mode"] = args.mode
    if changes:
        config = with_zenoh(config, **changes)
    return config


def setup_logging(verbose: bool = False) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(asctime)s %(levelname).1s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
        stream=sys.stderr,
    )


def main_for(cls: type[Service], argv: list[str] | None = None) -> int:
    """``python -m services.<name>``: common flags, config, run, exit code (2 = bad config)."""
    parser = argparse.ArgumentParser(
        prog=f"python -m services.{cls.name}", description=(cls.__doc__ or "").strip()
    )
    add_common_flags(parser)
    parser.add_argument("--name", help="instance name (default: the service name)")
    args = parser.parse_args(argv)
    setup_logging(args.verbose)
    try:
        config = config_from_args(args)
        config.section(cls.name, cls.Settings)
    except ConfigError as exc:
        print(f"mimics: {exc}", file=sys.stderr)
        return 2
    with contextlib.suppress(KeyboardInterrupt):
        return asyncio.run(run_service(cls, config, instance=args.name))
    return 130
