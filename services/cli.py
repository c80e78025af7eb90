"""The `mimics` command: the composition root. Services are imported lazily.

Every subcommand has ``--help`` and the common flags ``--config``, ``--set``,
``--connect``, ``--listen``, ``--mode``, ``--prefix``, ``--station``. Exit codes:
0 done, 1 a service failed, 2 bad configuration or arguments, 130 interrupted.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import importlib
import json
import math
import os
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

from common import messages as m
from common.config import DEFAULT_ROUTER, ConfigError, StationConfig, joined, with_zenoh
from common.service import (
    Service,
    add_common_flags,
    check_clock,
    config_from_args,
    run_service,
    setup_logging,
)
from services.acquisition import cli_args as acquisition_args
from services.haptics import cli_args as haptics_args
from services.monitor import cli_args as monitor_args
from services.offline import cli_args as offline_args
from services.recorder import cli_args as recorder_args
from services.rl_agent import cli_args as rl_args
from services.state_estimator import cli_args as estimator_args

#: service name → "module:Class"; `mimics up` and `mimics run` start these.
SERVICES: dict[str, str] = {
    "acquisition": "services.acquisition.service:Acquisition",
    "haptics": "services.haptics.service:Haptics",
    "gait": "services.gait.service:Gait",
    "state_estimator": "services.state_estimator.service:StateEstimator",
    "rl_agent": "services.rl_agent.service:RlAgent",
    "scenario_bridge": "services.scenario_bridge.service:ScenarioBridge",
    "sim_game": "services.sim_game.service:SimGameService",
    "recorder": "services.recorder.service:Recorder",
    "monitor": "services.monitor.service:Monitor",
}


def service_class(name: str) -> type[Service]:
    try:
        target = SERVICES[name]
    except KeyError:
        known = ", ".join(sorted(SERVICES))
        raise ConfigError(f"unknown service {name!r}; known services: {known}") from None
    module, _, cls = target.partition(":")
    return getattr(importlib.import_module(module), cls)  # type: ignore[no-any-return]


def _config(args: argparse.Namespace, extra: list[str] | None = None) -> StationConfig:
    """The config from the common flags plus subcommand-made overrides."""
    args.overrides = [*args.overrides, *(extra or [])]
    return joined(config_from_args(args))


def _run(cls: type[Service], config: StationConfig) -> int:
    config.section(cls.name, cls.Settings)  # a bad section is exit 2, before any network
    with contextlib.suppress(KeyboardInterrupt):
        return asyncio.run(run_service(cls, config))
    return 130


def _toml(value: str) -> str:
    return json.dumps(value)  # a JSON string is a valid TOML basic string


# ---------------------------------------------------------------------------
# subcommands
# ---------------------------------------------------------------------------


def cmd_run(args: argparse.Namespace) -> int:
    cls = service_class(args.service)
    return _run(cls, _config(args))


def cmd_record(args: argparse.Namespace) -> int:
    extra = [f"service.recorder.path={_toml(args.out)}"]
    if args.keys:
        extra.append(f"service.recorder.keys={_toml(args.keys)}")
    if args.all_payloads:
        extra.append("service.recorder.validate=false")
    return _run(service_class("recorder"), _config(args, extra))


VIEWER_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://", "http://", "https://")


def cmd_monitor(args: argparse.Namespace) -> int:
    # `--connect URL` names a viewer, `--connect tcp/…` a zenoh endpoint: the schemes differ
    viewers = [c for c in args.connect if c.startswith(VIEWER_SCHEMES)]
    args.connect = [c for c in args.connect if not c.startswith(VIEWER_SCHEMES)]
    if len(viewers) > 1 or (viewers and args.viewer):
        raise ConfigError("mimics monitor: give one viewer URL")
    args.viewer = args.viewer or (viewers[0] if viewers else None)
    if not (args.save or args.serve or args.viewer or args.spawn):
        raise ConfigError(
            "mimics monitor: say where to: --save FILE.rrd, --serve PORT, "
            "--connect rerun+http://HOST:PORT/proxy or --spawn"
        )
    extra = []
    if args.save:
        extra.append(f"service.monitor.save={_toml(args.save)}")
    if args.serve:
        extra.append(f"service.monitor.serve_port={int(args.serve)}")
    if args.viewer:
        extra.append(f"service.monitor.connect={_toml(args.viewer)}")
    if args.spawn:
        extra.append("service.monitor.spawn=true")
    return _run(service_class("monitor"), _config(args, extra))


def cmd_replay(args: argparse.Namespace) -> int:
    from services.recorder import replay

    config = _config(args)
    remap = None
    if args.remap:
        src, sep, dst = args.remap.partition("=")
        if not sep:
            raise ConfigError(f"--remap {args.remap!r}: expected FROM=TO, e.g. mimics/s1=mimics/s2")
        remap = (src, dst)
    return replay.main(config, args.input, speed=args.speed, fast=args.fast, remap=remap)


def cmd_inspect(args: argparse.Namespace) -> int:
    from pathlib import Path

    from common.recording import summary
    from services.recorder.repair import repair

    if not Path(args.input).is_file():
        raise ConfigError(f"{args.input}: no such file")
    s = summary(args.input)
    span = (s.end_ns - s.start_ns) / 1e9 if s.messages else 0.0
    state = "complete" if s.complete else "torn (not finished; readable up to the tear)"
    print(f"{s.path}: {s.messages} messages over {span:.1f} s, {len(s.keys)} keys, {state}")
    for k in sorted(s.keys.values(), key=lambda k: k.key):
        print(f"    {k.key:<48} {k.messages:>9}  {k.schema or '(no schema)'}")
    for name, meta in s.metadata.items():
        print(f"    metadata {name}: " + ", ".join(f"{a}={b}" for a, b in sorted(meta.items())))
    if args.repair:
        report = repair(args.input, args.repair)
        print(f"repaired into {args.repair}: {report.records} messages")
    return 0


def cmd_features(args: argparse.Namespace) -> int:
    from services.acquisition.offline import main as features_main
    from services.acquisition.offline import parse_columns

    try:
        return features_main(
            args.file,
            rate=args.rate,
            columns=parse_columns(args.columns),
            window_s=args.window,
            step_s=args.step,
            as_json=args.json,
            peaks_out=args.peaks,
            rr_artefacts=args.rr_artefacts,
        )
    except ValueError as exc:
        raise ConfigError(f"features: {exc}") from None


def cmd_haptics_stats(args: argparse.Namespace) -> int:
    from common.features import PARAMETER_NAMES
    from services.haptics.group_stats import group_summary, render_table
    from services.haptics.sessions import EFFICIENCIES, session_rows

    try:
        rows = session_rows(args.sessions)
        by = tuple(f.strip() for f in args.group_by.split(",") if f.strip())
        missing = sorted({f for f in by for r in rows if f not in r})
        if missing:
            known = ", ".join(sorted(k for k in rows[0] if k not in PARAMETER_NAMES))
            raise ValueError(f"no field {', '.join(missing)} in the sessions; fields: {known}")
        groups = [g.strip() for g in args.groups.split(",")] if args.groups else None
        table = group_summary(rows, (*EFFICIENCIES, *PARAMETER_NAMES), by=by, groups=groups)
    except ValueError as exc:
        raise ConfigError(f"haptics-stats: {exc}") from None
    title = f"Haptic parameters by {' × '.join(by)} ({len(rows)} sessions)"
    print(render_table(table, digits=args.digits, title=title))
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from services.state_estimator.evaluate import train_main

    try:
        return train_main(args)
    except ValueError as exc:
        raise ConfigError(f"train: {exc}") from None


def cmd_evaluate(args: argparse.Namespace) -> int:
    from services.state_estimator.evaluate import evaluate_main

    try:
        return evaluate_main(args)
    except ValueError as exc:
        raise ConfigError(f"evaluate: {exc}") from None


def cmd_pca(args: argparse.Namespace) -> int:
    from services.state_estimator.pca_report import pca_main

    try:
        return pca_main(args)
    except ValueError as exc:
        raise ConfigError(f"pca: {exc}") from None


def cmd_hr_model(args: argparse.Namespace) -> int:
    from services.state_estimator.hr_model_cli import main as hr_model_main

    return hr_model_main(args)  # bad input: ConfigError, one line, exit code 2


def cmd_simulate_dataset(args: argparse.Namespace) -> int:
    from services.offline.simulate_dataset import simulate_main

    try:
        return simulate_main(args)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def cmd_rl_bench(args: argparse.Namespace) -> int:
    from services.rl_agent.mountain_car import rl_bench_main

    try:
        return rl_bench_main(args)
    except ValueError as exc:
        raise ConfigError(f"rl-bench: {exc}") from None


def cmd_rl_train(args: argparse.Namespace) -> int:
    from services.rl_agent.pretrain import rl_train_main
    from services.rl_agent.settings import RlSettings

    rl = _config(args).section("rl_agent", RlSettings)  # a bad section: exit 2
    try:
        if (args.task or rl.task) == "effort":  # walkers in the simulated Lokomat: offline's
            from services.offline.gait_effort import effort_train_main

            return effort_train_main(args, rl)
        return rl_train_main(args, rl)
    except ValueError as exc:
        raise ConfigError(f"rl-train: {exc}") from None


def cmd_evaluate_loop(args: argparse.Namespace) -> int:
    from services.offline.evaluate_loop import evaluate_loop_main

    try:
        return evaluate_loop_main(args)
    except ValueError as exc:
        raise ConfigError(f"evaluate-loop: {exc}") from None


def cmd_fit_performance(args: argparse.Namespace) -> int:
    from services.offline.fit_performance import fit_performance_main

    try:
        return fit_performance_main(args)
    except ValueError as exc:
        raise ConfigError(f"fit-performance: {exc}") from None


def cmd_schema(args: argparse.Namespace) -> int:
    if args.type:
        unknown = [t for t in args.type if t not in m.BY_TAG]
        if unknown:
            raise ConfigError(f"unknown message {unknown[0]!r}; known: {', '.join(m.BY_TAG)}")
        schema = m.json_schema(tuple(m.BY_TAG[t] for t in args.type))
    else:
        schema = m.json_schema()
    print(json.dumps(schema, indent=2, allow_nan=False))
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    from common.bus import Bus, BusUnavailable

    if args.zenoh_config:
        args.overrides.append(f"zenoh.config_file={json.dumps(args.zenoh_config)}")
    config = config_from_args(args)
    if config.zenoh.config_file and not args.listen:
        # the file's own endpoints (a TLS-only router must not get a tcp listener)
        listen: tuple[str, ...] = config.zenoh.listen
    else:
        listen = tuple(args.listen) or config.zenoh.listen or (config.up.router or DEFAULT_ROUTER,)
    config = with_zenoh(config, mode="router", listen=listen)

    async def serve() -> int:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        try:
            bus = await Bus.open(config.zenoh)
        except BusUnavailable as exc:  # port in use, bad endpoint
            print(f"mimics router: {exc}", file=sys.stderr)
            return 1
        where = ", ".join(listen) or f"the endpoints of {config.zenoh.config_file}"
        print(f"mimics router {bus.zid} listening on {where}", file=sys.stderr)
        try:
            await stop.wait()
        finally:
            await bus.close()
        return 0

    return asyncio.run(serve())


def cmd_status(args: argparse.Namespace) -> int:
    from common.bus import Bus, BusUnavailable

    config = _config(args)
    keys = config.keys()

    async def ask() -> list[tuple[str, str, m.ServiceStats | None]]:
        async with await Bus.open(config.zenoh) as bus:
            # right after joining, the router may not yet route our queries: ask again
            # until something answers or the timeout is spent (an empty station costs it)
            deadline = time.monotonic() + args.timeout
            pattern = keys.health_all(every_station=args.all)
            tokens = await bus.alive(pattern, timeout=0.25)
            while not tokens and time.monotonic() < deadline:
                tokens = await bus.alive(pattern, timeout=0.25)
            out = []
            for token in tokens:
                parts = token.split("/")
                station, service = parts[-3], parts[-1]
                stats_key = "/".join([*parts[:-2], "stats", service])
                replies = await bus.query(stats_key, m.ServiceStats, timeout=args.timeout)
                stats = next((r.message for r in replies if r.message is not None), None)
                out.append((station, service, stats))
            return out

    try:
        rows = asyncio.run(ask())
    except BusUnavailable as exc:
        hint = "" if str(exc).endswith("?") else "; is `mimics up` or a router running?"
        print(f"mimics status: {exc}{hint}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps([_as_json(st, sv, s) for st, sv, s in rows], indent=2, allow_nan=False))
        return 0
    if not rows:
        where = (
            ", ".join(config.zenoh.connect)
            or (config.zenoh.config_file and f"the endpoints of {config.zenoh.config_file}")
            or "multicast"
        )
        print(
            f"no live services under {keys.prefix}/ (looked via {where}); is `mimics up` running?"
        )
        return 0
    now = time.time_ns()
    for station, service, s in rows:
        if s is None:
            print(f"{station}/{service}: STALE: its health token is up but it answers no "
                  "stats query (stopped, overloaded or cut off?)")
            continue
        up_s = (now - s.started_ns) / 1e9
        print(f"{station}/{service}  pid {s.pid} on {s.host}, up {up_s:.0f} s")
        for k in sorted(s.keys, key=lambda k: (k.direction, k.key)):
            rel = k.key.removeprefix(f"{keys.prefix}/{station}/")
            stale = "-" if math.isnan(k.staleness_s) else f"{k.staleness_s:.1f} s"
            print(
                f"    {k.direction:<3} {rel:<32} {k.messages:>9} msgs  rej {k.rejected:<5}"
                f" gaps {k.gaps:<5} drop {k.dropped:<5} stale {stale}"
                + (f"  seq jumps {k.jumps}" if k.jumps else "")
            )
    return 0


def _as_json(station: str, service: str, s: m.ServiceStats | None) -> dict[str, Any]:
    import msgspec

    out: dict[str, Any] = {"station": station, "service": service, "stats": None}
    if s is not None:
        keys = [
            {
                k: (None if isinstance(v, float) and math.isnan(v) else v)
                for k, v in msgspec.structs.asdict(ks).items()
            }
            for ks in s.keys
        ]
        out["stats"] = {**msgspec.structs.asdict(s), "keys": keys}
    return out


#: the gait station's file (`mimics up --station-type gait`): the Lokomat, its walker and the
#: gait game, in the repository's deploy/ beside the arm's example
GAIT_STATION_FILE = Path(__file__).resolve().parents[1] / "deploy" / "station-gait.toml"


def _gait_controller(controller: str) -> list[str]:
    """``--controller`` at the gait station: ``rl`` is the effort-driven agent, which sets
    the Lokomat's speed and guidance itself (the bridge holds the game's level); the others
    decide the bridge's level, which the gait service follows (``controller = "level"``)."""
    if controller == "rl":
        return ['service.scenario_bridge.controller="fixed"', 'service.gait.controller="rl"',
                'service.rl_agent.task="effort"']  # fmt: skip
    return [f'service.scenario_bridge.controller="{controller}"', 'service.gait.controller="level"']


