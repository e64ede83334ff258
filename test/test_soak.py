"""The 20-second version of the real-time soak benchmark (bench/ros.py), through the real nodes."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_realtime_stack_holds_its_deadlines_for_20_s(tmp_path):
    out = tmp_path / "ros.json"
    env = os.environ.copy()
    env["PYTHONPATH"] = str(ROOT)
    run = subprocess.run([sys.executable, str(ROOT / "bench" / "ros.py"), "--controller", "pi",
                          "--lockstep-runs", "0", "--waiter-reps", "0", "--soak", "20", "--out", str(out)],
                         capture_output=True, text=True, env=env, timeout=240, cwd=ROOT)
    assert run.returncode == 0, run.stdout + run.stderr
    rt = json.loads(out.read_text())["realtime"]
    assert rt["samples"] >= 1900
    # A command that arrives after a stall of the shared machine is rejected as late: none on an idle
    # machine (bench/timing.py's target), 112 of 6000 measured at load average 7-10 on 2 CPUs.
    assert rt["rejected_commands"] <= 0.05 * rt["samples"]
    # A shared host can take the CPUs away for longer than the command time-out; the plant then
    # rightly fails safe. Every such event must follow a stall the machine's sleepers saw too,
    # and they stay rare.
    assert rt["failsafe_events_without_machine_stall"] == 0, rt["failsafe"]
    assert rt["failsafe_events"] <= 3, rt["failsafe"]
    # Sanity bounds a loaded machine meets; the targets (p50 < 200 us, at most 1 % missed) are bench/timing.py's.
    assert rt["period_error_us"]["p50"] < 2000.0
    assert rt["missed_deadlines"] <= 0.1 * rt["samples"]
    assert rt["round_trip_us"]["n"] >= 1900 and rt["echo_round_trip_us"]["n"] >= 1900
    # Both round trips end at the middleware's receive time, on the same clock as their start.
    for key in ("round_trip_us", "echo_round_trip_us"):
        assert 50.0 < rt[key]["p50"] < 10_000.0, (key, rt[key])
    for node, growth in rt["rss_growth_kib"].items():
        assert growth < 4096, (node, growth)
