"""Launch MPC: the problem over the PWA design model, its online solution, and its explicit solution.

* :mod:`.problem`: weights, constraints, parameter vector, one parametric program per mode sequence;
* :mod:`.online`: the same problem solved at every step (DAQP or HiGHS, called directly);
* :mod:`.mpqp`: the multiparametric solver (critical-region exploration);
* :mod:`.partition`: the versioned partition file;
* :mod:`.locate`: point location in the partition;
* :mod:`.kernel`: the compiled point location, on the flat arrays of
  :mod:`.region_tree` (laid out as :mod:`.layout` says);
* :mod:`.lp`: the small linear programs of the offline geometry.

May import: :mod:`clutch_ros.core` and :mod:`clutch_ros.plant` (the PWA design model).
"""
