"""`mimics up --station-type gait`: its station file, and who --controller puts in charge."""

from __future__ import annotations

import pytest

from common.config import load
from services.cli import GAIT_STATION_FILE, _gait_controller, main, service_class


def test_the_gait_station_file_is_valid_for_every_service_it_starts() -> None:
    """Every section of deploy/station-gait.toml converts to its service's settings (a typo
    is refused there), and it names the gait station's services and no arm robot."""
    config = load(str(GAIT_STATION_FILE), [])
    assert "gait" in config.up.services and "haptics" not in config.up.services
    for name in config.up.services:
        config.section(name, service_class(name).Settings)
    assert config.service["gait"]["controller"] == "level"
    assert config.service["sim_game"]["game"] == "gait"


def test_rl_is_the_effort_agent_and_the_others_decide_the_level() -> None:
    config = load(str(GAIT_STATION_FILE), _gait_controller("rl"))
    assert config.service["scenario_bridge"]["controller"] == "fixed"
    assert (config.service["gait"]["controller"], config.service["rl_agent"]["task"]) == (
        "rl", "effort",
    )  # fmt: skip
    config = load(str(GAIT_STATION_FILE), _gait_controller("ada"))
    assert config.service["scenario_bridge"]["controller"] == "ada"
    assert config.service["gait"]["controller"] == "level"


def test_a_station_file_and_the_gait_station_together_is_a_one_line_error(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["up", "--station-type", "gait", "--config", "other.toml"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "not both" in err and "station-gait.toml" in err
