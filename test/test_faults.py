"""The real multi-process stack under faults: a killed controller, a cut network link, garbage input."""

from __future__ import annotations

import math
import os
import random
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from clutch_ros.bag.reader import BagReader
from clutch_ros.ros import messages

pytestmark = [pytest.mark.ros, pytest.mark.slow]

SAMPLE_NS = 10_000_000


def read_bag(path: Path) -> dict[str, list]:
    """Per topic, (stamp, message) pairs read back from the recorder's bag."""
    topics: dict[str, list] = {}
    for record, msg in BagReader(path).decoded():
        stamp = messages.stamp_ns(msg.clock) if hasattr(msg, "clock") else (
            messages.stamp_ns(msg.header.stamp) if hasattr(msg, "header") else record.log_time_ns)
        topics.setdefault(record.topic, []).append((stamp, msg))
    return topics


def plant_status(topics: dict[str, list]) -> tuple[np.ndarray, list[dict[str, str]]]:
    stamps, values = [], []
    for stamp, msg in topics["/driveline/status"]:
        stamps.append(stamp)
        values.append({kv.key: kv.value for kv in msg.status[0].values})
    return np.array(stamps), values


def command_stamps(topics: dict[str, list]) -> np.ndarray:
    return np.array(sorted(stamp for stamp, _ in topics.get("/clutch/command", [])))


def wait_for_nodes(ros_peer, names: set[str], timeout: float = 60.0) -> None:  # type: ignore[no-untyped-def]
    assert ros_peer.spin_until(lambda: names <= set(ros_peer.node.get_node_names()), timeout), \
        sorted(names - set(ros_peer.node.get_node_names()))


def wait_for_log(proc, text: str, timeout: float) -> None:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if text in proc.output():
            return
        assert proc.alive(), proc.output()
        time.sleep(0.02)
    raise AssertionError(f"{proc.name} never logged {text!r}:\n{proc.output()}")


def test_killed_controller_trips_the_failsafe_and_a_restarted_one_takes_over(nodes, ros_peer, tmp_path):
    bag = tmp_path / "bag"
    recorder = nodes.start("recorder", "--ros-args", "-p", f"bag:={bag}", name="recorder")
    nodes.start("reference", name="reference")
    controller = nodes.start("controller", "--ros-args", "-p", "strategy:=pi", name="controller-1")
    wait_for_nodes(ros_peer, {"recorder", "reference", "controller"})
    plant = nodes.start("plant", "--ros-args", "-p", "mode:=realtime", "-p", "duration:=10.0",
                        "-p", "wait_for_subscribers:=2", name="plant")
    wait_for_log(plant, "launch starts", timeout=60.0)
    wait_until_controlled(plant, timeout=30.0)
    time.sleep(1.0)
    controller.kill()  # SIGKILL: no goodbye, no last command
    time.sleep(0.5)
    replacement = nodes.start("controller", "--ros-args", "-p", "strategy:=pi", name="controller-2")
    assert plant.wait(60) == 0, plant.output()
    for proc in (replacement, nodes.started[1], recorder):
        assert proc.stop() == 0, proc.output()

    topics = read_bag(bag)
    stamps, status = plant_status(topics)
    failsafe = np.array([s["failsafe"] == "true" for s in status])
    demand = np.array([float(s["clutch_demand"]) for s in status])
    commands = command_stamps(topics)
    gap = np.argmax(np.diff(commands))
    last_before, first_after = commands[gap], commands[gap + 1]
    assert first_after - last_before > 500_000_000, "the kill must leave a gap in the commands"
    onset = stamps[failsafe & (stamps > last_before)][0]
    assert onset - last_before <= 50_000_000 + 2 * SAMPLE_NS, (onset - last_before) * 1e-6
    # The plant may hear the replacement a few samples before the recorder discovers it, so the
    # recovery is read from the plant's own status, not from the first recorded command.
    recovered = stamps[~failsafe & (stamps > onset)][0]
    assert recovered >= last_before + 500_000_000, (last_before, recovered, first_after)
    during = (stamps > onset + 300_000_000) & (stamps < recovered)
    assert np.all(failsafe[during]) and np.all(demand[during] == 0.0), "the clutch must be open"
    # A cold process answers its first states late (the plant rejects those as late), then keeps up:
    # the replacement takes over well before the end and keeps control. A stall of the shared
    # machine longer than the time-out can still trip the fail-safe for a few samples afterwards.
    assert stamps[-1] - recovered > 1_500_000_000, "the restarted controller must take over well before the end"
    after = stamps >= recovered
    assert failsafe[after].mean() < 0.05, ("the replacement must keep control", failsafe[after].sum())
    assert not failsafe[-1], "the launch must end under control"
    assert "fail-safe opens the clutch" in plant.output() and "valid commands again" in plant.output()
    # The recorder kept every sample the plant published: 0 .. 10 s at 100 Hz, each stamp once, but
    # for sample 0, which the plant offers again each time-out until the controller has answered it.
    state_stamps = [s for s, _ in topics["/driveline/joint_states"]]
    first = state_stamps.count(0)
    assert state_stamps == [0] * first + list(range(SAMPLE_NS, 10_000_000_001, SAMPLE_NS)), state_stamps[:first + 3]
    assert [s for s, _ in topics["/clock"]] == state_stamps