def _browser_game(args: argparse.Namespace) -> None:
    """``--game browser``: a person plays the ball game in a browser, with the pointer as the
    robot (haptics ``source = "pointer"``) instead of the simulated game and player, and
    sim_game a shadow of the person (``mode = "shadow"``: the simulated amplifier's subject
    from their results on ``game/events``); the session ends the station (the bridge's
    ``end_when_done``). Prints the two addresses."""
    import secrets

    if args.station_type == "gait":
        raise ConfigError("up: --game browser is the ball game's (the arm station), not gait's")
    config = config_from_args(args)
    bridge = config.section("scenario_bridge", service_class("scenario_bridge").Settings)
    token = bridge.console_token or secrets.token_urlsafe(18)
    args.overrides.extend([
        'service.sim_game.mode="shadow"',
        'service.haptics.source="pointer"',
        "service.scenario_bridge.end_when_done=true",
    ])  # fmt: skip
    from services.scenario_bridge.console import CONSOLE_TOKEN_ENV

    os.environ[CONSOLE_TOKEN_ENV] = token  # the children's environment, not their argv
    host = "127.0.0.1" if bridge.host in ("0.0.0.0", "") else bridge.host
    if bridge.port:
        base = f"http://{host}:{bridge.port}"
        print(f"up: play in a browser: {base}/game", file=sys.stderr)
        print(f"up: the therapist's console: {base}/console?token={token}", file=sys.stderr)
    else:
        print("up: the bridge picks a free port (port = 0): its log line names the game's and "
              "the console's addresses", file=sys.stderr)  # fmt: skip


