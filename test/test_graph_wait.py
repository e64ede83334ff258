"""The launcher waits for the nodes through a probe process that gets their environment; its own stays as it was."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from clutch_ros.ros.launcher import LaunchError, Stack, wait_for_graph

pytestmark = pytest.mark.ros


def test_the_probe_sees_the_graph_of_the_environment_it_is_given_and_this_process_keeps_its_own(ros_peer, tmp_path):
    name = ros_peer.node.get_name()
    before = dict(os.environ)
    same = os.environ.copy()
    wait_for_graph(same, [name], Stack(tmp_path, same), timeout=30.0)
    assert dict(os.environ) == before
    # The same node is not in another domain: only the probe's environment says which one to look at.
    other = os.environ.copy()
    other["ROS_DOMAIN_ID"] = str(int(os.environ["ROS_DOMAIN_ID"]) + 1)
    started = time.monotonic()
    with pytest.raises(LaunchError, match=name):
        wait_for_graph(other, [name], Stack(tmp_path, other), timeout=2.0)
    assert time.monotonic() - started >= 2.0
    assert dict(os.environ) == before


def test_a_node_that_exits_ends_the_wait_with_its_log(tmp_path: Path):
    env = os.environ.copy()
    stack = Stack(tmp_path, env)
    log = tmp_path / "controller.log"
    log.write_text("controller: strategy 'nope' cannot start\n")
    stack.logs["controller"] = log
    stack.procs["controller"] = subprocess.Popen([sys.executable, "-c", "raise SystemExit(2)"])
    stack.procs["controller"].wait(timeout=10)
    started = time.monotonic()
    with pytest.raises(LaunchError, match=r"(?s)'controller' exited with code 2.*cannot start"):
        wait_for_graph(env, ["controller"], stack, timeout=60.0)
    assert time.monotonic() - started < 10.0
