"""The ROS 2 layer, and the only package that imports rclpy: thin nodes around the core.

* :mod:`.plant`, :mod:`.controller`, :mod:`.reference`, :mod:`.recorder`: the four nodes,
  one ``main()`` each;
* :mod:`.launcher`: ``clutch_ros launch``, the four nodes as processes and the launch report;
* :mod:`.player` and :mod:`.replay`: bags republished on the graph (``clutch_ros replay``);
* :mod:`.messages`: messages to and from the core's signals; :mod:`.ros_params`: dataclass
  parameters declared, validated and updated on a node;
* :mod:`.runner`, :mod:`.spinner`, :mod:`.parameter_watch`: the node life cycle and the
  executor of each node, the recorder's wait loop, and parameter events;
* :mod:`.graph_wait`: the launcher's wait for the nodes, in a process of its own.

May import: every package of clutch_ros except :mod:`clutch_ros.experiments`.
"""