def cmd_up(args: argparse.Namespace) -> int:
    from services.up import up

    if args.station_type == "gait":
        if args.config:
            raise ConfigError(
                f"up: --station-type gait is a station file of its own ({GAIT_STATION_FILE}); "
                "give --config or --station-type, not both"
            )
        if not GAIT_STATION_FILE.is_file():
            raise ConfigError(f"up: the gait station file {GAIT_STATION_FILE} is missing")
        args.config = str(GAIT_STATION_FILE)  # forwarded to every child by `up`
    if args.game == "browser":
        _browser_game(args)
    if args.controller:
        gait = args.station_type == "gait" or "gait" in config_from_args(args).up.services
        args.overrides.extend(
            _gait_controller(args.controller) if gait
            else [f'service.scenario_bridge.controller="{args.controller}"']
        )  # fmt: skip
    if args.short_protocol:
        for key, value in (("rest_s", 20), ("period_s", 20), ("answer_timeout_s", 6),
                           ("deadline_s", 8)):  # fmt: skip
            args.overrides.append(f"service.scenario_bridge.{key}={value}")
    config = config_from_args(args)
    if config.clock.scale != 1.0 and not config.clock.epoch_ns:
        # one epoch for every process of the station, so their scaled clocks agree
        args.overrides.append(f"clock.epoch_ns={time.time_ns()}")
        config = config_from_args(args)
    for name in config.up.services:
        cls = service_class(name)
        check_clock(cls, config.section(name, cls.Settings), config)  # exit 2, before anything
    return up(config, args, duration=args.duration)


