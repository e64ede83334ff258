"""Schemas written to bags: rosbag2's concatenated .msg layout, and type hashes that match the installed types."""

from __future__ import annotations

import json
import re

import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from clutch_ros.bag.schema import SEPARATOR, DefinitionNotFoundError, message_definition, share_directories, type_hash
from clutch_ros.core.topics import TOPICS

TYPES = sorted({t.type for t in TOPICS})


def sections(text: str) -> dict[str, str]:
    """Root text under '' and each dependency under its 'pkg/Name'."""
    parts = text.split(f"\n{SEPARATOR}\n")
    result = {"": parts[0]}
    for part in parts[1:]:
        header, _, body = part.partition("\n")
        assert header.startswith("MSG: "), header
        assert header[5:] not in result, f"{header} appears twice"
        result[header[5:]] = body
    return result


def installed(type_name: str, suffix: str = ".msg") -> str:
    package, _, name = type_name.replace("/msg/", "/").partition("/")
    for share in share_directories():
        path = share / package / "msg" / f"{name}{suffix}"
        if path.is_file():
            return path.read_text(encoding="utf-8")
    raise AssertionError(f"{type_name} not installed")


def rosidl_hash(type_name: str) -> str:
    """The RIHS01 hash rosidl wrote into the type's installed ``.json`` type description."""
    entries = json.loads(installed(type_name, ".json"))["type_hashes"]
    return next(entry["hash_string"] for entry in entries if entry["type_name"] == type_name)


@pytest.mark.parametrize("type_name", TYPES)
def test_sections_are_the_installed_files(type_name: str) -> None:
    parts = sections(message_definition(type_name))
    assert parts[""] == installed(type_name)
    for dependency, body in parts.items():
        if dependency:
            assert re.fullmatch(r"[a-z_]+/[A-Za-z0-9]+", dependency)
            assert body == installed(dependency)


def test_dependencies_of_the_nested_types() -> None:
    assert set(sections(message_definition("diagnostic_msgs/msg/DiagnosticArray"))) == {
        "", "diagnostic_msgs/DiagnosticStatus", "diagnostic_msgs/KeyValue", "std_msgs/Header",
        "builtin_interfaces/Time"}
    assert set(sections(message_definition("geometry_msgs/msg/AccelStamped"))) == {
        "", "geometry_msgs/Accel", "geometry_msgs/Vector3", "std_msgs/Header", "builtin_interfaces/Time"}
    assert set(sections(message_definition("std_msgs/msg/Float64"))) == {""}


@pytest.mark.parametrize("type_name", TYPES)
def test_hash_of_the_written_definition_is_the_installed_type_hash(type_name: str) -> None:
    """rosbags parses the schema text we write and hashes it: the RIHS01 must be the installed type's."""
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(message_definition(type_name), type_name))
    assert store.hash_rihs01(type_name) == type_hash(type_name)
    assert type_hash(type_name) == get_typestore(Stores.ROS2_JAZZY).hash_rihs01(type_name)
    assert type_hash(type_name) == rosidl_hash(type_name)


def test_unknown_type_names_the_type() -> None:
    with pytest.raises(DefinitionNotFoundError, match="no_such_msgs/msg/Thing"):
        message_definition("no_such_msgs/msg/Thing")
    with pytest.raises(ValueError, match="not of the form"):
        message_definition("JointState")
