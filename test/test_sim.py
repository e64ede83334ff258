"""Headless simulation: loop order, records, disturbance, design parameters and the command line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from clutch_ros.analysis.metrics import METRIC_KEYS, launch_metrics
from clutch_ros.analysis.sim import PLANT_ONLY_FIELDS, StepDisturbance, design_parameters, main, simulate
from clutch_ros.control.base import make_controller
from clutch_ros.control.reference import ReferenceGenerator, ReferenceParams
from clutch_ros.control.supervisor import ControllerParams, Supervisor
from clutch_ros.core.params import RPM, DrivelineParams
from clutch_ros.core.signals import Command, Measurement
from clutch_ros.plant.driveline import Driveline

PLANT = DrivelineParams(clutch_mu=0.3, initial_engine_speed=1900 * RPM)


@pytest.fixture(scope="module")
def trace():
    return simulate(controller="pi", plant=PLANT, duration=2.5)


def commands_of(trace) -> list[Command]:
    return [Command(clutch_torque=float(c), engine_torque=float(e))
            for c, e in zip(trace.clutch_demand, trace.engine_request)]


def test_one_row_per_sample_including_the_last(trace) -> None:
    assert len(trace) == 251
    np.testing.assert_array_equal(trace.time, np.arange(251) * 10_000_000 * 1e-9)
    assert trace.engine_speed[0] == PLANT.initial_engine_speed
    assert set(trace.strategy) == {"pi"}


def test_reference_rows_are_the_generator_at_each_stamp(trace) -> None:
    design = design_parameters(PLANT)
    generator = ReferenceGenerator(ReferenceParams(), design)
    generator.reset()
    samples = [generator.sample(k * 10_000_000) for k in range(len(trace))]
    np.testing.assert_array_equal(trace.reference, [s.r for s in samples])
    np.testing.assert_array_equal(trace.reference_d3, [s.r_d3 for s in samples])
    np.testing.assert_array_equal(trace.engine_launch_speed, [s.engine_launch_speed for s in samples])


def test_each_command_answers_the_sample_and_reference_of_its_own_row(trace) -> None:
    # replaying the recorded rows through a fresh supervised controller gives the recorded commands bit for bit
    design = design_parameters(PLANT)
    supervisor = Supervisor(make_controller("pi", design), design, ControllerParams())
    generator = ReferenceGenerator(ReferenceParams(), design)
    generator.reset()
    for k in range(len(trace)):
        stamp = round(trace.time[k] * 1e9)
        y = Measurement(stamp_ns=stamp, engine_speed=trace.engine_speed[k], clutch_speed=trace.clutch_speed[k],
                        wheel_speed=trace.wheel_speed[k], engine_torque=trace.engine_torque[k],
                        clutch_torque=trace.clutch_torque[k], shaft_torque=trace.shaft_torque[k])
        command = supervisor.step(y, generator.sample(stamp)).command
        assert command.clutch_torque == trace.clutch_demand[k], k
        assert command.engine_torque == trace.engine_request[k], k


def test_the_plant_stepped_with_the_recorded_commands_reproduces_the_states(trace) -> None:
    plant = Driveline(PLANT)
    samples = [plant.reset()] + [plant.step(c) for c in commands_of(trace)[:-1]]
    np.testing.assert_array_equal(trace.engine_speed, [s.engine_speed for s in samples])
    np.testing.assert_array_equal(trace.shaft_torque, [s.shaft_torque for s in samples])
    np.testing.assert_array_equal(trace.vehicle_accel, [s.vehicle_accel for s in samples])
    np.testing.assert_array_equal(trace.locked, [s.locked for s in samples])


def test_dissipated_energy_metric_matches_the_plant_energy_account(trace) -> None:
    # two methods: the plant integrates T_c (w_e - w_c) inside its substeps, the metric by the trapezoid at 100 Hz
    metrics = launch_metrics(trace)
    assert metrics["lockup_time_s"] is not None
    plant = Driveline(PLANT)
    plant.reset()
    for command in commands_of(trace)[:-1]:
        plant.step(command)
    np.testing.assert_allclose(metrics["dissipated_energy_kJ"], plant.energy().clutch_dissipation * 1e-3, rtol=0.01)


def test_compute_time_is_measured_per_step(trace) -> None:
    assert np.all(np.isfinite(trace.compute_time_us)) and np.all(trace.compute_time_us > 0.0)
    assert np.median(trace.compute_time_us) < 1000.0


def test_disturbance_acts_on_the_plant_only_from_its_start() -> None:
    disturbance = StepDisturbance(start=0.5, clutch_torque=15.0, duration=0.2)
    base = simulate(controller="pi", plant=PLANT, duration=1.5)
    disturbed = simulate(controller="pi", plant=PLANT, duration=1.5, disturbance=disturbance)
    before = base.time <= 0.5 + 1e-9  # the first disturbed command is the one answering t = 0.5 s
    np.testing.assert_array_equal(base.engine_speed[before], disturbed.engine_speed[before])
    assert np.max(np.abs(base.engine_speed - disturbed.engine_speed)) > 1.0
    # the recorded commands are the controller's; the plant saw them plus the offset
    plant = Driveline(PLANT)
    samples = [plant.reset()]
    for k, command in enumerate(commands_of(disturbed)[:-1]):
        samples.append(plant.step(disturbance(disturbed.time[k], command)))
    np.testing.assert_array_equal(disturbed.engine_speed, [s.engine_speed for s in samples])


def test_step_disturbance_window_and_clutch_floor() -> None:
    disturbance = StepDisturbance(start=1.0, clutch_torque=-50.0, engine_torque=5.0, duration=0.5)
    command = Command(clutch_torque=20.0, engine_torque=30.0)
    assert disturbance(0.99, command) == command
    assert disturbance(1.0, command) == Command(clutch_torque=0.0, engine_torque=35.0)
    assert disturbance(1.5, command) == command


def test_controller_sees_everything_but_the_plant_only_fields() -> None:
    plant = DrivelineParams(clutch_mu=0.45, plant_model="extended", vehicle_mass=1400.0,
                            initial_engine_speed=1500 * RPM)
    design = design_parameters(plant)
    defaults = DrivelineParams()
    for name in PLANT_ONLY_FIELDS:
        assert getattr(design, name) == getattr(defaults, name)
    assert design.vehicle_mass == 1400.0
    trace = simulate(controller="pi", plant=DrivelineParams(clutch_mu=0.45), duration=0.1)
    assert trace.metadata["design"]["clutch_mu"] == defaults.clutch_mu
    assert trace.metadata["plant"]["clutch_mu"] == 0.45


def test_duration_must_be_positive() -> None:
    with pytest.raises(ValueError, match="duration"):
        simulate(controller="pi", plant=PLANT, duration=0.0)


def test_command_line_prints_the_metrics_as_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--controller", "pi", "--duration", "2.5", "--mu", "0.3", "--engine-rpm", "1900", "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert list(metrics)[:len(METRIC_KEYS)] == list(METRIC_KEYS)
    expected = launch_metrics(simulate(controller="pi", plant=PLANT, duration=2.5))
    for key in METRIC_KEYS:
        if not key.startswith("compute_time"):
            assert metrics[key] == expected[key], key


def test_command_line_reads_parameter_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    params = tmp_path / "params.yaml"
    params.write_text("/**:\n  ros__parameters:\n    vehicle_mass: 1500.0\n    pi_speed_kp: 0.9\n"
                      "reference:\n  ros__parameters:\n    target_torque: 800.0\n")
    assert main(["--controller", "pi", "--duration", "0.5", "--params-file", str(params), "--json"]) == 0
    from_file = json.loads(capsys.readouterr().out)
    assert main(["--controller", "pi", "--duration", "0.5", "--json"]) == 0
    default = json.loads(capsys.readouterr().out)
    assert from_file["max_accel_mps2"] != default["max_accel_mps2"]


def test_command_line_rejects_an_out_of_range_value(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--controller", "pi", "--mu", "7", "--duration", "0.5"]) == 2
    assert "clutch_mu" in capsys.readouterr().err


@pytest.mark.parametrize("duration", ["1e9", "86401"])
def test_command_line_refuses_a_duration_beyond_the_plants_range(duration: str,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--controller", "pi", "--duration", duration]) == 2
    err = capsys.readouterr().err
    assert "parameter 'duration'" in err and "86400" in err
    with pytest.raises(ValueError, match="duration"):
        simulate(controller="pi", plant=PLANT, duration=float(duration))


def test_a_misspelt_parameter_is_warned_of_and_with_strict_refused(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    params = tmp_path / "params.yaml"
    params.write_text("plant:\n  ros__parameters:\n    clutch_mux: 0.3\n")
    assert main(["--controller", "pi", "--duration", "0.5", "--params-file", str(params), "--json"]) == 0
    captured = capsys.readouterr()
    assert "warning" in captured.err and "'clutch_mux'" in captured.err and "'plant'" in captured.err
    assert "did you mean 'clutch_mu'" in captured.err
    ignored = json.loads(captured.out)
    assert main(["--controller", "pi", "--duration", "0.5", "--json"]) == 0
    default = json.loads(capsys.readouterr().out)
    for key in METRIC_KEYS:
        if not key.startswith("compute_time"):
            assert ignored[key] == default[key], key
    assert main(["--controller", "pi", "--duration", "0.5", "--params-file", str(params), "--strict"]) == 2
    captured = capsys.readouterr()
    assert not captured.out
    assert "'clutch_mux'" in captured.err and "did you mean 'clutch_mu'" in captured.err


def test_parameter_files_reach_plant_design_reference_and_the_pi_tuning(tmp_path: Path) -> None:
    from clutch_ros.analysis.sim import _parser, build_inputs

    params = tmp_path / "params.yaml"
    params.write_text("/**:\n  ros__parameters:\n    vehicle_mass: 1500.0\n    pi_speed_kp: 0.9\n"
                      "plant:\n  ros__parameters:\n    clutch_mu: 0.35\n"
                      "reference:\n  ros__parameters:\n    target_torque: 800.0\n")
    inputs = build_inputs(_parser().parse_args(["--controller", "pi", "--params-file", str(params),
                                                "--engine-rpm", "1700"]))
    assert inputs["plant"].vehicle_mass == 1500.0 and inputs["design"].vehicle_mass == 1500.0
    assert inputs["plant"].clutch_mu == 0.35 and inputs["design"].clutch_mu == DrivelineParams().clutch_mu
    assert inputs["plant"].initial_engine_speed == pytest.approx(1700 * RPM)
    assert inputs["reference"].target_torque == 800.0
    assert inputs["options"] == {"pi_speed_kp": 0.9}
    assert inputs["controller_params"].strategy == "pi"


def test_command_line_writes_the_figure_and_the_trace(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    figure, table = tmp_path / "launch.png", tmp_path / "launch.csv"
    assert main(["--controller", "pi", "--duration", "1", "--plot", str(figure), "--csv", str(table)]) == 0
    assert figure.stat().st_size > 10_000
    import pandas

    frame = pandas.read_csv(table, index_col="time")
    assert len(frame) == 101 and "clutch_demand" in frame
    assert "lockup_time_s" in capsys.readouterr().out


@pytest.mark.parametrize("controller, tolerance", [
    ("pi", 0.0), ("pwlq", 0.0), ("pwlq_integral", 0.0), ("pwlq_paper", 0.0), ("empc", 0.0),
    ("mpc", 1e-12),  # the online solver keeps its warm start across reset(): commands differ by ~1e-22 Nm
])
def test_a_reused_controller_gives_the_launch_of_a_fresh_one(controller: str, tolerance: float) -> None:
    # reset() must forget everything: a cached controller and plant that ran another launch first give the
    # same launch (the plant cache is keyed by its parameters: the same plant after a run with another controller)
    try:
        fresh = simulate(controller=controller, plant=PLANT, duration=1.5)
    except Exception as exc:  # a strategy whose data files are not in this build
        pytest.skip(f"{controller} cannot be built here: {type(exc).__name__}")
    simulate(controller=controller, plant=DrivelineParams(clutch_mu=0.15), duration=1.5, reuse=True)
    simulate(controller="pi" if controller != "pi" else "pwlq", plant=PLANT, duration=1.0, reuse=True)
    reused = simulate(controller=controller, plant=PLANT, duration=1.5, reuse=True)
    for name in ("clutch_demand", "engine_request", "engine_speed", "shaft_torque"):
        np.testing.assert_allclose(getattr(reused, name), getattr(fresh, name), rtol=0.0, atol=tolerance,
                                   err_msg=name)
