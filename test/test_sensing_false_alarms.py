"""Healthy production sensors raise no fault alarm in any launch of the sensing results table (bench/sensing.py)."""

from __future__ import annotations

import pytest

from clutch_ros.analysis.metrics import launch_metrics
from clutch_ros.analysis.sim import simulate
from clutch_ros.core.params import DrivelineParams
from clutch_ros.plant.sensors import SensorParams

PRODUCTION = SensorParams(sensor_model="production")
STRATEGIES = ("pi", "pwlq", "empc")
PLANTS = ("reduced", "extended")
MUS = (0.15, 0.3, 0.4)
CASES = [(s, plant, mu) for s in STRATEGIES for plant in PLANTS for mu in MUS]


@pytest.mark.parametrize("strategy, plant, mu", CASES, ids=[f"{s}-{p}-{mu:g}" for s, p, mu in CASES])
def test_no_alarm_on_healthy_production_sensors(strategy: str, plant: str, mu: float) -> None:
    # the table's 3 s launch: the alarms this guards against came at 0.28-0.74 s (clutch speed dropped,
    # engine torque bias) and, on other seeds, up to 1.14 s after lock-up
    trace = simulate(controller=strategy, plant=DrivelineParams(clutch_mu=mu, plant_model=plant), duration=3.0,
                     sensors=PRODUCTION, state_source="estimated", reuse=True)
    assert trace.metadata["fault_times"] == {}
    assert not trace.sensor_fault.any() and not trace.fallback.any()
    metrics = launch_metrics(trace)
    assert not metrics["stalled"]
    if strategy != "pwlq" or mu > 0.15:  # pwlq at mu 0.15 slips past 3 s on ideal sensors too
        assert metrics["lockup_time_s"] is not None and metrics["lockup_time_s"] < 2.0, metrics["lockup_time_s"]