def controlled(log: str) -> bool:
    """The plant log shows commands arriving: control established, and no fail-safe since the last recovery."""
    if "under control from" not in log:
        return False
    return log.rfind("fail-safe opens the clutch") < max(log.rfind("valid commands again"),
                                                         log.rfind("under control from"))


def wait_until_controlled(proc, timeout: float) -> None:  # type: ignore[no-untyped-def]
    """Wait until the plant's log shows valid commands arriving (start-up is over)."""
    end = time.monotonic() + timeout
    while not controlled(proc.output()):
        assert proc.alive() and time.monotonic() < end, proc.output()
        time.sleep(0.02)


def _netns_available() -> str:
    if os.geteuid() != 0 or shutil.which("ip") is None:
        return "network namespaces need root and iproute2"
    probe = f"crprobe{os.getpid() % 10000}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True)
    if made.returncode != 0:
        return f"cannot create a network namespace: {made.stderr.decode().strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return ""


UDP_ONLY_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>udp_only</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="udp_only" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>udp_only</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""
"""A Fast DDS profile with UDPv4 as the only transport: what two real hosts have between them."""


class TwoHosts:
    """Two network namespaces joined by a veth pair, with private addresses of their own."""

    def __init__(self) -> None:
        tag = os.getpid() % 10000
        self.a, self.b = f"cra{tag}", f"crb{tag}"
        self.veth_a, self.veth_b = f"cva{tag}", f"cvb{tag}"
        self.addr_a, self.addr_b = "10.231.7.1", "10.231.7.2"
        for cmd in (["netns", "add", self.a], ["netns", "add", self.b],
                    ["link", "add", self.veth_a, "type", "veth", "peer", "name", self.veth_b],
                    ["link", "set", self.veth_a, "netns", self.a], ["link", "set", self.veth_b, "netns", self.b],
                    ["-n", self.a, "addr", "add", f"{self.addr_a}/24", "dev", self.veth_a],
                    ["-n", self.b, "addr", "add", f"{self.addr_b}/24", "dev", self.veth_b],
                    ["-n", self.a, "link", "set", "lo", "up"], ["-n", self.b, "link", "set", "lo", "up"],
                    ["-n", self.a, "link", "set", self.veth_a, "up"], ["-n", self.b, "link", "set", self.veth_b, "up"]):
            subprocess.run(["ip", *cmd], check=True, capture_output=True)

    def link(self, up: bool) -> None:
        subprocess.run(["ip", "-n", self.a, "link", "set", self.veth_a, "up" if up else "down"], check=True)

    def remove(self) -> None:
        for ns in (self.a, self.b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def test_plant_and_controller_on_two_hosts_survive_a_cut_link(tmp_path):
    reason = _netns_available()
    if reason:
        pytest.skip(reason)
    hosts = TwoHosts()
    procs: list[subprocess.Popen[bytes]] = []
    logs: dict[str, Path] = {}

    profile = tmp_path / "udp_only.xml"
    profile.write_text(UDP_ONLY_PROFILE)

    def start(ns: str, peer: str, name: str, *args: str) -> subprocess.Popen[bytes]:
        env = os.environ.copy()
        # Different hosts: no shared memory between them (both namespaces see the same
        # /dev/shm), discovery by unicast to the peer host.
        env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET", ROS_STATIC_PEERS=peer, FASTDDS_BUILTIN_TRANSPORTS="UDPv4",
                   FASTRTPS_DEFAULT_PROFILES_FILE=str(profile))
        logs[name] = tmp_path / f"{name}.log"
        # Each host also gets a /dev/shm of its own (ip netns exec runs in a new mount namespace),
        # so no shared-memory transport can bypass the link.
        proc = subprocess.Popen(["ip", "netns", "exec", ns, "sh", "-c",
                                 'mount -t tmpfs tmpfs /dev/shm && exec "$0" "$@"',
                                 sys.executable, "-m", "clutch_ros", *args],
                                stdout=open(logs[name], "w"),  # noqa: SIM115 - the child writes it until it ends
                                stderr=subprocess.STDOUT, env=env, start_new_session=True)
        procs.append(proc)
        return proc

    bag = tmp_path / "bag"
    try:
        recorder = start(hosts.a, hosts.addr_b, "recorder", "recorder", "--ros-args", "-p", f"bag:={bag}",
                         "-p", "query_parameters:=false")
        reference = start(hosts.b, hosts.addr_a, "reference", "reference")
        controller = start(hosts.b, hosts.addr_a, "controller", "controller", "--ros-args", "-p", "strategy:=pi")
        plant = start(hosts.a, hosts.addr_b, "plant", "plant", "--ros-args", "-p", "mode:=realtime",
                      "-p", "duration:=14.0", "-p", "wait_for_subscribers:=2")
        end = time.monotonic() + 90
        while "launch starts" not in logs["plant"].read_text():
            assert plant.poll() is None and time.monotonic() < end, logs["plant"].read_text()
            time.sleep(0.05)
        # Discovery across the hosts can take a moment: cut only once control runs over the link.
        while not controlled(logs["plant"].read_text()):
            assert plant.poll() is None and time.monotonic() < end, logs["plant"].read_text()
            time.sleep(0.05)
        time.sleep(1.5)
        hosts.link(up=False)
        time.sleep(1.5)
        hosts.link(up=True)
        assert plant.wait(timeout=90) == 0, logs["plant"].read_text()
        for proc in (controller, reference, recorder):
            proc.send_signal(2)
            assert proc.wait(timeout=20) == 0, logs
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        hosts.remove()

    topics = read_bag(bag)
    stamps, status = plant_status(topics)
    failsafe = np.array([s["failsafe"] == "true" for s in status])
    assert int(status[-1]["failsafe_events"]) >= 1
    # Control ran over the link before the cut (from the first sample without the fail-safe after
    # the start-up one), the fail-safe acted during the cut, and control resumed after it.
    first_failsafe = np.flatnonzero(failsafe)[0]
    if stamps[first_failsafe] < 200_000_000:  # commands still on their way at the start
        first_failsafe += np.flatnonzero(~failsafe[first_failsafe:])[0]
    else:
        first_failsafe = 0
    started = stamps[first_failsafe]
    assert not failsafe[(stamps >= started) & (stamps < started + 1_000_000_000)].any()
    after = stamps > started
    edges = np.flatnonzero(np.diff(np.concatenate(([0], (failsafe & after).astype(int), [0]))))
    intervals = [(stamps[a], stamps[b - 1]) for a, b in zip(edges[::2], edges[1::2])]
    cut_start, cut_end = max(intervals, key=lambda iv: iv[1] - iv[0])
    outage = (cut_end - cut_start) * 1e-9
    # Reliable topics repair the gap on the writers' heartbeat (Fast DDS default period 3 s)
    # and work through the queued samples, so control resumes seconds after the link is back.
    assert 1.0 < outage < 1.5 + 8.0, outage
    assert stamps[-1] - cut_end > 2_000_000_000, "control must resume well before the end"
    resumed = stamps > cut_end
    assert failsafe[resumed].mean() < 0.05, "after the link is back, control holds"
    print(f"fail-safe for {outage:.2f} s of simulated time around a 1.5 s cut; intervals {intervals}")
    log = logs["plant"].read_text()
    assert "fail-safe opens the clutch" in log and "valid commands again" in log


