"""State and parameter estimation from production measurements.

* :mod:`.kalman`: the linear Kalman predict and update steps (NaN rows skipped, Joseph form);
* :mod:`.hybrid`: :class:`~clutch_ros.estimation.hybrid.DrivelineEstimator`, a mode-switching
  (slip/stick) Kalman filter of the reduced driveline that estimates the speeds, the shaft and
  engine torques and the clutch friction coefficient, with its health and sensor-fault
  detection (docs/estimation.md);
* :mod:`.offline`: :func:`~clutch_ros.estimation.offline.estimate_trace`, the sensor model and the
  filter over a recorded launch.

May import: clutch_ros.core and clutch_ros.plant.
"""

from clutch_ros.estimation.hybrid import DrivelineEstimator, Estimate, EstimatorHealth, EstimatorParams
from clutch_ros.estimation.kalman import KalmanError, predict, update
from clutch_ros.estimation.offline import estimate_trace

__all__ = ["DrivelineEstimator", "Estimate", "EstimatorHealth", "EstimatorParams", "KalmanError", "estimate_trace",
           "predict", "update"]
