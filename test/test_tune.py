"""clutch_ros tune: the objective and its penalties, the scenario evaluation, the study and the parameter file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from clutch_ros.analysis.configuration import unknown_parameters
from clutch_ros.analysis.metrics import launch_metrics
from clutch_ros.analysis.sim import simulate
from clutch_ros.analysis.tune import (
    OBJECTIVE_SCALES,
    PENALTIES,
    Candidate,
    Scenario,
    TuneError,
    TuneStudy,
    candidate_from_files,
    candidate_from_params,
    default_candidate,
    evaluate,
    load_study,
    main,
    scenario_cost,
    tune,
)
from clutch_ros.control.pwlq import load_gains
from clutch_ros.control.supervisor import ControllerParams
from clutch_ros.core.params import DrivelineParams

CLEAN = {"lockup_time_s": 1.5, "dissipated_energy_kJ": 7.5, "max_abs_jerk_mps3": 12.0, "post_lock_ts_p2p_Nm": 300.0,
         "stalled": False, "engine_floor_violation_s": 0.0, "infeasible_steps": 0}
CLEAN_COST = 1.5 / 1.0 + 7.5 / 5.0 + 12.0 / 10.0 + 300.0 / 200.0
SMALL = TuneStudy(name="small", duration=3.0, scenarios=(
    Scenario(mu=0.2, pedal=0.85), Scenario(mu=0.4, mass=916.0, pedal=0.3),
    Scenario(mu=0.15, grade=0.04, pedal=1.0, engine_rpm=1800.0), Scenario(mu=0.3, pedal=0.6, plant="extended")))


def test_clean_launch_costs_its_scaled_metrics() -> None:
    assert OBJECTIVE_SCALES == {"lockup_time_s": 1.0, "dissipated_energy_kJ": 5.0, "max_abs_jerk_mps3": 10.0,
                                "post_lock_ts_p2p_Nm": 200.0}
    assert scenario_cost(CLEAN, 4.0) == pytest.approx(CLEAN_COST, rel=1e-12)


def test_a_stall_is_penalised() -> None:
    assert scenario_cost({**CLEAN, "stalled": True}, 4.0) == pytest.approx(CLEAN_COST + PENALTIES["stall"])


def test_no_lockup_costs_the_duration_and_its_penalty() -> None:
    row = {**CLEAN, "lockup_time_s": None, "post_lock_ts_p2p_Nm": None}
    want = 4.0 + 7.5 / 5.0 + 12.0 / 10.0 + PENALTIES["no_lockup"]
    assert scenario_cost(row, 4.0) == pytest.approx(want)
    assert scenario_cost({**row, "lockup_time_s": float("nan")}, 4.0) == pytest.approx(want)


def test_time_below_the_engine_floor_is_penalised_by_its_length() -> None:
    cost = scenario_cost({**CLEAN, "engine_floor_violation_s": 0.5}, 4.0)
    assert cost == pytest.approx(CLEAN_COST + PENALTIES["engine_floor"] + 0.5 * PENALTIES["engine_floor_per_s"])


def test_infeasible_steps_are_penalised_by_their_count() -> None:
    cost = scenario_cost({**CLEAN, "infeasible_steps": 20}, 4.0)
    assert cost == pytest.approx(CLEAN_COST + PENALTIES["infeasible"] + 20 * PENALTIES["infeasible_per_step"])


def test_evaluation_changes_the_plant_only_and_matches_one_launch() -> None:
    """Batched reduced launches and a scalar extended one give simulate's metrics with the nominal design."""
    rows = evaluate(default_candidate("pi"), SMALL.scenarios, duration=SMALL.duration)
    assert len(rows) == 4
    for scenario, row in zip(SMALL.scenarios, rows):
        trace = simulate(controller="pi", plant=scenario.plant_params(), design=DrivelineParams(),
                         pedal=scenario.pedal, duration=SMALL.duration)
        want = launch_metrics(trace)
        assert row["lockup_time_s"] == pytest.approx(want["lockup_time_s"], abs=1e-9)
        assert row["dissipated_energy_kJ"] == pytest.approx(want["dissipated_energy_kJ"], rel=1e-6)
        assert row["cost"] == pytest.approx(scenario_cost(want, SMALL.duration), rel=1e-6)
    # the heavier, lighter, steeper plants are not what the controller was designed for: the launches differ
    assert len({round(row["dissipated_energy_kJ"], 3) for row in rows}) == 4


