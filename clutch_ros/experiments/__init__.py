"""Studies built on the library: the paper rerun (:mod:`.paper`).

May import: every package of clutch_ros except :mod:`clutch_ros.ros`.
"""
