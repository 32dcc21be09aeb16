"""Configuration loading: valid files load, every bad input names the file and the field."""

from pathlib import Path

import pytest

from gripperd.config import ConfigError, load_config
from tests.conftest import PAPER


def _write(tmp_path: Path, text: str, name: str = "c.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_paper_config_loads(paper_cfg):
    assert paper_cfg.actuator.finger_count == 1300
    assert paper_cfg.published_model.A[0][1] == pytest.approx(0.5196)
    assert paper_cfg.design.state_bounds == (9.5, 3.0, 9.5, 0.3)
    assert "finger_count" in paper_cfg.source_text


def test_models_are_frozen(paper_cfg):
    with pytest.raises(Exception, match="frozen"):
        paper_cfg.limits.voltage_max_V = 500.0


def test_unknown_field_is_named(tmp_path):
    p = _write(tmp_path, f'extends = "{PAPER}"\n[limits]\nvoltage_maximum_V = 150.0\n')
    with pytest.raises(ConfigError) as e:
        load_config(p)
    msg = str(e.value)
    assert str(p) in msg and "limits.voltage_maximum_V" in msg and "Extra inputs" in msg


def test_missing_field_is_named(tmp_path):
    text = PAPER.read_text().replace("finger_gap_m = 6e-6", "")
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert "actuator.finger_gap_m" in str(e.value) and "Field required" in str(e.value)


@pytest.mark.parametrize(
    ("section", "line", "field"),
    [
        ("limits", "voltage_max_V = 250.0", "limits.voltage_max_V"),
        ("limits", "force_max_N = 200e-6", "limits.force_max_N"),
        ("actuator", "finger_gap_m = -1.0", "actuator.finger_gap_m"),
        ("noise", "measurement_variance_V2 = nan", "noise.measurement_variance_V2"),
        ("design", 'kalman = "magic"', "design.kalman"),
    ],
)
def test_bad_values_are_named(tmp_path, section, line, field):
    p = _write(tmp_path, f'extends = "{PAPER}"\n[{section}]\n{line}\n')
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert field in str(e.value) and str(p) in str(e.value)


def test_cross_field_checks(tmp_path):
    p = _write(tmp_path, f'extends = "{PAPER}"\n[amplifier]\ngain_V_per_V = 10.0\n')
    with pytest.raises(ConfigError, match="exceeds what the amplifier"):
        load_config(p)
    p = _write(tmp_path, f'extends = "{PAPER}"\n[design]\nstate_bounds = [1.0, 2.0]\n', "d.toml")
    with pytest.raises(ConfigError, match="state_bounds needs 4"):
        load_config(p)


def test_unreadable_and_invalid_toml(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_config(_write(tmp_path, "[limits\n"))
    loop = _write(tmp_path, 'extends = "loop.toml"\n', "loop.toml")
    with pytest.raises(ConfigError, match="loops back"):
        load_config(loop)


def test_extends_merges_key_by_key(tmp_path, paper_cfg):
    p = _write(tmp_path, f'extends = "{PAPER}"\n[limits]\nvoltage_max_V = 150.0\n')
    cfg = load_config(p)
    assert cfg.limits.voltage_max_V == 150.0
    assert cfg.limits.slew_V_per_s == paper_cfg.limits.slew_V_per_s
