"""The simulated amplifier expresses the virtual subject: its features follow arousal."""

from __future__ import annotations

import numpy as np

from common.sim import SubjectParams, VirtualSubject
from services.acquisition.devices.simulated import SimulatedAmplifier
from services.acquisition.features import physio_offline

RATE = 256.0
PHASE_S = 300.0  # long enough for skin temperature (minutes) to move


def simulate(seed: int) -> tuple[np.ndarray, float]:
    """An easy phase then a hard phase: the subject's latent drives the amplifier."""
    params = SubjectParams.sample("healthy", seed=seed)
    subject = VirtualSubject(params, noise=0.0)
    lo, hi = subject.levels
    amp = SimulatedAmplifier(rate=RATE, seed=seed)
    amp.start(start_ns=0)
    chunks: list[np.ndarray] = []
    t_ns = 0
    step_ns = 100_000_000  # the subject publishes at 10 Hz
    for phase, level in enumerate((lo, hi)):
        subject.set_difficulty(level)
        for _ in range(int(PHASE_S * 10)):
            amp.set_latent(subject.step(0.1))
            t_ns += step_ns
            chunks += [c.data for c in amp.read(t_ns)]
        if phase == 0:
            split_s = t_ns / 1e9
    return np.concatenate(chunks), split_s


def test_features_follow_arousal_from_easy_to_hard() -> None:
    """Harder → heart rate up, SCR rate up, skin temperature down, in the measured signals."""
    data, split = simulate(seed=3)
    roles = {"ECG": 0, "EDA": 1, "RSP": 2, "TEMP": 3}
    easy_end, hard_end = split, data.shape[0] / RATE
    res = physio_offline(data, RATE, roles, window_s=120.0, step_s=120.0)
    by_end = {round(w.t_end_s): w for w in res.windows}
    easy, hard = by_end[round(easy_end) // 120 * 120], by_end[round(hard_end) // 120 * 120]
    assert easy.is_valid("mean_hr_bpm") and hard.is_valid("mean_hr_bpm")
    assert hard["mean_hr_bpm"] > easy["mean_hr_bpm"] + 5
    assert hard["scr_rate_per_min"] > easy["scr_rate_per_min"]
    assert hard["temp_mean_c"] < easy["temp_mean_c"]
