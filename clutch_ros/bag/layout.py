"""The rosbag2 bag layout: a directory holding ``<name>_0.mcap`` and ``metadata.yaml``.

``metadata.yaml`` follows rosbag2 version 9 (ROS 2 Jazzy): per topic its type,
``cdr`` serialization, the offered QoS profiles as a list of mappings with
lower-case policy names, and the RIHS01 ``type_description_hash``. The same
profiles go, as a YAML string, into the ``offered_qos_profiles`` entry of each
MCAP channel, next to ``topic_type_hash``, which is what
``rosbag2_storage_mcap`` writes and reads.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "METADATA_FILE",
    "ROSBAG2_VERSION",
    "INFINITE_DURATION",
    "TopicInfo",
    "default_qos_profile",
    "qos_profiles_yaml",
    "bag_metadata",
    "write_metadata_yaml",
    "mcap_file_in",
]

METADATA_FILE = "metadata.yaml"
ROSBAG2_VERSION = 9
INFINITE_DURATION = {"sec": 9223372036, "nsec": 854775807}
"""rmw's 'infinite' duration as rosbag2 writes it."""


@dataclasses.dataclass
class TopicInfo:
    """One recorded topic and its running statistics."""

    name: str
    type: str
    type_hash: str
    qos_profiles: list[dict[str, Any]]
    serialization_format: str = "cdr"
    message_count: int = 0

    def metadata_entry(self) -> dict[str, Any]:
        return {
            "topic_metadata": {
                "name": self.name,
                "type": self.type,
                "serialization_format": self.serialization_format,
                "offered_qos_profiles": list(self.qos_profiles),
                "type_description_hash": self.type_hash,
            },
            "message_count": self.message_count,
        }


def default_qos_profile(*, depth: int = 10, reliability: str = "reliable", durability: str = "volatile",
                        history: str = "keep_last") -> dict[str, Any]:
    """A QoS profile mapping in the rosbag2 version 9 spelling."""
    return {
        "history": history,
        "depth": int(depth),
        "reliability": reliability,
        "durability": durability,
        "deadline": dict(INFINITE_DURATION),
        "lifespan": dict(INFINITE_DURATION),
        "liveliness": "automatic",
        "liveliness_lease_duration": dict(INFINITE_DURATION),
        "avoid_ros_namespace_conventions": False,
    }


def qos_profiles_yaml(profiles: Sequence[Mapping[str, Any]]) -> str:
    """Profiles as the YAML string stored in MCAP channel metadata (empty string for none)."""
    if not profiles:
        return ""
    return yaml.safe_dump([dict(p) for p in profiles], default_flow_style=False, sort_keys=False).strip()


def bag_metadata(*, file_name: str, topics: Sequence[TopicInfo], start_ns: int, end_ns: int,
                 custom_data: Mapping[str, str] | None = None, ros_distro: str = "jazzy") -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping for one MCAP file."""
    count = sum(t.message_count for t in topics)
    start = start_ns if count else 0
    duration = max(0, end_ns - start_ns) if count else 0
    return {
        "version": ROSBAG2_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": count,
        "topics_with_message_count": [t.metadata_entry() for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [{
            "path": file_name,
            "starting_time": {"nanoseconds_since_epoch": start},
            "duration": {"nanoseconds": duration},
            "message_count": count,
        }],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ros_distro,
    }


def write_metadata_yaml(directory: Path, information: Mapping[str, Any]) -> Path:
    """Write ``metadata.yaml`` atomically (temporary file, then rename)."""
    path = Path(directory) / METADATA_FILE
    tmp = path.with_suffix(".yaml.tmp")
    tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": dict(information)},
                                  default_flow_style=False, sort_keys=False), encoding="utf-8")
    tmp.replace(path)
    return path


def mcap_file_in(directory: Path) -> Path | None:
    """The MCAP file of a bag directory: the one ``metadata.yaml`` names, else the only ``*.mcap``."""
    directory = Path(directory)
    meta = directory / METADATA_FILE
    if meta.is_file():
        try:
            info = (yaml.safe_load(meta.read_text(encoding="utf-8")) or {}).get("rosbag2_bagfile_information", {})
            for name in info.get("relative_file_paths", []) or []:
                candidate = directory / str(name)
                if candidate.is_file():
                    return candidate
        except (yaml.YAMLError, AttributeError, OSError):
            pass
    files = sorted(directory.glob("*.mcap"))
    return files[0] if files else None
