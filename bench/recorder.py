"""Benchmark: does the recorder keep up with every clutch_ros topic at 100 Hz?

Starts the real ``recorder`` node and a publisher as separate processes on a
private DDS domain. The publisher sends numbered samples on all nine topics at
``--rate`` for ``--duration`` seconds, then the recorder is stopped with
SIGINT. The bag is read back and compared with what was sent.

Reported: messages sent and recorded per topic (drops), receive latency
(MCAP log time minus the publisher's source timestamp, both system clock),
the recorder's CPU time and peak memory, and the bag size.

    python bench/recorder.py --duration 600          # the 10-minute run
    python bench/recorder.py --duration 30 --out bench/results/recorder_30s.json
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PUBLISHER = ROOT / "test" / "bag_publisher.py"


def _proc_stats(pid: int) -> tuple[float, int]:
    """CPU seconds (user + system) and peak resident memory (bytes) of a live process."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    cpu = (int(fields[11]) + int(fields[12])) / ticks
    peak = 0
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            peak = int(line.split()[1]) * 1024
    return cpu, peak


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=600.0, help="publishing time in s (default 600)")
    parser.add_argument("--rate", type=float, default=100.0, help="samples per second on every topic")
    parser.add_argument("--out", type=Path, help="write the results as JSON here")
    parser.add_argument("--keep", action="store_true", help="keep the bag and logs (printed path)")
    args = parser.parse_args(argv)

    work = Path(tempfile.mkdtemp(prefix="clutch_ros_bench_"))
    env = os.environ.copy()
    env.update(ROS_DOMAIN_ID=str(random.randint(100, 200)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=str(work / "ros_log"), RMW_IMPLEMENTATION="rmw_fastrtps_cpp",
               PYTHONPATH=str(ROOT) + os.pathsep + env.get("PYTHONPATH", ""))
    bag = work / "bench"
    count = int(round(args.duration * args.rate))

    def start(cmd: list[str], name: str) -> subprocess.Popen[bytes]:
        return subprocess.Popen(cmd, stdout=open(work / f"{name}.log", "wb"), stderr=subprocess.STDOUT,
                                env=env, start_new_session=True, cwd=ROOT)

    recorder = start([sys.executable, "-m", "clutch_ros", "recorder", "--ros-args", "-p", f"bag:={bag}",
                      "-p", "query_parameters:=false"], "recorder")
    publisher = start([sys.executable, str(PUBLISHER), str(work / "published.txt"), "--count", str(count),
                       "--rate", str(args.rate)], "publisher")
    cpu = peak = 0.0
    started = time.monotonic()
    try:
        while publisher.poll() is None:
            time.sleep(0.5)
            if recorder.poll() is not None:
                print("recorder ended early:\n" + (work / "recorder.log").read_text(), file=sys.stderr)
                return 1
            cpu, peak = _proc_stats(recorder.pid)
        wall = time.monotonic() - started
        cpu, peak = _proc_stats(recorder.pid)
        os.kill(recorder.pid, signal.SIGINT)
        recorder.wait(timeout=60)
    finally:
        for proc in (publisher, recorder):
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait()

    sys.path.insert(0, str(ROOT))
    from clutch_ros.bag import BagReader

    reader = BagReader(bag)
    sent = sum(1 for line in (work / "published.txt").read_text().splitlines() if line.strip())
    topics = reader.topics()
    latency = np.array([m.log_time_ns - m.publish_time_ns for m in reader.messages()], dtype=float) * 1e-3
    per_topic = {name: info.message_count for name, info in sorted(topics.items())}
    drops = {name: sent - n for name, n in per_topic.items()}
    size = sum(p.stat().st_size for p in bag.iterdir())
    result = {
        "duration_s": args.duration, "rate_hz": args.rate, "publisher_wall_s": round(wall, 2),
        "samples_sent_per_topic": sent, "topics": len(per_topic), "recorded_per_topic": per_topic,
        "drops_per_topic": drops, "total_drops": int(sum(drops.values())), "truncated": reader.truncated,
        "latency_us": {"median": float(np.median(latency)), "p99": float(np.percentile(latency, 99)),
                       "max": float(latency.max())},
        "recorder_cpu_s": round(cpu, 2), "recorder_cpu_percent": round(100.0 * cpu / max(wall, 1e-9), 1),
        "recorder_peak_rss_MB": round(peak / 2**20, 1), "bag_bytes": size,
        "bag_bytes_per_s": round(size / max(args.duration, 1e-9)),
    }
    print(json.dumps(result, indent=2))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    if args.keep:
        print(f"bag and logs kept in {work}", file=sys.stderr)
    else:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
    return 0 if result["total_drops"] == 0 and not reader.truncated else 1


if __name__ == "__main__":
    sys.exit(main())
