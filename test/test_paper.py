"""``clutch_ros paper``: the files it writes, and its numbers against runs recomputed here."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from clutch_ros.analysis.continuous import continuous_reference
from clutch_ros.analysis.metrics import EXTRA_KEYS, METRIC_KEYS, launch_metrics
from clutch_ros.analysis.sim import simulate
from clutch_ros.cli import main as cli_main
from clutch_ros.core.params import DrivelineParams
from clutch_ros.experiments.paper.claims import CLAIMS
from clutch_ros.experiments.paper.plan import QUICK, plan_runs
from clutch_ros.plant.pwa import pwlq_model

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
TIMING_KEYS = {"compute_time_median_us", "compute_time_p99_us"}


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("paper")
    assert cli_main(["paper", "--out", str(out), "--quick"]) == 0
    return out


def _document(out: Path) -> dict[str, Any]:
    return json.loads((out / "metrics.json").read_text())


def _tables(report: str) -> dict[str, dict[str, str]]:
    """``run -> metric -> cell`` from every markdown metrics table of the report.

    A run shown in several tables (``fig5_pwlq`` is in ``fig5`` and ``fig8``) must show the same cells.
    """
    tables: dict[str, dict[str, str]] = {}
    header: list[str] | None = None
    for line in report.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")] if line.startswith("|") else None
        if cells is None:
            header = None
        elif cells[0] == "metric":
            header = cells[1:]
        elif header is not None and not set(cells[0]) <= set("-:"):
            for run, cell in zip(header, cells[1:]):
                previous = tables.setdefault(run, {}).setdefault(cells[0], cell)
                assert previous == cell, (run, cells[0], previous, cell)
    return tables


def _value(cell: str) -> Any:
    if cell == "null":
        return None
    if cell in ("true", "false"):
        return cell == "true"
    return float(cell)


def _assert_table_equals(table: dict[str, str], metrics: dict[str, Any]) -> None:
    for key in (*METRIC_KEYS, *EXTRA_KEYS):
        if key in TIMING_KEYS:  # wall-clock time of each step: differs between any two runs
            continue
        cell, expected = _value(table[key]), metrics[key]
        if expected is None or isinstance(expected, bool):
            assert cell == expected, key
        else:
            assert cell == pytest.approx(expected, rel=1e-5, abs=1e-12), key


def _expected_figures(document: dict[str, Any]) -> set[str]:
    ok = {key for key, run in document["runs"].items() if run["error"] is None}
    plan = plan_runs(quick=True)
    names = {f"{key}.png" for key in ok
             if key.startswith(("fig4_", "fig5_", "fig6_", "low_mu_", "dist_empc_")) or key == "fig8_pi"}
    overlays = {"fig4_comparison": [r.key for r in plan["fig4"]],
                "fig5_comparison": ["fig5_pwlq", "fig5_pwlq_paper_ct"],
                "fig6_comparison": ["fig6_pwlq", "fig6_pwlq_paper_ct"],
                "fig8_comparison": [r.key for r in plan["fig8"]],
                "low_mu_comparison": [r.key for r in plan["low_mu"]],
                "disturbance_comparison": [r.key for r in plan["disturbance"] if r.controller != "pwlq"],
                "disturbance_pwlq": [r.key for r in plan["disturbance"] if r.controller == "pwlq"]}
    names |= {f"{name}.png" for name, keys in overlays.items() if len(ok.intersection(keys)) >= 2}
    return names


def test_every_expected_file_is_written(quick_run: Path) -> None:
    document = _document(quick_run)
    expected = _expected_figures(document)
    written = {p.name for p in quick_run.glob("*.png")}
    assert expected <= written, sorted(expected - written)
    assert (quick_run / "REPORT.md").is_file()
    # the runs that need no optional strategy always succeed
    for key in ("fig5_pwlq", "fig5_pwlq_paper_ct", "fig5_pwlq_paper_100hz", "fig6_pwlq", "fig8_pi",
                "low_mu_pwlq", "low_mu_pwlq_integral", "dist_pwlq_plus10", "dist_pwlq_minus10"):
        assert document["runs"][key]["error"] is None, key


def test_figures_are_valid_small_images(quick_run: Path) -> None:
    for path in quick_run.glob("*.png"):
        assert path.read_bytes()[:8] == PNG_SIGNATURE, path.name
        with Image.open(path) as image:
            image.verify()
        with Image.open(path) as image:
            width, height = image.size
            assert width >= 400 and height >= 400, path.name
            assert len(set(np.asarray(image.convert("L")).ravel()[::97])) > 3, path.name  # not blank
        assert path.stat().st_size < 300_000, path.name


def test_report_has_metrics_tables_and_one_evidence_line_per_claim(quick_run: Path) -> None:
    report = (quick_run / "REPORT.md").read_text()
    for key in METRIC_KEYS:
        assert re.search(rf"^\| {key} \|", report, re.MULTILINE), key
    lines = report.splitlines()
    for claim_id, *_ in CLAIMS:
        index = [k for k, line in enumerate(lines) if line.startswith(f"- **[{claim_id}]**")]
        assert len(index) == 1, claim_id
        verdict, evidence = lines[index[0] + 1], lines[index[0] + 2]
        assert re.match(r"\s+- verdict: \*\*(supported|contradicted|partly supported|"
                        r"not available in this build|not run|run failed)\*\*", verdict), verdict
        assert evidence.strip().startswith("- evidence: ") and re.search(r"\d", evidence), claim_id
    assert re.search(r"^- date: \d{4}-\d\d-\d\d \d\d:\d\d:\d\d UTC", report, re.MULTILINE)
    assert re.search(r"^- package: clutch_ros \S+, git ", report, re.MULTILINE)
    assert re.search(r"^- machine: \S", report, re.MULTILINE)


def test_report_numbers_equal_recomputed_runs(quick_run: Path) -> None:
    tables = _tables((quick_run / "REPORT.md").read_text())
    pwlq = simulate(controller="pwlq", plant=DrivelineParams(clutch_mu=0.2), duration=QUICK.launch)
    _assert_table_equals(tables["fig5_pwlq"], launch_metrics(pwlq))
    pi = simulate(controller="pi", plant=DrivelineParams(clutch_mu=0.2), duration=QUICK.launch)
    _assert_table_equals(tables["fig8_pi"], launch_metrics(pi))
    continuous = continuous_reference(plant=DrivelineParams(clutch_mu=0.4), duration=QUICK.continuous)
    _assert_table_equals(tables["fig6_pwlq_paper_ct"], launch_metrics(continuous))


def test_spectral_radius_is_computed(quick_run: Path) -> None:
    """The 100 Hz radius in the report equals the one of the ZOH slip loop computed here from the gains file."""
    report = (quick_run / "REPORT.md").read_text()
    match = re.search(r"^\| published slip L_1, ZOH \| 100 Hz \| (\S+) \|", report, re.MULTILINE)
    assert match
    gains = json.loads((Path(__file__).resolve().parent.parent / "clutch_ros" / "data" / "pwlq_paper.json")
                       .read_text())["gains"]["slip"]
    model = pwlq_model(DrivelineParams(), 0.01)
    radius = max(abs(np.linalg.eigvals(model.slip.A + model.slip.B @ np.asarray(gains)[:, :4])))
    assert float(match.group(1)) == pytest.approx(radius, rel=1e-5)
    verdict = re.search(r"\*\*\[unstable-100hz\]\*\*.*\n\s+- verdict: \*\*(\w+)", report)
    assert verdict and verdict.group(1) == ("supported" if radius > 1.0 else "contradicted")


def test_verdicts_follow_the_measured_numbers(quick_run: Path) -> None:
    document = _document(quick_run)
    verdicts = {c["claim_id"]: c["verdict"] for c in document["claims"]}
    runs = document["runs"]
    plain, integral = runs["low_mu_pwlq"]["metrics"], runs["low_mu_pwlq_integral"]["metrics"]
    expected = {(True, True): "supported", (False, False): "contradicted"}.get(
        (plain["lockup_time_s"] is None, integral["lockup_time_s"] is not None), "partly supported")
    assert verdicts["low-mu"] == expected
    if runs["fig4_empc_n2"]["error"] is not None:
        assert runs["fig4_empc_n2"]["error"].startswith("not available in this build")
        for claim_id in ("fig4-lockup", "fig4-stages", "fig4-regions", "compute"):
            assert verdicts[claim_id] == "not available in this build", claim_id


def test_only_selects_experiments(tmp_path: Path) -> None:
    assert cli_main(["paper", "--out", str(tmp_path), "--quick", "--only", "fig8,stability"]) == 0
    document = _document(tmp_path)
    assert document["experiments"] == ["fig8", "stability"]
    assert set(document["runs"]) == {r.key for r in plan_runs(quick=True)["fig8"]}
    assert {p.name for p in tmp_path.glob("*.png")} == {"fig8_pi.png", "fig8_comparison.png"}
    verdicts = {c["claim_id"]: c["verdict"] for c in document["claims"]}
    for claim_id in ("fig4-lockup", "fig4-horizon", "fig6-earlier", "low-mu", "disturbance"):
        assert verdicts[claim_id] == "not run", claim_id
    assert verdicts["unstable-100hz"] != "not run"


def test_bad_selection_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["paper", "--out", str(tmp_path), "--only", "fig5,fig7"]) == 2
    assert "'fig7'" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_continuous_reference_obeys_the_shaft_law_and_closes_at_the_slow_pole() -> None:
    plant = DrivelineParams(clutch_mu=0.2)
    trace = continuous_reference(plant=plant, duration=3.0)
    twist = trace.clutch_speed / plant.gear_ratio - trace.wheel_speed
    # T_s' = k_s (w_c/i - w_v): shaft torque increments against the trapezoid of the twist rate
    increments = np.diff(trace.shaft_torque)
    predicted = plant.shaft_stiffness * 0.5 * (twist[1:] + twist[:-1]) * np.diff(trace.time)
    np.testing.assert_allclose(increments, predicted, atol=0.01 * np.max(np.abs(increments)))
    # the slip closes at the slowest pole of A_1 + B_1 L_1 (published gains, continuous time)
    gains = json.loads((Path(__file__).resolve().parent.parent / "clutch_ros" / "data" / "pwlq_paper.json")
                       .read_text())["gains"]["slip"]
    model = pwlq_model(plant)
    slowest = max(np.linalg.eigvals(model.slip.A + model.slip.B @ np.asarray(gains)[:, :4]).real)
    window = (trace.time >= 1.5) & (trace.time <= 3.0)
    rate = np.polyfit(trace.time[window], np.log(trace.slip_speed[window]), 1)[0]
    assert rate == pytest.approx(slowest, rel=0.1)
    assert not trace.locked.any() and np.isnan(trace.compute_time_us).all()  # no lock-up within 3 s; no step timing


def test_continuous_reference_refuses_what_it_cannot_run() -> None:
    from clutch_ros.core.params import ParameterError

    with pytest.raises(ParameterError, match="pi"):
        continuous_reference(controller="pi", plant=DrivelineParams(), duration=0.1)
    with pytest.raises(ParameterError, match="step"):
        continuous_reference(plant=DrivelineParams(), duration=0.1, step=3e-4)
