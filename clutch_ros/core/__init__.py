"""Plain data every layer shares: parameters, signals, topic names, run traces and provenance.

* :mod:`.params`: :class:`~clutch_ros.core.params.DrivelineParams` and the frozen-dataclass
  machinery (:class:`~clutch_ros.core.params.ParamsBase`, :func:`~clutch_ros.core.params.spec`)
  that every node and offline tool validates its parameters with;
* :mod:`.signals`: the measurement, reference and command samples that cross block boundaries;
* :mod:`.topics`: the ROS topic names, joint names and reference fields of the interface;
* :mod:`.trace`: :class:`~clutch_ros.core.trace.RunTrace`, the aligned arrays of one launch;
* :mod:`.provenance`: version, source revision and the packaged data directory.

May import: nothing of clutch_ros outside this package (and the version).
"""
