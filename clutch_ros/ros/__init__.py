"""The ROS 2 layer, and the only package that imports rclpy: thin nodes around the core.

* :mod:`.plant`, :mod:`.controller`, :mod:`.reference`, :mod:`.recorder`: the four nodes,
  one ``main()`` each;
* :mod:`.launcher`: ``clutch_ros launch``, the four nodes as processes and the launch report;
* :mod:`.player` and :mod:`.replay`: bags republished on the graph (``clutch_ros replay``);
* :mod:`.messages`: messages to and from the core's signals; :mod:`.ros_params`: dataclass
  parameters declared, validated and updated on a node;
* :mod:`.spinner`, :mod:`.runner`, :mod:`.parameter_watch`: the single-threaded wait,
  the node life cycle and parameter events.

May import: every package of clutch_ros except :mod:`clutch_ros.experiments`.
"""
