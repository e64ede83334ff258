"""The supervisor's stall guard, on single samples and on whole launches."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from clutch_ros.analysis.metrics import launch_metrics
from clutch_ros.analysis.sim import simulate
from clutch_ros.control.supervisor import ControllerParams, Supervisor
from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.signals import Command, ControlOutput, Measurement, ReferenceSample

PLANT = DrivelineParams()
REF = ReferenceSample(stamp_ns=0, r=500.0, r_d1=0.0, r_d2=0.0, r_d3=0.0)
RPM = 2.0 * np.pi / 60.0


class Fixed:
    """A controller that always asks for the same command."""

    name = "fixed"

    def __init__(self, clutch: float, engine: float) -> None:
        self.command = Command(clutch, engine)

    def reset(self) -> None:
        pass

    def initialize(self, y, ref, previous) -> None:  # type: ignore[no-untyped-def]
        pass

    def step(self, y: Measurement, ref: ReferenceSample) -> ControlOutput:
        return ControlOutput(self.command)


def sample(engine_rpm: float, clutch_rpm: float, engine_torque: float, clutch_torque: float) -> Measurement:
    return Measurement(stamp_ns=0, engine_speed=engine_rpm * RPM, clutch_speed=clutch_rpm * RPM, wheel_speed=0.0,
                       engine_torque=engine_torque, clutch_torque=clutch_torque, shaft_torque=0.0)


def test_guard_cuts_the_excess_torque_and_asks_for_full_engine_torque() -> None:
    params = ControllerParams()
    supervisor = Supervisor(Fixed(80.0, 20.0), PLANT, params)
    y = sample(800.0, 300.0, 40.0, 90.0)
    limit = 40.0 + PLANT.engine_inertia * (y.engine_speed - params.stall_guard_speed) / params.stall_guard_horizon
    out = supervisor.step(y, REF)
    assert supervisor.guarding and supervisor.guard_samples == 1
    assert out.command.clutch_torque == pytest.approx(80.0 - params.stall_guard_gain * (90.0 - limit))
    assert out.command.engine_torque == pytest.approx(PLANT.engine_torque_limit(y.engine_speed))


def test_guard_is_idle_with_margin_inside_the_band_and_when_turned_off() -> None:
    high = Supervisor(Fixed(80.0, 20.0), PLANT)
    assert high.step(sample(2000.0, 300.0, 40.0, 90.0), REF).command == Command(80.0, 20.0)
    assert not high.guarding
    stuck = Supervisor(Fixed(80.0, 20.0), PLANT)
    stuck.step(sample(750.0, 750.0, 40.0, 90.0), REF)
    assert not stuck.guarding
    off = Supervisor(Fixed(80.0, 20.0), PLANT, ControllerParams(stall_guard_speed=0.0))
    assert off.step(sample(800.0, 300.0, 40.0, 90.0), REF).command == Command(80.0, 20.0)


@pytest.mark.parametrize("mu", [0.3, 0.4, 0.5])
def test_guard_keeps_the_engine_above_the_margin_where_the_bare_law_does_not(mu: float) -> None:
    plant = dataclasses.replace(PLANT, clutch_mu=mu)
    guarded = launch_metrics(simulate(controller="pwlq", plant=plant, duration=3.0))
    bare = launch_metrics(simulate(controller="pwlq", plant=plant, duration=3.0,
                                   controller_params=ControllerParams(stall_guard_speed=0.0)))
    assert guarded["lockup_time_s"] is not None and not guarded["stalled"]
    assert guarded["min_engine_rpm"] > bare["min_engine_rpm"] + 50.0, (guarded, bare)
    assert guarded["min_engine_rpm"] > (700.0 if mu < 0.5 else 650.0), guarded
    assert bare["min_engine_rpm"] < 700.0, bare


def test_a_nominal_launch_never_wakes_the_guard() -> None:
    guarded = simulate(controller="pwlq", plant=PLANT, duration=3.0)
    bare = simulate(controller="pwlq", plant=PLANT, duration=3.0,
                    controller_params=ControllerParams(stall_guard_speed=0.0))
    np.testing.assert_array_equal(guarded.clutch_demand, bare.clutch_demand)
    np.testing.assert_array_equal(guarded.engine_speed, bare.engine_speed)
