"""Parameter studies: specification parsing, launch points, parallel runs, tables and figures."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas
import pytest

from clutch_ros.analysis.metrics import METRIC_KEYS
from clutch_ros.analysis.sweep import (
    Study,
    SweepError,
    launch_points,
    load_study,
    main,
    parse_values,
    run_launch,
    run_study,
    summary_plots,
    write_table,
)

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "robustness.yaml"


def test_values_from_ranges_lists_and_scalars() -> None:
    assert parse_values("mu", "0.1:0.5:5") == pytest.approx((0.1, 0.2, 0.3, 0.4, 0.5))
    assert parse_values("mu", {"start": 0.2, "stop": 0.4, "num": 3}) == pytest.approx((0.2, 0.3, 0.4))
    assert parse_values("plant", "reduced,extended") == ("reduced", "extended")
    assert parse_values("mass", [1000, 1400]) == (1000, 1400)
    assert parse_values("grade", 0.05) == (0.05,)
    with pytest.raises(SweepError, match="mu"):
        parse_values("mu", "0.1:x:3")


def test_study_file_and_overrides(tmp_path: Path) -> None:
    spec = tmp_path / "study.yaml"
    spec.write_text("name: s\nduration: 1.5\ncontrollers: [pi]\ngrid:\n  mu: [0.1, 0.2]\n"
                    "fixed:\n  reference.target_torque: 800.0\n")
    study = load_study(spec, overrides=["engine_rpm=1500:2500:3"])
    assert study.name == "s" and study.duration == 1.5 and study.controllers == ("pi",)
    assert study.grid["engine_rpm"] == pytest.approx((1500.0, 2000.0, 2500.0))
    assert study.size() == 6
    points = list(launch_points(study))
    assert len(points) == 6
    assert points[0] == {"reference.target_torque": 800.0, "mu": 0.1, "engine_rpm": 1500.0, "controller": "pi"}
    assert [p["engine_rpm"] for p in points[:3]] == pytest.approx([1500.0, 2000.0, 2500.0])


@pytest.mark.parametrize("text, message", [
    ("grid:\n  nonsense: [1, 2]\n", "unknown parameter 'nonsense'"),
    ("grid:\n  plant.no_such_field: [1]\n", "no field 'no_such_field'"),
    ("controllers: [fuzzy]\n", "unknown controller 'fuzzy'"),
    ("random:\n  n: 0\n  mu: [0.1, 0.5]\n", "n >= 1"),
    ("grid:\n  mu: [0.1]\nrandom:\n  n: 3\n  mass: [1000, 1200]\n", "not both"),
    ("colour: red\n", "unknown study key 'colour'"),
])
def test_malformed_studies_are_refused_by_name(tmp_path: Path, text: str, message: str) -> None:
    spec = tmp_path / "bad.yaml"
    spec.write_text(text)
    with pytest.raises(SweepError, match=message):
        load_study(spec)


def test_random_draws_are_reproducible_and_inside_their_bounds(tmp_path: Path) -> None:
    spec = tmp_path / "random.yaml"
    spec.write_text("controllers: [pi, pwlq]\nrandom:\n  n: 50\n  seed: 4\n  mu: [0.1, 0.5]\n  mass: [1000, 1600]\n")
    first, second = list(launch_points(load_study(spec))), list(launch_points(load_study(spec)))
    assert first == second and len(first) == 100
    mu = np.array([p["mu"] for p in first])
    assert mu.min() >= 0.1 and mu.max() <= 0.5 and np.ptp(mu) > 0.3
    assert [p["controller"] for p in first[:4]] == ["pi", "pwlq", "pi", "pwlq"]


def test_one_launch_row_has_its_parameters_and_the_metrics() -> None:
    row = run_launch({"mu": 0.3, "mass": 1300.0, "engine_rpm": 1800.0, "controller": "pi"}, 1.0)
    assert row["error"] == ""
    assert set(METRIC_KEYS) <= set(row)
    assert row["mu"] == 0.3 and row["controller"] == "pi"
    assert row["min_engine_rpm"] <= 1800.0 + 1e-9  # the launch started at the swept engine speed


def test_a_failing_launch_becomes_a_row_with_its_error() -> None:
    row = run_launch({"mu": 5.0, "controller": "pi"}, 1.0)  # above the parameter's range
    assert "clutch_mu" in row["error"]
    assert row["lockup_time_s"] is None


def test_parallel_run_gives_the_rows_of_the_serial_run_in_order() -> None:
    study = Study(name="t", duration=0.6, controllers=("pi",), grid={"mu": (0.15, 0.3), "engine_rpm": (1700.0, 2100.0)})
    serial = run_study(study, jobs=1, progress=False)
    parallel = run_study(study, jobs=2, chunk_size=1, progress=False)
    assert [(r["mu"], r["engine_rpm"]) for r in parallel] == [(r["mu"], r["engine_rpm"]) for r in serial]
    for a, b in zip(serial, parallel):
        for key in METRIC_KEYS:
            if key.startswith("compute_time"):
                continue
            assert a[key] == b[key], key


def test_tables_round_trip_through_csv_and_parquet(tmp_path: Path) -> None:
    rows = [{"mu": 0.1, "controller": "pi", "lockup_time_s": None, "error": ""},
            {"mu": 0.2, "controller": "pi", "lockup_time_s": 1.25, "error": ""}]
    for name in ("t.csv", "t.parquet"):
        write_table(rows, tmp_path / name)
        frame = pandas.read_csv(tmp_path / name) if name.endswith("csv") else pandas.read_parquet(tmp_path / name)
        assert list(frame["mu"]) == [0.1, 0.2]
        assert math.isnan(frame["lockup_time_s"][0]) and frame["lockup_time_s"][1] == 1.25
    with pytest.raises(SweepError, match="xlsx"):
        write_table(rows, tmp_path / "t.xlsx")


def test_summary_plot_per_swept_parameter(tmp_path: Path) -> None:
    study = Study(name="t", controllers=("pi", "pwlq"), grid={"mu": (0.1, 0.2, 0.3), "plant": ("reduced",)},
                  metrics=("lockup_time_s",))
    rows = [{"mu": mu, "plant": "reduced", "controller": c, "lockup_time_s": 1.0 + mu}
            for mu in (0.1, 0.2, 0.3) for c in ("pi", "pwlq")]
    paths = summary_plots(rows, study, tmp_path / "out.csv")
    assert paths == [tmp_path / "out_mu.png"]
    assert paths[0].stat().st_size > 5000


def test_command_line_writes_the_table_and_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "results.csv"
    code = main(["--out", str(out), "--set", "mu=0.2:0.4:2", "--controllers", "pi", "--duration", "0.5",
                 "--jobs", "1", "--quiet"])
    assert code == 0
    frame = pandas.read_csv(out)
    assert list(frame["mu"]) == pytest.approx([0.2, 0.4])
    assert (tmp_path / "results_mu.png").exists()
    assert "2 launches" in capsys.readouterr().out


def test_command_line_rejects_a_bad_output_name(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--out", str(tmp_path / "r.txt"), "--set", "mu=0.2", "--quiet"]) == 2
    assert "r.txt" in capsys.readouterr().err


def test_example_study_covers_every_controller_over_mu() -> None:
    study = load_study(EXAMPLE)
    from clutch_ros.control.base import strategy_names

    assert set(study.controllers) == set(strategy_names())
    assert min(study.grid["mu"]) == pytest.approx(0.1) and max(study.grid["mu"]) == pytest.approx(0.5)


def test_engine_rpm_axis_is_converted_to_rad_per_s() -> None:
    row = run_launch({"engine_rpm": 1600.0, "controller": "pi"}, 0.05)
    assert row["error"] == ""
    # the first sample is the initial engine speed, and in 0.05 s the engine barely moves
    assert 1540.0 < row["min_engine_rpm"] <= 1600.0 + 1e-9


def test_random_draws_from_the_command_line() -> None:
    study = load_study(None, random_overrides=["mu=0.1:0.5", "grade=0:0.05"], draws=20, seed=3,
                       controllers=["pi"])
    points = list(launch_points(study))
    assert len(points) == 20 and study.size() == 20
    assert all(0.1 <= p["mu"] <= 0.5 and 0.0 <= p["grade"] <= 0.05 for p in points)
    with pytest.raises(SweepError, match="low:high"):
        load_study(None, random_overrides=["mu=0.3"], draws=2)


def test_small_robustness_study_shows_the_paper_findings_for_pwlq() -> None:
    """A reduced examples/robustness.yaml: PWLQ with and without integral action over mu."""
    study = dataclasses.replace(load_study(EXAMPLE), controllers=("pwlq", "pwlq_integral"),
                                grid={"mu": (0.1, 0.15, 0.2, 0.4)})
    rows = {(r["controller"], r["mu"]): r for r in run_study(study, jobs=1, progress=False)}
    assert all(r["error"] == "" for r in rows.values())
    # PWLQ locks earlier at higher friction
    assert rows["pwlq", 0.4]["lockup_time_s"] < rows["pwlq", 0.2]["lockup_time_s"]
    # below the nominal friction it keeps slipping at a steady offset
    for mu in (0.1, 0.15):
        assert rows["pwlq", mu]["lockup_time_s"] is None
        assert rows["pwlq", mu]["final_slip_rpm"] > 100.0
    # the integral version locks at mu = 0.15; at mu = 0.1 it has not locked within the study's time
    # but has closed the slip to a small fraction of the plain PWLQ offset
    assert rows["pwlq_integral", 0.15]["lockup_time_s"] is not None
    assert rows["pwlq_integral", 0.1]["final_slip_rpm"] < 0.1 * rows["pwlq", 0.1]["final_slip_rpm"]


def test_design_axis_sets_what_the_controller_sees() -> None:
    known = run_launch({"mass": 1500.0, "controller": "pwlq"}, 1.0)
    nominal = run_launch({"mass": 1500.0, "design.vehicle_mass": 1145.0, "controller": "pwlq"}, 1.0)
    assert known["error"] == "" and nominal["error"] == ""
    # PWLQ's feedforward uses J_v: designing for the lighter car changes the launch
    assert known["ts_tracking_rms_Nm"] != nominal["ts_tracking_rms_Nm"]


@pytest.mark.parametrize("pedal", [0.2, 0.9])
def test_pedal_axis_sets_the_launch_speed_the_pi_locks_at(pedal: float) -> None:
    # the launch speed is linear in the pedal, 1500 to 2000 rpm; the PI locks when w_c reaches it
    row = run_launch({"pedal": pedal, "engine_rpm": 1500.0 + 500.0 * pedal, "controller": "pi"}, 3.0)
    assert row["error"] == ""
    np.testing.assert_allclose(row["lockup_engine_rpm"], 1500.0 + 500.0 * pedal, atol=10.0)


@pytest.mark.parametrize("argv", [["--duration", "1e9"], ["--duration", "0"]])
def test_command_line_refuses_a_duration_outside_the_plants_range(argv: list[str], tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r.csv"
    assert main(["--out", str(out), "--set", "mu=0.2", "--controllers", "pi", "--quiet", *argv]) == 2
    assert "parameter 'duration'" in capsys.readouterr().err
    assert not out.exists()


def test_a_study_file_duration_beyond_the_plants_range_is_refused(tmp_path: Path) -> None:
    spec = tmp_path / "s.yaml"
    spec.write_text("duration: 1.0e+9\ngrid:\n  mu: [0.2]\n")
    with pytest.raises(SweepError, match=r"duration.*86400"):
        load_study(spec)


def test_a_misspelt_field_is_refused_with_the_nearest_name() -> None:
    with pytest.raises(SweepError, match=r"did you mean 'plant\.clutch_mu'"):
        load_study(overrides=["plant.clutch_mux=0.3"])


def test_a_design_axis_the_controller_does_not_read_is_warned_of_or_with_strict_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r.csv"
    argv = ["--out", str(out), "--set", "design.clutch_mu_nominal=0.3", "--controllers", "pi", "--duration", "0.2",
            "--jobs", "1", "--quiet", "--no-plots"]
    assert main([*argv, "--strict"]) == 2
    err = capsys.readouterr().err
    assert "design.clutch_mu_nominal" in err and "--strict" in err
    assert not out.exists()
    assert main(argv) == 0
    assert "warning: design.clutch_mu_nominal" in capsys.readouterr().err
    assert out.exists()


def test_sensing_axes_run_the_launch_of_sim_on_production_sensors() -> None:
    from clutch_ros.analysis.metrics import launch_metrics
    from clutch_ros.analysis.sim import simulate
    from clutch_ros.core.params import DrivelineParams
    from clutch_ros.plant.sensors import SensorParams

    point = {"mu": 0.3, "controller": "pwlq", "sensors": "production", "state_source": "estimated"}
    row = run_launch(point, 2.0)
    assert row["error"] == ""
    alone = launch_metrics(simulate(controller="pwlq", plant=DrivelineParams(clutch_mu=0.3), duration=2.0,
                                    sensors=SensorParams(sensor_model="production"), state_source="estimated"))
    for key in ("lockup_time_s", "min_engine_rpm", "dissipated_energy_kJ", "max_abs_jerk_mps3"):
        assert row[key] == pytest.approx(alone[key], rel=1e-12, abs=1e-12), key
    ideal = run_launch({"mu": 0.3, "controller": "pwlq"}, 2.0)
    assert ideal["min_engine_rpm"] != row["min_engine_rpm"]  # the estimate, not the truth, was read
    refused = run_launch({**point, "state_source": "measured"}, 2.0)  # production sensors are no state
    assert "state_source" in refused["error"]


def test_command_line_sensing_flags_fix_every_launch(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sensing.csv"
    assert main(["--out", str(out), "--set", "mu=0.2,0.3", "--duration", "1.5", "--sensors", "production",
                 "--state-source", "estimated", "--quiet", "--no-plots", "--jobs", "1"]) == 0
    table = pandas.read_csv(out)
    assert list(table["sensors"]) == ["production"] * 2 and list(table["state_source"]) == ["estimated"] * 2
    assert table["error"].isna().all()  # an empty error cell: every launch ran
