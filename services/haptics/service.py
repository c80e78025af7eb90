"""The haptics shell: the robot onto ``raw/haptic``, trials, haptic variables, assistance.

It owns no algorithm. A :class:`~services.haptics.loop.ControlLoop` thread ticks the
robot and the :class:`~services.haptics.controller.AssistanceController` at the
device rate; this shell drains its blocks every ``chunk_s`` and publishes:

- ``raw/<device>``: the robot rows (channels of :mod:`services.haptics.channels`);
- ``haptics/assistance``: stiffness, completion time, force, modes, stale and the live
  intention (the basket decided on, its probability), per block;
- ``haptics/trial``: the parameters of each ball (``trial`` >= 0, with the movement
  intention of its transport: the basket decided on, how early, whether right) and, at each
  ``PeriodEnd``, the period's aggregate (``trial = -1``: catching and placing
  efficiency and the means of the trial parameters);
- ``features/haptic``: the haptic variables over the rest and task periods
  (boundaries from ``game/events``) and over a sliding window.

Inputs: ``sim/subject`` (the simulated arm expresses the virtual subject),
``game/events`` (periods; ``DifficultyApplied`` sets the simulated task's level) and
``command/assistance`` (modes on and off). Everything that touches the device or the
controller runs in the loop thread (``ControlLoop.call``).
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
from collections import deque
from typing import Annotated, Literal

import msgspec
import numpy as np

from common import messages as m
from common.ball_game import GAME_LEVELS, level_spec
from common.bus import IncomingQuery
from common.config import ConfigError
from common.devices.base import DeviceChunk, to_sample_chunk, to_stream_info
from common.features import PERIOD_NAMES, to_feature_vector
from common.service import Input, Output, Service
from services.haptics.arm import SubjectState
from services.haptics.controller import (
    MODES,
    AssistanceController,
    ControllerSettings,
    ControllerState,
    Movement,
)
from services.haptics.devices.base import HapticDevice
from services.haptics.devices.pointer import (
    MOVEMENT_NAMES,
    UNMEASURED_PARAMETERS,
    UNMEASURED_VARIABLES,
    PointerRobot,
    movement_parameters,
    pointer_context,
)
from services.haptics.devices.replay import ReplayRobot
from services.haptics.devices.simulated import SimulatedRobot
from services.haptics.loop import ControlLoop, LoopBlock, context_of
from services.haptics.parameters import period_parameters, to_trial_parameters
from services.haptics.safety import LimiterSettings
from services.haptics.trials import Trial, TrialAssembler
from services.haptics.variables import haptic_features

log = logging.getLogger("mimics.haptics")


class HapticsSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """``[service.haptics]``: which robot, the assistance, and how features are windowed."""

    source: Literal["sim", "replay", "pointer"] = "sim"
    device: str = "haptic"
    # source = "pointer": the browser's pointer (raw/<pointer_device> from the bridge)
    pointer_device: str = "pointer"
    pointer_rate: Annotated[float, msgspec.Meta(gt=0, le=1000)] = 60.0  # the rows' rate
    pointer_delay_s: Annotated[float, msgspec.Meta(ge=0, le=2)] = 0.15
    stale_s: Annotated[float, msgspec.Meta(gt=0)] = 1.0  # no chunk this long: stale
    rate: Annotated[float, msgspec.Meta(gt=0, le=10_000)] = 1000.0
    seed: int = 0
    chunk_s: Annotated[float, msgspec.Meta(gt=0, le=1)] = 0.02
    impairment: Annotated[float, msgspec.Meta(ge=0, le=1)] = 0.0  # until sim/subject speaks
    level: Annotated[float, msgspec.Meta(ge=1, le=10)] = 5.0
    replay_path: str = ""
    modes: tuple[str, ...] = ("adaptive",)
    follow_intention: bool = True  # assistance turns to the basket the patient heads for
    force_max_n: Annotated[float, msgspec.Meta(gt=0, le=100)] = 40.0
    force_rate_n_s: Annotated[float, msgspec.Meta(gt=0)] = 2000.0
    fade_s: Annotated[float, msgspec.Meta(gt=0, le=0.05)] = 0.05
    features: bool = True
    sliding_window_s: Annotated[float, msgspec.Meta(gt=0)] = 60.0
    sliding_step_s: Annotated[float, msgspec.Meta(gt=0)] = 5.0
    horizon_s: Annotated[float, msgspec.Meta(gt=0)] = 120.0

    def __post_init__(self) -> None:
        unknown = [x for x in self.modes if x not in MODES]
        if unknown:
            raise ValueError(f"modes {unknown} are not among {MODES}")
        if self.source == "replay" and not self.replay_path:
            raise ValueError("replay_path is required when source = 'replay'")
        if self.sliding_window_s > self.horizon_s:
            raise ValueError("sliding_window_s must not exceed horizon_s")
        if self.source == "pointer" and self.device == self.pointer_device:
            # both would be raw/<device>: the rows we publish would come back as input
            raise ValueError("device and pointer_device must differ when source = 'pointer'")


def _for_robot(settings: ControllerSettings, device: HapticDevice) -> ControllerSettings:
    """``settings`` with what the controller must know of the robot and its task: the
    mass and damping the robot renders (the intention filter's admittance model) and the
    task's place radius. The simulated robot gives its arm's and task's; any other
    device keeps the defaults (which are the simulated robot's). The pointer reports
    missing samples as NaN itself, so the limiter's frozen-row staleness (meant for a
    robot whose sensors always carry noise) is off: a still mouse reads the same pixel."""
    if isinstance(device, PointerRobot):
        limiter = dataclasses.replace(settings.limiter, stale_timeout=1e9)
        return dataclasses.replace(
            settings, limiter=limiter, place_radius_m=device.geometry.basket_radius
        )
    if not isinstance(device, SimulatedRobot):
        return settings
    arm = device.arm.settings
    intention = settings.intention
    if intention is not None:
        intention = intention.for_robot(arm.robot_mass_kg, arm.robot_damping)
    return dataclasses.replace(
        settings, intention=intention, place_radius_m=device.task.geometry.basket_radius
    )


class Haptics(Service):
    """Rehabilitation robot (simulated or replayed) → raw rows, trials, variables, assistance."""

    name = "haptics"
    Settings = HapticsSettings

    subject = Input("sim/subject", m.SubjectLatent, delivery="latest", maxlen=1)
    events = Input("game/events", m.GameEvent, delivery="fifo")
    commands = Input("command/assistance", m.AssistanceCommand, delivery="fifo")
    pointer = Input("raw/{pointer_device}", m.SampleChunk, delivery="fifo")
    serves = ("info/*",)  # StreamInfo of its device
    raw = Output("raw/{device}", m.SampleChunk)
    trials = Output("haptics/trial", m.TrialParameters)
    assistance = Output("haptics/assistance", m.AssistanceState)
    features = Output("features/haptic", m.FeatureVector)

    async def start(self) -> None:
        s: HapticsSettings = self.settings
        self.device: HapticDevice = self._make_device(s)
        info = self.device.info
        self.stream_info = to_stream_info(info)
        self.controller = AssistanceController(
            _for_robot(
                ControllerSettings(
                    modes=tuple(s.modes),
                    follow_intention=s.follow_intention,
                    limiter=LimiterSettings(
                        max_force=s.force_max_n,
                        max_rate=s.force_rate_n_s,
                        fade_time=s.fade_s,
                        period=1.0 / info.rate,
                    ),
                ),
                self.device,
            )
        )
        self.assembler = TrialAssembler(info.rate, horizon_s=s.horizon_s)
        self.loop = ControlLoop(
            self.device,
            self.controller,
            chunk_n=max(1, round(s.chunk_s * info.rate)),
            context=pointer_context if isinstance(self.device, PointerRobot) else context_of,
            clock=self.clock,
        )
        self.bus.serve(self.keys.info(s.device), self._serve_info)
        self.period: m.PeriodStart | None = None
        self.game_levels = GAME_LEVELS  # until the bridge announces the session's
        self.period_start_s = 0.0
        self.period_trials: list[Trial] = []
        self.transports: deque[Movement] = deque(maxlen=64)  # for the trials' intention
        self.next_sliding_s = s.sliding_window_s
        self.last_t0_ns: int | None = None
        self.last_first_sample = 0
        self.trials_published = 0
        self.windows_published = 0
        self.trial_errors = 0
        self.fault = ""
        self.pointer_stale = True  # until the first chunk
        self.pointer_rejected = 0
        self.loop.start()
        log.info(
            "haptics: %s %s at %g Hz, modes %s, force clamp %g N",
            info.source,
            s.device,
            info.rate,
            ",".join(s.modes) or "none",
            s.force_max_n,
        )

    def _make_device(self, s: HapticsSettings) -> HapticDevice:
        if s.source == "pointer":
            return PointerRobot(
                s.pointer_rate,
                delay_s=s.pointer_delay_s,
                stale_s=s.stale_s,
                name=s.device,
                clock=self.clock.time_ns,
            )
        if s.source == "sim":
            return SimulatedRobot(
                rate=s.rate,
                seed=s.seed,
                subject=SubjectState(impairment=s.impairment),
                level=s.level,
                name=s.device,
                clock=self.clock.time_ns,
            )
        try:
            return ReplayRobot.from_mcap(s.replay_path, device=s.device, clock=self.clock.time_ns)
        except (ValueError, LookupError, OSError) as exc:
            raise ConfigError(f"service.haptics: {exc}") from None

    async def _serve_info(self, _q: IncomingQuery) -> m.Message:
        return self.stream_info

    # -- inputs -----------------------------------------------------------------

    async def on_subject(self, latent: m.SubjectLatent) -> None:
        dev = self.device
        if isinstance(dev, SimulatedRobot):
            try:
                SubjectState.from_latent(latent)  # refuse here, not in the loop thread
            except ValueError as exc:
                self.bus.count_rejected(self.keys.sim_subject(), str(exc))
                return
            self.loop.call(lambda: dev.set_latent(latent))

    async def on_pointer(self, chunk: m.SampleChunk) -> None:
        dev = self.device
        if not isinstance(dev, PointerRobot):
            return
        info = self.pointer_info
        channels = info.channels if info is not None else ["x", "y", "gap"]
        data = chunk.data.to_numpy()
        if data.ndim != 2 or data.shape[1] != len(channels) or data.shape[0] > 10_000:
            self.pointer_rejected += 1
            self.bus.count_rejected(
                self.keys.raw(self.settings.pointer_device),
                f"pointer chunk of shape {data.shape} for channels {channels}",
            )
            return
        t0, rate, first = chunk.t0_ns, chunk.rate, chunk.first_sample

        def feed() -> None:  # in the loop thread: the device is only touched there
            try:
                dev.feed(t0, rate, first, data, channels)
            except ValueError as exc:
                log.warning("haptics: pointer chunk refused: %s", exc)

        self.loop.call(feed)

    @property
    def pointer_info(self) -> m.StreamInfo | None:
        return getattr(self, "_pointer_info", None)

    async def _fetch_pointer_info(self) -> None:
        """``info/<pointer_device>``: the channels' order (x, y, gap until it answers)."""
        key = self.keys.info(self.settings.pointer_device)
        while True:
            try:
                got = await self.bus.query(key, m.StreamInfo, timeout=2.0)
            except Exception as exc:  # a query that fails is asked again, never fatal
                log.debug("haptics: info/pointer query failed: %s", exc)
                got = []
            for reply in got:
                info = reply.message
                if {"x", "y"} <= set(info.channels) and info.kind == "pointer":
                    self._pointer_info = info
                    return
            await asyncio.sleep(self.clock.real_s(self.settings.stale_s))

    async def on_commands(self, cmd: m.AssistanceCommand) -> None:
        params = dict(cmd.params)
        if cmd.mode not in MODES or not all(math.isfinite(v) for v in params.values()):
            self.bus.count_rejected(
                self.keys.command_assistance(),
                f"assistance command refused: mode {cmd.mode!r}, params {params}",
            )
            return
        log.info(
            "haptics: %s %s by %s %s",
            cmd.mode,
            "on" if cmd.enabled else "off",
            cmd.source,
            params or "",
        )
        self.loop.call(lambda: self._apply_command(cmd.mode, cmd.enabled, params))

    def _apply_command(self, mode: str, enabled: bool, params: dict[str, float]) -> None:
        """In the loop thread."""
        self.controller.set_mode(mode, enabled, params)
        dev = self.device
        if mode == "grasping" and isinstance(dev, SimulatedRobot):
            if not enabled:
                dev.task.set_grasp_threshold(None)
            elif params.get("sticky", 0.0) > 0:
                dev.task.set_grasp_threshold(0.0)
            else:
                dev.task.set_grasp_threshold(params.get("threshold_n"))

    async def on_events(self, event: m.GameEvent) -> None:
        dev = self.device
        if isinstance(dev, PointerRobot):
            self._pointer_event(dev, event)
        if isinstance(event, m.DifficultyApplied) and isinstance(dev, SimulatedRobot):
            # the robot's task level of the game's level, as the offline station maps it
            level = level_spec(event.level, self.game_levels).task_level
            self.loop.call(lambda: dev.set_level(level))
        elif isinstance(event, m.Spawn) and isinstance(dev, SimulatedRobot):
            # the game's ball: the simulated arm goes for it instead of scripted ones
            ball, x, speed = event.ball, event.x, event.speed
            self.loop.call(lambda: dev.throw(ball=ball, x=x, speed=speed))
        elif isinstance(event, m.PeriodStart):
            self.game_levels = event.levels or self.game_levels
            self.period, self.period_start_s = event, self._stream_s(event.t_ns)
            self.assembler.new_period(event.period)
            self.period_trials = []
        elif isinstance(event, m.PeriodEnd) and self.period is not None:
            start, kind, period = self.period_start_s, self.period.kind, self.period.period
            end = self._stream_s(event.t_ns)
            try:
                self._publish_period(period)
            except ValueError as exc:  # counts the cores refuse: said, and the window still goes
                log.warning("haptics: period %d aggregate not computed: %s", period, exc)
            self._publish_window(start, end, "rest" if kind == "rest" else "period", period)
            self.period = None
            self.assembler.new_period(-1)  # balls between periods belong to none

    def _pointer_event(self, dev: PointerRobot, event: m.GameEvent) -> None:
        """The game's ball events to the pointer's task, played back in row time."""
        t = event.t_ns
        if isinstance(event, m.Spawn):
            ball, x, speed = event.ball, event.x, event.speed
            self.loop.call(lambda: dev.game_event("spawn", t, ball=ball, x=x, speed=speed))
        elif isinstance(event, m.Catch):
            ball = event.ball
            self.loop.call(lambda: dev.game_event("catch", t, ball=ball))
        elif isinstance(event, m.Place):
            ball, ok = event.ball, event.success
            self.loop.call(lambda: dev.game_event("place", t, ball=ball, success=ok))
        elif isinstance(event, m.Miss):
            ball = event.ball
            self.loop.call(lambda: dev.game_event("miss", t, ball=ball))

    # -- the shell loop ------------------------------------------------------------

    async def run(self) -> None:
        s: HapticsSettings = self.settings
        if isinstance(self.device, PointerRobot):
            self._info_task = asyncio.create_task(self._fetch_pointer_info())
        while True:
            for block in self.loop.drain():
                self._handle(block)
            if s.features:
                rate = self.device.info.rate
                while self.assembler.rows.n / rate >= self.next_sliding_s:
                    end = self.next_sliding_s
                    self._publish_window(end - s.sliding_window_s, end, "sliding", -1)
                    self.next_sliding_s += s.sliding_step_s
            if self.loop.ended and self.loop.out.empty():
                log.info("haptics: the recording has ended")
                return
            await asyncio.sleep(self.clock.real_s(s.chunk_s))

    def _handle(self, block: LoopBlock) -> None:
        info = self.device.info
        dev = self.device
        t0_ns = block.t0_ns
        if isinstance(dev, PointerRobot):
            t0_ns -= dev.delay_ns  # a pointer row is the pointer delay_s before its tick
            self._pointer_block(dev, block)
        chunk = DeviceChunk(t0_ns, block.first_sample, block.data)
        if not isinstance(dev, PointerRobot) or np.isfinite(block.data[:, 0]).any():
            # no pointer: no rows published (first_sample shows the hole), none invented
            self.raw.put(to_sample_chunk(chunk, info))
        self.last_t0_ns, self.last_first_sample = t0_ns, block.first_sample
        rows = block.data.astype(np.float64)
        line = block.context.line if block.context is not None else None
        self.transports.extend(mv for mv in block.movements if mv.kind == "transport")
        self.assembler.feed(rows, block.events, line)  # type: ignore[arg-type]
        for tr in self.assembler.completed():
            self._publish_trial(tr)
        self._publish_state(block.state)

    def _pointer_block(self, dev: PointerRobot, block: LoopBlock) -> None:
        """The transport's line of a ball placed in this block (the assembler takes the
        line before the place closes the trial), and the stream's staleness."""
        cur = self.assembler.current
        for ev in block.events:
            if ev.kind == "release":  # type: ignore[attr-defined]
                line = dev.trial_line(ev.trial)  # type: ignore[attr-defined]
                if cur is not None and cur.index == ev.trial and cur.line is None:  # type: ignore[attr-defined]
                    cur.line = line  # type: ignore[assignment]
        stale = dev.stale
        if stale != self.pointer_stale:
            if stale:
                log.warning("haptics: pointer stream stale (no chunk for %g s)", dev.stale_s)
            else:
                log.info("haptics: pointer stream back")
            self.pointer_stale = stale

    def _publish_state(self, st: ControllerState) -> None:
        if st.fault != self.fault:
            if st.fault:
                log.warning("haptics: assistance fading out: robot stream %s", st.fault)
            else:
                log.info("haptics: robot stream valid again, assistance back")
            self.fault = st.fault
        self.assistance.put(
            m.AssistanceState(
                stiffness=st.stiffness,
                completion_time=st.completion_time,
                force=st.force,
                force_max=st.force_max,
                mode=",".join(st.modes),
                stale=st.stale or bool(st.fault) or self._device_stale(),
                intent_target=st.intent_target,
                intent_probability=st.intent_probability,
            )
        )

    def _device_stale(self) -> bool:
        return isinstance(self.device, PointerRobot) and self.pointer_stale

    def _publish_trial(self, tr: Trial) -> None:
        if tr.result is None:
            self.trial_errors += 1
            log.warning("haptics: trial %d not evaluated: %s", tr.index, tr.error)
            return
        self.period_trials.append(tr)
        msg = to_trial_parameters(
            tr.result,
            trial=tr.index,
            period=tr.period,
            t_start_ns=self._wall_ns(tr.t_spawn),
            t_end_ns=self._wall_ns(tr.t_end),
        )
        mv = self._transport_of(tr)
        if mv is not None:
            msg = msgspec.structs.replace(
                msg,
                intent_target=mv.intent_target,
                intent_probability=mv.intent_probability,
                intent_lead_ms=mv.intent_lead_s * 1e3,
                intent_reached=mv.reached,
                intent_correct=mv.intent_correct,
            )
        if isinstance(self.device, PointerRobot):
            msg = self._pointer_trial(msg, tr)
        self.trials.put(msg)
        self.trials_published += 1

    def _pointer_trial(self, msg: m.TrialParameters, tr: Trial) -> m.TrialParameters:
        """The pointer's trial: what it cannot measure flagged ``not_measured``, and its
        movement's duration, path and peak speed appended (``MOVEMENT_NAMES``)."""
        assert tr.result is not None
        flags = [
            "not_measured" if name in UNMEASURED_PARAMETERS else ",".join(fl)
            for name, fl in zip(tr.result.names, tr.result.flags, strict=True)
        ]
        rate = self.device.info.rate
        i0 = math.floor(tr.t_spawn * rate)
        first, data = self.assembler.rows.get(i0, math.ceil(tr.t_end * rate) + 1)
        t_catch = tr.t_catch if tr.caught else math.nan
        t_place = tr.t_place if tr.caught else math.nan
        values, mflags = movement_parameters(
            (first + np.arange(len(data))) / rate, data, tr.t_spawn, t_catch, t_place
        )
        return msgspec.structs.replace(
            msg,
            names=[*msg.names, *MOVEMENT_NAMES],
            values=[*msg.values, *values],
            flags=[*flags, *(",".join(f) for f in mflags)],
        )

    def _transport_of(self, tr: Trial) -> Movement | None:
        """The controller's transport movement of a trial: started between its grasp and
        its end (the controller and the assembler count time the same way, k / rate)."""
        if not math.isfinite(tr.t_grasp):
            return None
        for mv in reversed(self.transports):
            if tr.t_grasp - 1e-9 <= mv.t_start <= tr.t_end + 1e-9:
                return mv
        return None

    def _publish_period(self, period: int) -> None:
        a = self.assembler
        results = [tr.result for tr in self.period_trials if tr.result is not None]
        pr = period_parameters(results, n_balls=a.balls, n_caught=a.caught, n_placed=a.placed)
        assert tuple(pr.names) == PERIOD_NAMES
        self.trials.put(
            m.TrialParameters(
                trial=-1,
                period=period,
                t_start_ns=self._wall_ns(self.period_start_s),
                t_end_ns=self._wall_ns(self.assembler.rows.n / self.device.info.rate),
                success=a.balls > 0 and a.placed == a.balls,
                names=list(pr.names),
                values=[v if ok else math.nan for v, ok in zip(pr.values, pr.valid, strict=True)],
            )
        )

    def _publish_window(self, t0: float, t1: float, window: str, period: int) -> None:
        if not self.settings.features:
            return
        rate = self.device.info.rate
        i0, i1 = math.ceil(t0 * rate - 1e-9), math.ceil(t1 * rate - 1e-9)
        _, data = self.assembler.rows.get(max(0, i0), i1)
        if len(data) == 0:
            return
        try:
            res = haptic_features(data, rate)
        except ValueError as exc:
            log.warning("haptics: window %.1f-%.1f s not computed: %s", t0, t1, exc)
            return
        fv = to_feature_vector(
            res,
            family="haptic",
            window=window,  # type: ignore[arg-type]
            t_start_ns=self._wall_ns(t0),
            t_end_ns=self._wall_ns(t1),
            period=period,
        )
        if isinstance(self.device, PointerRobot):
            # a force the pointer has no sensor for is not measured, not a NaN glitch
            fv = msgspec.structs.replace(fv, flags=[
                "not_measured" if n in UNMEASURED_VARIABLES else f
                for n, f in zip(fv.names, fv.flags or [""] * len(fv.names), strict=True)
            ])  # fmt: skip
        self.features.put(fv)
        self.windows_published += 1

    # -- time ---------------------------------------------------------------------

    def _stream_s(self, t_ns: int) -> float:
        """A wall-clock time as seconds of the robot stream (sample index / rate)."""
        if self.last_t0_ns is None:
            return 0.0
        rate = self.device.info.rate
        return max(0.0, self.last_first_sample / rate + (t_ns - self.last_t0_ns) / 1e9)

    def _wall_ns(self, t_s: float) -> int:
        if self.last_t0_ns is None:
            return 0
        rate = self.device.info.rate
        return max(0, self.last_t0_ns + round((t_s - self.last_first_sample / rate) * 1e9))

    async def stop(self) -> None:
        task = getattr(self, "_info_task", None)
        if task is not None:
            task.cancel()
        self.loop.stop()
        self.device.stop()

    def control_get(self) -> dict[str, str]:
        timing = self.loop.timing()
        st = self.controller.state()
        out = {
            "source": self.settings.source,
            "ticks": str(self.loop.ticks),
            "tick_late_p99_us": f"{timing['p99_us']:.0f}",
            "loop_errors": str(self.loop.errors),
            "modes": ",".join(st.modes),
            "stiffness": f"{st.stiffness:.1f}",
            "trials": str(self.trials_published),
            "windows": str(self.windows_published),
        }
        dev = self.device
        if isinstance(dev, PointerRobot):
            c = dev.counts  # read across threads: plain ints, a stats line may lag a tick
            out.update(
                pointer_stale=str(self.pointer_stale).lower(),
                pointer_rows_valid=str(c["rows_valid"]),
                pointer_rows_gap=str(c["rows_gap"]),
                pointer_rows_missing=str(c["rows_missing"]),
                pointer_chunks=str(c["chunks"]),
                pointer_rejected=str(self.pointer_rejected + c["rejected"]),
                not_measured=",".join((*UNMEASURED_VARIABLES, *UNMEASURED_PARAMETERS)),
            )
        return out