# ---------------------------------------------------------------------------
# parser
# ---------------------------------------------------------------------------


def add_up_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``up`` options to ``parser``."""
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    parser.add_argument(
        "--controller",
        choices=("protocol", "ada", "rl", "manual", "fixed"),
        help="the active controller (default: the config's, protocol): at the arm station the "
        "bridge's difficulty controller; at the gait station protocol|ada|manual|fixed decide "
        "the level the Lokomat follows and rl is the effort-driven agent on speed and guidance",
    )
    parser.add_argument(
        "--game",
        choices=("sim", "browser"),
        default="sim",
        help="sim: the simulated game and its virtual player; browser: a person plays the ball "
        "game in a browser (the pointer is the robot); up prints the game's and the "
        "therapist console's addresses",
    )
    parser.add_argument(
        "--station-type",
        choices=("arm", "gait"),
        default="arm",
        help="arm: the config's station (default: the HapticMaster and the ball game); gait: "
        "deploy/station-gait.toml, the simulated Lokomat, its walker and the gait game",
    )
    parser.add_argument(
        "--short-protocol",
        action="store_true",
        help="20 s rest and 20 s task periods (demos and tests; HRV spectra need longer)",
    )
    return parser


def add_run_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``run`` options to ``parser``."""
    parser.add_argument("service", help=f"one of: {', '.join(sorted(SERVICES))}")
    return parser


