"""The simulated car: the hybrid driveline plants and their linear design models.

* :mod:`.base`: clutch states, the plant sample, the energy account and the step contract;
* :mod:`.reduced`: the paper's reduced driveline (engine, clutch, drive shaft, vehicle);
* :mod:`.extended`: the extended driveline (torsion damper, tyre slip, drag, grade, torque limits);
* :mod:`.batch`: many reduced plants stepped together (sweeps);
* :mod:`.driveline`: :class:`~clutch_ros.plant.driveline.Driveline`, the one face of either model;
* :mod:`.pwa`: the piecewise-affine design models the controllers are synthesised on.

May import: :mod:`clutch_ros.core`.
"""
