"""The gait shell: the simulated Lokomat onto ``raw/gait``, gait variables, commands.

It owns no algorithm. Every ``chunk_s`` (station seconds) it ticks the
:class:`~services.gait.lokomat.SimulatedLokomat` (with its
:class:`~common.sim.walker.VirtualWalker`) up to the samples due on the station clock, so
the robot keeps its rate against the clock and runs faster than real time on a scaled
one, and publishes:

- ``raw/<device>`` (``gait``): the robot's rows (:data:`services.gait.lokomat.CHANNELS`),
  described by ``info/<device>`` (queryable);
- ``features/gait``: the gait variables (:mod:`services.gait.variables`) of each period,
  at its ``PeriodEnd`` on ``game/events`` (``rest`` or ``period`` window);
- ``sim/subject``: the walker's latent (:meth:`VirtualWalker.latent`) at ``subject_hz``,
  which the simulated amplifier expresses (``publish_subject``; at the gait station the
  walker is the station's virtual subject, as the ball game's player is at the arm's).

Inputs: ``command/gait`` (:class:`~common.messages.GaitCommand`: screened by source,
then the Lokomat's safety; :mod:`services.gait.commands`) and ``game/events`` (periods;
with ``controller = "protocol"`` the player's answer moves the belt by
``protocol_step_kmh``). ``control/gait``: the figures; ``controller``, and the
operator's ``speed_kmh``, ``guidance``, ``bws`` (same safety) and ``stop`` (the belt).
"""

from __future__ import annotations

import asyncio
import logging
import math
from typing import Annotated, Literal

import msgspec
import numpy as np

from common import messages as m
from common.bus import IncomingQuery
from common.config import ConfigError
from common.devices.base import DeviceChunk, to_sample_chunk, to_stream_info
from common.features import to_feature_vector
from common.gait_levels import GAIT_LEVEL_RANGE, gait_level
from common.service import Input, Output, Service
from common.sim.walker import VirtualWalker, WalkerParams
from services.gait.commands import CommandGate, GaitController, Outcome
from services.gait.lokomat import BWS_LIMIT, SPEED_LIMIT_KMH, LokomatSettings, SimulatedLokomat
from services.gait.variables import gait_features

log = logging.getLogger("mimics.gait")

_MAX_LOGS = 20  # refusals logged one by one; after that only counted


class GaitSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """``[service.gait]``: the robot, the walker in it, the controller, the windows."""

    device: str = "gait"
    rate: Annotated[float, msgspec.Meta(gt=0, le=2000)] = 200.0
    chunk_s: Annotated[float, msgspec.Meta(gt=0, le=1)] = 0.02
    seed: int = 0
    population: str = "chronic_stroke"  # the walker is drawn from this preset with `seed`
    impairment: Annotated[float, msgspec.Meta(ge=0, le=1)] | None = None  # None: the draw's
    walker_noise: Annotated[float, msgspec.Meta(ge=0)] = 1.0
    controller: GaitController = "protocol"
    start_speed_kmh: Annotated[float, msgspec.Meta(ge=0, le=SPEED_LIMIT_KMH)] = 1.0
    start_guidance: Annotated[float, msgspec.Meta(ge=0, le=1)] = 1.0
    start_bws: Annotated[float, msgspec.Meta(ge=0, le=BWS_LIMIT)] = 0.3
    step_policy: Literal["clip", "refuse"] = "clip"
    protocol_step_kmh: Annotated[float, msgspec.Meta(ge=0, le=0.5)] = 0.2
    publish_subject: bool = True
    subject_hz: Annotated[float, msgspec.Meta(gt=0, le=100)] = 10.0
    features: bool = True
    horizon_s: Annotated[float, msgspec.Meta(gt=0)] = 900.0