def add_router_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``router`` options to ``parser``."""
    parser.add_argument(
        "--zenoh-config", metavar="FILE.json5",
        help="the router's zenoh config (e.g. DIR/router/router.json5 from `mimics lab init`: "
        "TLS, client certificates, access control); its listen endpoints are used unless "
        "--listen is given",
    )  # fmt: skip
    return parser


def lab_roles() -> dict[str, Any]:
    """Each identity's rights at a station: the services' from their declared ports."""
    from common.keys import template_expr as expr
    from common.lab import Rights

    roles: dict[str, Rights] = {}
    for name in SERVICES:
        cls = service_class(name)
        roles[name] = Rights(
            puts=tuple(sorted({expr(o.key) for o in cls.outputs.values()})),
            reads=tuple(sorted({expr(i.key) for i in cls.inputs.values()})),
            serves=(f"control/{name}", f"stats/{name}", *cls.serves),
            asks=cls.asks,
            token=name,
        )
    roles["operator"] = Rights(
        puts=("command/difficulty", "command/assistance", "command/gait"),
        reads=("**",),
        asks=("control/*", "stats/*", "info/*"),
    )
    roles["up"] = Rights()  # `mimics up`: it watches the health tokens, nothing more
    return roles


def add_lab_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``lab`` options to ``parser``."""
    sub = parser.add_subparsers(dest="lab_command", required=True, metavar="ACTION")
    init = sub.add_parser(
        "init", help="a CA, a certificate per process and the router's access control",
        description=(
            "Write a lab's identities: a private CA, the router's config (TLS only, "
            "client certificates, default-deny access control per identity) and one "
            "client config per process of each station (DIR/<station>/<service>.json5, "
            "operator.json5, up.json5) plus DIR/admin (reads every station)."
        ),
    )  # fmt: skip
    init.add_argument("dir", metavar="DIR", help="a new directory for the lab's files")
    init.add_argument("--stations", required=True, help="comma-separated: bed1,bed2")
    init.add_argument("--router-host", required=True, action="append", metavar="HOST",
                      help="the router's name or address (repeat for more; clients use "
                      "the first)")  # fmt: skip
    init.add_argument("--port", type=int, default=7447)
    init.add_argument("--listen", default=None, metavar="ENDPOINT",
                      help="the router's listen endpoint (default tls/0.0.0.0:PORT)")
    init.add_argument("--install-dir", default=None, metavar="PATH",
                      help="where DIR will be on the lab's machines (default: DIR)")
    init.add_argument("--days", type=int, default=825, help="certificate lifetime")
    return parser


