"""Closed-loop runs without ROS, and what is measured on them.

* :mod:`.configuration`: what each node reads, and checks of parameter files against it;
* :mod:`.sim`: one headless launch on the same core objects the nodes use (``clutch_ros sim``);
* :mod:`.continuous`: the closed loop with the law acting continuously (the paper's gains);
* :mod:`.sweep`: parameter studies over :func:`~clutch_ros.analysis.sim.simulate` (``clutch_ros sweep``);
* :mod:`.metrics`: the launch metrics of a :class:`~clutch_ros.core.trace.RunTrace`;
* :mod:`.plots`: launch and comparison figures;
* :mod:`.analyze`: metrics and figures from recorded bags (``clutch_ros analyze``);
* :mod:`.replay`: recorded states fed to another controller, offline.

May import: :mod:`clutch_ros.core`, :mod:`~clutch_ros.plant`, :mod:`~clutch_ros.mpc`,
:mod:`~clutch_ros.control` and :mod:`~clutch_ros.bag`.
"""
