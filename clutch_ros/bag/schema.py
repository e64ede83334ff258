"""Message definitions, type stores and type hashes from the installed interface packages.

The recorder writes each schema the way rosbag2 does
(``rosbag2_cpp::LocalMessageDefinitionSource``): the text of the root ``.msg``
file first, then every dependency, depth first in sorted order and each once,
preceded by a line of 80 ``=`` and a ``MSG: pkg/Name`` line. The files are
parsed by rosbags (:func:`rosbags.typesys.get_types_from_msg`), which names the
dependencies; the parsed types go into one rosbags type store, which serializes
messages (:func:`type_store`) and computes the RIHS01 type hash
(:func:`type_hash`), the one rosidl installs in each type's ``.json``.

Interface packages are found through the ament index (``AMENT_PREFIX_PATH``),
then under ``sys.prefix/share`` and ``$VIRTUAL_ENV/share``, which is where the
``ros-jazzy-*`` wheels put them. Nothing here imports rclpy.
"""

from __future__ import annotations

import functools
import os
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = ["DefinitionNotFoundError", "message_definition", "type_hash", "type_store", "share_directories",
           "split_type_name", "full_type_name"]

SEPARATOR = "=" * 80
"""Line between the definitions of a ``ros2msg`` schema."""

_TYPE_NAME = re.compile(r"^([A-Za-z0-9_]+)(?:/[A-Za-z0-9_]+)*/(?:msg/)?([A-Za-z0-9_]+)$")
_STORE = get_typestore(Stores.EMPTY)
"""The types parsed so far (rosbags keeps each type once, and refuses a second, different definition)."""


class DefinitionNotFoundError(LookupError):
    """No installed ``.msg`` file for a message type; names the type and where it looked."""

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


@functools.cache
def _msg_file(package: str, name: str) -> Path:
    searched = []
    for share in share_directories():
        candidate = share / package / "msg" / f"{name}.msg"
        searched.append(candidate)
        if candidate.is_file():
            return candidate
    raise DefinitionNotFoundError(f"{package}/msg/{name}", searched)


def _dependencies(text: str, package: str, short: str) -> list[str]:
    """The message types the fields of one ``.msg`` text name, as ``pkg/Name``, sorted."""
    full = f"{package}/msg/{short}"
    _, fields = get_types_from_msg(text, full)[full]
    found = set()
    for _, (kind, detail) in fields:
        if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            kind, detail = detail[0]
        if kind == Nodetype.NAME:
            found.add("/".join(split_type_name(detail)))
    return sorted(found)


@functools.cache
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
        text = _msg_file(package, short).read_text(encoding="utf-8")
        result = text
        for dependency in _dependencies(text, package, short):
            if dependency not in seen:
                seen.add(dependency)
                result += f"\n{SEPARATOR}\nMSG: {dependency}\n" + append(dependency, depth - 1)
        return result

    return append(type_name, 50)


def full_type_name(type_name: str) -> str:
    """``'sensor_msgs/JointState'`` or ``'sensor_msgs/msg/JointState'`` -> ``'sensor_msgs/msg/JointState'``."""
    package, short = split_type_name(type_name)
    return f"{package}/msg/{short}"


@functools.cache
def type_store(type_name: str) -> Typestore:
    """The rosbags type store that holds ``type_name`` and its dependencies, parsed from :func:`message_definition`.

    Raises
    ------
    DefinitionNotFoundError
        If the ``.msg`` of the type or of one of its dependencies is not installed.
    """
    _STORE.register(get_types_from_msg(message_definition(type_name), full_type_name(type_name)))
    return _STORE


@functools.cache
def type_hash(type_name: str) -> str:
    """RIHS01 type description hash of ``type_name`` (``'RIHS01_<64 hex>'``), from its installed definition."""
    return type_store(type_name).hash_rihs01(full_type_name(type_name))