def cmd_lab(args: argparse.Namespace) -> int:
    from common.lab import init_lab

    config = config_from_args(args)
    stations = [x.strip() for x in args.stations.split(",") if x.strip()]
    try:
        summary = init_lab(
            args.dir, stations, lab_roles(), router_hosts=args.router_host, port=args.port,
            prefix=config.prefix, install_dir=args.install_dir, days=args.days,
            listen=args.listen,
        )  # fmt: skip
    except (ValueError, RuntimeError) as exc:
        print(f"mimics lab init: {exc}", file=sys.stderr)
        return 2
    d = summary["dir"]
    print(f"mimics lab init: wrote {d} ({summary['rules']} access rules)", file=sys.stderr)
    print(f"  router:   mimics router --zenoh-config {d}/router/router.json5", file=sys.stderr)
    for station in stations:
        print(f"  {station}:     mimics up --config STATION.toml "
              f'--set up.identities="{d}/{station}"', file=sys.stderr)  # fmt: skip
    print(f'  anywhere: mimics status --all --set zenoh.config_file="{d}/admin/admin.json5"',
          file=sys.stderr)  # fmt: skip
    print(f"  keep {d}/private (the CA's key) off the lab network", file=sys.stderr)
    return 0


def add_status_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``status`` options to ``parser``."""
    parser.add_argument("--all", action="store_true", help="every station under the prefix")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.add_argument("--timeout", type=float, default=2.0, metavar="S", help="query timeout")
    return parser


def add_schema_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``schema`` options to ``parser``."""
    parser.add_argument("type", nargs="*", help="message names (default: all)")
    return parser


