"""``clutch_ros launch``: one launch through the real nodes, each in its own process.

Starts the recorder, reference, controller and plant as separate processes so
every message crosses real DDS, waits for the plant to finish the launch,
stops the other nodes in order with SIGINT (the recorder last), then prints the
launch metrics and writes a figure next to the bag.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from clutch_ros import __version__
from clutch_ros.analysis.configuration import check_duration, check_params_files
from clutch_ros.control.base import strategy_names
from clutch_ros.core.params import ParameterError
from clutch_ros.ros.domain_check import OCCUPIED, Occupant, refusal
from clutch_ros.ros.launch_args import (
    LOCKSTEP_COMMAND_TIMEOUT,  # noqa: F401 - part of this module's interface
    NODE_ORDER,
    readiness_command,
    ready_topics,
    settings_from_namespace,
    write_override_files,
)
from clutch_ros.ros.launch_args import node_arguments as launch_node_arguments


class LaunchError(RuntimeError):
    """A node failed; the message names it."""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clutch_ros launch", description=__doc__.splitlines()[0])
    parser.add_argument("--controller", default="pwlq", choices=strategy_names() + ["open_loop"],
                        help="control strategy; open_loop drives the plant through a fixed profile (default pwlq)")
    parser.add_argument("--duration", type=float, default=3.0, help="simulated launch duration in s (default 3)")
    parser.add_argument("--bag", type=Path, help="bag directory to write (default bags/<time>_<controller>)")
    parser.add_argument("--mu", type=float, help="true clutch friction coefficient of the plant")
    parser.add_argument("--engine-rpm", type=float, help="initial engine speed in rpm (default 2000)")
    parser.add_argument("--plant", choices=("reduced", "extended"), default="reduced", help="plant model")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep", help="plant clocking")
    parser.add_argument("--sensors", choices=("ideal", "production"), default="ideal",
                        help="what the TCU reads: the true values (ideal, default) or production sensors")
    parser.add_argument("--state-source", choices=("measured", "estimated"), default="measured",
                        help="the controller reads the sensors (measured, default) or the estimator's estimate "
                             "(estimated: starts the estimator node)")
    parser.add_argument("--params-file", type=Path, action="append", default=[],
                        help="ROS parameter file passed to every node (repeatable)")
    parser.add_argument("--strict", action="store_true",
                        help="refuse a params-file key no node reads (default: warn and ignore it)")
    parser.add_argument("--no-plot", action="store_true", help="skip the figure")
    parser.add_argument("--json", action="store_true", help="print the metrics as JSON instead of a table")
    parser.add_argument("--timeout", type=float, default=0.0,
                        help="wall-clock limit for the whole launch in s (default: 60 s plus 4x the duration)")
    parser.add_argument("--free-domain", action="store_true",
                        help="when the ROS domain already holds clutch_ros nodes or writers of the launch's topics, "
                             "run on a free domain instead of refusing")
    parser.add_argument("--no-domain-check", action="store_true",
                        help="start without first looking for other nodes and writers on the ROS domain (3-4 s): "
                             "for a domain known to be the launch's alone, such as a test session's own")
    parser.add_argument("--keystore", type=Path,
                        help="SROS2 keystore: each node runs under its enclave /clutch_ros/<node>, security "
                             "enforced (needs a middleware built with DDS security; docs/interface.md)")
    return parser


def _ros_environment() -> dict[str, str]:
    env = os.environ.copy()
    env.setdefault("ROS_DOMAIN_ID", str(random.randint(30, 200)))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def node_arguments(args: argparse.Namespace, bag: Path, config_dir: Path) -> dict[str, list[str]]:
    """The command line of each node: ``clutch_ros <node> --ros-args ...``.

    The launch's own parameters go into one file per node in ``config_dir``,
    passed after the user's ``--params-file`` files so that they win over them
    (:mod:`clutch_ros.ros.launch_args`, shared with ``clutch.launch.py``).
    """
    settings = settings_from_namespace(args, args.params_file)
    overrides = write_override_files(settings, bag, __version__, config_dir)
    secured = getattr(args, "keystore", None) is not None
    return {name: [argv[0], "--ros-args", *(["--enclave", enclave(name)] if secured else []), *argv[2:]]
            for name, argv in launch_node_arguments(settings, overrides).items()}


ENCLAVE_ROOT = "/clutch_ros"
"""Root of the launch's SROS2 enclaves: ``/clutch_ros/<node>``, and ``/clutch_ros/launcher`` for the probes."""


