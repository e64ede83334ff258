"""Introspection during a real-time launch: participants that join, echo one message and leave, and parameter
service calls, each from a process of its own (as ``ros2 topic echo --once`` and ``ros2 service call`` are).

``python bench/introspection.py --echoes 20 --calls 20 [--hogs 2] [--out bench/results/introspection.json]``
runs ``clutch_ros launch --mode realtime`` and, once the plant runs, starts the visitors one after another;
then reads the bag (rosbags) and reports the plant's fail-safe events, the states without a command, the
missed deadlines and how far simulated time fell behind the wall clock.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ECHO = """
import sys, rclpy
from rclpy.qos import qos_profile_sensor_data
from geometry_msgs.msg import TwistStamped
rclpy.init()
node = rclpy.create_node('echo_once')
got = []
node.create_subscription(TwistStamped, '/vehicle/twist', got.append, 10)
end = __import__('time').monotonic() + 20
while not got and __import__('time').monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.1)
node.destroy_node(); rclpy.shutdown()
sys.exit(0 if got else 1)
"""

CALL = """
import sys, rclpy
from rcl_interfaces.srv import ListParameters
rclpy.init()
node = rclpy.create_node('param_call')
client = node.create_client(ListParameters, '/plant/list_parameters')
ok = client.wait_for_service(timeout_sec=20)
if ok:
    future = client.call_async(ListParameters.Request())
    rclpy.spin_until_future_complete(node, future, timeout_sec=20)
    ok = future.done()
node.destroy_node(); rclpy.shutdown()
sys.exit(0 if ok else 1)
"""

HOG = "while True: pass"


def read_bag(bag: Path) -> dict[str, object]:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    states: set[int] = set()
    commands: set[int] = set()
    last_status: dict[str, str] = {}
    wall: list[tuple[int, int]] = []
    with Reader(bag) as reader:
        for connection, log_ns, raw in reader.messages():
            if connection.topic not in ("/driveline/joint_states", "/clutch/command", "/driveline/status"):
                continue
            msg = typestore.deserialize_cdr(raw, connection.msgtype)
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            if connection.topic == "/driveline/joint_states":
                states.add(stamp)
                wall.append((stamp, log_ns))
            elif connection.topic == "/clutch/command":
                commands.add(stamp)
            else:
                last_status = {kv.key: kv.value for kv in msg.status[0].values}
    wall.sort()
    behind_s = 0.0
    if wall:
        start_sim, start_wall = wall[0]
        behind_s = max((w - start_wall) - (s - start_sim) for s, w in wall) * 1e-9
    return {"states": len(states), "unanswered_states": len(states - commands),
            "unanswered_fraction": round(len(states - commands) / max(len(states), 1), 4),
            "failsafe_events": int(last_status.get("failsafe_events", -1)),
            "rejected_commands": int(last_status.get("rejected_commands", -1)),
            "missed_deadlines": int(last_status.get("missed_deadlines", -1)),
            "sim_behind_wall_max_s": round(behind_s, 3)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--echoes", type=int, default=20)
    parser.add_argument("--calls", type=int, default=20)
    parser.add_argument("--hogs", type=int, default=0, help="CPU-bound processes beside the launch")
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--label", default="")
    parser.add_argument("--params-file", default="", help="passed to the launch")
    parser.add_argument("--stack-transports", default=None,
                        help="FASTDDS_BUILTIN_TRANSPORTS for the launch's nodes (default: the launch's own choice)")
    parser.add_argument("--visitor-transports", default=None,
                        help="FASTDDS_BUILTIN_TRANSPORTS for the visitors (default: Fast DDS's, SHM and UDPv4)")
    args = parser.parse_args(argv)
    env = os.environ.copy()
    env.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env.pop("FASTDDS_BUILTIN_TRANSPORTS", None)
    visitor_env = dict(env)
    if args.visitor_transports:
        visitor_env["FASTDDS_BUILTIN_TRANSPORTS"] = args.visitor_transports
    if args.stack_transports:
        env["FASTDDS_BUILTIN_TRANSPORTS"] = args.stack_transports
    work = Path(tempfile.mkdtemp(prefix="bench_introspection_"))
    bag = work / "bag"
    hogs = [subprocess.Popen([sys.executable, "-c", HOG]) for _ in range(args.hogs)]
    try:
        with open(work / "launch.log", "wb") as log:
            launch = subprocess.Popen([sys.executable, "-m", "clutch_ros", "launch", "--mode", "realtime",
                                       "--duration", str(args.duration), "--bag", str(bag), "--no-plot", "--json",
                                       *(["--params-file", args.params_file] if args.params_file else [])],
                                      stdout=log, stderr=subprocess.STDOUT, env=env)
        while launch.poll() is None and "launch starts" not in _text(bag / "logs" / "plant.log", work):
            time.sleep(0.2)
        visitors = [ECHO] * args.echoes + [CALL] * args.calls
        visitors = [v for pair in zip(visitors[: args.echoes], visitors[args.echoes:]) for v in pair] or visitors
        results = []
        for code in visitors:
            if launch.poll() is not None:
                break
            results.append(subprocess.run([sys.executable, "-c", code], env=visitor_env,
                                          capture_output=True).returncode)
        launch.wait()
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
    text = (work / "launch.log").read_text()
    summary = {"label": args.label, "stack_transports": args.stack_transports or "launch default",
               "visitor_transports": args.visitor_transports or "SHM+UDPv4", "params_file": args.params_file,
               "echoes": args.echoes, "calls": args.calls, "hogs": args.hogs,
               "duration_s": args.duration, "visitors_run": len(results), "visitors_ok": results.count(0),
               "launch_exit_code": launch.returncode, "load_average": os.getloadavg(), **read_bag(bag),
               "bag": str(bag)}
    print(json.dumps(summary))
    if launch.returncode != 0:
        print(text[-3000:], file=sys.stderr)
    if args.out:
        previous = json.loads(args.out.read_text()) if args.out.exists() else []
        args.out.write_text(json.dumps([*previous, summary], indent=1) + "\n")
    return 0


def _text(path: Path, work: Path) -> str:
    """The plant's log while the launch runs (the launcher keeps it in its temp directory until the end)."""
    for log in Path(tempfile.gettempdir()).glob("clutch_ros_launch_*/plant.log"):
        try:
            if log.stat().st_mtime > work.stat().st_mtime - 1:
                return log.read_text(errors="replace")
        except OSError:
            continue
    return path.read_text(errors="replace") if path.exists() else ""


if __name__ == "__main__":
    sys.exit(main())