class Command(NamedTuple):
    """One subcommand: its options, what runs it and its one-line help."""

    name: str
    arguments: Callable[[argparse.ArgumentParser], argparse.ArgumentParser]
    handler: Callable[[argparse.Namespace], int]
    help: str


#: The subcommands, in the order ``mimics --help`` lists them. Every ``arguments``
#: comes from a light module (no scipy, no numerical cores): each ``mimics`` process,
#: every child of ``mimics up`` included, builds the whole parser before it runs.
COMMANDS: tuple[Command, ...] = (
    Command("up", add_up_arguments, cmd_up,
            "start the station's services (+ recorder, monitor) and watch them"),
    Command("run", add_run_arguments, cmd_run, "run one service in the foreground"),
    Command("router", add_router_arguments, cmd_router,
            "a zenoh router in a Python session (for labs without zenohd)"),
    Command("status", add_status_arguments, cmd_status,
            "live services per station, with their per-key figures"),
    Command("record", recorder_args.add_record_arguments, cmd_record,
            "record every sample of the bus to MCAP, bytes unchanged"),
    Command("replay", recorder_args.add_replay_arguments, cmd_replay,
            "re-publish an MCAP recording with its timing"),
    Command("inspect", recorder_args.add_inspect_arguments, cmd_inspect,
            "what an MCAP recording holds; --repair a torn one"),
    Command("monitor", monitor_args.add_monitor_arguments, cmd_monitor,
            "live view in rerun: save .rrd, serve gRPC, or connect"),
    Command("features", acquisition_args.add_features_arguments, cmd_features,
            "physiological features of a recording (CSV or WFDB)"),
    Command("simulate-dataset", offline_args.add_simulate_arguments, cmd_simulate_dataset,
            "virtual subjects through the data-collection protocol, with the real feature cores"),
    Command("train", estimator_args.add_train_arguments, cmd_train,
            "fit a state-estimator model on a dataset, save it (npz)"),
    Command("evaluate", estimator_args.add_evaluate_arguments, cmd_evaluate,
            "leave-one-subject-out accuracy of the estimators"),
    Command("pca", estimator_args.add_pca_arguments, cmd_pca,
            "per subject: principal components + varimax of the physiology (Table 5)"),
    Command("hr-model", estimator_args.add_hr_model_arguments, cmd_hr_model,
            "the study's heart-rate model: fit it on a recording (power, speed), predict"),
    Command("evaluate-loop", offline_args.add_evaluate_loop_arguments, cmd_evaluate_loop,
            "closed-loop outcome offline: share of periods in the optimal band per controller"),
    Command("fit-performance", offline_args.add_fit_performance_arguments, cmd_fit_performance,
            "fit the game's performance curve from recorded sessions (bands unknown)"),
    Command("rl-bench", rl_args.add_rl_bench_arguments, cmd_rl_bench,
            "the RL agent against the book's result (Mountain Car)"),
    Command("rl-train", rl_args.add_rl_train_arguments, cmd_rl_train,
            "pre-train the RL agent on a population of virtual subjects"),
    Command("haptics-stats", haptics_args.add_haptics_stats_arguments, cmd_haptics_stats,
            "haptic parameters of recorded sessions by group"),
    Command("lab", add_lab_arguments, cmd_lab,
            "a lab's identities: certificates and the router's access control"),
    Command("schema", add_schema_arguments, cmd_schema,
            "print the JSON Schema of every message (or of some)"),
)  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mimics",
        description="Closed-loop, physiology-aware robot rehabilitation on Eclipse Zenoh.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in COMMANDS:
        p = sub.add_parser(command.name, help=command.help, description=command.help)
        add_common_flags(p)
        p.set_defaults(fn=command.handler)
        command.arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.verbose)
    try:
        return int(args.fn(args))
    except ConfigError as exc:
        print(f"mimics: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
