"""clutch_ros: a ROS 2 bench for dry-clutch launch control of an automated manual transmission."""

__version__ = "0.1.0"