# -- garbage on every subscribed topic -------------------------------------------------------

def _wild(rng: random.Random) -> float:
    return rng.choice([math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0, -1.0, rng.uniform(-1e6, 1e6),
                       rng.uniform(0, 300)])


class Fuzzer:
    """Publishes garbage on every topic a clutch_ros node subscribes to, near the plant's current stamp."""

    def __init__(self, peer, seed: int = 7) -> None:  # type: ignore[no-untyped-def]
        node = peer.node
        self.rng = random.Random(seed)
        self.now_ns = 0
        self.sent = 0
        self.pubs = {
            "/clutch/command": node.create_publisher(JointState, "/clutch/command", messages.DATA_QOS),
            "/driveline/joint_states": node.create_publisher(JointState, "/driveline/joint_states", messages.DATA_QOS),
            "/driveline/reference": node.create_publisher(JointState, "/driveline/reference", messages.DATA_QOS),
            "/driveline/status": node.create_publisher(DiagnosticArray, "/driveline/status", messages.DATA_QOS),
            "/clock": node.create_publisher(Clock, "/clock", messages.DATA_QOS),
            "/driver/pedal": node.create_publisher(Float64, "/driver/pedal", messages.DATA_QOS),
        }
        node.create_subscription(JointState, "/driveline/joint_states", self._track, messages.DATA_QOS)

    def _track(self, msg: JointState) -> None:
        self.now_ns = max(self.now_ns, messages.stamp_ns(msg.header.stamp))

    def _stamp(self) -> int:
        rng = self.rng
        return max(0, rng.choice([self.now_ns, self.now_ns - SAMPLE_NS, self.now_ns + SAMPLE_NS, self.now_ns + 1234,
                                  self.now_ns - 5_000_000_000, self.now_ns + 50_000_000_000, 0,
                                  rng.randrange(0, 1 << 62)]))

    def _joint_state(self, names: list[str]) -> JointState:
        rng = self.rng
        msg = JointState()
        msg.header.stamp = messages.time_msg(self._stamp())
        msg.name = rng.choice([names, names[::-1], ["bogus"] * len(names), names[:1], [], names + ["extra"]])
        n = rng.choice([len(msg.name), len(msg.name), 0, 1, 7])
        msg.position = [_wild(rng) for _ in range(n)]
        msg.velocity = [_wild(rng) for _ in range(rng.choice([n, 3, 0]))]
        msg.effort = [_wild(rng) for _ in range(rng.choice([n, 2, 3]))]
        return msg

    def burst(self) -> None:
        rng = self.rng
        self.pubs["/clutch/command"].publish(self._joint_state(["clutch", "engine"]))
        self.pubs["/driveline/joint_states"].publish(self._joint_state(["engine", "clutch", "wheel"]))
        self.pubs["/driveline/reference"].publish(self._joint_state(
            ["shaft_torque", "shaft_torque_d1", "shaft_torque_d2", "shaft_torque_d3", "engine_launch_speed", "pedal"]))
        status = DiagnosticArray()
        status.header.stamp = messages.time_msg(self._stamp())
        status.status = [DiagnosticStatus(name=rng.choice(["plant", "controller", "x"]), values=[
            KeyValue(key=rng.choice(["launch", "mode", "failsafe"]), value=rng.choice(["7", "-1", "nan", "",
                                                                                       "x" * 300]))])]
        self.pubs["/driveline/status"].publish(status)
        self.pubs["/clock"].publish(Clock(clock=messages.time_msg(self._stamp())))
        self.pubs["/driver/pedal"].publish(Float64(data=_wild(rng)))
        self.sent += 6


