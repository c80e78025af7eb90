"""The simulated amplifier: ECG, EDA, respiration and skin temperature of the virtual subject.

It is an ordinary :class:`~services.acquisition.devices.base.ClockedDevice`: the same
start/stop/read path and target-clock timing as a file replay or an LSL inlet, so
a service cannot tell it from a real amplifier (DESIGN §7). It expresses the
latest :class:`~common.messages.SubjectLatent` given to :meth:`SimulatedAmplifier.set_latent`
(the ``*_now`` physiology of ``sim/subject``); without one it follows
:func:`scripted_latent`, a slow arousal ramp. Pure numpy/scipy, seeded: the same
seed, channels, ``chunk_s`` and latent sequence (applied at the same chunks) give
identical samples.

Signal model (``t`` in s since sample 0; the latent is held over a chunk)
======  =======================================================================
ECG     mV. Sum-of-Gaussians P-QRS-T beat (McSharry et al. 2003, ECGSYN, in the
        time domain): P, Q, R, S, T waves at ``-0.2 s``, ``-30 ms``, 0,
        ``+30 ms``, ``+0.3 s``; P and T offsets and the T width scale with
        ``sqrt(RR)`` (Bazett). Beat ``n+1`` follows beat ``n`` after
        ``RR = 60/HR (1 + m)``, ``m = a_hf sin(phi_resp) + a_lf sin(phi_lf) + e``:
        respiratory sinus arrhythmia locked to the simulated breathing phase,
        a ~0.1 Hz Mayer-wave rhythm (frequency jittering 0.1 +- 0.015 Hz), and
        white beat noise ``e`` (sd ``0.008 hrv_scale``). With ``sd = 0.055
        hrv_scale`` (SDNN ~ 50 ms at 70 bpm) and ``r = lf_hf_ratio``:
        ``a_lf^2 / a_hf^2 = r`` and ``(a_lf^2 + a_hf^2)/2 = sd^2``. RR is
        clipped to [0.3, 2] s. Plus baseline wander (0.03 Hz and respiratory),
        pink noise (~10 uV) and white noise (~5 uV); no mains.
EDA     uS. Tonic level relaxing to ``scl_us`` (tau 15 s) plus SCRs as a Poisson
        process at ``scr_rate_per_min``, amplitudes log-normal around
        ``scr_amplitude_us`` (sigma 0.35), shape ``A (exp(-t/td) - exp(-t/tr))``
        normalised to peak ``A``, ``tr`` = 0.7 s, ``td`` uniform in 3-6 s (rise
        to peak ~1.4-1.8 s). White noise 3 nS. Never below 0.
RSP     a.u., a belt: ``depth * -cos(phi + 0.25 sin phi)`` (inspiration a little
        faster than expiration), the phase advancing at ``resp_rate_bpm`` times a
        per-breath factor (sd 7 %), the depth ``resp_depth`` times a per-breath
        factor (sd 10 %, eased in over ~1.5 s); slow baseline drift, white noise.
TEMP    degC, relaxing to ``skin_temp_c`` with tau 120 s; white noise 3 mdegC.
======  =======================================================================

Artefacts (:class:`Artefacts`, off by default): motion spikes (Poisson; a sharp
transient on ECG and RSP, a slower one on EDA), lead-off (a channel flat at 0 over
an interval) and saturation (a channel clipped at its rails).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from common.devices.base import DEFAULT_CHUNK_S, DeviceInfo
from common.messages import SubjectLatent
from services.acquisition.devices.base import ClockedDevice

__all__ = [
    "CHANNELS",
    "UNITS",
    "Artefacts",
    "LeadOff",
    "Saturation",
    "SimulatedAmplifier",
    "scripted_latent",
]

#: the channels the simulator can produce, and their units
CHANNELS: tuple[str, ...] = ("ECG", "EDA", "RSP", "TEMP")
UNITS: dict[str, str] = {"ECG": "mV", "EDA": "uS", "RSP": "a.u.", "TEMP": "degC"}
_INDEX = {c: i for i, c in enumerate(CHANNELS)}
_PHYSIOLOGY = (
    "heart_rate_bpm",
    "hrv_scale",
    "lf_hf_ratio",
    "scl_us",
    "scr_rate_per_min",
    "scr_amplitude_us",
    "resp_rate_bpm",
    "resp_depth",
    "skin_temp_c",
)

# ECG beat template: (offset s, offset scales with sqrt(RR)?, width s, width scales?, amplitude mV)
_WAVES = np.array(
    [
        # mu,   mu*s, sigma, sigma*s, amp
        [-0.200, 1.0, 0.025, 0.0, 0.12],  # P
        [-0.030, 0.0, 0.010, 0.0, -0.12],  # Q
        [0.000, 0.0, 0.011, 0.0, 1.10],  # R
        [0.030, 0.0, 0.010, 0.0, -0.25],  # S
        [0.300, 1.0, 0.055, 1.0, 0.28],  # T
    ]
)
RR_MIN_S, RR_MAX_S = 0.3, 2.0
HRV_SD_REL = 0.055  # relative RR sd at hrv_scale 1 (SDNN ~ 50 ms at 70 bpm)
RR_WHITE_REL = 0.008
LF_HZ, LF_JITTER_HZ, LF_JITTER_TAU_S = 0.1, 0.015, 20.0
SCL_TAU_S, TEMP_TAU_S, RESP_AMP_TAU_S = 15.0, 120.0, 1.5
SCR_RISE_S, SCR_DECAY_RANGE_S, SCR_AMP_SIGMA = 0.7, (3.0, 6.0), 0.35
# Paul Kellet's economy pink-noise filter (-3 dB/octave over the band that matters)
_PINK_B = np.array([0.049922035, -0.095993537, 0.050612699, -0.004408786])
_PINK_A = np.array([1.0, -2.494956002, 2.017265875, -0.522189400])
_PINK_GAIN = 11.5  # brings the filter's output to ~unit sd
# motion artefact: amplitude (per unit scale) and decay time constant per channel
_MOTION_AMP = np.array([1.5, 0.4, 1.0, 0.0])
_MOTION_TAU_S = np.array([0.08, 0.8, 0.3, 0.3])


@dataclass(frozen=True, slots=True)
class LeadOff:
    """``channel`` reads a flat ``value`` from ``start_s`` to ``end_s`` (s since sample 0)."""

    channel: str
    start_s: float
    end_s: float
    value: float = 0.0


@dataclass(frozen=True, slots=True)
class Saturation:
    """``channel`` is clipped at its rails ``low`` and ``high``."""

    channel: str
    low: float
    high: float


@dataclass(frozen=True, slots=True)
class Artefacts:
    """Optional artefacts; the default is none.

    ``motion_rate_per_min`` motion spikes per minute (Poisson), ``motion_scale``
    multiplies their amplitude (ECG 1.5 mV, EDA 0.4 uS, RSP 1 a.u. at 1).
    """

    motion_rate_per_min: float = 0.0
    motion_scale: float = 1.0
    lead_off: tuple[LeadOff, ...] = ()
    saturation: tuple[Saturation, ...] = ()

    def __post_init__(self) -> None:
        if not (math.isfinite(self.motion_rate_per_min) and self.motion_rate_per_min >= 0):
            raise ValueError(f"motion_rate_per_min must be >= 0, got {self.motion_rate_per_min}")
        for lo in self.lead_off:
            if lo.channel not in _INDEX or not lo.end_s >= lo.start_s:
                raise ValueError(f"bad lead-off {lo}: channel in {CHANNELS}, end_s >= start_s")
        for s in self.saturation:
            if s.channel not in _INDEX or not s.high > s.low:
                raise ValueError(f"bad saturation {s}: channel in {CHANNELS}, high > low")


def scripted_latent(t_s: float, *, period_s: float = 600.0) -> SubjectLatent:
    """The latent followed when none is given: arousal ramps 0.2 -> 0.8 -> 0.2 over ``period_s``.

    Effort follows arousal; the physiology uses the virtual subject's formulas
    (``common/sim/subject.py``) with a typical healthy adult at rest.
    """
    phase = (t_s / period_s) % 1.0
    arousal = 0.2 + 0.6 * (1.0 - abs(2.0 * phase - 1.0))
    a = arousal - 0.2
    effort = 0.3 + 0.6 * a
    return SubjectLatent(
        subject="scripted",
        population="healthy",
        difficulty=5.0,
        skill=5.0,
        challenge=0.0,
        arousal=arousal,
        valence=0.0,
        effort=effort,
        fatigue=0.0,
        p_catch=0.9,
        p_place=0.9,
        heart_rate_bpm=70.0 + 28.0 * a + 6.0 * effort,
        hrv_scale=math.exp(-1.2 * a - 0.3 * effort),
        lf_hf_ratio=1.5 * math.exp(1.2 * a + 0.3 * effort),
        scl_us=6.0 * math.exp(0.9 * a),
        scr_rate_per_min=2.0 * math.exp(2.6 * a),
        scr_amplitude_us=0.15 * (1.0 + 2.0 * a),
        resp_rate_bpm=15.0 + 6.0 * a + 5.0 * effort,
        resp_depth=1.0 + 0.5 * effort + 0.2 * a,
        skin_temp_c=33.0 - 1.5 * a,
        sim_time_s=t_s,
    )


_Beat = tuple[float, float, np.ndarray, np.ndarray, float, float]


def _beat(t_r: float, rr: float, gain: float) -> _Beat:
    """A beat with R at ``t_r`` after an interval ``rr``: (t_r, gain, mu, sigma, start, end)."""
    s = math.sqrt(rr)
    mu = _WAVES[:, 0] * np.where(_WAVES[:, 1] > 0, s, 1.0)
    sig = _WAVES[:, 2] * np.where(_WAVES[:, 3] > 0, s, 1.0)
    return (t_r, gain, mu, sig, t_r + mu[0] - 4 * sig[0], t_r + mu[-1] + 4 * sig[-1])


def _relax(x0: float, target: float, t_rel: np.ndarray, tau: float) -> np.ndarray:
    """First-order approach of ``target`` from ``x0`` at times ``t_rel`` (s) after the start."""
    return target + (x0 - target) * np.exp(-t_rel / tau)


class SimulatedAmplifier(ClockedDevice):
    """A seeded amplifier expressing the virtual subject.

    Parameters
    ----------
    rate : float
        Sampling rate, Hz (> 0; ECG morphology needs >= ~100 Hz).
    channels : sequence of str
        Which of ``CHANNELS`` to stream, in this order.
    seed : int
        Seeds every random process (noise, RR, SCRs, breaths, artefacts).
    chunk_s : float
        Chunk duration, s.
    artefacts : Artefacts, optional
        Off by default.
    name : str
        Device name (``info.name``).
    clock : callable, optional
        Now in ns for ``start()``/``read()`` without a time; default wall clock.
    latent_script : callable, optional
        ``t_s -> SubjectLatent`` used until :meth:`set_latent` is called;
        default :func:`scripted_latent`.

    Attributes
    ----------
    true_r_peaks : ndarray of int64
        Sample indices of the R peaks generated so far (empty without ECG).
    true_scr_onsets : ndarray of int64
        Sample indices of the SCR onsets generated so far (empty without EDA).
    """

    def __init__(
        self,
        rate: float = 256.0,
        channels: Sequence[str] = CHANNELS,
        seed: int = 0,
        chunk_s: float = DEFAULT_CHUNK_S,
        artefacts: Artefacts | None = None,
        *,
        name: str = "sim-amp",
        clock: Callable[[], int] | None = None,
        latent_script: Callable[[float], SubjectLatent] = scripted_latent,
    ) -> None:
        channels = tuple(channels)
        unknown = [c for c in channels if c not in _INDEX]
        if unknown:
            raise ValueError(f"unknown channels {unknown}: the simulator offers {CHANNELS}")
        self._info = DeviceInfo(
            name=name,
            channels=channels,
            units=tuple(UNITS[c] for c in channels),
            rate=rate,
            source="sim",
        )
        super().__init__(chunk_s=chunk_s, clock=clock)
        self.chunk_n  # noqa: B018 -- validates chunk_s now
        self._seed = int(seed)
        self._artefacts = artefacts if artefacts is not None else Artefacts()
        self._script = latent_script
        self._columns = np.array([_INDEX[c] for c in channels])
        self._wanted = frozenset(int(i) for i in self._columns)
        self._latent: SubjectLatent | None = None
        self._reset()

    # -- inputs -----------------------------------------------------------------

    def set_latent(self, latent: SubjectLatent | None) -> None:
        """Express ``latent`` from the next chunk on (None: back to the script).

        Raises ValueError, keeping the previous latent, if a physiological field
        is not finite.
        """
        if latent is not None:
            bad = [f for f in _PHYSIOLOGY if not math.isfinite(getattr(latent, f))]
            if bad:
                raise ValueError(f"SubjectLatent fields not finite: {', '.join(bad)}")
        self._latent = latent

    @property
    def latent(self) -> SubjectLatent | None:
        """The latent set by :meth:`set_latent`, if any."""
        return self._latent

    @property
    def artefacts(self) -> Artefacts:
        return self._artefacts

    @property
    def true_r_peaks(self) -> np.ndarray:
        return np.asarray(self._r_peaks, dtype=np.int64)

    @property
    def true_scr_onsets(self) -> np.ndarray:
        return np.asarray(self._scr_onsets, dtype=np.int64)

    # -- generation -------------------------------------------------------------

    def _reset(self) -> None:
        ss = np.random.SeedSequence(self._seed)
        self._rng_ecg, self._rng_eda, self._rng_rsp, self._rng_temp, self._rng_art = (
            np.random.default_rng(s) for s in ss.spawn(5)
        )
        self._initialised = False
        # ECG: scheduled beats, see _beat
        self._beats: list[_Beat] = []
        self._r_peaks: list[int] = []
        self._phi_lf = float(self._rng_ecg.uniform(0, 2 * math.pi))
        self._lf_jitter = 0.0
        self._wander_phase = float(self._rng_ecg.uniform(0, 2 * math.pi))
        self._pink_zi = np.zeros(len(_PINK_A) - 1)
        # EDA
        self._scl = 0.0
        self._scrs: list[tuple[float, float, float, float]] = []  # onset, amp, td, norm
        self._scr_onsets: list[int] = []
        # RSP
        self._phi_resp = float(self._rng_rsp.uniform(0, 2 * math.pi))
        self._breath_rate = 1.0
        self._breath_depth = 1.0
        self._resp_amp = 1.0
        self._rsp_drift = 0.0
        # TEMP
        self._temp = 0.0
        # artefacts: onset s, amplitudes per channel
        self._motions: list[tuple[float, np.ndarray]] = []

    def _current_latent(self, t_s: float) -> SubjectLatent:
        return self._latent if self._latent is not None else self._script(t_s)

    def _generate(self, first_sample: int, n: int) -> np.ndarray:
        rate = self._info.rate
        k = first_sample + np.arange(n)
        t = k / rate
        dur = n / rate
        t_rel = t - t[0] + 1.0 / rate  # time since the previous chunk's last sample
        lat = self._current_latent(float(t[0]))
        if not self._initialised:
            self._scl = lat.scl_us
            self._temp = lat.skin_temp_c
            self._resp_amp = lat.resp_depth
            self._initialised = True
        # each signal has its own generator, so a channel left out changes no other
        out = np.zeros((n, len(CHANNELS)))
        rsp, phi_resp = self._respiration(t, t_rel, lat)  # always: RSA needs its phase
        out[:, 2] = rsp
        if 0 in self._wanted:
            out[:, 0] = self._ecg(k, t, dur, lat, phi_resp, rsp)
        if 1 in self._wanted:
            out[:, 1] = self._eda(t, t_rel, dur, lat, rate)
        if 3 in self._wanted:
            out[:, 3] = _relax(self._temp, lat.skin_temp_c, t_rel, TEMP_TAU_S)
            self._temp = float(out[-1, 3])
            out[:, 3] += self._rng_temp.normal(0.0, 0.003, n)
        self._apply_artefacts(out, t, dur, rate)
        return out[:, self._columns].astype(np.float32)

    def _respiration(
        self, t: np.ndarray, t_rel: np.ndarray, lat: SubjectLatent
    ) -> tuple[np.ndarray, np.ndarray]:
        rate = self._info.rate
        rng = self._rng_rsp
        f = max(lat.resp_rate_bpm, 1.0) / 60.0 * self._breath_rate
        phi = self._phi_resp + (2 * math.pi * f / rate) * np.arange(1, len(t) + 1)
        if math.floor(phi[-1] / (2 * math.pi)) > math.floor(self._phi_resp / (2 * math.pi)):
            # a new breath began in this chunk: draw its rate and depth factors
            self._breath_rate = float(np.clip(rng.normal(1.0, 0.07), 0.75, 1.25))
            self._breath_depth = float(np.clip(rng.normal(1.0, 0.10), 0.6, 1.4))
        self._phi_resp = float(phi[-1])
        amp = _relax(self._resp_amp, lat.resp_depth * self._breath_depth, t_rel, RESP_AMP_TAU_S)
        self._resp_amp = float(amp[-1])
        drift_end = 0.999 * self._rsp_drift + rng.normal(0.0, 0.01) * math.sqrt(len(t) / rate)
        drift = np.linspace(self._rsp_drift, drift_end, len(t) + 1)[1:]
        self._rsp_drift = float(drift_end)
        rsp = amp * -np.cos(phi + 0.25 * np.sin(phi)) + drift + rng.normal(0.0, 0.01, len(t))
        return rsp, phi

    def _ecg(
        self,
        k: np.ndarray,
        t: np.ndarray,
        dur: float,
        lat: SubjectLatent,
        phi_resp: np.ndarray,
        rsp: np.ndarray,
    ) -> np.ndarray:
        rate = self._info.rate
        rng = self._rng_ecg
        n = len(t)
        # ~0.1 Hz rhythm with a slowly wandering frequency (Ornstein-Uhlenbeck)
        a = math.exp(-dur / LF_JITTER_TAU_S)
        self._lf_jitter = a * self._lf_jitter + math.sqrt(1 - a * a) * float(rng.normal())
        f_lf = LF_HZ + LF_JITTER_HZ * self._lf_jitter
        phi_lf = self._phi_lf + (2 * math.pi * f_lf / rate) * np.arange(1, n + 1)
        self._phi_lf = float(phi_lf[-1])
        # schedule beats: when beat n's R passes, beat n+1 follows after RR
        rr0 = 60.0 / min(max(lat.heart_rate_bpm, 30.0), 200.0)
        sd = HRV_SD_REL * max(lat.hrv_scale, 0.0)
        r = max(lat.lf_hf_ratio, 1e-3)
        a_hf = sd * math.sqrt(2.0 / (1.0 + r))
        a_lf = sd * math.sqrt(2.0 * r / (1.0 + r))
        if not self._beats:
            t_first = t[0] + 0.35 + float(rng.uniform(0.0, rr0))
            self._beats.append(_beat(t_first, rr0, 1.0))
        while self._beats[-1][0] <= t[-1]:
            t_r = self._beats[-1][0]
            self._r_peaks.append(round(t_r * rate))
            i = min(max(round(t_r * rate) - int(k[0]), 0), n - 1)
            m = (
                a_hf * math.sin(phi_resp[i])
                + a_lf * math.sin(phi_lf[i])
                + RR_WHITE_REL * lat.hrv_scale * float(rng.normal())
            )
            rr = min(max(rr0 * (1.0 + m), RR_MIN_S), RR_MAX_S)
            self._beats.append(_beat(t_r + rr, rr, 1.0 + 0.02 * float(rng.normal())))
        ecg = np.zeros(n)
        keep = []
        for beat in self._beats:
            t_r, gain, mu, sig, lo, hi = beat
            if hi < t[0]:
                continue  # done with this beat
            keep.append(beat)
            if lo > t[-1]:
                continue  # not started yet
            x = (t[:, None] - (t_r + mu)) / sig
            ecg += gain * (np.exp(-0.5 * x * x) @ _WAVES[:, 4])
        self._beats = keep
        wander = 0.08 * np.sin(2 * math.pi * 0.03 * t + self._wander_phase) + 0.03 * rsp
        pink, self._pink_zi = lfilter(_PINK_B, _PINK_A, rng.normal(0.0, 1.0, n), zi=self._pink_zi)
        return ecg + wander + 0.01 * _PINK_GAIN * pink + rng.normal(0.0, 0.005, n)

    def _eda(
        self, t: np.ndarray, t_rel: np.ndarray, dur: float, lat: SubjectLatent, rate: float
    ) -> np.ndarray:
        rng = self._rng_eda
        tonic = _relax(self._scl, lat.scl_us, t_rel, SCL_TAU_S)
        self._scl = float(tonic[-1])
        for _ in range(int(rng.poisson(max(lat.scr_rate_per_min, 0.0) / 60.0 * dur))):
            onset = float(t[0] + rng.uniform(0.0, dur))
            amp = max(lat.scr_amplitude_us, 0.0) * float(rng.lognormal(0.0, SCR_AMP_SIGMA))
            td = float(rng.uniform(*SCR_DECAY_RANGE_S))
            tr = SCR_RISE_S
            tp = math.log(td / tr) * tr * td / (td - tr)
            norm = math.exp(-tp / td) - math.exp(-tp / tr)
            self._scrs.append((onset, amp, td, norm))
            self._scr_onsets.append(math.ceil(onset * rate))
        phasic = np.zeros(len(t))
        keep = []
        for scr in self._scrs:
            onset, amp, td, norm = scr
            if t[0] - onset > 10 * td:
                continue
            keep.append(scr)
            u = np.maximum(t - onset, 0.0)
            phasic += amp / norm * (np.exp(-u / td) - np.exp(-u / SCR_RISE_S))
        self._scrs = keep
        return np.maximum(tonic + phasic + rng.normal(0.0, 0.003, len(t)), 0.0)

    def _apply_artefacts(self, out: np.ndarray, t: np.ndarray, dur: float, rate: float) -> None:
        art = self._artefacts
        if art.motion_rate_per_min > 0:
            rng = self._rng_art
            for _ in range(int(rng.poisson(art.motion_rate_per_min / 60.0 * dur))):
                onset = float(t[0] + rng.uniform(0.0, dur))
                sign = np.where(rng.random(len(CHANNELS)) < 0.5, -1.0, 1.0)
                sign[1] = 1.0  # EDA rises with movement (pressure on the electrodes)
                amps = art.motion_scale * _MOTION_AMP * sign * rng.uniform(0.5, 1.5)
                self._motions.append((onset, amps))
            keep = []
            for onset, amps in self._motions:
                if t[0] - onset > 10 * _MOTION_TAU_S.max():
                    continue
                keep.append((onset, amps))
                u = (t - onset)[:, None]
                out += np.where(u >= 0, amps * np.exp(-np.maximum(u, 0.0) / _MOTION_TAU_S), 0.0)
            self._motions = keep
        for lo in art.lead_off:
            mask = (t >= lo.start_s) & (t < lo.end_s)
            out[mask, _INDEX[lo.channel]] = lo.value
        for s in art.saturation:
            c = _INDEX[s.channel]
            np.clip(out[:, c], s.low, s.high, out=out[:, c])
