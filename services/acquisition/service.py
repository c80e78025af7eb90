"""The acquisition shell: a biosignal amplifier onto ``raw/physio``, features onto
``features/physio``.

It owns no algorithm: the device (simulated, a CSV file, an LSL inlet or a
recording) yields chunks against its own target clock (the station's); each chunk
is published and fed to the pure feature extractor; windows are cut for the rest
baseline and each task period (boundaries from ``game/events``) and over a sliding
window. The simulated amplifier expresses the
virtual subject on ``sim/subject``.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Annotated, Literal

import msgspec

from common import messages as m
from common.bus import IncomingQuery
from common.config import ConfigError, StationConfig
from common.devices.base import to_sample_chunk, to_stream_info
from common.devices.replay import McapReplayDevice
from common.features import to_feature_vector
from common.service import Input, Output, Service
from services.acquisition.devices.base import AmplifierDevice
from services.acquisition.devices.csvfile import CsvFileDevice
from services.acquisition.devices.lsl import LslInletDevice, LslStreamNotFound
from services.acquisition.devices.simulated import SimulatedAmplifier
from services.acquisition.features import PhysioFeatureExtractor

log = logging.getLogger("mimics.acquisition")

ROLES = ("ECG", "EDA", "RSP", "TEMP")
_LSL_HINT = (
    "is the amplifier's LSL outlet running and reachable from this host? Check "
    "service.acquisition.lsl_name / lsl_type, or wait longer with lsl_timeout_s"
)


class AcquisitionSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """``[service.acquisition]``: which amplifier, and how features are windowed."""

    source: Literal["sim", "csv", "lsl", "replay"] = "sim"
    device: str = "physio"  # the key: raw/<device>, info/<device>
    rate: Annotated[float, msgspec.Meta(gt=0, le=40_000)] = 256.0
    channels: tuple[str, ...] = ROLES  # sim: which signals; csv: the roles of `columns`
    chunk_s: Annotated[float, msgspec.Meta(gt=0, le=1)] = 0.02
    seed: int = 0
    csv_path: str = ""
    csv_columns: dict[str, str] = {}  # role -> CSV column, e.g. {ECG = "ECG"}
    lsl_name: str = ""  # source = "lsl": the stream's name, or
    lsl_type: str = ""  # its type (e.g. "EEG", "Biosig")
    lsl_channels: dict[str, int] = {}  # role -> channel index in the LSL stream
    lsl_timeout_s: Annotated[float, msgspec.Meta(gt=0, le=600)] = 5.0  # wall s to find it
    replay_path: str = ""  # source = "replay": an MCAP recording with raw/<device>
    replay_channels: tuple[str, ...] = ()  # names of the recorded columns (default ch0..)
    loop: bool = True
    features: bool = True
    sliding_window_s: Annotated[float, msgspec.Meta(gt=0)] = 60.0
    sliding_step_s: Annotated[float, msgspec.Meta(gt=0)] = 5.0
    rr_artefacts: Literal["reject", "correct"] = "reject"

    def __post_init__(self) -> None:
        if self.source == "csv" and not self.csv_path:
            raise ValueError("csv_path is required when source = 'csv'")
        if self.source == "lsl" and not (self.lsl_name or self.lsl_type):
            raise ValueError("lsl_name or lsl_type is required when source = 'lsl'")
        if self.source == "replay" and not self.replay_path:
            raise ValueError("replay_path is required when source = 'replay'")
        unknown = [c for c in self.channels if c not in ROLES]
        if unknown:
            raise ValueError(f"channels {unknown} are not among {ROLES}")
        for field, roles in (
            ("lsl_channels", self.lsl_channels),
            ("csv_columns", self.csv_columns),
        ):
            unknown = [r for r in roles if r not in ROLES]
            if unknown:  # such a channel would be read and never reach a feature
                near = [r.upper() for r in unknown if r.upper() in ROLES]
                hint = f" (did you mean {', '.join(near)}?)" if near else ""
                raise ValueError(f"{field}: roles {unknown} are not among {ROLES}{hint}")


class Acquisition(Service):
    """Biosignal amplifier (simulated or file) → raw chunks and physiological features."""

    name = "acquisition"
    Settings = AcquisitionSettings

    subject = Input("sim/subject", m.SubjectLatent, delivery="latest", maxlen=1)
    events = Input("game/events", m.GameEvent, delivery="fifo")
    serves = ("info/*",)  # StreamInfo of its device
    raw = Output("raw/{device}", m.SampleChunk)
    features = Output("features/physio", m.FeatureVector)

    @classmethod
    def real_time_only(cls, settings: AcquisitionSettings, config: StationConfig) -> str:
        # a recording (csv, replay) plays on the station's clock like the simulator
        return "source = 'lsl' is a live amplifier" if settings.source == "lsl" else ""

    async def start(self) -> None:
        s: AcquisitionSettings = self.settings
        self.device: AmplifierDevice = self._make_device(s)
        try:
            info = self.device.info  # an LSL stream is looked for here
        except LslStreamNotFound as exc:
            raise ConfigError(f"service.acquisition: {exc}; {_LSL_HINT}") from None
        self.stream_info = to_stream_info(info)
        roles = {c: i for i, c in enumerate(info.channels) if c in ROLES}
        self.extractor = (
            PhysioFeatureExtractor(rate=info.rate, channels=roles, rr_artefacts=s.rr_artefacts)
            if s.features
            else None
        )
        self.bus.serve(self.keys.info(s.device), self._serve_info)
        self.period_start_s: float | None = None
        self.period: m.PeriodStart | None = None
        self.next_sliding_s = s.sliding_window_s
        self.windows_published = 0
        self.bad_chunks = 0
        self.samples_seen = 0
        self.device_trouble: dict[str, int] = {}
        self.last_t0_ns: int | None = None
        self.last_first_sample = 0
        try:
            self.device.start()
        except LslStreamNotFound as exc:
            raise ConfigError(f"service.acquisition: {exc}; {_LSL_HINT}") from None
        log.info(
            "acquisition: %s %s at %g Hz, channels %s",
            info.source,
            s.device,
            info.rate,
            ",".join(info.channels),
        )

    def _make_device(self, s: AcquisitionSettings) -> AmplifierDevice:
        if s.source == "sim":
            return SimulatedAmplifier(
                rate=s.rate,
                channels=s.channels,
                seed=s.seed,
                chunk_s=s.chunk_s,
                name=s.device,
                clock=self.clock.time_ns,
            )
        try:
            if s.source == "csv":
                columns = s.csv_columns or {c: c for c in s.channels}
                return CsvFileDevice(
                    s.csv_path,
                    s.rate,
                    columns,
                    loop=s.loop,
                    chunk_s=s.chunk_s,
                    name=s.device,
                    clock=self.clock.time_ns,
                )
            if s.source == "replay":
                return McapReplayDevice(
                    s.replay_path,
                    device=s.device,
                    loop=s.loop,
                    channels=s.replay_channels or None,
                    name=s.device,
                    clock=self.clock.time_ns,
                )
            return LslInletDevice(
                name=s.lsl_name or None,
                type=s.lsl_type or None,
                channels=s.lsl_channels or None,
                chunk_s=s.chunk_s,
                timeout_s=s.lsl_timeout_s,
            )
        except (ValueError, LookupError, OSError) as exc:
            raise ConfigError(f"service.acquisition: {exc}") from None

    async def _serve_info(self, _q: IncomingQuery) -> m.Message:
        return self.stream_info

    # -- inputs -----------------------------------------------------------------

    async def on_subject(self, latent: m.SubjectLatent) -> None:
        if isinstance(self.device, SimulatedAmplifier):
            try:
                self.device.set_latent(latent)
            except ValueError as exc:  # a latent the simulator cannot express: keep the last
                self.bus.count_rejected(self.keys.sim_subject(), str(exc))

    async def on_events(self, event: m.GameEvent) -> None:
        if self.extractor is None:
            return
        if isinstance(event, m.PeriodStart):
            self.period, self.period_start_s = event, self._stream_s(event.t_ns)
        elif isinstance(event, m.PeriodEnd) and self.period is not None:
            start, self.period_start_s = self.period_start_s, None
            kind = "rest" if event.kind == "rest" else "period"
            end = self._stream_s(event.t_ns)
            # the window can be cut once the samples up to its end have arrived
            await self._when_samples_reach(end)
            self._publish_window(start or 0.0, end, kind, event.period)
            self.period = None

    def _stream_s(self, t_ns: int) -> float:
        """A wall-clock time as seconds of the stream (sample index / rate), from the
        newest chunk's own stamp, so it holds for devices on a remote clock (LSL) too."""
        if self.last_t0_ns is None:
            return 0.0
        rate = self.device.info.rate
        return max(0.0, self.last_first_sample / rate + (t_ns - self.last_t0_ns) / 1e9)

    def _samples_s(self) -> float:
        return self.samples_seen / self.device.info.rate

    async def _when_samples_reach(self, t_s: float, timeout_s: float = 2.0) -> None:
        deadline = self.clock.monotonic() + timeout_s
        while self._samples_s() < t_s and self.clock.monotonic() < deadline:
            await asyncio.sleep(self.clock.real_s(self.settings.chunk_s))

    def _publish_window(self, t0: float, t1: float, window: str, period: int) -> None:
        if self.extractor is None:
            return
        w = self.extractor.window(t0, t1)
        # t0_ns: the wall time of sample 0, so window bounds come out on the wall clock
        zero_ns = (self.last_t0_ns or 0) - round(
            self.last_first_sample / self.device.info.rate * 1e9
        )
        t_start_ns, t_end_ns = w.bounds_ns(max(0, zero_ns))
        fv = to_feature_vector(
            w,
            family="physio",
            window=window,  # type: ignore[arg-type]
            t_start_ns=t_start_ns,
            t_end_ns=t_end_ns,
            period=period,
        )
        self.features.put(fv)
        self.windows_published += 1

    # -- the device loop ----------------------------------------------------------

    async def run(self) -> None:
        s: AcquisitionSettings = self.settings
        info = self.device.info
        while True:
            for chunk in self.device.read(self.clock.time_ns()):
                try:
                    self.raw.put(to_sample_chunk(chunk, info))
                except ValueError as exc:  # e.g. a chunk of the wrong width: flag it, go on
                    self.bad_chunks += 1
                    self.bus.count_rejected(self.raw.key, f"device chunk refused: {exc}")
                    continue
                if chunk.first_sample < self.samples_seen:
                    self.bus.count_rejected(self.raw.key, "device went back in samples")
                self.last_t0_ns, self.last_first_sample = chunk.t0_ns, chunk.first_sample
                self.samples_seen = chunk.first_sample + chunk.n_samples
                if self.extractor is not None:
                    try:
                        self.extractor(chunk.data, chunk.first_sample)
                    except ValueError as exc:  # a chunk the cores cannot take: flag, go on
                        self.bad_chunks += 1
                        self.bus.count_rejected(self.raw.key, f"not used for features: {exc}")
            if self.extractor is not None:
                now_s = self._samples_s()
                while now_s >= self.next_sliding_s:
                    end = self.next_sliding_s
                    self._publish_window(end - s.sliding_window_s, end, "sliding", -1)
                    self.next_sliding_s += s.sliding_step_s
            self._report_device_trouble()
            if getattr(self.device, "ended", False):
                log.info("acquisition: the file has ended")
                return
            await asyncio.sleep(self.clock.real_s(s.chunk_s))

    def _report_device_trouble(self) -> None:
        """Gaps and steps back that a device counted (LSL, replay) get one log line each
        time they grow; the windows over them are flagged by the extractor."""
        for name in ("gaps", "backwards"):
            n = getattr(self.device, name, 0)
            if n > self.device_trouble.get(name, 0):
                log.warning("acquisition: the device reports %d %s so far", n, name)
                self.device_trouble[name] = n

    async def stop(self) -> None:
        self.device.stop()

    def control_get(self) -> dict[str, str]:
        return {
            "source": self.settings.source,
            "samples": str(getattr(self.device, "samples_read", 0)),
            "windows": str(self.windows_published),
            "bad_chunks": str(self.bad_chunks),
            **{k: str(v) for k, v in self.device_trouble.items()},
        }
