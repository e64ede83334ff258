"""Benchmark: the wall-clock targets of the ROS stack, checked on this machine.

The tests check what a loaded machine meets (every sample, no rejected command,
paced playback); the targets below need an idle one, so they are measured here:

- real-time soak (``bench/ros.py --soak``, the plant on its 100 Hz deadline loop):
  median period error below 200 us, at most 1 % missed deadlines, no command
  rejected (a late one is), no fail-safe event without a stall of the machine itself;
- replay pacing (``clutch_ros replay``): a 1.99 s recording played at ``--rate 2``
  spans 0.995 s, and a lock-step recording (stamps 10 ms apart, log times 1 ms
  apart) played with ``--timing stamp`` spans 0.99 s, each within 0.15 s
  (first to last arrival at a subscriber in this process, median of the repetitions).

Run from the repository root:

    python bench/timing.py                            # soak 60 s, replay 3 x each
    python bench/timing.py --soak 20 --out /tmp/timing.json

The exit status is 1 when a target is missed. Nothing is left in the temp directory.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results" / "timing.json"

PERIOD_ERROR_P50_TARGET_US = 200.0
MISSED_DEADLINE_SHARE_TARGET = 0.01
REPLAY_TOLERANCE_S = 0.15


def soak(env: dict[str, str], seconds: float, controller: str, work: Path) -> dict[str, Any]:
    """The real-time soak of bench/ros.py (no lock-step runs, no waiter comparison) and its checks."""
    out = work / "ros.json"
    run = subprocess.run([sys.executable, str(ROOT / "bench" / "ros.py"), "--controller", controller,
                          "--lockstep-runs", "0", "--waiter-reps", "0", "--soak", str(seconds), "--out", str(out)],
                         capture_output=True, text=True, env=env, cwd=ROOT, timeout=seconds * 4 + 300)
    if run.returncode != 0:
        raise RuntimeError("bench/ros.py failed:\n" + run.stdout + run.stderr)
    rt = json.loads(out.read_text())["realtime"]
    p50 = float(rt["period_error_us"]["p50"])
    missed_share = rt["missed_deadlines"] / max(rt["samples"], 1)
    return {
        "seconds": seconds,
        "controller": controller,
        "samples": rt["samples"],
        "period_error_us": rt["period_error_us"],
        "missed_deadlines": rt["missed_deadlines"],
        "rejected_commands": rt["rejected_commands"],
        "round_trip_us": rt["round_trip_us"],
        "failsafe_events": rt["failsafe_events"],
        "failsafe_events_without_machine_stall": rt["failsafe_events_without_machine_stall"],
        "checks": {
            "period_error_p50_below_200_us": p50 < PERIOD_ERROR_P50_TARGET_US,
            "missed_deadlines_at_most_1_percent": missed_share <= MISSED_DEADLINE_SHARE_TARGET,
            "no_failsafe_without_machine_stall": rt["failsafe_events_without_machine_stall"] == 0,
            "no_rejected_commands": rt["rejected_commands"] == 0,
        },
    }


def _recording(path: Path, *, log_step_ns: int, samples: int) -> Path:
    """``samples`` joint states with stamps 10 ms apart and log times ``log_step_ns`` apart, and a pedal topic."""
    from clutch_ros.bag import BagWriter
    from clutch_ros.bag.convert import encoder

    state, pedal = encoder("sensor_msgs/msg/JointState"), encoder("std_msgs/msg/Float64")
    with BagWriter(path) as writer:
        writer.add_topic("/driveline/joint_states", "sensor_msgs/msg/JointState")
        writer.add_topic("/driver/pedal", "std_msgs/msg/Float64")
        for k in range(samples):
            ns = 10_000_000 * k
            stamp = {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}
            writer.write("/driveline/joint_states", state({"header": {"stamp": stamp}, "name": ["engine"],
                                                           "velocity": [float(k)]}), log_time_ns=log_step_ns * k)
            writer.write("/driver/pedal", pedal({"data": 0.5}), log_time_ns=log_step_ns * k + 1)
    return path


def _arrivals(bag: Path, args: list[str], env: dict[str, str], log: Path, expected: int) -> list[float]:
    """Monotonic arrival times of the replayed joint states at a subscriber in this process."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    context = Context()
    rclpy.init(context=context, args=[])
    arrivals: list[float] = []
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "clutch_ros", "replay", str(bag), "--topics",
                                 "/driveline/joint_states", "--wait-for-subscribers", "1", *args],
                                stdout=out, stderr=subprocess.STDOUT, env=env, cwd=ROOT, start_new_session=True)
    try:
        node = rclpy.create_node("timing_listener", context=context)
        node.create_subscription(JointState, "/driveline/joint_states", lambda _msg: arrivals.append(time.monotonic()),
                                 QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and len(arrivals) < expected and proc.poll() is None:
            executor.spin_once(timeout_sec=0.01)
        while time.monotonic() < deadline and len(arrivals) < expected:  # the last ones after the replay ended
            executor.spin_once(timeout_sec=0.01)
        node.destroy_node()
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait()
        rclpy.shutdown(context=context)
    if len(arrivals) != expected:
        raise RuntimeError(f"received {len(arrivals)} of {expected} replayed messages:\n" + log.read_text())
    return arrivals


def replay_pacing(env: dict[str, str], repetitions: int, work: Path) -> dict[str, Any]:
    """Arrival spans of the two replay cases, against their targets."""
    cases = {
        "rate_2": (_recording(work / "recorded", log_step_ns=10_000_000, samples=200), ["--rate", "2"], 1.99 / 2),
        "timing_stamp": (_recording(work / "lockstep", log_step_ns=1_000_000, samples=100), ["--timing", "stamp"],
                         0.99),
    }
    os.environ.update({k: v for k, v in env.items() if k.startswith("ROS_") or k == "RMW_IMPLEMENTATION"})
    out: dict[str, Any] = {}
    for name, (bag, args, target) in cases.items():
        expected = 200 if name == "rate_2" else 100
        spans = []
        for rep in range(repetitions):
            arrivals = _arrivals(bag, args, env, work / f"replay_{name}_{rep}.log", expected)
            spans.append(arrivals[-1] - arrivals[0])
        median = float(np.median(spans))
        out[name] = {"target_span_s": target, "spans_s": [round(s, 4) for s in spans], "median_span_s": median,
                     "tolerance_s": REPLAY_TOLERANCE_S, "meets_target": abs(median - target) <= REPLAY_TOLERANCE_S}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--soak", type=float, default=60.0, help="real-time soak length in s (0 skips it)")
    parser.add_argument("--controller", default="pi")
    parser.add_argument("--replay-repetitions", type=int, default=3, help="runs of each replay case (0 skips them)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)

    work = Path(tempfile.mkdtemp(prefix="clutch_ros_bench_"))
    env = os.environ.copy()
    env.update(ROS_DOMAIN_ID=str(random.randint(100, 200)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=str(work / "ros_log"), RMW_IMPLEMENTATION="rmw_fastrtps_cpp",
               PYTHONPATH=str(ROOT) + os.pathsep + env.get("PYTHONPATH", ""))
    result: dict[str, Any] = {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()},
        "load_average_start": [round(x, 2) for x in os.getloadavg()],
    }
    try:
        if args.replay_repetitions > 0:
            result["replay"] = replay_pacing(env, args.replay_repetitions, work)
            for name, r in result["replay"].items():
                print(f"replay {name}: median span {r['median_span_s']:.3f} s (target {r['target_span_s']:.3f} "
                      f"+/- {REPLAY_TOLERANCE_S} s): {'meets' if r['meets_target'] else 'MISSES'}", flush=True)
        if args.soak > 0:
            result["realtime"] = soak(env, args.soak, args.controller, work)
            rt = result["realtime"]
            print(f"real time, {args.soak:.0f} s: period error p50 {rt['period_error_us']['p50']:.0f} us, "
                  f"missed deadlines {rt['missed_deadlines']} of {rt['samples']}, "
                  f"checks {rt['checks']}", flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    result["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    checks = [r["meets_target"] for r in result.get("replay", {}).values()]
    checks += list(result.get("realtime", {}).get("checks", {}).values())
    result["all_targets_met"] = all(checks)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0 if result["all_targets_met"] else 1


if __name__ == "__main__":
    sys.exit(main())
