"""Batched closed loop: each launch of simulate_batch equals the one-by-one simulate, and so do its metrics."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from clutch_ros.analysis.batch import RECORDED, batch_metrics, simulate_batch
from clutch_ros.analysis.metrics import EXTRA_KEYS, METRIC_KEYS, launch_metrics
from clutch_ros.analysis.sim import design_parameters, simulate
from clutch_ros.control.base import UnknownStrategyError
from clutch_ros.control.batch import DesignBatch, ReferenceBatch, SupervisorBatch, make_batch_controller
from clutch_ros.control.reference import ReferenceParams
from clutch_ros.control.supervisor import ControllerParams, controller_options
from clutch_ros.core.params import RPM, DrivelineParams, ParameterError

P = DrivelineParams
SCENARIOS = [  # (plant, pedal): nominal lock-up, a lining that never locks, a grab, a low engine speed,
    (P(), 0.85),  # a heavy car uphill, and a different pedal and start
    (P(clutch_mu=0.15), 0.85),
    (P(clutch_mu=0.5), 0.6),
    (P(initial_engine_speed=900 * RPM), 0.85),
    (P(vehicle_mass=1600.0, grade=0.05), 1.0),
    (P(clutch_mu=0.3, initial_engine_speed=1900 * RPM), 0.3),
]
GUARD_OFF = ControllerParams(stall_guard_speed=0.0)
MEASURED = ("engine_speed", "clutch_speed", "wheel_speed", "engine_torque", "clutch_torque", "shaft_torque")


def assert_close(got: np.ndarray, want: np.ndarray, name: str, tolerance: float = 1e-9) -> None:
    """|got - want| <= tolerance max(1, |want|): absolute below 1, relative where values exceed 1."""
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    assert got.shape == want.shape, name
    both_nan = np.isnan(got) & np.isnan(want)
    error = np.where(both_nan, 0.0, np.abs(got - want))
    bound = tolerance * np.maximum(1.0, np.abs(want))
    worst = int(np.argmax(error - bound))
    assert np.all(error <= bound), f"{name}: sample {worst} has {got[worst]!r}, want {want[worst]!r}"


def run_both(controller: str, params: ControllerParams, reference: ReferenceParams | None = None):
    plants = [p for p, _ in SCENARIOS]
    pedals = [pedal for _, pedal in SCENARIOS]
    batch = simulate_batch(controller=controller, plants=plants, pedal=pedals, controller_params=params,
                           reference=reference)
    single = [simulate(controller=controller, plant=p, pedal=pedal, controller_params=params, reference=reference)
              for p, pedal in SCENARIOS]
    return batch, single


# pwlq_integral: DrivelineBatch and the scalar plant differ by rounding (1e-11 Nm), which its integral gains
# carry to 1.6e-9 Nm of engine request in one launch; its controller alone is bit-exact (test below).
@pytest.mark.parametrize("controller, tolerance", [("pwlq", 1e-9), ("pi", 1e-9), ("pwlq_integral", 1e-8)])
@pytest.mark.parametrize("params", [ControllerParams(), GUARD_OFF], ids=["guard", "no_guard"])
def test_each_batch_launch_equals_simulate(controller: str, tolerance: float, params: ControllerParams) -> None:
    batch, single = run_both(controller, params)
    assert batch.n == len(SCENARIOS)
    for k, want in enumerate(single):
        got = batch.trace(k)
        np.testing.assert_array_equal(got.time, want.time)
        for name in RECORDED:
            assert_close(getattr(got, name), getattr(want, name), f"launch {k} {name}", tolerance)
        for name in ("controller_region", "infeasible", "fallback", "strategy"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
        assert np.all(np.isnan(got.compute_time_us))
        assert got.lock_band == want.lock_band
        assert got.metadata["plant"] == want.metadata["plant"] and got.metadata["design"] == want.metadata["design"]


@pytest.mark.parametrize("controller", ["pwlq", "pi", "pwlq_integral"])
@pytest.mark.parametrize("profile", ["s_curve", "pedal"])
@pytest.mark.parametrize("params", [ControllerParams(), GUARD_OFF], ids=["guard", "no_guard"])
def test_batched_controller_answers_the_recorded_rows_bit_for_bit(controller: str, profile: str,
                                                                  params: ControllerParams) -> None:
    # the rows simulate recorded, fed to the batched reference, controller and supervisor
    reference = ReferenceParams(profile=profile)
    single = [simulate(controller=controller, plant=p, pedal=pedal, controller_params=params, reference=reference)
              for p, pedal in SCENARIOS]
    designs = DesignBatch([design_parameters(p) for p, _ in SCENARIOS])
    generator = ReferenceBatch(reference, designs, [pedal for _, pedal in SCENARIOS])
    supervisor = SupervisorBatch(make_batch_controller(controller, designs, controller_options(controller, params)),
                                 designs, params)
    column = lambda name, k: np.array([getattr(t, name)[k] for t in single])  # noqa: E731
    for k in range(len(single[0])):
        y = SimpleNamespace(**{name: column(name, k) for name in MEASURED})
        ref = generator.sample(k * 10_000_000)
        clutch, engine, mode = supervisor.step(y, ref)
        for name, value in (("reference", ref.r), ("reference_d3", ref.r_d3), ("pedal", ref.pedal),
                            ("engine_launch_speed", ref.engine_launch_speed), ("clutch_demand", clutch),
                            ("engine_request", engine), ("controller_mode", mode)):
            np.testing.assert_array_equal(np.broadcast_to(value, (len(single),)), column(name, k), f"{k} {name}")


def test_the_sample_holds_a_lock_up_a_stall_and_a_launch_that_never_locks() -> None:
    pwlq, _ = run_both("pwlq", GUARD_OFF)
    metrics = batch_metrics(pwlq)
    assert not math.isnan(metrics["lockup_time_s"][0]) and not metrics["stalled"][0]
    assert math.isnan(metrics["lockup_time_s"][1])  # mu 0.15 with pwlq
    assert metrics["stalled"][2] and pwlq.stalled[-1, 2]  # mu 0.5 with the stall guard off
    guarded = simulate_batch(controller="pwlq", plants=[SCENARIOS[2][0]], pedal=SCENARIOS[2][1])
    assert not guarded.stalled.any()


@pytest.mark.parametrize("controller", ["pwlq", "pi"])
def test_pedal_profile_per_launch_equals_simulate(controller: str) -> None:
    batch, single = run_both(controller, ControllerParams(), ReferenceParams(profile="pedal"))
    for k, want in enumerate(single):
        for name in RECORDED:
            assert_close(getattr(batch.trace(k), name), getattr(want, name), f"launch {k} {name}")
    assert len(set(batch.reference[-1])) > 1  # the pedal and the car set each launch's target


@pytest.mark.parametrize("controller", ["pwlq", "pi"])
def test_batch_metrics_equal_launch_metrics_of_each_trace(controller: str) -> None:
    batch, single = run_both(controller, GUARD_OFF)
    metrics = batch_metrics(batch)
    assert list(metrics) == list(launch_metrics(single[0]))  # the same keys, in the same order
    assert set(METRIC_KEYS + EXTRA_KEYS) <= set(metrics)
    for k, trace in enumerate(single):
        for source in (launch_metrics(batch.trace(k)), launch_metrics(trace)):
            for key, want in source.items():
                if key.startswith("compute_time") and want is not None:
                    continue  # simulate times its steps; the batch does not record a compute time
                got = metrics[key][k]
                if want is None:
                    assert np.isnan(got), (k, key, got)
                elif isinstance(want, bool):
                    assert bool(got) is want, (k, key)
                else:
                    assert_close(np.array([got]), np.array([want]), f"launch {k} {key}")


def test_torque_limit_is_the_scalar_curve() -> None:
    designs = DesignBatch([P(), P(engine_torque_max=200.0)])
    speeds = np.concatenate([[0.0, 52.36, 73.30, 733.04, 800.0], np.linspace(0.0, 800.0, 997)])
    both = np.repeat(speeds[None, :], 2, axis=0)
    for design in designs.unique:
        batch = DesignBatch([design] * speeds.size).engine_torque_limit(speeds)
        np.testing.assert_array_equal(batch, [design.engine_torque_limit(float(w)) for w in speeds])
    mixed = DesignBatch([P(), P(engine_torque_max=200.0)] * speeds.size)
    w = both.T.reshape(-1)
    np.testing.assert_array_equal(mixed.engine_torque_limit(w),
                                  [mixed.unique[k % 2].engine_torque_limit(float(x)) for k, x in enumerate(w)])


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="plant_model"):
        simulate_batch(controller="pwlq", plants=[P(plant_model="extended")])
    with pytest.raises(ParameterError, match="empc"):
        simulate_batch(controller="empc", plants=[P()])
    with pytest.raises(UnknownStrategyError):
        simulate_batch(controller="lqr", plants=[P()])
    with pytest.raises(ParameterError, match="pedal"):
        simulate_batch(controller="pi", plants=[P(), P()], pedal=[0.5, 1.5])
    with pytest.raises(ParameterError, match="designs"):
        simulate_batch(controller="pi", plants=[P(), P()], designs=[P()])


def test_plant_tables_are_those_of_the_scalar_plant() -> None:
    from clutch_ros.plant.batch import MODES, DrivelineBatch
    from clutch_ros.plant.reduced import ReducedDriveline

    plist = [P(), P(clutch_mu=0.17, static_friction_ratio=1.1), P(vehicle_mass=1500.0, grade=0.05),
             P(initial_engine_speed=90.0), P(clutch_mu=0.4, clutch_torque_max=300.0)]
    batch = DrivelineBatch(plist)
    assert batch.group.tolist() == [0, 1, 2, 0, 3]  # a different start shares the maps
    for g, params in enumerate(batch.first):
        scalar = ReducedDriveline(params)
        for m, key in enumerate(MODES):
            mode = scalar.modes[key]
            E = mode.E.copy()
            E[9:, 9:] = np.eye(4)
            batch._exponentiate(np.array([batch.table[g, m]]))
            np.testing.assert_array_equal(batch.E[batch.table[g, m]], E)
            np.testing.assert_array_equal(batch.M[batch.table[g, m]], mode.M)
            for slot, a in zip((0, 1) if key[0] == 2 else (0,), mode.events):
                np.testing.assert_array_equal(batch.guard[g, m, slot], a)
        launches = batch.group == g
        assert set(batch.gain[launches]) == {scalar._gain} and set(batch.load[launches]) == {scalar.load}
        assert set(batch.tolerance[launches]) == {scalar.tolerance}
    assert batch.order == max(mode.order for p in batch.first for mode in ReducedDriveline(p).modes.values())


def test_plant_without_energy_account_steps_the_same() -> None:
    from clutch_ros.core.signals import Command
    from clutch_ros.plant.batch import DrivelineBatch
    from clutch_ros.plant.driveline import Driveline

    plist = [P(), P(clutch_mu=0.15), P(initial_engine_speed=900 * RPM)]
    kept, skipped = DrivelineBatch(plist), DrivelineBatch(plist, energy=False)
    kept.reset(), skipped.reset()
    for k in range(200):
        a, b = kept.step(60.0 + k, 40.0), skipped.step(60.0 + k, 40.0)
        np.testing.assert_array_equal(a.engine_speed, b.engine_speed)
        np.testing.assert_array_equal(a.shaft_torque, b.shaft_torque)
    scalar = [Driveline(p) for p in plist]
    for plant in scalar:
        plant.reset()
        for k in range(200):
            plant.step(Command(clutch_torque=60.0 + k, engine_torque=40.0))
    np.testing.assert_allclose(kept.energy()["residual"], [plant.energy().residual for plant in scalar], atol=1e-9)
    with pytest.raises(RuntimeError, match="energy"):
        skipped.energy()