def test_pwlq_candidate_is_synthesised_and_its_gains_file_loads(tmp_path: Path) -> None:
    candidate = candidate_from_params("pwlq", {"synthesis.q_slip_slip": 2.0})
    assert candidate.gains is not None
    path = tmp_path / "gains.json"
    path.write_text(json.dumps(candidate.gains))
    gains = load_gains(path)
    packaged = load_gains(Path(__file__).resolve().parents[1] / "clutch_ros" / "data" / "pwlq_gains.json")
    assert gains.slip != packaged.slip  # a different slip weight gives different slip gains
    rows = evaluate(candidate, SMALL.scenarios[:2], duration=2.0)
    assert all(row["cost"] > 0.0 for row in rows)


def test_study_file_and_its_errors(tmp_path: Path) -> None:
    spec = tmp_path / "study.yaml"
    spec.write_text("name: two\nduration: 2.5\nscenarios:\n  - {mu: 0.3, pedal: 0.5}\n  - {plant: extended}\n")
    study = load_study(spec)
    assert (study.name, study.duration, len(study.scenarios)) == ("two", 2.5, 2)
    assert study.scenarios[1].plant_params().plant_model == "extended"
    spec.write_text("scenarios:\n  - {mu: 0.3, pedl: 0.5}\n")
    with pytest.raises(TuneError, match="pedl"):
        load_study(spec)
    with pytest.raises(TuneError, match="'hybrid'"):
        Scenario(plant="hybrid")
    with pytest.raises(TuneError, match="'nope'"):
        candidate_from_params("pi", {"nope": 1.0})