def enclave(name: str) -> str:
    return f"{ENCLAVE_ROOT}/{name}"


def secure_environment(env: dict[str, str], keystore: Path) -> dict[str, str]:
    """``env`` with SROS2 enforced from ``keystore`` (the enclaves are given to each node as a ROS argument)."""
    return {**env, "ROS_SECURITY_KEYSTORE": str(keystore.resolve()), "ROS_SECURITY_ENABLE": "true",
            "ROS_SECURITY_STRATEGY": "Enforce"}


def probe_environment(env: dict[str, str]) -> dict[str, str]:
    """The environment of the launcher's own probes: the nodes', under the launcher's enclave when secured."""
    if env.get("ROS_SECURITY_ENABLE") == "true":
        return {**env, "ROS_SECURITY_ENCLAVE_OVERRIDE": enclave("launcher")}
    return env


FREE_DOMAIN_TRIES = 8
"""Domains ``--free-domain`` tries before it gives up."""


def domain_occupants(env: dict[str, str], domain: int | None = None) -> list[Occupant]:
    """What the domain of ``env`` (or ``domain``) holds that a launch would meet, seen by a probe process.

    Raises :class:`LaunchError` when the probe itself fails (its message says why).
    """
    argv = [sys.executable, "-m", "clutch_ros.ros.domain_check"] + ([] if domain is None else ["--domain", str(domain)])
    done = subprocess.run(argv, env=probe_environment(env), capture_output=True, timeout=60.0)
    if done.returncode not in (0, OCCUPIED):
        text = done.stderr.decode(errors="replace").strip().splitlines()
        raise LaunchError("the domain check could not join the ROS graph: " + (text[-1] if text else
                                                                                 f"exit code {done.returncode}"))
    found = json.loads(done.stdout.decode().strip().splitlines()[-1])
    return [Occupant(o["node"], tuple(o["topics"])) for o in found["occupants"]]


def check_domain(env: dict[str, str], *, free_domain: bool, free_hint: str = "clutch_ros launch --free-domain",
                 prefix: str = "clutch_ros launch") -> str:
    """Check the domain a launch is to run on before any node starts; ``""`` if it may, else why not.

    With ``free_domain``, an occupied domain is traded for a free one (``env`` is
    updated and a line says which); without, the refusal names the occupants.
    """
    domain = env.get("ROS_DOMAIN_ID", "0")
    occupants = domain_occupants(env)
    if not occupants:
        return ""
    if not free_domain:
        return refusal(domain, occupants, free_hint=free_hint)
    tried = {domain}
    for _ in range(FREE_DOMAIN_TRIES):
        candidate = str(random.randint(30, 101))
        if candidate in tried:
            continue
        tried.add(candidate)
        if not domain_occupants(env, int(candidate)):
            env["ROS_DOMAIN_ID"] = candidate
            print(f"{prefix}: domain {domain} is in use ({'; '.join(o.describe() for o in occupants)}); "
                  f"running on domain {candidate}", file=sys.stderr)
            return ""
    others = ", ".join(sorted(tried - {domain}))
    return refusal(domain, occupants, free_hint=free_hint) + f" No free domain among {others}."


