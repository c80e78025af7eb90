"""Gait variables of a window of Lokomat rows (``features/gait``): a pure core.

Takes the rows of :data:`services.gait.lokomat.CHANNELS` over one window (a period, at
its ``PeriodEnd``) and returns :data:`common.features.GAIT_NAMES`:

=====================  ====================================================================
``speed_mean_kmh``     mean belt speed
``guidance_mean``      mean guidance force (fraction)
``bws_mean``           mean body-weight support (fraction)
``power_pos_mean_w``   mean of the walker's positive mechanical power (``power_w``)
``torque_abs_mean_nm`` mean ``|interaction torque|`` over the four joints
``cadence_mean_spm``   mean cadence
``effort_share``       the patient's share of the joint work: ``P / (P + R)``, ``P`` the
                       walker's mean power, ``R = mean(sum_j tau_j omega_j)`` the robot's
                       mean interaction power (``omega`` the central difference of the
                       joint angles); NaN (``not_walking``) when ``P + R`` < 0.1 W
``gait_deviation_deg`` RMS over the four joints of the angle minus the normal-gait
                       reference at the row's phase (the left leg half a cycle later);
                       NaN (``not_walking``) when the belt stands still
=====================  ====================================================================

A window under 1 s or 8 rows is ``window_too_short`` on every variable; non-finite rows
are dropped, and more than 5 % of them flags ``nan`` everywhere. Numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.features import GAIT_NAMES, NamedValues
from common.sim.walker import GAIT_TEMPLATE
from services.gait.lokomat import CHANNELS

__all__ = ["GaitResult", "gait_features"]

_I = {name: i for i, name in enumerate(CHANNELS)}
MIN_DURATION_S = 1.0
MIN_SAMPLES = 8
MAX_NAN_FRACTION = 0.05
MIN_POWER_W = 0.1


@dataclass(frozen=True, slots=True)
class GaitResult(NamedValues):
    """Gait variables of a window (``names``, ``values`` NaN if invalid, ``valid``, ``flags``)."""

    names: tuple[str, ...]
    values: tuple[float, ...]
    valid: tuple[bool, ...]
    flags: tuple[tuple[str, ...], ...]
    n_samples: int


def _reference(phase: np.ndarray, table: np.ndarray) -> np.ndarray:
    grid = np.arange(len(table)) / len(table)
    return np.interp(phase % 1.0, grid, table, period=1.0)


def gait_features(data: np.ndarray, rate: float) -> GaitResult:
    """The gait variables of ``data``, ``(n, len(CHANNELS))`` rows at ``rate`` Hz."""
    x = np.asarray(data, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != len(CHANNELS):
        raise ValueError(f"rows must be (n, {len(CHANNELS)}), got {x.shape}")
    n = len(x)
    names = GAIT_NAMES
    if n < MIN_SAMPLES or n / rate < MIN_DURATION_S:
        return _all_invalid(n, ("window_too_short",))
    ok = np.isfinite(x).all(axis=1)
    if (~ok).mean() > MAX_NAN_FRACTION:
        return _all_invalid(n, ("nan",))
    x = x[ok]
    col = {c: x[:, i] for c, i in _I.items()}
    torques = x[:, [_I[f"torque_{j}_nm"] for j in ("hip_l", "knee_l", "hip_r", "knee_r")]]
    angles = x[:, [_I[f"{j}_deg"] for j in ("hip_l", "knee_l", "hip_r", "knee_r")]]
    omega = np.gradient(np.deg2rad(angles), axis=0) * rate
    power = float(np.mean(col["power_w"]))
    robot = float(np.mean(np.sum(torques * omega, axis=1)))
    walking = bool(np.mean(col["speed_kmh"]) > 0.0)
    values: dict[str, float] = {
        "speed_mean_kmh": float(np.mean(col["speed_kmh"])),
        "guidance_mean": float(np.mean(col["guidance"])),
        "bws_mean": float(np.mean(col["bws"])),
        "power_pos_mean_w": float(np.mean(np.maximum(col["power_w"], 0.0))),
        "torque_abs_mean_nm": float(np.mean(np.abs(torques))),
        "cadence_mean_spm": float(np.mean(col["cadence_spm"])),
        "effort_share": np.nan,
        "gait_deviation_deg": np.nan,
    }
    flags: dict[str, tuple[str, ...]] = {}
    total = power + max(robot, 0.0)
    if walking and total >= MIN_POWER_W:
        values["effort_share"] = float(np.clip(power / total, 0.0, 1.0))
    else:
        flags["effort_share"] = ("not_walking",)
    if walking:
        ph = col["phase"]
        ref = np.column_stack(
            (
                _reference(ph + 0.5, GAIT_TEMPLATE.hip),
                _reference(ph + 0.5, GAIT_TEMPLATE.knee),
                _reference(ph, GAIT_TEMPLATE.hip),
                _reference(ph, GAIT_TEMPLATE.knee),
            )
        )
        values["gait_deviation_deg"] = float(np.sqrt(np.mean((angles - ref) ** 2)))
    else:
        flags["gait_deviation_deg"] = ("not_walking",)
    valid = tuple(name not in flags for name in names)
    return GaitResult(
        names=names,
        values=tuple(values[k] if v else np.nan for k, v in zip(names, valid, strict=True)),
        valid=valid,
        flags=tuple(flags.get(k, ()) for k in names),
        n_samples=n,
    )


def _all_invalid(n: int, why: tuple[str, ...]) -> GaitResult:
    k = len(GAIT_NAMES)
    return GaitResult(
        names=GAIT_NAMES,
        values=(np.nan,) * k,
        valid=(False,) * k,
        flags=(why,) * k,
        n_samples=n,
    )