def test_tune_improves_on_the_defaults_and_sim_takes_the_file(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    """The done-when of the tuner with a few trials on a small study: best below default, file accepted."""
    from clutch_ros.analysis.sim import main as sim_main
    from clutch_ros.analysis.sweep import params_file_fixed

    spec = tmp_path / "small.yaml"
    spec.write_text("name: small\nduration: 3.0\nscenarios:\n  - {mu: 0.2}\n  - {mu: 0.4, mass: 916.0, pedal: 0.3}\n"
                    "  - {mu: 0.15, grade: 0.04, pedal: 1.0}\n")
    out = tmp_path / "pi.yaml"
    assert main(["--controller", "pi", "--study", str(spec), "--trials", "16", "--json", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "it/s" not in captured.err  # no progress bar with --json
    summary = json.loads(captured.out)
    assert summary["trials"] == 16
    assert summary["best_objective"] < summary["default_objective"]
    assert set(summary["best_params"]) >= {"pi.pi_speed_kp", "controller.stall_guard_speed"}
    assert unknown_parameters(out) == []  # every key is a parameter the controller or reference node declares
    text = out.read_text()
    assert "# study: small" in text and "default objective" in text and "# provenance: clutch_ros" in text

    candidate = candidate_from_files("pi", [out])
    assert candidate.options["pi_speed_kp"] == pytest.approx(summary["best_params"]["pi.pi_speed_kp"])
    rows = evaluate(candidate, load_study(spec).scenarios, duration=3.0)
    assert sum(r["cost"] for r in rows) / 3 == pytest.approx(summary["best_objective"], rel=1e-9)

    assert sim_main(["--controller", "pi", "--params-file", str(out), "--strict", "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["lockup_time_s"] is not None and not metrics["stalled"]
    fixed = params_file_fixed([out])
    assert fixed["pi.pi_speed_kp"] == pytest.approx(summary["best_params"]["pi.pi_speed_kp"])
    assert "controller.strategy" not in fixed


def test_study_is_reproducible_and_resumes_from_storage(tmp_path: Path) -> None:
    study = TuneStudy(name="resume", duration=2.5, scenarios=SMALL.scenarios[:2])
    first = tune("pi", study, trials=4, seed=3)
    again = tune("pi", study, trials=4, seed=3)
    assert first["best_params"] == again["best_params"]
    assert first["history"][0] == pytest.approx(first["default_objective"], rel=1e-12)  # trial 0: the defaults
    storage = f"sqlite:///{tmp_path / 'tune.db'}"
    part = tune("pi", study, trials=3, seed=3, storage=storage)
    assert part["trials"] == 3
    whole = tune("pi", study, trials=5, seed=3, storage=storage)
    assert whole["trials"] == 5
    assert whole["history"][:3] == part["history"]
    assert whole["best_objective"] <= part["best_objective"] + 1e-12


def test_supervisor_tunables_reach_the_launch() -> None:
    guarded = candidate_from_params("pi", {"controller.stall_guard_speed": 150.0, "controller.clamp_rate": 200.0})
    assert guarded.controller_params.stall_guard_speed == 150.0
    assert guarded.controller_params.clamp_rate == 200.0
    assert guarded.reference.launch_speed_max >= guarded.reference.launch_speed_min
    assert guarded.controller_params.replace(strategy="pi") == ControllerParams(
        strategy="pi", stall_guard_speed=150.0, clamp_rate=200.0,
        stall_guard_horizon=guarded.controller_params.stall_guard_horizon,
        stall_guard_gain=guarded.controller_params.stall_guard_gain)
    # the PWLQ launch pulls the engine to about 800 rpm; a guard at 1430 rpm holds it up, batched and not
    scenarios = [SMALL.scenarios[0], SMALL.scenarios[3]]
    high, low = (evaluate(Candidate(controller="pwlq", controller_params=ControllerParams(stall_guard_speed=guard)),
                          scenarios, duration=3.0) for guard in (150.0, 50.0))
    for with_guard, without in zip(high, low):
        assert with_guard["min_engine_rpm"] > without["min_engine_rpm"] + 100.0


TUNED = sorted(p for p in (Path(__file__).resolve().parents[1] / "config" / "tuned").glob("*.yaml")
               if p.stem != "held_out")


@pytest.mark.parametrize("path", TUNED, ids=lambda p: p.name)
def test_shipped_tuned_configurations_are_parameter_files_of_the_nodes(path: Path) -> None:
    assert unknown_parameters(path) == []
    text = path.read_text()
    assert "# study: default" in text and "tuned objective" in text and "# provenance: clutch_ros" in text
    candidate = candidate_from_files(path.stem, [path])
    if candidate.controller_params.pwlq_gains_file:
        gains_file = Path(__file__).resolve().parents[1] / candidate.controller_params.pwlq_gains_file
        assert load_gains(gains_file).document["provenance"]["command"].startswith("clutch_ros tune")


def test_held_out_scenarios_are_not_tuning_scenarios() -> None:
    from clutch_ros.analysis.tune import DEFAULT_SCENARIOS

    held_out = load_study(Path(__file__).resolve().parents[1] / "config" / "tuned" / "held_out.yaml")
    tuning = {(s.plant_params(), s.pedal) for s in DEFAULT_SCENARIOS}
    assert not tuning & {(s.plant_params(), s.pedal) for s in held_out.scenarios}
    mus = [s.mu for s in held_out.scenarios]
    assert min(mus) == 0.15 and max(mus) == 0.4
    assert max(s.mass or 0.0 for s in held_out.scenarios) == pytest.approx(1.2 * DrivelineParams().vehicle_mass)
    assert max(s.grade or 0.0 for s in held_out.scenarios) == pytest.approx(0.0798299857)


def test_sweep_and_sim_run_a_tuned_file_alike(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import csv

    from clutch_ros.analysis.sim import main as sim_main
    from clutch_ros.analysis.sweep import main as sweep_main

    path = Path(__file__).resolve().parents[1] / "config" / "tuned" / "pi.yaml"
    table = tmp_path / "sweep.csv"
    assert sweep_main(["--set", "mu=0.3", "--controllers", "pi", "--params-file", str(path), "--out", str(table),
                       "--no-plots", "--quiet", "--jobs", "1", "--duration", "2.5"]) == 0
    row = next(csv.DictReader(table.open()))
    capsys.readouterr()
    assert sim_main(["--controller", "pi", "--mu", "0.3", "--duration", "2.5", "--params-file", str(path),
                     "--json"]) == 0
    tuned = json.loads(capsys.readouterr().out)
    assert float(row["dissipated_energy_kJ"]) == pytest.approx(tuned["dissipated_energy_kJ"], rel=1e-9)
    assert sim_main(["--controller", "pi", "--mu", "0.3", "--duration", "2.5", "--json"]) == 0
    default = json.loads(capsys.readouterr().out)
    assert abs(default["dissipated_energy_kJ"] - tuned["dissipated_energy_kJ"]) > 0.1  # the file changed the launch


def test_tuning_on_production_sensors_evaluates_the_launches_of_sim() -> None:
    from clutch_ros.analysis.sim import simulate
    from clutch_ros.plant.sensors import SensorParams

    study = TuneStudy(name="sensing", duration=2.0, scenarios=SMALL.scenarios[:1])
    rows = evaluate(default_candidate("pwlq"), study.scenarios, duration=2.0, sensors="production",
                    state_source="estimated")
    alone = launch_metrics(simulate(controller="pwlq", plant=study.scenarios[0].plant_params(), duration=2.0,
                                    design=DrivelineParams(), pedal=study.scenarios[0].pedal,
                                    sensors=SensorParams(sensor_model="production"), state_source="estimated"))
    assert rows[0]["min_engine_rpm"] == pytest.approx(alone["min_engine_rpm"], rel=1e-12)
    summary = tune("pwlq", study, trials=1, sensors="production", state_source="estimated")
    assert summary["sensors"] == "production" and summary["default_scenarios"] == rows
    with pytest.raises(TuneError, match="state-source estimated"):
        tune("pwlq", study, trials=1, sensors="production")
