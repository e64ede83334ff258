"""Shared fixtures: an isolated ROS environment per test session and node processes ended by pid."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest

SHM = Path("/dev/shm")
_SHM_PATTERNS = ("fastrtps_*", "sem.fastrtps_*")  # Fast DDS segments and port semaphores


def _shm_files() -> list[Path]:
    """The Fast DDS files in ``/dev/shm`` (none if it does not exist)."""
    return [p for pattern in _SHM_PATTERNS for p in SHM.glob(pattern)] if SHM.exists() else []


def _shm_in_use() -> set[str]:
    """Shared-memory files some live process still maps or holds open."""
    used: set[str] = set()
    for proc in Path("/proc").glob("[0-9]*"):
        try:
            for line in (proc / "maps").read_text().splitlines():
                if "/dev/shm/" in line:
                    used.add(line.split("/dev/shm/", 1)[1].split()[0])
            for fd in (proc / "fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("/dev/shm/"):
                    used.add(target[len("/dev/shm/"):])
        except OSError:
            continue
    return used


@pytest.fixture(scope="session", autouse=True)
def sigint_as_in_a_terminal() -> Iterator[None]:
    """SIGINT handled in this process, so the processes the tests start inherit no ignored SIGINT.

    A shell starts a background job (``make test &``) with SIGINT ignored, and Python leaves an
    inherited ignored SIGINT ignored: the Ctrl-C tests' launcher and build would then not see the
    SIGINT they are sent. The tests are about a Ctrl-C in a terminal, where SIGINT is delivered.
    """
    ignored = signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    if ignored:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    if ignored:
        signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.fixture(scope="session", autouse=True)
def ros_isolation() -> Iterator[None]:
    """A private DDS domain, localhost-only discovery, logs and built locators in temp dirs, shm files cleaned."""
    log_dir = tempfile.mkdtemp(prefix="clutch_ros_log_")
    cache_dir = tempfile.mkdtemp(prefix="clutch_ros_cache_")
    domain = 20 + os.getpid() % 180
    saved = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR",
                                            "RMW_IMPLEMENTATION", "CLUTCH_ROS_CACHE_DIR")}
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_LOG_DIR=log_dir,
                      RMW_IMPLEMENTATION="rmw_fastrtps_cpp", CLUTCH_ROS_CACHE_DIR=cache_dir)
    before = {p.name for p in _shm_files()}
    yield
    shutil.rmtree(cache_dir, ignore_errors=True)
    shutil.rmtree(log_dir, ignore_errors=True)
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value
    if SHM.exists():
        in_use = _shm_in_use()
        for path in _shm_files():
            if path.name not in before and path.name not in in_use:
                path.unlink(missing_ok=True)


class NodeProcess:
    """A clutch_ros executable in its own session, output captured to a file."""

    def __init__(self, args: Sequence[str], log_dir: Path, name: str) -> None:
        self.name = name
        self.log_path = log_dir / f"{name}.log"
        self._log = open(self.log_path, "w")  # noqa: SIM115 (open for the life of the process; stop() closes it)
        self.popen = subprocess.Popen([sys.executable, "-m", "clutch_ros", *args], stdout=self._log,
                                      stderr=subprocess.STDOUT, start_new_session=True, env=os.environ.copy())

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def wait(self, timeout: float) -> int:
        return self.popen.wait(timeout=timeout)

    def stop(self, timeout: float = 10.0) -> int:
        """One SIGINT to this process, then SIGKILL if it has not ended within ``timeout``."""
        if self.alive():
            os.kill(self.pid, signal.SIGINT)
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.kill(self.pid, signal.SIGKILL)
                self.popen.wait()
        self._log.close()
        return self.popen.returncode

    def kill(self) -> None:
        if self.alive():
            os.kill(self.pid, signal.SIGKILL)
            self.popen.wait()

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text()


class NodeProcesses:
    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.started: list[NodeProcess] = []

    def start(self, *args: str, name: str | None = None) -> NodeProcess:
        proc = NodeProcess(args, self.log_dir, name or f"{args[0]}-{len(self.started)}")
        self.started.append(proc)
        return proc

    def stop_all(self) -> None:
        for proc in reversed(self.started):
            proc.stop()

    def launch(self, bag: Path, *args: str, timeout: float = 240.0) -> dict:  # type: ignore[type-arg]
        """Run ``clutch_ros launch`` writing ``bag`` on the session's own domain; the metrics it prints (JSON).

        The launcher's check for other nodes on the domain is skipped (``--no-domain-check``): the
        domain is the session's, and the check itself is tested in test_foreign_writers.
        """
        proc = self.start("launch", "--bag", str(bag), "--json", "--no-plot", "--no-domain-check", *args,
                          name=f"launch-{bag.name}")
        code = proc.wait(timeout)
        out = proc.output()
        assert code == 0, out
        return json.loads(out.strip().splitlines()[-1])


@pytest.fixture
def nodes(tmp_path: Path) -> Iterator[NodeProcesses]:
    """Start clutch_ros executables as separate processes; each is ended by its own pid afterwards."""
    registry = NodeProcesses(tmp_path)
    yield registry
    registry.stop_all()


def wait_until(predicate, timeout: float, interval: float = 0.05) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()


class RosPeer:
    """An rclpy node in the test process, on a private context, spun with ``spin_once``."""

    def __init__(self, name: str) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.context = Context()
        rclpy.init(context=self.context, args=[])
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def spin_until(self, predicate, timeout: float) -> bool:  # type: ignore[no-untyped-def]
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return bool(predicate())

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def ros_peer() -> Iterator[RosPeer]:
    peer = RosPeer(f"test_peer_{os.getpid()}")
    yield peer
    peer.close()