def test_garbage_on_every_topic_is_counted_and_the_plant_stays_valid(nodes, ros_peer, tmp_path):
    bag = tmp_path / "bag"
    fuzzer = Fuzzer(ros_peer)
    recorder = nodes.start("recorder", "--ros-args", "-p", f"bag:={bag}", name="recorder")
    reference = nodes.start("reference", name="reference")
    controller = nodes.start("controller", "--ros-args", "-p", "strategy:=pi", name="controller")
    wait_for_nodes(ros_peer, {"recorder", "reference", "controller"})
    plant = nodes.start("plant", "--ros-args", "-p", "mode:=realtime", "-p", "duration:=8.0",
                        "-p", "wait_for_subscribers:=3", name="plant")
    assert ros_peer.spin_until(lambda: fuzzer.now_ns > 1_000_000_000 and controlled(plant.output()),
                               timeout=60.0), plant.output()
    end = time.monotonic() + 2.0
    while time.monotonic() < end:  # 2 s of garbage on six topics, about 500 bursts a second
        fuzzer.burst()
        ros_peer.executor.spin_once(timeout_sec=0.002)
    assert ros_peer.spin_until(lambda: not plant.alive(), timeout=60.0), plant.output()
    assert plant.wait(5) == 0, plant.output()
    for proc in (controller, reference, recorder):
        assert proc.alive(), f"{proc.name} crashed:\n{proc.output()}"
        assert proc.stop() == 0, proc.output()
    assert fuzzer.sent > 1000, fuzzer.sent

    topics = read_bag(bag)
    # Only the plant's own samples count: the fuzzer's fake states are in the bag too.
    stamps, status = plant_status({"/driveline/status": [(s, m) for s, m in topics["/driveline/status"]
                                                         if m.status and m.status[0].name == "plant"
                                                         and m.status[0].hardware_id == "clutch_ros"]})
    last = status[-1]
    assert int(last["rejected_commands"]) > 100
    controller_status = [{kv.key: kv.value for kv in m.status[0].values} for _, m in topics["/controller/status"]
                         if m.status and m.status[0].name == "controller"]
    assert int(controller_status[-1]["rejected_inputs"]) > 100
    assert "rejected clock" in reference.output() and "rejected pedal value" in reference.output()
    # The fuzzer never publishes the vehicle topics: they show the plant's own state.
    speeds = [m.twist.linear.x for _, m in topics["/vehicle/twist"]]
    accels = [m.accel.linear.x for _, m in topics["/vehicle/accel"]]
    assert len(speeds) == len(accels) == 801
    assert all(math.isfinite(v) and 0.0 <= v < 50.0 for v in speeds)
    assert all(math.isfinite(a) and abs(a) < 20.0 for a in accels)
    for s in status:
        assert math.isfinite(float(s["clutch_capacity"])) and 0.0 <= float(s["clutch_demand"]) <= 195.0
    failsafe = np.array([s["failsafe"] == "true" for s in status])
    assert not failsafe[stamps > stamps[-1] - 1_000_000_000].any(), "control must resume after the garbage"
