"""ROS stack benchmark: lock-step speed through four processes, and a real-time soak.

Run from the repository root:

    python bench/ros.py                       # lock-step 3 x 20 s, real-time soak 600 s, waiters 3 x 4
    python bench/ros.py --soak 20 --lockstep-runs 1 --waiter-reps 0 --out /tmp/ros.json   # the short CI version

Lock-step: recorder, reference, controller and plant as separate processes; the
plant's own wall-clock time for the launch gives the speed as a multiple of real
time (median of the runs).

Real time: the same four processes with the plant on its 100 Hz deadline loop,
and, in the same run, a minimal rclpy echo node that this process pings at
100 Hz. Reported: the plant's state-to-command round trip (p50, p99) against the
echo round trip, the plant's period error (lateness of each sample against its
absolute deadline, p50/p99/max), missed deadlines, fail-safe events, and the
resident memory growth of each node between the end of the warm-up and the end.
A sleeper thread on each CPU logs the stalls of the machine itself, and each
fail-safe event in the measured window is reported with the longest such stall
that led up to it.

Waiters, side by side in the same run (``--waiter-reps``, 0 skips it): the same
lock-step launch and a shorter real-time run with every node served by
clutch_ros's Spinner (``spinner``), by rclpy's SingleThreadedExecutor
(``single``), or by rclpy's EventsExecutor (``events``), and with each node
served as it is by default (``default``, runner.make_executor), repeated in
turn; medians over the repetitions, and ratios against Spinner. EventsExecutor
(rclpy 7.1.5) raises SystemError on a subscription whose callback takes the
message info, which the plant (its round trip) and the recorder (its
timestamps) need: in ``events`` those two stay on Spinner and only the
controller and the reference use it.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import random
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results" / "ros.json"
WAITERS = ("spinner", "single", "events", "default")
EVENTS_UNSUPPORTED = ("plant", "recorder")
"""The nodes with callbacks that take the message info, which EventsExecutor cannot deliver."""


def environment() -> dict[str, str]:
    env = os.environ.copy()
    env.setdefault("ROS_DOMAIN_ID", str(random.randint(30, 200)))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="clutch_ros_bench_log_"))
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


class Procs:
    """The node processes of one run; with ``waiter``, each node waits on that waiter (see :func:`node_main`)."""

    def __init__(self, env: dict[str, str], log_dir: Path, waiter: str | None = None) -> None:
        self.env, self.log_dir, self.waiter = env, log_dir, waiter
        self.procs: dict[str, subprocess.Popen[bytes]] = {}

    def start(self, name: str, *args: str, module: bool = True) -> subprocess.Popen[bytes]:
        if not module:
            cmd = [sys.executable, *args]
        elif self.waiter is None:
            cmd = [sys.executable, "-m", "clutch_ros", *args]
        else:
            cmd = [sys.executable, str(Path(__file__).resolve()), "--run-node", self.waiter, *args]
        with open(self.log_dir / f"{name}.log", "wb") as log:
            self.procs[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                                start_new_session=True, cwd=ROOT)
        return self.procs[name]

    def log(self, name: str) -> str:
        return (self.log_dir / f"{name}.log").read_text(errors="replace")

    def stop_all(self) -> None:
        for proc in reversed(list(self.procs.values())):
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def wait_for_nodes(node, names: set[str], timeout: float = 60.0) -> None:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if names <= set(node.get_node_names()):
            return
        time.sleep(0.1)
    raise RuntimeError(f"nodes {sorted(names - set(node.get_node_names()))} did not start")


def lockstep_run(env: dict[str, str], controller: str, duration: float, waiter: str | None = None) -> float:
    """Real-time factor of one lock-step launch through the four processes."""
    log_dir = Path(tempfile.mkdtemp(prefix="clutch_ros_bench_"))
    procs = Procs(env, log_dir, waiter)
    try:
        procs.start("recorder", "recorder", "--ros-args", "-p", f"bag:={log_dir / 'bag'}")
        procs.start("reference", "reference")
        procs.start("controller", "controller", "--ros-args", "-p", f"strategy:={controller}")
        time.sleep(1.0)
        plant = procs.start("plant", "plant", "--ros-args", "-p", "mode:=lockstep", "-p", f"duration:={duration}",
                            "-p", "wait_for_subscribers:=2", "-p", "command_timeout:=1.0")
        plant.wait(timeout=120 + 20 * duration)
        match = re.search(r"after ([0-9.]+) s wall clock", procs.log("plant"))
        if plant.returncode != 0 or match is None:
            raise RuntimeError(f"lock-step plant failed:\n{procs.log('plant')}")
        return duration / float(match.group(1))
    finally:
        procs.stop_all()


def node_main(waiter: str, args: list[str]) -> int:
    """Run ``clutch_ros ARGS...`` with the node served by ``waiter`` (one of :data:`WAITERS`)."""
    from clutch_ros import cli
    from clutch_ros.ros import runner

    if waiter not in WAITERS:
        raise SystemExit(f"unknown waiter {waiter!r}; choose from {', '.join(WAITERS)}")
    default = runner.make_executor

    def make_executor(node, *, message_info: bool = False, high_rate: bool = False):  # type: ignore[no-untyped-def]
        from rclpy.executors import SingleThreadedExecutor

        from clutch_ros.ros.spinner import Spinner

        if waiter == "default" or (waiter == "events" and not message_info):
            return default(node, message_info=message_info, high_rate=high_rate)
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        return executor if waiter == "single" else Spinner(node, executor)

    runner.make_executor = make_executor
    return cli.main(args)


def echo_main() -> int:
    """A minimal rclpy echo node: /bench/ping back on /bench/pong, nothing else."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import JointState

    from clutch_ros.ros.messages import DATA_QOS

    rclpy.init()
    node = rclpy.create_node("bench_echo")
    pub = node.create_publisher(JointState, "/bench/pong", DATA_QOS)
    node.create_subscription(JointState, "/bench/ping", pub.publish, DATA_QOS)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def percentiles(values: list[float] | np.ndarray) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max())}