class Stack:
    """The node processes of one launch."""

    def __init__(self, log_dir: Path, env: dict[str, str]) -> None:
        self.log_dir = log_dir
        self.env = env
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.logs: dict[str, Path] = {}

    def start(self, name: str, argv: list[str]) -> None:
        log = self.log_dir / f"{name}.log"
        self.logs[name] = log
        with open(log, "wb") as out:
            self.procs[name] = subprocess.Popen([sys.executable, "-m", "clutch_ros", *argv], stdout=out,
                                                stderr=subprocess.STDOUT, env=self.env, start_new_session=True)

    def failed(self) -> list[tuple[str, int]]:
        return [(n, p.returncode) for n, p in self.procs.items() if p.poll() is not None and p.returncode != 0]

    def stop(self, name: str, timeout: float = 10.0) -> int:
        proc = self.procs[name]
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
                return -signal.SIGKILL
        return proc.returncode

    def kill_all(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()

    def tail(self, name: str, lines: int = 15) -> str:
        try:
            return "\n".join(self.logs[name].read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


def wait_for_graph(env: dict[str, str], expected: Sequence[str], stack: Stack, timeout: float,
                   recorded: Sequence[str] = ()) -> None:
    """Wait until every expected node has joined the ROS graph, as seen by a probe process given ``env``,
    and the recorder subscribes to each ``recorded`` topic's publisher.

    The probe (:mod:`clutch_ros.ros.graph_wait`, the command of
    :func:`~clutch_ros.ros.launch_args.readiness_command`, as in ``clutch.launch.py``)
    gets the nodes' environment explicitly, so this process's own stays as it was.
    """
    probe = subprocess.Popen(readiness_command(expected, recorded, timeout), env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, start_new_session=True)
    try:
        while probe.poll() is None:
            failed = stack.failed()
            if failed:
                raise LaunchError(_failure_text(stack, failed))
            time.sleep(0.05)
    finally:
        if probe.poll() is None:
            probe.kill()
        _, err = probe.communicate()
    if probe.returncode != 0:
        raise LaunchError(err.decode(errors="replace").strip() or f"graph probe exited with code {probe.returncode}")
    time.sleep(0.3)


def wait_for_log(stack: Stack, name: str, text: str, timeout: float) -> None:
    """Wait until node ``name`` has logged ``text``: the recorder says so once it sees every publisher."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in stack.tail(name, lines=200):
            return
        failed = stack.failed()
        if failed:
            raise LaunchError(_failure_text(stack, failed))
        time.sleep(0.05)
    raise LaunchError(f"node '{name}' did not log {text!r} within {timeout:.0f} s")


def _failure_text(stack: Stack, failed: list[tuple[str, int]]) -> str:
    parts = []
    for name, code in failed:
        parts.append(f"node '{name}' exited with code {code}:\n{stack.tail(name)}")
    return "\n".join(parts)


def run(args: argparse.Namespace) -> int:
    stamp = dt.datetime.now().strftime("%Y%m%d_%H%M%S")
    bag = args.bag or Path("bags") / f"{stamp}_{args.controller}"
    if bag.exists():
        print(f"clutch_ros launch: {bag} exists already; choose another --bag", file=sys.stderr)
        return 2
    bag.parent.mkdir(parents=True, exist_ok=True)
    env = _ros_environment()
    if args.keystore is not None:
        env = secure_environment(env, args.keystore)
    try:
        refused = "" if args.no_domain_check else check_domain(env, free_domain=args.free_domain)
    except LaunchError as exc:
        refused = str(exc)
    if refused:
        print(f"clutch_ros launch: {refused}", file=sys.stderr)
        return 2
    log_dir = Path(tempfile.mkdtemp(prefix="clutch_ros_launch_"))  # moved to <bag>/logs when the command ends
    env.setdefault("ROS_LOG_DIR", str(log_dir / "ros"))
    try:
        commands = node_arguments(args, bag, log_dir / "parameters")
    except ParameterError as exc:
        shutil.rmtree(log_dir, ignore_errors=True)
        print(f"clutch_ros launch: {exc}", file=sys.stderr)
        return 2
    try:
        return _run(args, bag, commands, Stack(log_dir, env))
    finally:
        _keep_logs(log_dir, bag)


def _keep_logs(log_dir: Path, bag: Path) -> Path | None:
    """Move the launch's node logs into ``<bag>/logs`` (when the bag exists) and remove ``log_dir``."""
    kept = None
    if log_dir.is_dir() and bag.is_dir():
        kept = bag / "logs"
        kept.mkdir(exist_ok=True)
        for path in log_dir.iterdir():
            shutil.move(str(path), str(kept / path.name))
    shutil.rmtree(log_dir, ignore_errors=True)
    return kept


def _run(args: argparse.Namespace, bag: Path, commands: dict[str, list[str]], stack: Stack) -> int:
    env = stack.env
    timeout = args.timeout or 60.0 + 4.0 * args.duration
    start = time.monotonic()
    try:
        others = [n for n in NODE_ORDER if n in commands and n != "plant"]
        for name in others:
            stack.start(name, commands[name])
        recorded = ready_topics(settings_from_namespace(args, args.params_file))
        wait_for_graph(probe_environment(env), others, stack, timeout=60.0, recorded=recorded)
        wait_for_log(stack, "recorder", "ready:", timeout=60.0)
        stack.start("plant", commands["plant"])
        plant = stack.procs["plant"]
        while plant.poll() is None:
            failed = stack.failed()
            if failed:
                raise LaunchError(_failure_text(stack, failed))
            if time.monotonic() - start > timeout:
                raise LaunchError(f"node 'plant' did not finish the launch within {timeout:.0f} s")
            time.sleep(0.05)
        if plant.returncode != 0:
            raise LaunchError(_failure_text(stack, [("plant", plant.returncode)]))
        time.sleep(0.3)
        for name in reversed(others):
            code = stack.stop(name)
            if code != 0:
                raise LaunchError(_failure_text(stack, [(name, code)]))
    except LaunchError as exc:
        stack.kill_all()
        kept = _keep_logs(stack.log_dir, bag)
        print(f"clutch_ros launch failed: {exc}" + (f"\n(node logs in {kept})" if kept else ""), file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        for name in ("plant", *reversed(NODE_ORDER[:-1])):
            if name in stack.procs:
                stack.stop(name)
        print("clutch_ros launch: interrupted; nodes stopped", file=sys.stderr)
        return 130
    wall = time.monotonic() - start
    _keep_logs(stack.log_dir, bag)
    return report(bag, args, wall)


def report(bag: Path, args: argparse.Namespace, wall: float) -> int:
    """Metrics table (or JSON) and figure of the bag just written."""
    from clutch_ros.analysis.analyze import load_trace_or_exit
    from clutch_ros.analysis.metrics import foreign_warning, format_metrics_table, launch_metrics

    if args.controller == "open_loop":
        # No controller ran, so there are no commands to require.
        from clutch_ros.bag import BagError, load_trace

        try:
            trace = load_trace(bag)
        except BagError as exc:
            print(f"clutch_ros launch: {bag}: {exc}", file=sys.stderr)
            return 1
    else:
        trace = load_trace_or_exit(bag)
        if trace is None:
            return 1
    metrics = launch_metrics(trace)
    metrics["wall_time_s"] = round(wall, 2)
    if foreign_warning(trace):
        print(f"clutch_ros launch: {foreign_warning(trace)}", file=sys.stderr)
    if args.json:
        print(json.dumps(metrics))
    else:
        print(f"launch: controller {args.controller}, plant {args.plant}, mode {args.mode}, bag {bag}")
        print(format_metrics_table({bag.name: metrics}))
    if not args.no_plot:
        from clutch_ros.analysis.plots import launch_figure

        figure = bag / "launch.png"
        launch_figure(trace, figure, title=f"{args.controller} ({args.plant}, mu {args.mu or 'default'})")
        print(f"figure: {figure}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.no_domain_check and args.free_domain:
        parser.error("--free-domain needs the domain check that --no-domain-check skips")
    if not check_arguments(args):
        return 2
    return run(args)


def check_arguments(args: argparse.Namespace) -> bool:
    """Check the duration and the parameter files before any node starts; print what is wrong.

    A key of a params file that no node reads is a warning, with ``--strict`` an
    error; a duration outside the plant's range is always an error.
    """
    try:
        check_duration(args.duration)
        check_params_files(args.params_file, strict=args.strict,
                           warn=lambda text: print(f"clutch_ros launch: {text}", file=sys.stderr))
    except ParameterError as exc:
        print(f"clutch_ros launch: {exc}", file=sys.stderr)
        return False
    return True
