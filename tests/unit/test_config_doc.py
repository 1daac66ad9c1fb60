"""One source of truth for the configuration: the reference in docs/ is generated from the
dataclasses that fly, every field says what it is, and `config show` prints what would fly."""

from pathlib import Path

from flightctl.cli import main
from flightctl.config_doc import markdown, unit_of, walk
from flightctl.flightconfig import FlightConfig

DOC = Path(__file__).resolve().parents[2] / "docs" / "configuration.md"


def test_the_reference_in_docs_is_the_generated_one():
    assert DOC.read_text() == markdown(FlightConfig()), \
        "docs/configuration.md is stale: flightctl config doc > docs/configuration.md"


def test_every_field_has_a_description_and_the_units_follow_the_names():
    rows = walk(FlightConfig())
    assert len(rows) > 100
    assert [r.key for r in rows if not r.description] == []
    assert unit_of("wait_height_m") == "m" and unit_of("a_z_range_mps2") == "m/s^2"
    assert unit_of("descend_speed_mps") == "m/s" and unit_of("max_aborts") == ""


def test_config_show_prints_the_effective_values(tmp_path, capsys):
    f = tmp_path / "c.toml"
    f.write_text("[mission]\nwait_height_m = 0.1\n")
    assert main(["config", "show", "--config", str(f)]) == 0
    out = capsys.readouterr().out
    assert "mission.wait_height_m = 0.1  # m\n" in out
    assert f"mission.touchdown_height_m = {FlightConfig().mission.touchdown_height_m}" in out
    f.write_text("[mission]\nwait_hieght_m = 0.1\n")
    assert main(["config", "show", "--config", str(f)]) == 2
    assert "unknown key 'mission.wait_hieght_m'" in capsys.readouterr().err
