"""Message definitions and type hashes from the installed interface packages.

The recorder writes each schema the way rosbag2 does
(``rosbag2_cpp::LocalMessageDefinitionSource``): the root ``.msg`` text first,
then every dependency, depth first in sorted order and each once, preceded by
a line of 80 ``=`` and a ``MSG: pkg/Name`` line. The RIHS01 type hash comes
from the ``.json`` type description that rosidl installs next to each ``.msg``.

Interface packages are found through the ament index (``AMENT_PREFIX_PATH``),
then under ``sys.prefix/share`` and ``$VIRTUAL_ENV/share``, which is where the
``ros-jazzy-*`` wheels put them. Nothing here imports rclpy.
"""

from __future__ import annotations

import functools
import json
import os
import re
import sys
from pathlib import Path

__all__ = ["DefinitionNotFoundError", "message_definition", "type_hash", "share_directories", "split_type_name"]

SEPARATOR = "=" * 80
"""Line between the definitions of a ``ros2msg`` schema."""

_TYPE_NAME = re.compile(r"^([A-Za-z0-9_]+)(?:/[A-Za-z0-9_]+)*/(?:msg/)?([A-Za-z0-9_]+)$")
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([A-Za-z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
                         "int32", "uint32", "int64", "uint64", "string", "wstring"})


class DefinitionNotFoundError(LookupError):
    """No installed ``.msg`` (or ``.json``) file for a message type; names the type and where it looked."""

    def __init__(self, type_name: str, searched: list[Path]) -> None:
        where = ", ".join(str(p) for p in searched) or "(no share directories found)"
        super().__init__(f"no installed definition for message type {type_name!r}; searched {where}")
        self.type_name = type_name


def split_type_name(type_name: str) -> tuple[str, str]:
    """``'sensor_msgs/msg/JointState'`` or ``'sensor_msgs/JointState'`` -> ``('sensor_msgs', 'JointState')``."""
    match = _TYPE_NAME.match(type_name)
    if match is None:
        raise ValueError(f"message type name {type_name!r} is not of the form package/msg/Name")
    return match.group(1), match.group(2)


def share_directories() -> list[Path]:
    """Prefix ``share`` directories to search, ament index first, without duplicates."""
    prefixes: list[str] = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    if os.environ.get("VIRTUAL_ENV"):
        prefixes.append(os.environ["VIRTUAL_ENV"])
    result: list[Path] = []
    for prefix in prefixes:
        share = Path(prefix) / "share"
        if share.is_dir() and share not in result:
            result.append(share)
    return result


@functools.lru_cache(maxsize=None)
def _interface_file(package: str, name: str, suffix: str) -> Path:
    searched = []
    for share in share_directories():
        candidate = share / package / "msg" / f"{name}{suffix}"
        searched.append(candidate)
        if candidate.is_file():
            return candidate
    raise DefinitionNotFoundError(f"{package}/msg/{name}", searched)


def _dependencies(text: str, package: str) -> list[str]:
    found = set()
    for match in _FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        found.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return sorted(found)


@functools.lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """Full ``ros2msg`` schema text of ``type_name``, dependencies included (rosbag2 layout).

    Raises
    ------
    DefinitionNotFoundError
        If the ``.msg`` of the type or of one of its dependencies is not installed.
    """
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f"message definition of {type_name!r} nests too deeply")
        package, short = split_type_name(name)
        text = _interface_file(package, short, ".msg").read_text(encoding="utf-8")
        result = text
        for dependency in _dependencies(text, package):
            if dependency not in seen:
                seen.add(dependency)
                result += f"\n{SEPARATOR}\nMSG: {dependency}\n" + append(dependency, depth - 1)
        return result

    return append(type_name, 50)


@functools.lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """RIHS01 type description hash of ``type_name`` (``'RIHS01_<64 hex>'``)."""
    package, short = split_type_name(type_name)
    path = _interface_file(package, short, ".json")
    full = f"{package}/msg/{short}"
    for entry in json.loads(path.read_text(encoding="utf-8")).get("type_hashes", []):
        if entry.get("type_name") == full:
            return str(entry["hash_string"])
    raise DefinitionNotFoundError(full, [path])
