"""One TOML file per station → typed, frozen msgspec Structs (DESIGN §6).

No file is needed: the defaults describe one all-simulated station on loopback.
``--set section.key=value`` overrides any field (the value is read as TOML, so
``--set zenoh.connect=["tcp/10.0.0.2:7447"]`` and ``--set zenoh.multicast=true``
work; a bare word is taken as a string). Each service's own settings live under
``[service.<name>]`` and are checked against that service's Settings Struct when
it starts (:meth:`StationConfig.section`), so ``common`` never imports a service.

Every error is a :class:`ConfigError` whose text is one line naming the file, the
field and what was expected; the CLI prints it and exits with code 2.
"""

from __future__ import annotations

import difflib
import math
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import msgspec

S = TypeVar("S", bound=msgspec.Struct)

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/.+")


class ConfigError(ValueError):
    """A configuration problem, phrased for the person who wrote the file."""


class ZenohSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """How a process joins the zenoh network.

    By default a process is a client of the station's router: ``connect`` if given,
    else ``up.router`` (which ``mimics up`` embeds). ``mode = "peer"`` listens on
    ``listen`` (default ``tcp/127.0.0.1:0``, never every interface).
    ``config_file`` (json5) is read first for anything else (TLS, access control)
    and the fields here override it. ``wait_for_router`` makes a client retry every
    second until its router answers, instead of failing at start.
    ``drop_wait_ms`` is how long a sample stream (congestion control DROP) may wait
    for room in a full transmission queue before zenoh drops it: zenoh's 1 ms lost
    recorded samples whenever a busy 2-core machine did not schedule a router's
    sender for a millisecond; 20 ms rides out such a stall and still drops on a link
    that stays congested.
    """

    mode: Literal["peer", "client", "router"] = "client"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    multicast: bool = False
    config_file: str = ""
    wait_for_router: bool = False
    drop_wait_ms: Annotated[float, msgspec.Meta(gt=0, le=1000)] = 20.0


class UpSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """What ``mimics up`` starts.

    ``router`` is the endpoint of the router ``up`` embeds (empty: connect to the
    routers in ``zenoh.connect`` instead). ``record`` is an MCAP path pattern
    (``{station}``, ``{time}``), empty for none; ``monitor`` an ``.rrd`` path
    pattern, empty for none.
    """

    # the whole loop, all simulated: the bridge, the amplifier, the robot, the estimator, the
    # agent, and last the simulated game (its player is the virtual subject on sim/subject):
    # the session starts when the game connects, so everything else must be listening by then
    services: tuple[str, ...] = (
        "scenario_bridge", "acquisition", "haptics", "state_estimator", "rl_agent", "sim_game",
    )  # fmt: skip
    router: str = DEFAULT_ROUTER
    record: str = "recordings/{station}-{time}.mcap"
    monitor: str = "recordings/{station}-{time}.rrd"
    stats_interval_s: float = 10.0
    # a lab: a directory from `mimics lab init` (DIR/<station>); each process joins as its
    # own identity (<service>.json5, up.json5 for `up` itself), so the router's access
    # control gives each only its own rights
    identities: str = ""
    router_config: str = ""  # the embedded router's zenoh json5 (TLS, ACL): listens as it says
    # a child that crashes (a non-zero exit other than 2, or a signal) is started again after
    # restart_backoff_s[n] (the last repeats), at most max_restarts times in all; then,
    # or with restart = "never", the station stops. restart_per_service overrides it
    # per service ({recorder = "never"}). A configuration error (exit 2) or an exit 0
    # of its own (the session is over) always stops the station.
    restart: Literal["on-failure", "never"] = "on-failure"
    restart_per_service: dict[str, Literal["on-failure", "never"]] = {}
    restart_backoff_s: tuple[float, ...] = (0.5, 1.0, 2.0, 5.0, 10.0)
    max_restarts: Annotated[int, msgspec.Meta(ge=0, le=1000)] = 5


class ClockSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """The station's clock (:mod:`common.clock`).

    ``scale`` station seconds pass per wall second: 1 is real time; above 1 (say 4)
    an all-simulated station runs that much faster, every duration in the settings
    meaning station seconds. A service with a real device, or a bridge whose game is
    not the simulated one, refuses any other scale. ``epoch_ns`` is when the station's
    clock equals the wall clock; ``mimics up`` sets it for every process it starts.
    """

    scale: float = 1.0
    epoch_ns: int = 0


class StationConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """One station: one patient, one robot, one game."""

    prefix: str = "mimics"
    station: str = "s1"
    zenoh: ZenohSettings = ZenohSettings()
    up: UpSettings = UpSettings()
    clock: ClockSettings = ClockSettings()
    service: dict[str, dict[str, Any]] = {}
    source: str = "<defaults>"  # the file it came from, for error messages

    def section(self, name: str, settings_type: type[S]) -> S:
        """Settings of one service, checked against its Struct (defaults if absent)."""
        raw = self.service.get(name, {})
        return _convert(raw, settings_type, self.source, f"service.{name}")

    def station_clock(self) -> Any:
        """The :class:`~common.clock.StationClock` of ``[clock]`` (ConfigError if unusable)."""
        from common.clock import StationClock

        try:
            return StationClock(self.clock.scale, self.clock.epoch_ns or None)
        except ValueError as exc:
            raise ConfigError(f"{self.source}: clock: {exc}") from None

    def keys(self) -> Any:
        from common.keys import Keys

        return Keys(self.prefix, self.station)


def _convert(raw: Any, type_: type[S], source: str, where: str) -> S:
    try:
        return msgspec.convert(raw, type_, strict=True)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{source}: {_phrase(str(exc), where)}") from None


