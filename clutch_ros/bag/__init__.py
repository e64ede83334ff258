"""MCAP recording in the rosbag2 layout: writer, reader, schemas and run traces.

- :class:`BagWriter` stores serialized CDR messages with their ``ros2msg``
  schemas (read from the installed ``.msg`` files) in chunked, compressed MCAP,
  and writes ``metadata.yaml`` so ``ros2 bag``, Foxglove and rosbags open it.
- :class:`BagReader` reads it back, recovering files whose writer was killed.
- :func:`load_trace` / :func:`write_trace` convert between bags and
  :class:`~clutch_ros.core.trace.RunTrace`.

May import: :mod:`clutch_ros.core` (never rclpy: bags are written and read without ROS).
"""

from clutch_ros.bag.convert import ANALYSIS_TOPICS, MissingTopicError, load_trace, recover_bag, write_trace
from clutch_ros.bag.reader import BagError, BagMessage, BagNotFoundError, BagReader, CorruptBagError, EmptyBagError
from clutch_ros.bag.writer import BagWriteError, BagWriter

__all__ = [
    "ANALYSIS_TOPICS", "BagError", "BagMessage", "BagNotFoundError", "BagReader", "BagWriteError", "BagWriter",
    "CorruptBagError", "EmptyBagError", "MissingTopicError", "load_trace", "recover_bag", "write_trace",
]
