"""The gait service's cores: the command gate (source rule, Lokomat safety) and gait variables."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.features import GAIT_NAMES
from common.sim.walker import VirtualWalker, WalkerParams
from services.gait.commands import CommandGate
from services.gait.lokomat import SimulatedLokomat
from services.gait.variables import gait_features


def _lokomat(impairment: float = 0.5) -> SimulatedLokomat:
    w = VirtualWalker(WalkerParams(subject="t", population="p", seed=1, impairment=impairment))
    return SimulatedLokomat(w, seed=1)


def test_gate_applies_only_the_active_source_and_refuses_protocol_from_the_bus() -> None:
    """Forged and non-active commands change nothing; the active one is step-limited."""
    lk = _lokomat()
    gate = CommandGate(lk, active="rl")
    assert gate.offer("protocol", 0.5, math.nan, math.nan).result == "forged"
    assert gate.offer("ada", 0.5, math.nan, math.nan).result == "ignored"
    assert lk.setpoint.speed_kmh == 0.0 and gate.ignored_["ada"] == 1
    out = gate.offer("rl", 2.0, math.nan, math.nan)
    assert out.result == "limited" and out.command.speed_kmh == 0.5
    refused = gate.offer("rl", 3.3, 0.5, math.nan)  # atomic: the guidance is not applied either
    assert refused.result == "refused" and "3.2 km/h" in refused.error
    assert lk.setpoint.speed_kmh == 0.5 and lk.setpoint.guidance == 1.0
    assert gate.offer("rl", math.nan, math.nan, math.nan).result == "unchanged"
    assert gate.protocol(0.7).result == "ignored"  # the session's own move, protocol inactive
    gate.set_active("protocol")
    assert gate.protocol(0.7).command.speed_kmh == 0.7
    assert gate.manual(bws=0.7).result == "refused"  # the operator's set: the same limits
    with pytest.raises(ValueError, match="active"):
        gate.set_active("nobody")
    assert gate.counts_ == {"applied": 1, "limited": 1, "refused": 2, "forged": 1,
                            "ignored": 2, "unchanged": 1}  # fmt: skip


def test_the_level_is_reached_in_allowed_steps_only_while_level_is_active() -> None:
    """A level two robot steps away is reached in steps each within the step limits (so
    also under "refuse"); ignored while another controller is active."""
    from common.gait_levels import gait_level
    from services.gait.lokomat import LokomatSettings

    lk = SimulatedLokomat(_lokomat().walker, seed=1,
                          settings=LokomatSettings(step_policy="refuse"))  # fmt: skip
    gate = CommandGate(lk, active="rl")
    assert gate.level(gait_level(7)).result == "ignored" and lk.setpoint.speed_kmh == 0.0
    gate.set_active("level")
    out = gate.level(gait_level(7))  # 0 -> 3.0 km/h: six 0.5 km/h steps; guidance 1 -> 0.4
    assert out.result == "applied"
    assert (lk.setpoint.speed_kmh, lk.setpoint.guidance, lk.setpoint.bws) == (3.0, 0.4, 0.0)
    assert gate.level(gait_level(99)).command.speed_kmh == 3.0  # clipped to the table
    assert gate.offer("rl", 1.0, math.nan, math.nan).result == "ignored"
    with pytest.raises(ValueError, match=r"3\.2 km/h"):  # reach keeps the robot's limits
        lk.reach(speed_kmh=3.5)
    assert lk.setpoint.speed_kmh == 3.0


def test_gait_features_follow_guidance_and_flag_short_or_still_windows() -> None:
    """Less guidance: a larger patient share, less robot torque, more deviation."""
    lk = _lokomat(0.6)
    for _ in range(3):
        lk.command(speed_kmh=1.5)
    full = gait_features(lk.run(30.0)[-2000:], 200.0)
    lk.command(guidance=0.8)
    lk.command(guidance=0.6)
    less = gait_features(lk.run(30.0)[-2000:], 200.0)
    assert full.names == GAIT_NAMES and all(full.valid) and all(less.valid)
    assert full["speed_mean_kmh"] == pytest.approx(1.5)
    assert 0.0 < full["effort_share"] < less["effort_share"] <= 1.0
    assert full["torque_abs_mean_nm"] > less["torque_abs_mean_nm"]
    assert full["gait_deviation_deg"] < 0.5 < less["gait_deviation_deg"]
    assert not any(gait_features(np.zeros((100, 14)), 200.0).valid)  # 0.5 s: too short
    still = gait_features(_lokomat().run(2.0), 200.0)
    assert still.flags_of("effort_share") == ("not_walking",) and still.is_valid("bws_mean")