def _phrase(msgspec_text: str, where: str) -> str:
    """'Expected `int`, got `str` - at `$.up.x`' → 'up.x: expected int, got str'."""
    text, _, path = msgspec_text.partition(" - at `")
    path = path.rstrip("`").removeprefix("$").lstrip(".")
    field = ".".join(p for p in (where, path) if p) or "(top level)"
    m = re.match(r"Object contains unknown field `(.+)`", text)
    if m:
        field = ".".join(p for p in (field if field != "(top level)" else "", m.group(1)) if p)
        return f"{field}: unknown field"
    return f"{field}: {text[0].lower() + text[1:].replace('`', '')}"


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"a.b=3"`` → ``(["a", "b"], 3)``; the value is TOML, else a plain string."""
    path, sep, value = text.partition("=")
    if not sep or not path.strip():
        raise ConfigError(f"--set {text!r}: expected section.key=value")
    parts = [p.strip() for p in path.split(".")]
    if any(not p for p in parts):
        raise ConfigError(f"--set {text!r}: empty name in {path!r}")
    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value
    return parts, parsed


def _apply(data: dict[str, Any], parts: list[str], value: Any, text: str) -> None:
    node = data
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ConfigError(f"--set {text!r}: {p} is a value, not a section")
        node = nxt
    node[parts[-1]] = value


#: the services a ``[service.<name>]`` section may configure (services/cli.py's registry,
#: which a test holds equal to this; common/ does not import services/)
SERVICE_NAMES = (
    "acquisition",
    "haptics",
    "gait",
    "state_estimator",
    "rl_agent",
    "scenario_bridge",
    "sim_game",
    "recorder",
    "monitor",
)


def load(
    path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()
) -> StationConfig:
    """Read a station file (or the defaults) and apply ``--set`` overrides."""
    source = str(path) if path else "<defaults>"
    data: dict[str, Any] = {}
    if path:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"{source}: no such file") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{source}: not valid TOML: {exc}") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{source}: cannot read: {exc}") from None
    for text in overrides:
        parts, value = parse_override(text)
        _apply(data, parts, value, text)
    if "source" in data:
        raise ConfigError(f"{source}: source: unknown field")
    data["source"] = source
    config = _convert(data, StationConfig, source, "")
    _check(config)
    return config


def _check(config: StationConfig) -> None:
    from common.keys import check_name

    try:
        for part in config.prefix.split("/"):
            check_name(part, "prefix part")
    except ValueError as exc:
        raise ConfigError(f"{config.source}: prefix: {exc}") from None
    try:
        check_name(config.station, "station")
    except ValueError as exc:
        raise ConfigError(f"{config.source}: station: {exc}") from None
    if config.up.router and not _ENDPOINT.match(config.up.router):
        raise ConfigError(
            f"{config.source}: up.router: {config.up.router!r} should look like tcp/HOST:PORT"
        )
    for endpoint in (*config.zenoh.connect, *config.zenoh.listen):
        if not _ENDPOINT.match(endpoint):
            raise ConfigError(
                f"{config.source}: zenoh: endpoint {endpoint!r} should look like tcp/HOST:PORT"
            )
    _check_identities(config)
    backoff = config.up.restart_backoff_s
    if not backoff or not all(math.isfinite(x) and 0 <= x <= 3600 for x in backoff):
        raise ConfigError(
            f"{config.source}: up.restart_backoff_s: expected one or more delays in "
            f"[0, 3600] s, got {list(backoff)}"
        )
    for name in config.up.restart_per_service:
        if name not in SERVICE_NAMES:
            raise ConfigError(f"{config.source}: up.restart_per_service: no service {name!r}")
    cf = config.zenoh.config_file
    if cf and not Path(cf).is_file():
        raise ConfigError(
            f"{config.source}: zenoh.config_file: {cf!r} "
            + ("is not a file" if Path(cf).exists() else "does not exist")
            + " (a zenoh json5 file, e.g. deploy/router-tls.json5)"
        )
    for name in config.service:
        if name not in SERVICE_NAMES:
            near = difflib.get_close_matches(name, SERVICE_NAMES, n=1)
            hint = (
                f"did you mean service.{near[0]}?" if near else "known: " + ", ".join(SERVICE_NAMES)
            )
            raise ConfigError(f"{config.source}: [service.{name}]: no such service; {hint}")
    if config.up.stats_interval_s <= 0:
        raise ConfigError(f"{config.source}: up.stats_interval_s: expected a positive number")
    scale = config.clock.scale
    if not (math.isfinite(scale) and 0 < scale <= 100):
        raise ConfigError(
            f"{config.source}: clock.scale: expected a number in (0, 100], got {scale}"
        )


def _check_identities(config: StationConfig) -> None:
    up = config.up
    if up.router_config and not Path(up.router_config).is_file():
        raise ConfigError(f"{config.source}: up.router_config: {up.router_config!r} does not exist")
    if not up.identities:
        return
    where = Path(up.identities)
    if not where.is_dir():
        raise ConfigError(
            f"{config.source}: up.identities: {up.identities!r} is not a directory "
            "(one station's folder from `mimics lab init`, e.g. lab/bed1)"
        )
    needed = ["up", *up.services]
    needed += ["recorder"] if up.record else []
    needed += ["monitor"] if up.monitor else []
    missing = [n for n in needed if not (where / f"{n}.json5").is_file()]
    if missing:
        raise ConfigError(
            f"{config.source}: up.identities: {up.identities!r} has no identity for "
            f"{', '.join(missing)} ({', '.join(f'{n}.json5' for n in missing)})"
        )


def identity_file(config: StationConfig, process: str) -> str:
    """The zenoh config of ``process`` (a service, or "up") in ``up.identities``, or ""."""
    return str(Path(config.up.identities) / f"{process}.json5") if config.up.identities else ""


def joined(config: StationConfig) -> StationConfig:
    """The config a process opens its session with: without ``connect`` or ``listen``,
    a client or peer joins the station's router at ``up.router``; with a ``config_file``,
    where the file says (``connect`` still overrides it)."""
    z = config.zenoh
    if z.config_file:  # the file says where to connect (a lab identity: the TLS router)
        return config
    if z.mode != "router" and not z.connect and not z.listen and config.up.router:
        return with_zenoh(config, connect=(config.up.router,))
    return config


def with_zenoh(config: StationConfig, **changes: Any) -> StationConfig:
    """A copy with some zenoh fields changed (used by the CLI's common flags)."""
    return msgspec.structs.replace(config, zenoh=msgspec.structs.replace(config.zenoh, **changes))
