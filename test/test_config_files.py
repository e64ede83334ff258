"""Shipped configuration files hold known keys only; misspelt keys and bad values are named."""

import dataclasses
from pathlib import Path

import pytest
import yaml

from clutch_ros.analysis.configuration import check_params_files, node_parameter_names, unknown_parameters
from clutch_ros.control.pwlq_synthesis import PwlqSynthesisParams
from clutch_ros.core.params import DrivelineParams, ParameterError, load_ros_params_file
from clutch_ros.mpc.problem import EmpcConfig
from clutch_ros.ros import launcher

CONFIG = Path(__file__).resolve().parents[1] / "config"
TOOL_CONFIGS = {"empc.yaml": EmpcConfig, "empc_paper.yaml": EmpcConfig, "pwlq.yaml": PwlqSynthesisParams}
"""Files read by an offline tool (build-empc, synthesize-pwlq) rather than by the nodes."""


def _sections(path: Path) -> dict[str, dict]:
    document = yaml.safe_load(path.read_text())
    assert isinstance(document, dict) and document, path
    return {str(k): (v or {}).get("ros__parameters") or {} for k, v in document.items()}


@pytest.mark.parametrize("path", sorted(CONFIG.glob("*.yaml")), ids=lambda p: p.name)
def test_every_key_of_every_config_file_is_a_parameter_of_its_section(path):
    if path.name in TOOL_CONFIGS:
        cls = TOOL_CONFIGS[path.name]
        known = {f.name for f in dataclasses.fields(cls)}
        for section, values in _sections(path).items():
            assert section in ("/**", cls.node_name), (path.name, section)
            assert set(values) <= known, (path.name, sorted(set(values) - known))
        cls.from_yaml(path)
    else:
        assert unknown_parameters(path) == [], path.name
        for section, values in _sections(path).items():
            assert values, (path.name, section)
            if section not in ("/**", "**"):
                assert set(values) <= set(node_parameter_names(section.lstrip("/"))), (path.name, section)


def test_the_plant_file_holds_overrides_not_a_copy_of_the_defaults():
    values = load_ros_params_file(CONFIG / "plant.yaml", "plant")
    assert len(values) < 5
    assert DrivelineParams.from_yaml(CONFIG / "plant.yaml") == DrivelineParams()


def test_a_misspelt_key_is_named_with_its_section_and_the_nearest_known_name(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("/**:\n  ros__parameters:\n    grade: 0.05\n    pi_speed_kp: 2.0\n    gear_ration: 12.0\n"
                    "plant:\n  ros__parameters:\n    clutch_mux: 0.3\n    clutch_mu: 0.3\n"
                    "controller:\n  ros__parameters:\n    strategy: pi\n    tyre_b: 3.0\n"
                    "plantt:\n  ros__parameters:\n    clutch_mu: 0.3\n")
    found = {(p.section, p.name): p for p in unknown_parameters(path)}
    assert set(found) == {("/**", "gear_ration"), ("plant", "clutch_mux"), ("controller", "tyre_b"), ("plantt", "")}
    assert found[("plant", "clutch_mux")].nearest == "clutch_mu"
    assert found[("/**", "gear_ration")].nearest == "gear_ratio"
    assert found[("plantt", "")].nearest == "plant"
    text = str(found[("plant", "clutch_mux")])
    assert "'clutch_mux'" in text and "'plant'" in text and "did you mean 'clutch_mu'" in text
    assert "node 'controller'" in str(found[("controller", "tyre_b")])


def test_check_params_files_warns_or_with_strict_refuses(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("plant:\n  ros__parameters:\n    clutch_mux: 0.3\n")
    warned: list[str] = []
    assert [p.name for p in check_params_files([path], warn=warned.append)] == ["clutch_mux"]
    assert len(warned) == 1 and "clutch_mux" in warned[0] and "clutch_mu" in warned[0]
    with pytest.raises(ParameterError, match=r"clutch_mux.*'plant'.*clutch_mu"):
        check_params_files([path], strict=True)
    good = tmp_path / "good.yaml"
    good.write_text("plant:\n  ros__parameters:\n    clutch_mu: 0.3\n")
    assert check_params_files([good], strict=True) == []


def test_launch_checks_the_params_file_before_starting_a_node(tmp_path, capsys, monkeypatch):
    path = tmp_path / "p.yaml"
    path.write_text("plant:\n  ros__parameters:\n    clutch_mux: 0.3\n")
    started: list[object] = []
    monkeypatch.setattr(launcher, "run", started.append)
    assert launcher.main(["--strict", "--params-file", str(path), "--bag", str(tmp_path / "bag")]) == 2
    err = capsys.readouterr().err
    assert "clutch_mux" in err and "'plant'" in err and "did you mean 'clutch_mu'" in err
    assert not started and not (tmp_path / "bag").exists()
    # Without --strict it is a warning and the launch goes ahead.
    launcher.main(["--params-file", str(path), "--bag", str(tmp_path / "bag")])
    assert len(started) == 1
    assert "warning" in capsys.readouterr().err


@pytest.mark.parametrize("duration", ["1e9", "86401", "0", "-1"])
def test_launch_refuses_a_duration_outside_the_plants_range(tmp_path, capsys, monkeypatch, duration):
    started: list[object] = []
    monkeypatch.setattr(launcher, "run", started.append)
    assert launcher.main(["--duration", duration, "--bag", str(tmp_path / "bag")]) == 2
    assert "duration" in capsys.readouterr().err
    assert not started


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
    with pytest.raises(ParameterError, match="no such file"):
        unknown_parameters(tmp_path / "nope.yaml")


def test_no_domain_check_skips_the_check_and_refuses_free_domain(tmp_path, capsys, monkeypatch):
    checked: list[object] = []
    monkeypatch.setattr(launcher, "check_domain", lambda *a, **k: checked.append(a) or "")
    monkeypatch.setattr(launcher, "_run", lambda *a, **k: 0)
    assert launcher.main(["--no-domain-check", "--bag", str(tmp_path / "a")]) == 0
    assert checked == []
    assert launcher.main(["--bag", str(tmp_path / "b")]) == 0
    assert len(checked) == 1
    with pytest.raises(SystemExit) as exit_info:
        launcher.main(["--no-domain-check", "--free-domain", "--bag", str(tmp_path / "c")])
    assert exit_info.value.code == 2 and "--free-domain" in capsys.readouterr().err