class Gait(Service):
    """Gait robot (the simulated Lokomat with a virtual walker) → raw rows, gait variables."""

    name = "gait"
    Settings = GaitSettings

    events = Input("game/events", m.GameEvent, delivery="fifo")
    commands = Input("command/gait", m.GaitCommand, delivery="fifo")
    serves = ("info/*",)  # StreamInfo of its device
    raw = Output("raw/{device}", m.SampleChunk)
    features = Output("features/gait", m.FeatureVector)
    subject = Output("sim/subject", m.SubjectLatent)

    async def start(self) -> None:
        s: GaitSettings = self.settings
        try:
            params = WalkerParams.sample(s.population, seed=s.seed)
            if s.impairment is not None:
                params = msgspec.structs.replace(params, impairment=s.impairment)
            walker = VirtualWalker(params, noise=s.walker_noise)
            settings = LokomatSettings(
                rate=s.rate,
                step_policy=s.step_policy,
                start_guidance=s.start_guidance,
                start_bws=s.start_bws,
            )
        except (ValueError, LookupError) as exc:
            raise ConfigError(f"service.gait: {exc}") from None
        self.lokomat = SimulatedLokomat(
            walker, seed=s.seed, settings=settings, name=s.device, clock=self.clock.time_ns
        )
        if s.controller != "level":  # a level session starts standing, at its rest
            # in allowed steps (one larger step is refused under step_policy = "refuse")
            self.lokomat.reach(speed_kmh=s.start_speed_kmh)
        self.gate = CommandGate(self.lokomat, active=s.controller)
        info = self.lokomat.info
        self.stream_info = to_stream_info(info)
        self.chunk_n = max(1, round(s.chunk_s * info.rate))
        self.bus.serve(self.keys.info(s.device), self._serve_info)
        self.lokomat.start()
        self.start_ns = int(self.lokomat.start_ns or 0)
        self.produced = 0  # samples read from the robot so far
        self.rows: list[tuple[int, np.ndarray]] = []  # (first sample, rows), the horizon's
        self.period: m.PeriodStart | None = None
        self.period_start = 0
        self.next_subject = 0
        self.windows_published = 0
        self.refusals_logged = 0
        self.levels_warned = False
        self.resume_kmh: float | None = None  # the speed a rest interrupted
        log.info(
            "gait: simulated Lokomat %s at %g Hz, walker %s (impairment %.2f), controller %s",
            s.device,
            info.rate,
            params.population,
            params.impairment,
            s.controller,
        )

    async def _serve_info(self, _q: IncomingQuery) -> m.Message:
        return self.stream_info

    # -- inputs -----------------------------------------------------------------------

    async def on_commands(self, cmd: m.GaitCommand) -> None:
        out = self.gate.offer(cmd.source, cmd.speed_kmh, cmd.guidance, cmd.bws)
        self._report(out, f"{cmd.source} (period {cmd.period}, {cmd.reason[:80]!r})")

    async def on_events(self, event: m.GameEvent) -> None:
        if isinstance(event, m.PeriodStart):
            self.period, self.period_start = event, self._sample_at(event.t_ns)
            if self.gate.active_ == "level":
                self._follow_level(event)
            elif event.kind == "rest":
                self._stand(event)
            elif self.resume_kmh is not None:  # the first task period after a rest
                self._report(
                    self.gate.resume(self.resume_kmh), f"walking again (period {event.period})"
                )
                self.resume_kmh = None
        elif isinstance(event, m.DifficultyApplied) and self.gate.active_ == "level":
            if self.period is not None and self.period.kind == "task":  # mid-period (manual)
                self._to_level(event.level, f"level {event.level} by {event.source}")
        elif isinstance(event, m.PeriodEnd) and self.period is not None:
            kind = "rest" if self.period.kind == "rest" else "period"
            self._publish_window(self.period_start, self._sample_at(event.t_ns), kind, event.period)
            self.period = None
        elif isinstance(event, m.PreferenceAnswer) and self.settings.protocol_step_kmh > 0:
            step = {"harder": 1.0, "easier": -1.0}.get(event.answer, 0.0)
            if step and self.gate.active_ == "protocol":
                speed = self.lokomat.setpoint.speed_kmh + step * self.settings.protocol_step_kmh
                speed = min(max(speed, 0.0), SPEED_LIMIT_KMH)
                self._report(self.gate.protocol(speed), f"protocol ({event.answer})")

    def _follow_level(self, start: m.PeriodStart) -> None:
        """``level``: stand through a rest (the baseline is standing, as offline); walk a task
        period at its level's setting (:data:`common.gait_levels.GAIT_LEVELS`)."""
        levels = start.levels
        if levels is not None and levels != GAIT_LEVEL_RANGE and not self.levels_warned:
            self.levels_warned = True
            log.warning("gait: the session's levels %d..%d are not the gait levels %d..%d: "
                        "clipped to them", *levels, *GAIT_LEVEL_RANGE)  # fmt: skip
        if start.kind == "rest":
            self._stand(start)
        else:
            self._to_level(start.difficulty, f"level {start.difficulty} (period {start.period})")

    def _stand(self, start: m.PeriodStart) -> None:
        """A rest period stands, whoever is in charge: the baseline is a standing one (as the
        offline gait datasets' and the effort agent's, whose band starts at the resting heart
        rate); other controllers walk again at the speed they had, at the next task period."""
        speed = self.lokomat.setpoint.speed_kmh
        if self.gate.active_ != "level" and speed > 0:
            self.resume_kmh = speed
        self.lokomat.stop_belt()
        log.info("gait: rest period %d: standing", start.period)

    def _to_level(self, level: int, who: str) -> None:
        self._report(self.gate.level(gait_level(level)), who)

    def _report(self, out: Outcome, who: str) -> None:
        key = self.keys.command_gait()
        sp = out.command
        if out.result in ("refused", "forged"):
            why = out.error or "source protocol from the bus: the protocol's moves are gait's own"
            self.bus.count_rejected(key, why)
            self.refusals_logged += 1
            if self.refusals_logged <= _MAX_LOGS:
                log.warning("gait: refused a command by %s: %s", who, why)
        elif out.result in ("applied", "limited"):
            log.info(
                "gait: setpoints %.2f km/h, guidance %.2f, BWS %.2f by %s%s",
                sp.speed_kmh,
                sp.guidance,
                sp.bws,
                who,
                f" (step-limited: {', '.join(sp.limited)})" if sp.limited else "",
            )

    # -- the shell loop ---------------------------------------------------------------

    async def run(self) -> None:
        s: GaitSettings = self.settings
        rate = self.lokomat.info.rate
        while True:
            due = int((self.clock.time_ns() - self.start_ns) * rate / 1e9) + 1
            while due - self.produced >= self.chunk_n:
                self._publish_chunk(self.lokomat.read(self.chunk_n))
            if s.publish_subject and self.produced >= self.next_subject:
                t_ns = self.start_ns + round(self.produced * 1e9 / rate)
                self.subject.put(self.lokomat.walker.latent(t_ns=t_ns))
                self.next_subject = self.produced + max(1, round(rate / s.subject_hz))
            await asyncio.sleep(self.clock.real_s(s.chunk_s))

    def _publish_chunk(self, data: np.ndarray) -> None:
        info = self.lokomat.info
        first = self.produced
        t0_ns = self.start_ns + round(first * 1e9 / info.rate)
        self.raw.put(to_sample_chunk(DeviceChunk(t0_ns, first, data), info))
        self.produced += len(data)
        self.rows.append((first, data))
        keep = self.produced - round(self.settings.horizon_s * info.rate)
        while self.rows and self.rows[0][0] + len(self.rows[0][1]) <= keep:
            self.rows.pop(0)

    def _sample_at(self, t_ns: int) -> int:
        return max(0, math.ceil((t_ns - self.start_ns) * self.lokomat.info.rate / 1e9 - 1e-9))

    def _window(self, i0: int, i1: int) -> np.ndarray:
        parts = [d[max(0, i0 - f) : max(0, i1 - f)] for f, d in self.rows if f < i1]
        parts = [p for p in parts if len(p)]
        return np.concatenate(parts) if parts else np.empty((0, len(self.stream_info.channels)))

    def _publish_window(self, i0: int, i1: int, window: str, period: int) -> None:
        if not self.settings.features:
            return
        rate = self.lokomat.info.rate
        data = self._window(i0, i1)
        if len(data) == 0:
            log.warning("gait: period %d has no rows (before the start, past the horizon)", period)
            return
        res = gait_features(data, rate)
        self.features.put(
            to_feature_vector(
                res,
                family="gait",
                window=window,  # type: ignore[arg-type]
                t_start_ns=self.start_ns + round(i0 * 1e9 / rate),
                t_end_ns=self.start_ns + round(max(i0, i1) * 1e9 / rate),
                period=period,
            )
        )
        self.windows_published += 1

    async def stop(self) -> None:
        self.lokomat.stop()

    # -- control ----------------------------------------------------------------------

    def control_get(self) -> dict[str, str]:
        lk, g = self.lokomat, self.gate
        sp, w = lk.setpoint, lk.walker.output
        last = g.last_
        return {
            "controller": g.active_,
            "speed_set_kmh": f"{sp.speed_kmh:.3f}",
            "guidance_set": f"{sp.guidance:.3f}",
            "bws_set": f"{sp.bws:.3f}",
            "speed_kmh": f"{lk.speed_kmh:.3f}",
            "guidance": f"{lk.guidance:.3f}",
            "bws": f"{lk.bws:.3f}",
            "samples": str(self.produced),
            "windows": str(self.windows_published),
            "last": "" if last is None else " ".join((last.result, *last.command.limited)),
            **{f"commands_{k}": str(v) for k, v in g.counts_.items()},
            "ignored": ",".join(f"{k}:{v}" for k, v in g.ignored_.items() if v) or "0",
            "walker_effort": f"{w.effort:.3f}",
            "walker_hr_bpm": f"{w.heart_rate_bpm:.1f}",
        }

    def control_set(self, name: str, value: str) -> None:
        if name == "controller":
            self.gate.set_active(value)
            return
        if name == "stop":
            self.lokomat.stop_belt()
            log.info("gait: belt stopped by the operator")
            return
        if name not in ("speed_kmh", "guidance", "bws"):
            raise ValueError(
                f"gait has no runtime setting {name!r} (controller, speed_kmh, guidance, bws, stop)"
            )
        try:
            x = float(value)
        except ValueError:
            raise ValueError(f"{name} must be a number, got {value!r}") from None
        out = self.gate.manual(**{name: x})
        self._report(out, "the operator (control/gait)")
        if out.result == "refused":
            raise ValueError(out.error)
