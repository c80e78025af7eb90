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
import signal
import sys
import time
from typing import Any

from common import messages as m
from common.config import DEFAULT_ROUTER, ConfigError, StationConfig, joined, with_zenoh
from common.service import Service, add_common_flags, config_from_args, run_service, setup_logging

#: service name → "module:Class"; `mimics up` and `mimics run` start these.
SERVICES: dict[str, str] = {
    "subject": "services.subject.service:SubjectService",
    "acquisition": "services.acquisition.service:Acquisition",
    "haptics": "services.haptics.service:Haptics",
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
        return rl_train_main(args, rl)
    except ValueError as exc:
        raise ConfigError(f"rl-train: {exc}") from None


def cmd_evaluate_loop(args: argparse.Namespace) -> int:
    from services.offline.evaluate_loop import evaluate_loop_main

    try:
        return evaluate_loop_main(args)
    except ValueError as exc:
        raise ConfigError(f"evaluate-loop: {exc}") from None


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

    config = config_from_args(args)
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
        print(f"mimics router {bus.zid} listening on {', '.join(listen)}", file=sys.stderr)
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
        print(f"mimics status: {exc}; is `mimics up` or a router running?", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps([_as_json(st, sv, s) for st, sv, s in rows], indent=2, allow_nan=False))
        return 0
    if not rows:
        where = ", ".join(config.zenoh.connect) or "multicast"
        print(
            f"no live services under {keys.prefix}/ (looked via {where}); is `mimics up` running?"
        )
        return 0
    now = time.time_ns()
    for station, service, s in rows:
        if s is None:
            print(f"{station}/{service}: alive, no figures (stats query unanswered)")
            continue
        up_s = (now - s.started_ns) / 1e9
        print(f"{station}/{service}  pid {s.pid} on {s.host}, up {up_s:.0f} s")
        for k in sorted(s.keys, key=lambda k: (k.direction, k.key)):
            rel = k.key.removeprefix(f"{keys.prefix}/{station}/")
            stale = "-" if math.isnan(k.staleness_s) else f"{k.staleness_s:.1f} s"
            print(
                f"    {k.direction:<3} {rel:<32} {k.messages:>9} msgs  rej {k.rejected:<5}"
                f" gaps {k.gaps:<5} drop {k.dropped:<5} stale {stale}"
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


def cmd_up(args: argparse.Namespace) -> int:
    from services.up import up

    if args.controller:
        args.overrides.append(f'service.scenario_bridge.controller="{args.controller}"')
    if args.short_protocol:
        for key, value in (("rest_s", 20), ("period_s", 20), ("answer_timeout_s", 6),
                           ("deadline_s", 8)):  # fmt: skip
            args.overrides.append(f"service.scenario_bridge.{key}={value}")
    config = config_from_args(args)
    for name in config.up.services:
        cls = service_class(name)
        config.section(name, cls.Settings)
    return up(config, args, duration=args.duration)


# ---------------------------------------------------------------------------
# parser
# ---------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mimics",
        description="Closed-loop, physiology-aware robot rehabilitation on Eclipse Zenoh.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name: str, fn: Any, help_: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_, description=help_)
        add_common_flags(p)
        p.set_defaults(fn=fn)
        return p

    p = add("up", cmd_up, "start the station's services (+ recorder, monitor) and watch them")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument(
        "--controller",
        choices=("protocol", "ada", "rl", "manual", "fixed"),
        help="the bridge's active difficulty controller (default: the config's, protocol)",
    )
    p.add_argument(
        "--short-protocol",
        action="store_true",
        help="20 s rest and 20 s task periods (demos and tests; HRV spectra need longer)",
    )

    p = add("run", cmd_run, "run one service in the foreground")
    p.add_argument("service", help=f"one of: {', '.join(sorted(SERVICES))}")

    add("router", cmd_router, "a zenoh router in a Python session (for labs without zenohd)")

    p = add("status", cmd_status, "live services per station, with their per-key figures")
    p.add_argument("--all", action="store_true", help="every station under the prefix")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--timeout", type=float, default=2.0, metavar="S", help="query timeout")

    p = add("record", cmd_record, "record every sample of the bus to MCAP, bytes unchanged")
    p.add_argument("out", metavar="OUT.mcap")
    p.add_argument("--keys", metavar="EXPR", help="key expression (default: <prefix>/**)")

    p = add("replay", cmd_replay, "re-publish an MCAP recording with its timing")
    p.add_argument("input", metavar="IN.mcap")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--speed", type=float, default=1.0, metavar="X", help="time scale (2 = 2×)")
    g.add_argument("--fast", action="store_true", help="as fast as possible, lossless")
    p.add_argument("--remap", metavar="FROM=TO", help="replace a key prefix, e.g. mimics/s1=x/s9")

    p = add("inspect", cmd_inspect, "what an MCAP recording holds; --repair a torn one")
    p.add_argument("input", metavar="IN.mcap")
    p.add_argument("--repair", metavar="OUT.mcap", help="copy what is readable into a new file")

    p = add("monitor", cmd_monitor, "live view in rerun: save .rrd, serve gRPC, or connect")
    p.add_argument("--save", metavar="FILE.rrd", help="write everything to an .rrd file")
    p.add_argument("--serve", type=int, metavar="PORT", help="serve gRPC for a viewer to join")
    p.add_argument(
        "--viewer",
        metavar="URL",
        help="connect to a running viewer "
        "(rerun+http://HOST:PORT/proxy; `--connect URL` does the same)",
    )
    p.add_argument("--spawn", action="store_true", help="spawn a local viewer (needs a display)")

    p = add("features", cmd_features, "physiological features of a recording (CSV or WFDB)")
    p.add_argument("file", metavar="FILE", help="a CSV with a header row, or a WFDB .hea/.dat")
    p.add_argument("--rate", type=float, metavar="HZ", help="Hz (CSV; WFDB: from the header)")
    p.add_argument(
        "--columns",
        required=True,
        metavar="ECG=col,EDA=col,RSP=col[,TEMP=col]",
        help="which column holds which signal",
    )
    p.add_argument("--window", type=float, metavar="S", help="window length (default: whole)")
    p.add_argument("--step", type=float, metavar="S", help="step between windows (default: S)")
    p.add_argument("--json", action="store_true", help="JSON lines instead of a table")
    p.add_argument("--peaks", metavar="OUT.csv", help="write R-peak times and sample indices")
    p.add_argument(
        "--rr-artefacts",
        choices=("reject", "correct"),
        default="reject",
        help="drop ectopic/artefactual RR intervals (default) or first correct the beats "
        "(Lipponen & Tarvainen 2019, as Kubios)",
    )

    from services.offline.simulate_dataset import add_simulate_arguments
    from services.state_estimator.evaluate import add_arguments as estimator_arguments

    p = add(
        "simulate-dataset",
        cmd_simulate_dataset,
        "virtual subjects through the data-collection protocol, with the real feature cores",
    )
    add_simulate_arguments(p)

    p_train = add("train", cmd_train, "fit a state-estimator model on a dataset, save it (npz)")
    p_eval = add("evaluate", cmd_evaluate, "leave-one-subject-out accuracy of the estimators")
    estimator_arguments(p_train, p_eval)

    from services.offline.evaluate_loop import add_evaluate_loop_arguments
    from services.rl_agent.mountain_car import add_rl_bench_arguments

    p = add(
        "evaluate-loop",
        cmd_evaluate_loop,
        "closed-loop outcome offline: share of periods in the optimal band per controller",
    )
    add_evaluate_loop_arguments(p)

    p = add("rl-bench", cmd_rl_bench, "the RL agent against the book's result (Mountain Car)")
    add_rl_bench_arguments(p)

    from services.rl_agent.pretrain import add_rl_train_arguments

    p = add("rl-train", cmd_rl_train, "pre-train the RL agent on a population of virtual subjects")
    add_rl_train_arguments(p)

    p = add("haptics-stats", cmd_haptics_stats, "haptic parameters of recorded sessions by group")
    p.add_argument("sessions", nargs="+", metavar="SESSION.mcap", help="recordings")
    p.add_argument(
        "--group-by",
        required=True,
        metavar="FIELD[,FIELD]",
        help="population, subject, assistance (on/off), session, station, …",
    )
    p.add_argument("--groups", metavar="G1,G2[,G3]", help="which groups, in column order")
    p.add_argument("--digits", type=int, default=2, help="decimals in the table")

    p = add("schema", cmd_schema, "print the JSON Schema of every message (or of some)")
    p.add_argument("type", nargs="*", help="message names (default: all)")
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