class StallMonitor:
    """A separate process with a sleeper thread pinned to each CPU, logging every wake-up ``threshold_ms`` late or more.

    A host that takes the virtual machine's CPUs away stalls every process on
    them; the sleepers see the same gap, which tells such stalls apart from a
    slow control path. They run in a process of their own so that nothing
    the benchmark itself does (its garbage collector, above all) can hold them.
    """

    def __init__(self, threshold_ms: float = 20.0) -> None:
        self.threshold_ms = threshold_ms
        self.stalls: list[tuple[int, int, int]] = []  # (cpu, start, end) in CLOCK_MONOTONIC ns
        self._proc: subprocess.Popen[str] | None = None

    def __enter__(self) -> StallMonitor:
        self._proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--stall-monitor",
                                       str(self.threshold_ms)], stdout=subprocess.PIPE, text=True,
                                      start_new_session=True)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._proc is None:
            return
        self._proc.send_signal(signal.SIGINT)
        out, _ = self._proc.communicate(timeout=10)
        self.stalls = [tuple(s) for s in json.loads(out or "[]")]  # type: ignore[misc]

    def near(self, t_ns: int, before_ns: int) -> list[tuple[int, int, int]]:
        """The stalls that overlap the ``before_ns`` leading up to ``t_ns``."""
        return [s for s in self.stalls if s[2] >= t_ns - before_ns and s[1] <= t_ns]


def stall_monitor_main(threshold_ms: float, tick_s: float = 0.001) -> int:
    threshold_ns, tick_ns = round(threshold_ms * 1e6), round(tick_s * 1e9)
    stalls: list[tuple[int, int, int]] = []
    stop = threading.Event()

    def sleeper(cpu: int) -> None:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(threading.get_native_id(), {cpu})
        last = time.monotonic_ns()
        while not stop.is_set():
            time.sleep(tick_s)
            now = time.monotonic_ns()
            if now - last - tick_ns >= threshold_ns:
                stalls.append((cpu, last, now))
            last = now

    signals = {signal.SIGINT, signal.SIGTERM}
    signal.pthread_sigmask(signal.SIG_BLOCK, signals)  # the sleepers inherit the mask; sigwait takes them
    threads = [threading.Thread(target=sleeper, args=(cpu,), daemon=True) for cpu in sorted(os.sched_getaffinity(0))]
    for thread in threads:
        thread.start()
    try:
        signal.sigwait(signals)
    finally:
        stop.set()
        for thread in threads:
            thread.join()
        print(json.dumps(stalls))
    return 0


