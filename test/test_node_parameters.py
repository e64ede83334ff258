"""Each node declares what it reads: the design-model fields are the ones the strategies read, none is dead."""

from __future__ import annotations

import ast
import dataclasses
import re
from pathlib import Path

import pytest

from clutch_ros.analysis.configuration import (
    DESIGN_MODEL_FIELDS,
    NODE_PARAMETERS,
    REFERENCE_MODEL_FIELDS,
    ParameterGroup,
    all_parameter_names,
    node_parameter_names,
)
from clutch_ros.control.base import make_controller, strategy_names
from clutch_ros.control.reference import ReferenceGenerator, ReferenceParams
from clutch_ros.control.supervisor import ControllerParams, Supervisor
from clutch_ros.core.params import DrivelineParams, ParameterError
from clutch_ros.plant.driveline import Driveline

ROOT = Path(__file__).resolve().parents[1]
FIELDS = frozenset(f.name for f in dataclasses.fields(DrivelineParams))


def _recording() -> tuple[DrivelineParams, set[str]]:
    """Default driveline parameters that note every field read from them, derived properties included."""
    seen: set[str] = set()

    @dataclasses.dataclass(frozen=True)
    class Recording(DrivelineParams):
        def __getattribute__(self, name: str):  # type: ignore[no-untyped-def]
            if name in FIELDS:
                seen.add(name)
            return object.__getattribute__(self, name)

    params = Recording()
    seen.clear()
    return params, seen


def _controller_reads(strategy: str, duration: float = 3.0, clutch_mu: float = 0.2) -> tuple[set[str], Supervisor]:
    """The design fields a strategy and its supervisor read over one closed-loop launch, and the supervisor."""
    design, seen = _recording()
    supervisor = Supervisor(make_controller(strategy, design), design, ControllerParams(strategy=strategy))
    plant = Driveline(DrivelineParams(clutch_mu=clutch_mu))
    reference = ReferenceGenerator(ReferenceParams(), DrivelineParams())
    reference.reset()
    sample = plant.reset()
    for _ in range(round(duration / 0.01) + 1):
        out = supervisor.step(sample.measurement(), reference.sample(sample.stamp_ns))
        sample = plant.step(out.command)
    assert supervisor.locked, f"{strategy}: the launch should reach lock-up, so the locked paths ran too"
    return seen, supervisor


def _node_reads(module: str) -> set[str]:
    """Fields a node module reads itself, as ``self.physics.values.<field>`` or ``node.physics.values.<field>``."""
    return set(re.findall(r"\bphysics\.values\.(\w+)", (ROOT / "clutch_ros" / "ros" / module).read_text()))


def test_the_controller_declares_exactly_the_design_fields_its_strategies_and_supervisor_read():
    read: set[str] = set()
    for strategy in strategy_names():
        read |= _controller_reads(strategy)[0]
    # A lining that grips far more than the nominal mu wakes the stall guard.
    seen, supervisor = _controller_reads("pwlq", clutch_mu=0.5)
    assert supervisor.guard_samples > 0
    read |= seen
    read |= _node_reads("controller.py")
    assert read <= FIELDS
    assert sorted(read) == sorted(DESIGN_MODEL_FIELDS)
    assert node_parameter_names("controller")[:len(DESIGN_MODEL_FIELDS)] == tuple(
        f.name for f in dataclasses.fields(DrivelineParams) if f.name in DESIGN_MODEL_FIELDS)


def test_the_reference_declares_exactly_the_fields_its_generator_and_node_read():
    design, seen = _recording()
    for profile in ("s_curve", "pedal", "step"):
        generator = ReferenceGenerator(ReferenceParams(profile=profile), design)
        generator.reset()
        for k in range(300):
            generator.sample(k * 10_000_000, pedal=0.2 + 0.002 * k)
    read = seen | _node_reads("reference.py")
    assert sorted(read) == sorted(REFERENCE_MODEL_FIELDS)


def test_the_design_model_physics_are_read_only_on_the_controller():
    physics = NODE_PARAMETERS["controller"][0]
    assert physics.cls is DrivelineParams and physics.read_only
    assert all(physics.is_read_only(f) for f in physics.declared())
    settings = NODE_PARAMETERS["controller"][1]
    assert not settings.is_read_only(next(f for f in settings.declared() if f.name == "strategy"))


def test_every_driveline_field_is_read_by_some_module():
    """A parameter read nowhere is dead: every field name appears in the package outside its declaration."""
    sources = [p.read_text() for p in (ROOT / "clutch_ros").rglob("*.py")
               if p.name not in ("params.py", "configuration.py")]
    params = (ROOT / "clutch_ros" / "core" / "params.py").read_text()
    body = params.split("class DrivelineParams", 1)[1].split("class PlantNodeParams", 1)[0]
    methods = body.split("def check(self)", 1)[1]  # derived properties read fields too (static_mu)
    unread = [name for name in FIELDS
              if not any(re.search(rf"\.{name}\b", text) for text in sources)
              and not re.search(rf"self\.{name}\b", methods)]
    assert not unread


def test_every_node_parameter_is_documented_once_per_node_and_known():
    for node in NODE_PARAMETERS:
        names = node_parameter_names(node)
        assert len(names) == len(set(names)), node
        assert set(names) <= all_parameter_names()
    assert "clutch_radius" not in all_parameter_names()


def test_a_group_refuses_a_field_its_class_does_not_have():
    with pytest.raises(ParameterError, match="clutch_radius"):
        ParameterGroup("bad", DrivelineParams, fields=("engine_inertia", "clutch_radius"))


def test_the_nodes_declare_their_parameters_through_the_registry_groups():
    """The nodes take their groups from NODE_PARAMETERS rather than declaring a dataclass on their own."""
    for module in ("plant.py", "controller.py", "reference.py", "recorder.py"):
        tree = ast.parse((ROOT / "clutch_ros" / "ros" / module).read_text())
        calls = [node for node in ast.walk(tree) if isinstance(node, ast.Call)
                 and getattr(node.func, "id", "") == "ParameterSet"]
        assert calls, module
        assert all(any(k.arg == "group" for k in call.keywords) for call in calls), module
