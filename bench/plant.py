"""Benchmark: how fast is the driveline plant?

Sections, each a function that returns a dict of figures; ``main()`` runs the
chosen ones and merges their results into ``bench/results/plant.json`` (other
sections already in the file are kept):

* ``core``: the plant core without ROS. The step time (median and p99 in us
  per 10 ms sample) of the reduced and the extended model over the open-loop
  launch, and the headless speed of a whole 3 s open-loop launch (reset, command
  profile and 300 steps) as a multiple of real time, median of several runs.
  Target: the reduced core at >= 300x real time.
* ``batch``: 1000 reduced launches stepped together by ``DrivelineBatch``.
* ``node``: the real-time plant node (``mode:=realtime``, open loop) for 60 s:
  the lateness of every sample against its absolute deadline as the node
  reports it (p50, p99, max), missed deadlines, and the period between
  arrivals at a subscriber in another process. Target: p99 lateness <= 0.5 ms.

    python bench/plant.py                    # every section
    python bench/plant.py --sections core --runs 30
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from a checkout
    sys.path.insert(0, str(ROOT))

from clutch_ros.core.params import DrivelineParams  # noqa: E402
from clutch_ros.plant.driveline import Driveline, DrivelineBatch, open_loop_profile  # noqa: E402

RESULTS = ROOT / "bench" / "results" / "plant.json"
LAUNCH_DURATION = 3.0  # s
REAL_TIME_TARGET = 300.0


def _launch_step_times(model: str, runs: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-step times (ns) of ``runs`` open-loop launches, and each launch's wall time (s)."""
    p = DrivelineParams(plant_model=model)
    plant = Driveline(p)
    n = round(LAUNCH_DURATION / p.sample_time)
    clock = time.perf_counter_ns
    steps = np.empty((runs, n), dtype=np.int64)
    walls = np.empty(runs)
    for r in range(runs):
        start = clock()
        s = plant.reset()
        for k in range(n):
            command = open_loop_profile(s.time)
            t0 = clock()
            s = plant.step(command)
            steps[r, k] = clock() - t0
        walls[r] = (clock() - start) * 1e-9
    assert s.locked, f"the {model} open-loop launch did not lock up"
    return steps, walls


def _headless_launch_walls(model: str, runs: int) -> np.ndarray:
    """Wall and CPU time (s) of whole 3 s launches without per-step timing: reset, profile, steps.

    The CPU time of the process leaves out the time other processes held the
    core, which the wall time includes on a shared machine.
    """
    p = DrivelineParams(plant_model=model)
    plant = Driveline(p)
    n = round(LAUNCH_DURATION / p.sample_time)
    walls = np.empty((runs, 2))
    for r in range(runs):
        start, cpu = time.perf_counter(), time.process_time()
        s = plant.reset()
        for _ in range(n):
            s = plant.step(open_loop_profile(s.time))
        walls[r] = time.perf_counter() - start, time.process_time() - cpu
    return walls


