"""Shipped configuration files load into exactly the documented defaults."""

from pathlib import Path

import pytest

from clutch_ros.core.params import DrivelineParams, ParameterError, PlantNodeParams, load_ros_params_file

CONFIG = Path(__file__).resolve().parents[1] / "config"


def test_plant_yaml_holds_the_defaults():
    assert DrivelineParams.from_yaml(CONFIG / "plant.yaml") == DrivelineParams()
    assert PlantNodeParams.from_yaml(CONFIG / "plant.yaml") == PlantNodeParams()


def test_node_section_overrides_the_wildcard_section(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("/**:\n  ros__parameters:\n    clutch_mu: 0.3\n    grade: 0.05\n"
                    "plant:\n  ros__parameters:\n    clutch_mu: 0.4\n")
    assert DrivelineParams.from_yaml(path) == DrivelineParams.from_mapping({"clutch_mu": 0.4, "grade": 0.05})


@pytest.mark.parametrize(("text", "needle"), [
    ("/**:\n  ros__parameters:\n    clutch_mu: -3.0\n", "clutch_mu"),
    ("/**:\n  ros__parameters:\n    clutch_mu: fast\n", "clutch_mu"),
    ("/**:\n  ros__parameters:\n    plant_model: quantum\n", "plant_model"),
    ("/**:\n  clutch_mu: 0.3\n", "ros__parameters"),
    ("/**: [\n", "not valid YAML"),
])
def test_bad_config_values_are_named(tmp_path, text, needle):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ParameterError, match=needle):
        DrivelineParams.from_yaml(path)


def test_missing_config_file_is_named(tmp_path):
    with pytest.raises(ParameterError, match="no such file"):
        load_ros_params_file(tmp_path / "nope.yaml")
