"""What the recorder node reads: its parameters, without ROS.

:class:`RecorderParams` is declared on the recorder node (``clutch_ros.ros.recorder``)
and read by the documentation generator; :data:`LIST_PARAMETERS` names the two
string-array parameters the node declares besides the dataclass fields.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from clutch_ros.core.params import ParamsBase, spec

__all__ = ["LIST_PARAMETERS", "RecorderParams"]


@dataclasses.dataclass(frozen=True)
class RecorderParams(ParamsBase):
    """Parameters of the recorder node (read at start)."""

    node_name: ClassVar[str] = "recorder"

    bag: str = spec("", "bag directory to create; empty for bags/<date>_<time>", read_only=True)
    compression: str = spec("zstd", "chunk compression", choices=("zstd", "lz4", "none"), read_only=True)
    chunk_interval: float = spec(0.5, "longest time a message waits before its chunk is written", unit="s",
                                 lo=0.0, hi=60.0, read_only=True)
    chunk_size: int = spec(1 << 20, "uncompressed chunk size limit", unit="bytes", lo=1024, hi=1 << 30,
                           read_only=True)
    run_config: str = spec("", "run configuration (JSON) from the launcher, stored in the bag", read_only=True)
    query_parameters: bool = spec(True, "read every node's parameters through its parameter services",
                                  read_only=True)
    drain_time: float = spec(0.3, "after SIGINT or SIGTERM, keep receiving this long before closing", unit="s",
                             lo=0.0, hi=10.0, read_only=True)


LIST_PARAMETERS: dict[str, str] = {
    "topics": "topics to add ('/name' or '/name:pkg/msg/Type') or to leave out ('-/name')",
    "ready_topics": "topics whose publishers the recorder must see before it logs 'ready' "
                    "(the launcher starts the plant only then)",
}
"""The recorder's read-only string-array parameters (no default) and their descriptions."""
