"""The estimator run offline over a recorded launch: true trace in, sensor model, filter, estimates out."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.signals import Command, Measurement
from clutch_ros.core.trace import RunTrace
from clutch_ros.estimation.hybrid import DrivelineEstimator, Estimate, EstimatorParams
from clutch_ros.plant.sensors import SensorFault, SensorModel, SensorParams, samples_from_trace

__all__ = ["estimate_trace"]


def estimate_trace(trace: RunTrace, plant: DrivelineParams, *, sensors: SensorParams | None = None,
                   params: EstimatorParams | None = None, design: DrivelineParams | None = None,
                   faults: Sequence[SensorFault] = ()) -> tuple[list[Measurement], list[Estimate]]:
    """Measure the true launch ``trace`` of the reduced plant ``plant`` and filter it.

    The samples are rebuilt with :func:`~clutch_ros.plant.sensors.samples_from_trace`,
    measured by a :class:`~clutch_ros.plant.sensors.SensorModel` (production
    sensors by default, with ``faults``), and each measurement goes to a
    :class:`~clutch_ros.estimation.hybrid.DrivelineEstimator` with the command
    of the row before (the one held over the last sample). ``design`` is what
    the estimator knows of the driveline (default: the defaults, nominal mu).
    Returns the measurements and the estimates, one per trace row.
    """
    sensors = sensors or SensorParams(sensor_model="production")
    model = SensorModel(sensors, plant, faults=tuple(faults))
    estimator = DrivelineEstimator(params, design or DrivelineParams(), sensors)
    measurements: list[Measurement] = []
    estimates: list[Estimate] = []
    demand = np.asarray(trace.clutch_demand, dtype=float)
    request = np.asarray(trace.engine_request, dtype=float)
    command: Command | None = None
    for k, sample in enumerate(samples_from_trace(trace, plant)):
        y = model.measure(sample)
        measurements.append(y)
        estimates.append(estimator.step(y, command))
        command = Command(float(demand[k]), float(request[k]))
    return measurements, estimates