def section_core(*, runs: int = 20) -> dict[str, Any]:
    """Step time and headless launch speed of the reduced and the extended core."""
    out: dict[str, Any] = {"launch_duration_s": LAUNCH_DURATION, "runs": runs,
                           "real_time_target": REAL_TIME_TARGET}
    for model in ("reduced", "extended"):
        model_runs = runs if model == "reduced" else max(3, runs // 4)
        _headless_launch_walls(model, 2)  # warm up
        steps, _ = _launch_step_times(model, model_runs)
        times = _headless_launch_walls(model, model_runs)
        walls, cpu = times[:, 0], times[:, 1]
        median_wall = float(np.median(walls))
        out[model] = {
            "step_median_us": float(np.median(steps) * 1e-3),
            "step_p99_us": float(np.percentile(steps, 99) * 1e-3),
            "step_max_us": float(steps.max() * 1e-3),
            "launch_median_ms": median_wall * 1e3,
            "launch_min_ms": float(walls.min()) * 1e3,
            "real_time_factor_median": LAUNCH_DURATION / median_wall,
            "real_time_factor_best": LAUNCH_DURATION / float(walls.min()),
            "launch_cpu_median_ms": float(np.median(cpu)) * 1e3,
            "real_time_factor_cpu_median": LAUNCH_DURATION / float(np.median(cpu)),
            "runs": model_runs,
        }
    out["reduced_meets_target"] = out["reduced"]["real_time_factor_median"] >= REAL_TIME_TARGET
    out["load_average_1min"] = os.getloadavg()[0]
    return out


def print_core(result: dict[str, Any]) -> None:
    print(f"core: 3 s open-loop launch, median of {result['runs']} runs (extended: fewer)")
    for model in ("reduced", "extended"):
        r = result[model]
        print(f"  {model:9s} step {r['step_median_us']:7.1f} us median, {r['step_p99_us']:7.1f} us p99 per "
              f"10 ms sample; launch {r['launch_median_ms']:7.2f} ms = {r['real_time_factor_median']:6.0f}x "
              f"real time (best {r['real_time_factor_best']:.0f}x, "
              f"by CPU time {r['real_time_factor_cpu_median']:.0f}x)")
    ratio = result["extended"]["step_median_us"] / result["reduced"]["step_median_us"]
    verdict = "meets" if result["reduced_meets_target"] else "MISSES"
    print(f"  extended/reduced step time ratio {ratio:.1f}; reduced {verdict} the "
          f"{result['real_time_target']:.0f}x target (wall-clock median; 1-min load average "
          f"{result['load_average_1min']:.1f})")


def section_batch(*, runs: int = 20, launches: int = 1000) -> dict[str, Any]:
    """Headless speed of :class:`DrivelineBatch`: ``launches`` 3 s open-loop launches at once."""
    p = DrivelineParams()
    n = round(LAUNCH_DURATION / p.sample_time)
    commands = [open_loop_profile(k * p.sample_time) for k in range(n)]
    batch = DrivelineBatch(p, launches)
    walls = np.empty(max(3, runs // 5))
    for r in range(walls.size):
        start = time.perf_counter()
        batch.reset()
        for c in commands:
            s = batch.step(c.clutch_torque, c.engine_torque)
        walls[r] = time.perf_counter() - start
    assert bool(np.all(s.locked)), "every batch launch must lock up"
    median = float(np.median(walls))
    return {"launches": launches, "launch_duration_s": LAUNCH_DURATION, "runs": int(walls.size),
            "wall_median_s": median, "us_per_launch_sample": median / (launches * n) * 1e6,
            "real_time_factor_per_launch": LAUNCH_DURATION * launches / median}


def print_batch(result: dict[str, Any]) -> None:
    print(f"batch: {result['launches']} launches of {result['launch_duration_s']:.0f} s at once, median of "
          f"{result['runs']} runs: {result['wall_median_s']:.2f} s wall, {result['us_per_launch_sample']:.2f} us "
          f"per launch and sample = {result['real_time_factor_per_launch']:.0f}x real time per launch")


def section_node(*, runs: int = 20, seconds: float = 60.0) -> dict[str, Any]:
    """Period jitter of the real-time plant node over ``seconds`` of wall time."""
    import random
    import signal
    import subprocess
    import tempfile

    env = os.environ.copy()
    env.setdefault("ROS_DOMAIN_ID", str(random.randint(30, 200)))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="clutch_ros_bench_log_"))
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR")})
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from clutch_ros.ros.messages import DATA_QOS

    rclpy.init()
    probe = rclpy.create_node("bench_plant_probe")
    lateness: list[float] = []
    arrivals: list[int] = []
    last: dict[str, str] = {}

    def on_status(msg: DiagnosticArray) -> None:
        values = {kv.key: kv.value for kv in msg.status[0].values}
        lateness.append(float(values["deadline_error_us"]))
        last.update(values)

    probe.create_subscription(DiagnosticArray, "/driveline/status", on_status, DATA_QOS)
    probe.create_subscription(JointState, "/driveline/joint_states", lambda m: arrivals.append(time.monotonic_ns()),
                              DATA_QOS)
    plant = subprocess.Popen([sys.executable, "-m", "clutch_ros", "plant", "--ros-args", "-p", "mode:=realtime",
                              "-p", "open_loop:=true", "-p", f"duration:={seconds}", "-p", "wait_for_subscribers:=1"],
                             env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        while plant.poll() is None:
            rclpy.spin_once(probe, timeout_sec=0.05)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            rclpy.spin_once(probe, timeout_sec=0.05)
    finally:
        if plant.poll() is None:
            plant.send_signal(signal.SIGINT)
            plant.wait(timeout=10)
        probe.destroy_node()
        rclpy.try_shutdown()
    late = np.array(lateness[10:])
    periods = np.diff(np.array(arrivals[10:])) * 1e-3
    return {
        "seconds": seconds, "samples": int(late.size),
        "lateness_us": {"p50": float(np.percentile(late, 50)), "p99": float(np.percentile(late, 99)),
                        "max": float(late.max())},
        "arrival_period_us": {"p50": float(np.percentile(periods, 50)), "p1": float(np.percentile(periods, 1)),
                              "p99": float(np.percentile(periods, 99)), "max": float(periods.max())},
        "missed_deadlines": int(last.get("missed_deadlines", -1)),
        "p99_target_us": 500.0, "meets_target": bool(np.percentile(late, 99) <= 500.0),
        "load_average_1min": os.getloadavg()[0],
    }


def print_node(result: dict[str, Any]) -> None:
    late, period = result["lateness_us"], result["arrival_period_us"]
    print(f"real-time node, {result['seconds']:.0f} s: lateness p50 {late['p50']:.0f} us, p99 {late['p99']:.0f} us, "
          f"max {late['max']:.0f} us; missed deadlines {result['missed_deadlines']}; arrival period p1/p50/p99 "
          f"{period['p1']:.0f}/{period['p50']:.0f}/{period['p99']:.0f} us (load {result['load_average_1min']:.1f})")


SECTIONS: dict[str, tuple[Callable[..., dict[str, Any]], Callable[[dict[str, Any]], None]]] = {
    "core": (section_core, print_core),
    "batch": (section_batch, print_batch),
    "node": (section_node, print_node),
}
"""name -> (run, print); a new section adds one entry here."""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sections", nargs="+", choices=list(SECTIONS), default=list(SECTIONS))
    parser.add_argument("--runs", type=int, default=20, help="launches per measurement (core section)")
    parser.add_argument("--out", type=Path, default=RESULTS, help=f"JSON file to merge into (default {RESULTS})")
    args = parser.parse_args(argv)

    merged: dict[str, Any] = {}
    if args.out.exists():
        merged = json.loads(args.out.read_text())
    merged["machine"] = {"python": platform.python_version(), "cpus": os.cpu_count(),
                         "processor": platform.processor() or platform.machine(),
                         "system": platform.platform()}
    for name in args.sections:
        run, show = SECTIONS[name]
        result = run(runs=args.runs)
        result["measured_at"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        show(result)
        merged[name] = result
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(merged, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