def soak(env: dict[str, str], controller: str, seconds: float, warmup: float = 10.0,
         waiter: str | None = None) -> dict[str, object]:
    """Real-time stack for ``seconds`` of wall time, with an echo node pinged in the same run."""
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION",
                                           "ROS_LOG_DIR")})
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from clutch_ros.core.params import PlantNodeParams
    from clutch_ros.ros.messages import DATA_QOS, received_wall_ns, stamp_ns

    log_dir = Path(tempfile.mkdtemp(prefix="clutch_ros_bench_"))
    procs = Procs(env, log_dir, waiter)
    context = Context()  # one per run: several runs share this process
    rclpy.init(context=context)
    node = rclpy.create_node("bench_probe", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    status: list[dict[str, str]] = []
    stamps: list[int] = []
    heard_ns: list[int] = []

    def on_status(msg: DiagnosticArray) -> None:
        heard_ns.append(time.monotonic_ns())
        stamps.append(stamp_ns(msg.header.stamp))
        status.append({kv.key: kv.value for kv in msg.status[0].values})

    node.create_subscription(DiagnosticArray, "/driveline/status", on_status, DATA_QOS)
    sent: dict[int, int] = {}
    echo_rtt: list[float] = []

    def on_pong(msg: JointState, info: dict[str, int]) -> None:
        # Measured like the plant's round trip: from publication to the middleware's receive time.
        key = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if key in sent:
            echo_rtt.append((received_wall_ns(info) - sent.pop(key)) * 1e-3)

    ping = node.create_publisher(JointState, "/bench/ping", DATA_QOS)
    node.create_subscription(JointState, "/bench/pong", on_pong, DATA_QOS)
    rss: dict[str, tuple[int, int]] = {}
    monitor = StallMonitor()
    try:
        monitor.__enter__()
        procs.start("echo", str(Path(__file__).resolve()), "--echo", module=False)
        procs.start("recorder", "recorder", "--ros-args", "-p", f"bag:={log_dir / 'bag'}")
        procs.start("reference", "reference")
        procs.start("controller", "controller", "--ros-args", "-p", f"strategy:={controller}")
        wait_for_nodes(node, {"bench_echo", "recorder", "reference", "controller"})
        plant = procs.start("plant", "plant", "--ros-args", "-p", "mode:=realtime",
                            "-p", f"duration:={seconds + warmup}", "-p", "wait_for_subscribers:=2")
        while not status:
            executor.spin_once(timeout_sec=0.05)
            if plant.poll() is not None:
                raise RuntimeError(procs.log("plant"))
        # Warm-up and end are simulation times of the plant's samples, so a probe that hears the
        # plant late still measures the same window.
        warm_ns, end_ns = round(warmup * 1e9), round((warmup + seconds - 1.0) * 1e9)
        next_ping = time.monotonic_ns()
        warm = False
        counter = 0
        while plant.poll() is None:
            now = time.monotonic_ns()
            if now >= next_ping:
                counter += 1
                msg = JointState()
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(counter, 1_000_000_000)
                msg.name, msg.velocity = ["ping"], [float(counter)]
                sent[counter] = time.time_ns()
                ping.publish(msg)
                next_ping += 10_000_000
            executor.spin_once(timeout_sec=max(0.0, (next_ping - time.monotonic_ns()) * 1e-9))
            if not warm and stamps[-1] >= warm_ns:
                warm = True
                warm_status = len(status)
                warm_echo = len(echo_rtt)
                rss = {name: (rss_kib(p.pid), 0) for name, p in procs.procs.items() if p.poll() is None}
            if warm and stamps[-1] >= end_ns and all(v[1] == 0 for v in rss.values()):
                rss = {name: (before, rss_kib(procs.procs[name].pid)) for name, (before, _) in rss.items()}
        end_spin = time.monotonic() + 0.5
        while time.monotonic() < end_spin:
            executor.spin_once(timeout_sec=0.05)
    finally:
        monitor.__exit__()
        procs.stop_all()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    measured = status[warm_status:]
    # Fail-safe events inside the measured window, each with the machine stalls that led up to it.
    timeout_ns = round(PlantNodeParams().command_timeout * 1e9)
    events = []
    for i in range(max(warm_status, 1), len(status)):
        if status[i]["failsafe"] == "true" and status[i - 1]["failsafe"] != "true":
            stalls = monitor.near(heard_ns[i], before_ns=10 * timeout_ns)
            events.append({"t_s": stamps[i] * 1e-9,
                           "machine_stall_ms": max(((e - b) * 1e-6 for _, b, e in stalls), default=0.0)})
    stall_ms = [(e - b) * 1e-6 for _, b, e in monitor.stalls]
    rtt = [float(s["round_trip_us"]) for s in measured]
    lateness = [float(s["deadline_error_us"]) for s in measured]
    rtt_stats, echo_stats = percentiles(rtt), percentiles(echo_rtt[warm_echo:])
    last = status[-1]
    return {
        "seconds": seconds,
        "samples": len(measured),
        "round_trip_us": rtt_stats,
        "echo_round_trip_us": echo_stats,
        "round_trip_p99_over_echo_p99": rtt_stats.get("p99", float("nan")) / echo_stats.get("p99", float("nan")),
        "round_trip_p50_over_echo_p50": rtt_stats.get("p50", float("nan")) / echo_stats.get("p50", float("nan")),
        "period_error_us": percentiles(lateness),
        "missed_deadlines": int(last["missed_deadlines"]),
        "failsafe_events": len(events),
        "failsafe_events_whole_run": int(last["failsafe_events"]),
        "failsafe": events,
        "failsafe_events_without_machine_stall": sum(e["machine_stall_ms"] < 0.5 * timeout_ns * 1e-6 for e in events),
        "machine_stalls": {"threshold_ms": monitor.threshold_ms, "count": len(stall_ms),
                           "max_ms": max(stall_ms, default=0.0)},
        "rejected_commands": int(last["rejected_commands"]),
        "rss_growth_kib": {name: after - before for name, (before, after) in rss.items()},
        "rss_kib_end": {name: after for name, (_, after) in rss.items()},
    }


WAITER_FIGURES = ("lockstep_real_time_factor", "round_trip_p50_us", "round_trip_p99_us", "period_error_p50_us",
                  "period_error_p99_us", "period_error_max_us", "missed_deadlines", "failsafe_events",
                  "echo_round_trip_p50_us")


def compare_waiters(env: dict[str, str], controller: str, reps: int, lockstep_duration: float, seconds: float,
                    warmup: float) -> dict[str, object]:
    """Each of :data:`WAITERS` in every node, in turn, ``reps`` times: medians and ratios against Spinner.

    The order of the waiters rotates from one repetition to the next, so that
    none always runs first (or last) on a machine whose load drifts.
    """
    runs: dict[str, dict[str, list[float]]] = {w: {k: [] for k in WAITER_FIGURES} for w in WAITERS}
    for rep in range(reps):
        for waiter in WAITERS[rep % len(WAITERS):] + WAITERS[:rep % len(WAITERS)]:
            figures = runs[waiter]
            figures["lockstep_real_time_factor"].append(lockstep_run(env, controller, lockstep_duration, waiter))
            rt = soak(env, controller, seconds, warmup=warmup, waiter=waiter)
            rtt, period, echo = rt["round_trip_us"], rt["period_error_us"], rt["echo_round_trip_us"]
            figures["round_trip_p50_us"].append(rtt["p50"])  # type: ignore[index]
            figures["round_trip_p99_us"].append(rtt["p99"])  # type: ignore[index]
            figures["period_error_p50_us"].append(period["p50"])  # type: ignore[index]
            figures["period_error_p99_us"].append(period["p99"])  # type: ignore[index]
            figures["period_error_max_us"].append(period["max"])  # type: ignore[index]
            figures["missed_deadlines"].append(rt["missed_deadlines"])  # type: ignore[arg-type]
            figures["failsafe_events"].append(rt["failsafe_events"])  # type: ignore[arg-type]
            figures["echo_round_trip_p50_us"].append(echo["p50"])  # type: ignore[index]
            print(f"  {waiter:8s} rep {rep + 1}: lock-step {figures['lockstep_real_time_factor'][-1]:.1f}x, "
                  f"round trip p50 {rtt['p50']:.0f} us, p99 {rtt['p99']:.0f} us, "  # type: ignore[index]
                  f"period error p99 {period['p99']:.0f} us, missed {rt['missed_deadlines']}", flush=True)
    medians = {w: {k: statistics.median(v) for k, v in figures.items()} for w, figures in runs.items()}
    ratios = {w: {k: (medians[w][k] / medians["spinner"][k] if medians["spinner"][k] else float("nan"))
                  for k in WAITER_FIGURES} for w in WAITERS}
    return {"repetitions": reps, "lockstep_duration_s": lockstep_duration, "realtime_seconds": seconds,
            "realtime_warmup_s": warmup, "events_executor_not_in": list(EVENTS_UNSUPPORTED),
            "runs": runs, "median": medians, "ratio_to_spinner": ratios}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--run-node"]:
        return node_main(argv[1], argv[2:])
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controller", default="pwlq")
    parser.add_argument("--lockstep-duration", type=float, default=20.0)
    parser.add_argument("--lockstep-runs", type=int, default=3)
    parser.add_argument("--soak", type=float, default=600.0, help="real-time soak length in s (0 skips it)")
    parser.add_argument("--waiter-reps", type=int, default=3,
                        help="repetitions of the side-by-side waiter runs (0 skips them)")
    parser.add_argument("--waiter-seconds", type=float, default=30.0, help="real-time length of each waiter run in s")
    parser.add_argument("--waiter-warmup", type=float, default=5.0, help="warm-up before each waiter run in s")
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--stall-monitor", type=float, metavar="MS", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.echo:
        return echo_main()
    if args.stall_monitor is not None:
        return stall_monitor_main(args.stall_monitor)
    env = environment()
    result: dict[str, object] = {
        "date": time.strftime("%Y-%m-%d"), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "load_average_start": os.getloadavg(), "controller": args.controller,
    }
    if args.lockstep_runs > 0:
        factors = [lockstep_run(env, args.controller, args.lockstep_duration) for _ in range(args.lockstep_runs)]
        result["lockstep"] = {"duration_s": args.lockstep_duration, "runs": factors,
                              "real_time_factor_median": statistics.median(factors)}
        print(f"lock-step through 4 processes: {statistics.median(factors):.1f}x real time "
              f"(runs {', '.join(f'{f:.1f}' for f in factors)})")
    if args.soak > 0:
        result["realtime"] = soak(env, args.controller, args.soak)
        rt = result["realtime"]
        print(f"real time, {args.soak:.0f} s: round trip p50 {rt['round_trip_us'].get('p50', float('nan')):.0f} us, "
              f"p99 {rt['round_trip_us'].get('p99', float('nan')):.0f} us; echo p50 "
              f"{rt['echo_round_trip_us'].get('p50', float('nan')):.0f} us, p99 "
              f"{rt['echo_round_trip_us'].get('p99', float('nan')):.0f} us; p99 ratio "
              f"{rt['round_trip_p99_over_echo_p99']:.2f}")
        period = rt["period_error_us"]
        print(f"  period error p50 {period.get('p50', float('nan')):.0f} us, p99 "
              f"{period.get('p99', float('nan')):.0f} us, max {period.get('max', float('nan')):.0f} us; "
              f"missed deadlines {rt['missed_deadlines']}; fail-safe events {rt['failsafe_events']} "
              f"({rt['failsafe_events_without_machine_stall']} without a machine stall; "
              f"{rt['machine_stalls']['count']} machine stalls, longest {rt['machine_stalls']['max_ms']:.0f} ms)")
        print(f"  RSS growth (KiB): {rt['rss_growth_kib']}")
    if args.waiter_reps > 0:
        print(f"waiters, {args.waiter_reps} repetitions:", flush=True)
        waiters = compare_waiters(env, args.controller, args.waiter_reps, args.lockstep_duration,
                                  args.waiter_seconds, args.waiter_warmup)
        result["waiters"] = waiters
        for waiter in WAITERS:
            m, r = waiters["median"][waiter], waiters["ratio_to_spinner"][waiter]  # type: ignore[index]
            print(f"  {waiter:8s} median: lock-step {m['lockstep_real_time_factor']:.1f}x "
                  f"({r['lockstep_real_time_factor']:.2f}), round trip p50 {m['round_trip_p50_us']:.0f} us "
                  f"({r['round_trip_p50_us']:.2f}), p99 {m['round_trip_p99_us']:.0f} us "
                  f"({r['round_trip_p99_us']:.2f}), "
                  f"period error p99 {m['period_error_p99_us']:.0f} us ({r['period_error_p99_us']:.2f}), "
                  f"missed deadlines {m['missed_deadlines']:.0f}")
    result["load_average_end"] = os.getloadavg()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
