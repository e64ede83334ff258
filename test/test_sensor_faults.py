"""Sensor faults in a closed-loop launch: the estimator detects them, the supervisor opens the clutch safely."""

from __future__ import annotations

import numpy as np
import pytest

from clutch_ros.analysis.metrics import launch_metrics
from clutch_ros.analysis.sim import simulate
from clutch_ros.core.params import RPM, DrivelineParams
from clutch_ros.plant.sensors import SensorFault, SensorParams

PLANT = DrivelineParams(clutch_mu=0.3)
PRODUCTION = SensorParams(sensor_model="production")
START = 0.4
"""Fault time (s): the nominal pwlq launch at mu 0.3 slips until 0.85 s."""

FAULTS = {
    "frozen engine speed": (SensorFault("engine_speed", "frozen", START), "frozen"),
    "dropped clutch speed": (SensorFault("clutch_speed", "dropped", START), "dropped"),
    "engine torque estimate 20 Nm high": (SensorFault("engine_torque", "offset", START, 20.0), "bias"),
}


def launch(fault: SensorFault, controller: str = "pwlq"):  # type: ignore[no-untyped-def]
    return simulate(controller=controller, plant=PLANT, sensors=PRODUCTION, state_source="estimated",
                    faults=[fault], reuse=True)


@pytest.fixture(scope="module", params=sorted(FAULTS))
def faulty(request):  # type: ignore[no-untyped-def]
    fault, kind = FAULTS[request.param]
    return fault, kind, launch(fault)


def test_the_estimator_detects_the_fault_within_0_1_s(faulty) -> None:
    fault, kind, trace = faulty
    detected = trace.metadata["fault_times"]
    assert list(detected) == [fault.channel]
    assert trace.metadata["detected_faults"] == {fault.channel: kind}
    assert START <= detected[fault.channel] <= START + 0.1, detected
    first = int(np.argmax(trace.sensor_fault))
    assert trace.sensor_fault[first:].all() and not trace.sensor_fault[:first].any()
    # the controller learns of it at most the filter's lag (2 samples) after the sample it was seen in
    assert trace.time[first] <= detected[fault.channel] + 0.02 + 1e-9


def test_the_supervisor_opens_the_clutch_at_its_rate_limit_and_the_engine_lives(faulty) -> None:
    _, _, trace = faulty
    first = int(np.argmax(trace.sensor_fault))
    demand = trace.clutch_demand[first:]
    step = PLANT.clutch_rate_max * PLANT.sample_time
    drops = -np.diff(trace.clutch_demand[first - 1:])
    assert (drops >= -1e-9).all() and (drops <= step + 1e-9).all()
    # from its last value to zero at the rate limit, then held open
    open_at = int(np.argmax(demand == 0.0))
    assert demand[open_at:].max() == 0.0
    assert open_at <= int(np.ceil(trace.clutch_demand[first - 1] / step))
    # while it opens, the engine is asked for the torque the clutch still takes; once open, left to its idle governor
    assert (trace.engine_request[first:] >= 0.0).all()
    assert (trace.engine_request[first + open_at + 20:] < 5.0).all()
    assert trace.fallback[first:].all()
    metrics = launch_metrics(trace)
    assert not metrics["stalled"] and metrics["lockup_time_s"] is None
    assert trace.engine_speed[first:].min() > 700.0 * RPM


def test_a_fault_after_lock_up_keeps_the_clutch_clamped() -> None:
    fault = SensorFault("engine_speed", "frozen", 1.2)
    trace = launch(fault)
    assert 1.2 <= trace.metadata["fault_times"]["engine_speed"] <= 1.3
    first = int(np.argmax(trace.sensor_fault))
    assert trace.locked[first:].all()
    assert (trace.clutch_demand[first:] == PLANT.clutch_torque_max).all()
    assert not launch_metrics(trace)["stalled"]


@pytest.mark.parametrize("controller", ["pi", "empc"])
def test_other_strategies_open_the_clutch_on_a_dropped_speed(controller: str) -> None:
    trace = launch(SensorFault("clutch_speed", "dropped", START), controller)
    first = int(np.argmax(trace.sensor_fault))
    assert first > 0 and trace.clutch_demand[-1] == 0.0
    assert not launch_metrics(trace)["stalled"] and trace.engine_speed.min() > 700.0 * RPM


def test_a_wheel_speed_lost_at_low_speed_is_detected_once_the_wheel_should_be_read() -> None:
    # at 0.4 s the wheel turns below the ABS sensor's 2 rad/s, where NaN is its normal dropout: the silence counts
    # once the estimate is three standard deviations above 2 + 3 rad/s (measured 0.43 s after the fault)
    trace = launch(SensorFault("wheel_speed", "dropped", START))
    assert trace.metadata["detected_faults"] == {"wheel_speed": "dropped"}
    assert START <= trace.metadata["fault_times"]["wheel_speed"] <= START + 0.5
    assert not launch_metrics(trace)["stalled"] and trace.engine_speed.min() > 700.0 * RPM
