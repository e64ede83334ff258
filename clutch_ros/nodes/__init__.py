"""ROS 2 nodes: thin shells that turn messages into core objects and back."""
