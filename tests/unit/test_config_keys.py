"""Config: TOML → typed settings, overrides, one-line errors; keys: the one key table."""

from __future__ import annotations

from pathlib import Path

import msgspec
import pytest

from common import messages as m
from common.config import ConfigError, load, parse_override
from common.keys import KEY_TABLE, Keys, lookup, message_type_for

REPO = Path(__file__).resolve().parents[2]


class DemoSettings(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    rate: float = 256.0
    channels: tuple[str, ...] = ("ECG",)


def test_defaults_need_no_file() -> None:
    """With no file the station is the all-simulated loopback default."""
    c = load()
    assert (c.prefix, c.station, c.zenoh.mode, c.zenoh.multicast) == (
        "mimics",
        "s1",
        "client",
        False,
    )
    assert c.up.router == "tcp/127.0.0.1:7447"
    assert c.section("acquisition", DemoSettings) == DemoSettings()


def test_file_and_overrides(tmp_path: Path) -> None:
    """A TOML file sets fields, and --set overrides win over the file."""
    f = tmp_path / "station.toml"
    f.write_text(
        'station = "bed3"\n[zenoh]\nmode = "client"\nconnect = ["tcp/10.0.0.2:7447"]\n'
        "[service.acquisition]\nrate = 512.0\n"
    )
    c = load(
        f, ["service.acquisition.channels=['ECG','EDA']", "zenoh.multicast=true", "prefix=lab"]
    )
    assert c.station == "bed3" and c.prefix == "lab"
    assert c.zenoh.connect == ("tcp/10.0.0.2:7447",) and c.zenoh.multicast is True
    expected = DemoSettings(rate=512.0, channels=("ECG", "EDA"))
    assert c.section("acquisition", DemoSettings) == expected
    assert c.keys().raw("physio") == "lab/bed3/raw/physio"


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("[zenoh]\nmode = 3\n", "station.toml: zenoh.mode: expected str, got int"),
        ("[zenoh]\nmod = 'peer'\n", "station.toml: zenoh.mod: unknown field"),
        ("stattion = 'x'\n", "station.toml: stattion: unknown field"),
        ("[zenoh]\nmode = 'router2'\n", "station.toml: zenoh.mode: invalid enum value 'router2'"),
        ("station = 'a/b'\n", "station.toml: station: station 'a/b' must be letters"),
        ("[zenoh]\nconnect = ['10.0.0.2:7447']\n", "endpoint '10.0.0.2:7447' should look like"),
        ("station = \n", "station.toml: not valid TOML"),
    ],
)
def test_bad_file_gives_one_clear_line(tmp_path: Path, text: str, expected: str) -> None:
    """Each error names the file, the field and what was expected, in one line."""
    f = tmp_path / "station.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        load(f)
    msg = str(info.value).replace(str(tmp_path) + "/", "")
    assert expected in msg
    assert "\n" not in msg


def test_bad_service_section_names_the_field(tmp_path: Path) -> None:
    """A service's own section is checked against its Settings with the same phrasing."""
    f = tmp_path / "s.toml"
    f.write_text("[service.acquisition]\nrate = 'fast'\n")
    c = load(f)
    why = r"s.toml: service.acquisition.rate: expected float, got str"
    with pytest.raises(ConfigError, match=why):
        c.section("acquisition", DemoSettings)


def test_missing_file_and_bad_override() -> None:
    """A missing file and a malformed --set are ConfigErrors, not tracebacks."""
    with pytest.raises(ConfigError, match="no such file"):
        load("/nonexistent/station.toml")
    with pytest.raises(ConfigError, match=r"expected section\.key=value"):
        load(None, ["novalue"])
    assert parse_override("a.b=hello") == (["a", "b"], "hello")
    assert parse_override("a.b=[1, 2]") == (["a", "b"], [1, 2])


def test_keys_are_checked_against_the_table() -> None:
    """Known relative keys resolve to their one message type; typos raise."""
    k = Keys("mimics", "s1")
    assert k.key("raw/physio") == "mimics/s1/raw/physio"
    assert lookup("state/compact").message is m.CompactState
    assert lookup("state/lda").message is m.UserState
    assert message_type_for("lab/a/b/s1/features/haptic") is m.FeatureVector
    assert message_type_for("mimics/s1/nothing/here") is None
    with pytest.raises(ValueError, match="unknown key"):
        k.key("featurs/physio")
    with pytest.raises(ValueError):
        k.raw("a/b")
    with pytest.raises(ValueError):
        Keys("mimics", "s*")


def test_key_table_matches_design_table() -> None:
    """Every key of DESIGN §3 is in the table (and nothing is listed twice)."""
    patterns = [r.pattern for r in KEY_TABLE]
    assert len(patterns) == len(set(patterns))
    for p in [
        "raw/{device}",
        "info/{device}",
        "features/{family}",
        "haptics/trial",
        "haptics/assistance",
        "state/{estimator}",
        "state/compact",
        "command/difficulty",
        "command/assistance",
        "game/events",
        "sim/subject",
        "control/{service}",
        "health/{service}",
    ]:
        assert p in patterns




def test_a_misspelled_service_section_is_refused_with_the_name_it_meant(tmp_path: Path) -> None:
    f = tmp_path / "s.toml"
    f.write_text("[service.scenario_brige]\nport = 9000\n")
    with pytest.raises(ConfigError, match=r"s.toml: \[service.scenario_brige\]: no such service; "
                       r"did you mean service.scenario_bridge\?"):  # fmt: skip
        load(f)
    with pytest.raises(ConfigError, match=r"\[service.zzz\]: no such service; known: acquisition"):
        load(None, ["service.zzz.x=1"])


def test_the_section_names_are_the_cli_registry() -> None:
    from common.config import SERVICE_NAMES
    from services.cli import SERVICES

    assert sorted(SERVICE_NAMES) == sorted(SERVICES)


def test_a_missing_zenoh_config_file_is_named(tmp_path: Path) -> None:
    missing = tmp_path / "nope.json5"
    with pytest.raises(ConfigError, match=rf"zenoh.config_file: '{missing}' does not exist"):
        load(None, [f'zenoh.config_file="{missing}"'])
    with pytest.raises(ConfigError, match="is not a file"):
        load(None, [f'zenoh.config_file="{tmp_path}"'])


def test_the_example_station_file_loads_and_its_defaults_are_the_codes() -> None:
    from tests.support import REPO

    example = load(REPO / "deploy" / "station-example.toml")
    defaults = load(None)
    assert example.up.restart_backoff_s == defaults.up.restart_backoff_s
    assert example.up.max_restarts == defaults.up.max_restarts
    assert example.up.services == defaults.up.services


def test_a_key_template_becomes_its_key_expression() -> None:
    from common.keys import template_expr

    assert template_expr("raw/{device}") == "raw/*"
    assert template_expr("state/compact") == "state/compact"
    assert template_expr("{keys}") == "**"  # the recorder's whole-expression placeholder
    assert template_expr("**") == "**"
