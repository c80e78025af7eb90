"""The station clock: real time exactly at scale 1; scaled, processes agree and durations
shrink; a scaled station refuses live devices and a person's game, before it starts."""

from __future__ import annotations

import time

import pytest

from common.clock import REAL, StationClock
from common.config import ConfigError, load
from common.service import check_clock
from services.acquisition.service import Acquisition
from services.haptics.service import Haptics
from services.scenario_bridge.service import ScenarioBridge
from services.sim_game.service import SimGameService


def test_scale_one_is_the_wall_clock() -> None:
    """At scale 1 both readings are time.time_ns and time.monotonic, to the call."""
    for _ in range(3):
        a, b, c = time.time_ns(), REAL.time_ns(), time.time_ns()
        assert a <= b <= c
        a, b, c = time.monotonic(), REAL.monotonic(), time.monotonic()
        assert a <= b <= c
    assert REAL.real and REAL.real_s(2.5) == 2.5


def test_scaled_clock_runs_faster_and_processes_agree() -> None:
    """Two clocks with one epoch read the same station time; it runs `scale` times the
    wall clock, and a station duration takes 1/scale of it in wall seconds."""
    epoch = time.time_ns() - 10**9  # the station started a wall second ago
    a, b = StationClock(4.0, epoch), StationClock(4.0, epoch)
    ta, tb = a.time_ns(), b.time_ns()
    assert abs(ta - tb) < 50_000_000  # the same station time (within a few ms of wall)
    assert ta - epoch == pytest.approx(4e9, rel=0.05)  # 1 wall second = 4 station seconds
    m0, w0 = a.monotonic(), time.monotonic()
    time.sleep(0.05)
    assert (a.monotonic() - m0) / (time.monotonic() - w0) == pytest.approx(4.0, rel=0.1)
    assert a.real_s(12.0) == 3.0 and not a.real


@pytest.mark.parametrize(
    ("args", "match"),
    [((0.0, 1), "positive"), ((-2.0, 1), "positive"), ((float("nan"), 1), "positive"),
     ((4.0, None), "epoch_ns"), ((True, 1), "positive")],
)  # fmt: skip
def test_bad_clocks_are_refused(args: tuple[float, int | None], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        StationClock(*args)  # type: ignore[arg-type]


def _config(*sets: str):  # type: ignore[no-untyped-def]
    return load(None, ["clock.scale=4", "clock.epoch_ns=1700000000000000000", *sets])


@pytest.mark.parametrize(
    ("cls", "sets", "why"),
    [
        (Acquisition, ['service.acquisition.source="lsl"', 'service.acquisition.lsl_name="amp"'],
         "live amplifier"),
        (ScenarioBridge, ['up.services=["scenario_bridge", "acquisition"]'], "person's"),
    ],
)  # fmt: skip
def test_a_scaled_station_refuses_the_real_world(cls, sets, why) -> None:  # type: ignore[no-untyped-def]
    """A live amplifier or a game played by a person cannot run faster: one ConfigError
    naming the scale and the reason."""
    config = _config(*sets)
    want = rf"clock.scale = 4: {cls.name} runs in real time only .*{why}"
    with pytest.raises(ConfigError, match=want):
        check_clock(cls, config.section(cls.name, cls.Settings), config)


@pytest.mark.parametrize("cls", [Acquisition, Haptics, ScenarioBridge, SimGameService])
def test_an_all_simulated_station_may_run_faster(cls) -> None:  # type: ignore[no-untyped-def]
    """The default station (every device and the game simulated) accepts a scale; files and
    recordings replay on the station's clock too."""
    config = _config('service.acquisition.source="csv"', 'service.acquisition.csv_path="x.csv"')
    check_clock(cls, config.section(cls.name, cls.Settings), config)


def test_a_scale_without_an_epoch_or_out_of_range_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="epoch_ns"):
        load(None, ["clock.scale=4"]).station_clock()
    with pytest.raises(ConfigError, match=r"clock.scale: expected a number in \(0, 100\]"):
        load(None, ["clock.scale=0"])
