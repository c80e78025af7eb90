"""What the feature families share: their variables' names and units, the shape of a
result of named values, and the one way a result becomes a ``FeatureVector``.

The names are a contract between the services that compute a family (acquisition:
``physio``; haptics: ``haptic`` and the per-period trial aggregates) and those that
consume it (the state estimator, offline datasets), so they live here rather than in
either. Pure: the standard library and :mod:`common.messages`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal

from common.messages import FeatureVector

__all__ = [
    "ECG_NAMES",
    "EDA_NAMES",
    "GAIT_NAMES",
    "GAIT_UNITS",
    "HAPTIC_NAMES",
    "HAPTIC_UNITS",
    "PARAMETER_NAMES",
    "PARAMETER_UNITS",
    "PERIOD_NAMES",
    "PHYSIO_NAMES",
    "PHYSIO_UNITS",
    "RSP_NAMES",
    "TEMP_NAMES",
    "WINDOWS",
    "Flags",
    "NamedValues",
    "to_feature_vector",
]

Flags = tuple[str, ...]
Window = Literal["sliding", "rest", "period"]
WINDOWS: tuple[str, ...] = ("sliding", "rest", "period")

# ---- physio (acquisition, features/physio) -------------------------------------------

ECG_NAMES: tuple[str, ...] = (
    "mean_hr_bpm",
    "nn_min_ms",
    "nn_max_ms",
    "nn_range_ms",
    "sdnn_ms",
    "rmssd_ms",
    "pnn50_pct",
    "hf_ms2",
    "lf_ms2",
    "lf_hf",
)
EDA_NAMES: tuple[str, ...] = (
    "scl_mean_us",
    "scl_end_us",
    "scl_change_us",
    "scr_rate_per_min",
    "scr_amp_mean_us",
    "scr_amp_sd_us",
)
RSP_NAMES: tuple[str, ...] = ("resp_rate_mean_bpm", "resp_rate_sd_bpm")
TEMP_NAMES: tuple[str, ...] = ("temp_mean_c", "temp_end_c")

PHYSIO_NAMES: tuple[str, ...] = ECG_NAMES + EDA_NAMES + RSP_NAMES + TEMP_NAMES
PHYSIO_UNITS: dict[str, str] = dict(
    zip(
        PHYSIO_NAMES,
        (
            *("bpm", "ms", "ms", "ms", "ms", "ms", "%", "ms2", "ms2", ""),
            *("uS", "uS", "uS", "1/min", "uS", "uS"),
            *("1/min", "1/min", "degC", "degC"),
        ),
        strict=True,
    )
)

# ---- haptic (haptics, features/haptic) ---------------------------------------------

HAPTIC_NAMES: tuple[str, ...] = (
    "force_mean_n",
    "velocity_mean_ms",
    "accel_mean_ms2",
    "work_total_j",
    "pos_mean_freq_hz",
    "vel_mean_freq_hz",
    "acc_mean_freq_hz",
    "force_mean_freq_hz",
)
HAPTIC_UNITS: dict[str, str] = dict(
    zip(HAPTIC_NAMES, ("N", "m/s", "m/s2", "J", "Hz", "Hz", "Hz", "Hz"), strict=True)
)

# ---- gait (gait, features/gait) ----------------------------------------------------

GAIT_NAMES: tuple[str, ...] = (
    "speed_mean_kmh",
    "guidance_mean",
    "bws_mean",
    "power_pos_mean_w",
    "torque_abs_mean_nm",
    "cadence_mean_spm",
    "effort_share",
    "gait_deviation_deg",
)
GAIT_UNITS: dict[str, str] = dict(
    zip(GAIT_NAMES, ("km/h", "1", "1", "W", "N m", "steps/min", "1", "deg"), strict=True)
)

# ---- trial parameters (haptics, haptics/trial) --------------------------------------

PARAMETER_NAMES: tuple[str, ...] = (
    "reach_force_n",
    "deviation_error",
    "work_toward_j",
    "work_away_j",
    "grasp_rise_s",
    "grasp_fall_s",
    "corr_grasping",
    "corr_transport",
    "corr_release",
)
PARAMETER_UNITS: dict[str, str] = dict(
    zip(PARAMETER_NAMES, ("N", "", "J", "J", "s", "s", "", "", ""), strict=True)
)
#: a period's aggregate (``haptics/trial`` with ``trial = -1``)
PERIOD_NAMES: tuple[str, ...] = (
    "catching_efficiency",
    "placing_efficiency",
    *(f"mean_{n}" for n in PARAMETER_NAMES),
)


class NamedValues:
    """Access by name to a result's aligned ``names``/``values``/``valid``/``flags``.

    The base of every result of named values (a physio window, HRV, haptic variables,
    a trial's parameters, a period's row): ``values[i]`` is NaN wherever ``valid[i]``
    is False, and ``flags[i]`` then says why.
    """

    __slots__ = ()
    names: tuple[str, ...]
    values: Sequence[float]
    valid: Sequence[bool]
    flags: Sequence[Any]

    def __getitem__(self, name: str) -> float:
        return float(self.values[self.names.index(name)])

    def is_valid(self, name: str) -> bool:
        return bool(self.valid[self.names.index(name)])

    def flags_of(self, name: str) -> Any:
        return self.flags[self.names.index(name)]

    def as_dict(self, *, valid_only: bool = False) -> dict[str, float]:
        """``{name: value}``, every variable (NaN where invalid) or only the valid ones."""
        return {
            n: float(v)
            for n, v, ok in zip(self.names, self.values, self.valid, strict=True)
            if ok or not valid_only
        }


def to_feature_vector(
    result: NamedValues,
    *,
    family: str,
    window: Window,
    t_start_ns: int,
    t_end_ns: int,
    period: int = -1,
) -> FeatureVector:
    """The :class:`~common.messages.FeatureVector` of a window's result.

    Invalid values are NaN; a variable's flags are joined by ``","`` (empty when valid).
    """
    if window not in WINDOWS:
        raise ValueError(f"window must be 'sliding', 'rest' or 'period', got {window!r}")
    return FeatureVector(
        family=family,
        window=window,
        t_start_ns=int(t_start_ns),
        t_end_ns=int(t_end_ns),
        names=list(result.names),
        values=[
            float(v) if ok else math.nan
            for v, ok in zip(result.values, result.valid, strict=True)
        ],
        valid=[bool(ok) for ok in result.valid],
        flags=[f if isinstance(f, str) else ",".join(f) for f in result.flags],
        period=int(period),
    )
