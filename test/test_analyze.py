"""``clutch_ros analyze``: metrics of synthetic launches with known answers, figures, and bad bags."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from clutch_ros.analysis.analyze import main as analyze
from clutch_ros.analysis.metrics import launch_metrics
from clutch_ros.bag import BagWriter, write_trace
from clutch_ros.core.params import RPM
from clutch_ros.core.topics import TOPICS
from clutch_ros.core.trace import RunTrace

ENGINE = 1500 * RPM  # rad/s, held constant
LOCK_TIME = 1.0  # s, clutch speed reaches the engine speed linearly
SLIP_TORQUE = 100.0  # Nm while slipping
OFFSET = 3.0  # Nm, shaft torque minus reference


def synthetic(*, duration: float = 2.0, strategy: str = "pi") -> RunTrace:
    """A launch with closed-form metrics.

    w_e is constant, w_c = w_e t / t_lock until lock-up, T_c constant while
    slipping: the friction work is T_c w_e t_lock / 2. The vehicle accelerates
    at 1 m/s^2, the shaft torque sits OFFSET above the reference.
    """
    t = np.round(np.arange(0.0, duration + 1e-9, 0.01), 10)
    n = t.size
    clutch = np.minimum(ENGINE * t / LOCK_TIME, ENGINE)
    slipping = t < LOCK_TIME
    shaft = 200.0 * np.minimum(t, 1.0)
    compute = 10.0 + (np.arange(n) % 11)  # 10..20 us, median 15
    infeasible = np.zeros(n, dtype=bool)
    infeasible[[5, 6, 7, 50]] = True
    return RunTrace(
        time=t, engine_speed=np.full(n, ENGINE), clutch_speed=clutch, wheel_speed=clutch / 13.894,
        engine_torque=np.full(n, 80.0), clutch_torque=np.where(slipping, SLIP_TORQUE, 150.0), shaft_torque=shaft,
        clutch_demand=np.where(slipping, SLIP_TORQUE, 150.0), engine_request=np.full(n, 80.0),
        reference=shaft - OFFSET, reference_d1=np.where(t < 1.0, 200.0, 0.0), reference_d2=np.zeros(n),
        reference_d3=np.zeros(n), engine_launch_speed=np.full(n, ENGINE), pedal=np.full(n, 0.4),
        vehicle_speed=1.0 * t, vehicle_accel=np.ones(n), locked=~slipping,
        controller_mode=(~slipping).astype(int), controller_region=np.full(n, -1),
        compute_time_us=compute, infeasible=infeasible, fallback=np.zeros(n, dtype=bool),
        strategy=np.full(n, strategy, dtype=object))


@pytest.fixture
def bag(tmp_path: Path) -> Path:
    return write_trace(synthetic(), tmp_path / "synthetic")


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = analyze(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_metrics_of_a_synthetic_launch_match_the_closed_form(bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run(capsys, str(bag), "--json")
    assert code == 0, err
    m = json.loads(out)
    assert m["bag"] == str(bag)
    assert m["lockup_time_s"] == pytest.approx(LOCK_TIME, abs=1e-9)
    assert m["dissipated_energy_kJ"] == pytest.approx(SLIP_TORQUE * ENGINE * LOCK_TIME / 2 * 1e-3, rel=1e-9)
    assert m["min_engine_rpm"] == pytest.approx(1500.0, rel=1e-9)
    assert m["stalled"] is False
    assert m["max_accel_mps2"] == pytest.approx(1.0, rel=1e-9)
    assert m["max_abs_jerk_mps3"] == pytest.approx(0.0, abs=1e-6)
    assert m["ts_tracking_rms_Nm"] == pytest.approx(OFFSET, rel=1e-9)
    assert m["post_lock_ts_p2p_Nm"] == pytest.approx(0.0, abs=1e-9)
    assert m["compute_time_median_us"] == pytest.approx(15.0)
    assert m["infeasible_steps"] == 4 and m["fallback_steps"] == 0


def test_bag_path_and_in_memory_trace_give_the_same_metrics(bag: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, str(bag), "--json")
    assert code == 0
    from_bag = json.loads(out)
    direct = launch_metrics(synthetic())
    for key, value in direct.items():
        if isinstance(value, float):
            assert from_bag[key] == pytest.approx(value, rel=1e-12, abs=1e-12), key
        else:
            assert from_bag[key] == value, key


def test_several_bags_side_by_side_with_figures_and_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    first = write_trace(synthetic(), tmp_path / "first")
    second = write_trace(synthetic(duration=1.5, strategy="mpc"), tmp_path / "second")
    plot, table = tmp_path / "fig" / "launch.png", tmp_path / "metrics.csv"
    code, out, err = run(capsys, str(first), str(second), "--plot", str(plot), "--csv", str(table))
    assert code == 0, err
    header = out.splitlines()[0].split()
    assert header == ["metric", "first", "second"]
    duration_row = next(line.split() for line in out.splitlines() if line.startswith("duration_s"))
    assert [float(v) for v in duration_row[1:]] == pytest.approx([2.0, 1.5])
    for png in (plot, tmp_path / "fig" / "launch_first.png", tmp_path / "fig" / "launch_second.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000, png
    rows = list(csv.DictReader(table.open()))
    assert [Path(r["bag"]).name for r in rows] == ["first", "second"]
    assert float(rows[1]["duration_s"]) == pytest.approx(1.5)
    code, out, _ = run(capsys, str(first), str(second), "--json")
    assert [Path(o["bag"]).name for o in json.loads(out)] == ["first", "second"]


def test_samples_csv_round_trips_the_trace(bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "samples.csv"
    assert run(capsys, str(bag), "--samples-csv", str(out))[0] == 0
    import pandas

    frame = pandas.read_csv(out, index_col="time")
    expected = synthetic()
    np.testing.assert_allclose(frame.index.to_numpy(), expected.time, atol=1e-12)
    np.testing.assert_allclose(frame["clutch_speed"].to_numpy(), expected.clutch_speed, rtol=1e-12)
    assert list(frame["strategy"].unique()) == ["pi"]


# ------------------------------------------------------------------------------ bad bags
def assert_refused(capsys: pytest.CaptureFixture[str], path: Path, *needles: str) -> str:
    code, out, err = run(capsys, str(path))
    assert code == 1
    assert out == ""
    assert "Traceback" not in err and str(path) in err
    for needle in needles:
        assert needle in err, err
    assert len(err.strip().splitlines()) == 1
    return err


def test_missing_path(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert_refused(capsys, tmp_path / "nowhere", "no bag at")


def test_empty_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "empty.mcap"
    path.write_bytes(b"")
    assert_refused(capsys, path, "is empty")


def test_directory_without_mcap(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "dir").mkdir()
    assert_refused(capsys, tmp_path / "dir", "no .mcap file")


def test_not_mcap(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "noise.mcap"
    path.write_bytes(np.random.default_rng(1).bytes(4096))
    assert_refused(capsys, path, "not an MCAP file")


def test_bag_without_messages(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with BagWriter(tmp_path / "silent") as writer:
        for t in TOPICS:
            writer.add_topic(t.name, t.type)
    assert_refused(capsys, tmp_path / "silent", "holds no messages")


@pytest.mark.parametrize("missing", ["/driveline/reference", "/clutch/command", "/driveline/joint_states"])
def test_bag_missing_a_topic(missing: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_trace(synthetic(), tmp_path / "partial", topics=[t.name for t in TOPICS if t.name != missing])
    err = assert_refused(capsys, path, f"lacks {missing}")
    assert "/vehicle/twist" in err  # says what the bag does hold


def test_truncated_bag_refused_then_analysed_on_request(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    source = write_trace(synthetic(duration=20.0), tmp_path / "long")
    data = (source / "long_0.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.7)])
    assert_refused(capsys, cut, "truncated", "--allow-truncated")
    code, out, err = run(capsys, str(cut), "--json", "--allow-truncated")
    assert code == 0 and "truncated" in err
    m = json.loads(out)
    assert 0.0 < m["duration_s"] < 20.0


def test_corrupt_chunk(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    source = write_trace(synthetic(duration=20.0), tmp_path / "long")
    data = bytearray((source / "long_0.mcap").read_bytes())
    with (source / "long_0.mcap").open("rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) >= 2
    middle = chunks[1].chunk_start_offset + chunks[1].chunk_length // 2
    data[middle:middle + 64] = bytes(64)  # zero a stretch inside the compressed data of the second chunk
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bytes(data))
    assert_refused(capsys, broken, "truncated", "unreadable record")


def test_json_has_no_nan(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    never_locks = synthetic()
    never = RunTrace(**{name: getattr(never_locks, name) for name in never_locks.array_fields()
                        if name not in ("clutch_speed", "locked")},
                     clutch_speed=0.5 * never_locks.clutch_speed)
    path = write_trace(never, tmp_path / "slipping")
    code, out, _ = run(capsys, str(path), "--json")
    assert code == 0
    m = json.loads(out)
    assert m["lockup_time_s"] is None and m["post_lock_ts_p2p_Nm"] is None
    assert all(not (isinstance(v, float) and math.isnan(v)) for v in m.values())


SAMPLES = sorted(p for p in (Path(__file__).parents[1] / "bags" / "samples").glob("*") if p.is_dir())


@pytest.mark.parametrize("sample", SAMPLES, ids=[p.name for p in SAMPLES])
def test_sample_bags_open_in_both_readers_and_analyse(sample: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from rosbags.rosbag2 import Reader as RosbagsReader

    from clutch_ros.bag import BagReader

    ours = BagReader(sample)
    assert not ours.truncated
    with RosbagsReader(sample) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == \
            {name: info.message_count for name, info in ours.topics().items()}
    code, out, err = run(capsys, str(sample), "--json")
    assert code == 0, err
    m = json.loads(out)
    assert m["duration_s"] == pytest.approx(3.0, abs=0.011)
    assert m["compute_time_median_us"] is not None
