"""Every parameter of every node, set out of range and to a wrong type, at start-up and at run time."""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import pytest
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException, ParameterException
from rclpy.parameter import Parameter

from clutch_ros.analysis.configuration import NODE_PARAMETERS
from clutch_ros.bag.recording import LIST_PARAMETERS
from clutch_ros.core.params import ParameterError
from clutch_ros.ros.runner import StartupError

pytestmark = pytest.mark.ros


def _node_classes() -> dict[str, type]:
    from clutch_ros.ros.controller import ControllerNode
    from clutch_ros.ros.estimator import EstimatorNode
    from clutch_ros.ros.plant import PlantNode
    from clutch_ros.ros.recorder import RecorderNode
    from clutch_ros.ros.reference import ReferenceNode

    return {"plant": PlantNode, "controller": ControllerNode, "reference": ReferenceNode, "recorder": RecorderNode,
            "estimator": EstimatorNode}


def _default(field: dataclasses.Field[Any]) -> Any:
    return field.default if field.default is not dataclasses.MISSING else field.default_factory()  # type: ignore[misc]


def bad_values(field: dataclasses.Field[Any]) -> list[tuple[str, Any]]:
    """(kind, value) pairs that must be refused for this field."""
    default, meta = _default(field), field.metadata
    out: list[tuple[str, Any]] = []
    if isinstance(default, bool):
        out.append(("wrong type", "yes"))
    elif isinstance(default, (int, float)):
        out.append(("wrong type", "fast"))
        if meta.get("hi") is not None:
            hi = meta["hi"]
            out.append(("above range", type(default)(hi + abs(hi) + 1)))
        if meta.get("lo") is not None:
            lo = meta["lo"]
            out.append(("below range", type(default)(lo - abs(lo) - 1)))
    elif isinstance(default, str):
        out.append(("wrong type", 2.5))
        if meta.get("choices"):
            out.append(("not a choice", "no-such-choice"))
    elif isinstance(default, tuple):
        out.append(("wrong type", "fast"))
        if meta.get("hi") is not None:
            out.append(("above range", [float(meta["hi"]) * 2 + 1.0] * len(default)))
    return out


def cases() -> list[tuple[str, str, str, Any]]:
    found = []
    for node_name, groups in NODE_PARAMETERS.items():
        for group in groups:
            for field in group.declared():
                for kind, value in bad_values(field):
                    found.append((node_name, field.name, kind, value))
    return found


ALL_CASES = cases()
REFUSED_AT_STARTUP = (ParameterError, StartupError, InvalidParameterValueException, InvalidParameterTypeException,
                      ParameterException)


def _build(node_name: str, ros_peer, tmp_path, overrides: list[Parameter]):  # type: ignore[no-untyped-def]
    node_class = _node_classes()[node_name]
    base = [Parameter("strategy", value="pi")] if node_name == "controller" else []
    if node_name == "recorder":
        base = [Parameter("bag", value=str(tmp_path / "bag")), Parameter("query_parameters", value=False)]
    names = {p.name for p in overrides}
    return node_class(context=ros_peer.context,
                      parameter_overrides=[p for p in base if p.name not in names] + overrides)


@pytest.mark.parametrize("node_name", ["plant", "controller", "reference", "recorder"])
def test_every_declared_parameter_is_covered(node_name, ros_peer, tmp_path):
    """The cases reach every parameter the node declares (rclpy's own and the recorder's topic lists aside)."""
    node = _build(node_name, ros_peer, tmp_path, [])
    try:
        declared = set(node._parameters) - {"use_sim_time", "start_type_description_service"}
    finally:
        node.destroy_node()
    covered = {param for name, param, _, _ in ALL_CASES if name == node_name}
    if node_name == "recorder":
        declared -= set(LIST_PARAMETERS)
    assert covered == declared


@pytest.mark.parametrize("node_name", ["plant", "controller", "reference", "recorder"])
def test_bad_values_at_run_time_are_refused_with_a_reason_and_the_node_keeps_running(node_name, ros_peer, tmp_path):
    node = _build(node_name, ros_peer, tmp_path, [])
    try:
        before = {name: p.value for name, p in node._parameters.items()}
        refused = 0
        for name, param, kind, value in ALL_CASES:
            if name != node_name:
                continue
            result = node.set_parameters([Parameter(param, value=value)])[0]
            assert not result.successful, f"{param} {kind} {value!r} was accepted"
            assert result.reason, f"{param} {kind}: no reason"
            refused += 1
        assert refused > 0
        after = {name: p.value for name, p in node._parameters.items()}
        assert after == before
        ros_peer.executor.add_node(node)
        ros_peer.spin_for(0.2)
        assert node.context.ok()
    finally:
        node.destroy_node()


@pytest.fixture(scope="module")
def startup_peer():  # type: ignore[no-untyped-def]
    """One context for the few hundred refused constructions, rather than a DDS participant each."""
    from conftest import RosPeer

    peer = RosPeer(f"bad_parameters_{os.getpid()}")
    yield peer
    peer.close()


@pytest.mark.parametrize(("node_name", "param", "kind", "value"), ALL_CASES,
                         ids=[f"{c[0]}-{c[1]}-{c[2]}" for c in ALL_CASES])
def test_bad_values_at_startup_are_refused_naming_the_parameter(node_name, param, kind, value, startup_peer, tmp_path):
    with pytest.raises(REFUSED_AT_STARTUP) as info:
        node = _build(node_name, startup_peer, tmp_path, [Parameter(param, value=value)])
        node.destroy_node()
    assert param in str(info.value)


@pytest.mark.parametrize("node_name", ["plant", "controller", "reference", "recorder"])
def test_a_refused_node_is_destroyed_at_once(node_name, ros_peer, tmp_path):
    """The half-built node leaves the graph while its traceback is still alive, not when it is collected."""
    param = "engine_inertia" if node_name != "recorder" else "chunk_interval"
    with pytest.raises(REFUSED_AT_STARTUP) as info:
        _build(node_name, ros_peer, tmp_path, [Parameter(param, value=-5.0)])
    assert info.traceback  # the frames that reference the node are still held here
    ros_peer.spin_for(0.2)
    assert node_name not in ros_peer.node.get_node_names()


@pytest.mark.parametrize("node_name", ["plant", "controller", "reference", "recorder"])
def test_bad_startup_parameter_ends_the_process_with_one_line(node_name, nodes, tmp_path):
    proc = nodes.start(node_name, "--ros-args", "-p", "engine_inertia:=-5.0" if node_name != "recorder"
                       else "chunk_interval:=-1.0", "-p", f"bag:={tmp_path / 'bag'}", name=f"{node_name}-bad")
    assert proc.wait(30) == 2
    out = proc.output()
    assert ("engine_inertia" if node_name != "recorder" else "chunk_interval") in out
    assert "Traceback" not in out
