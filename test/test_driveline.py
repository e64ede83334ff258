"""The driveline plant core: energy balance, an independent reference integration,
located lock and breakaway, no chatter at the friction limit, stall and idle,
and the parameter set it is built from."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from scipy.integrate import solve_ivp

from clutch_ros.core.params import RPM, DrivelineParams, ParameterError
from clutch_ros.core.signals import Command, Measurement
from clutch_ros.plant.base import engine_request, rate_limit
from clutch_ros.plant.driveline import (
    SLIP_NEGATIVE,
    SLIP_POSITIVE,
    STICK,
    CommandError,
    Driveline,
    PlantSample,
    open_loop_profile,
    reduced_rhs,
    stuck_clutch_torque,
)
from clutch_ros.plant.reduced import RUNNING

LAUNCH_SAMPLES = 300  # 3 s


def run(plant: Driveline, commands, samples: int) -> list[PlantSample]:
    out = [plant.sample()]
    for k in range(samples):
        out.append(plant.step(commands(k * plant.params.sample_time)))
    return out


def grade_for(p: DrivelineParams, engine_torque: float) -> float:
    """Road grade whose load balances ``engine_torque`` through the gear: the vehicle holds its speed."""
    return math.asin(p.gear_ratio * engine_torque / (p.wheel_radius * p.vehicle_mass * p.gravity))


# -- energy ---------------------------------------------------------------------------------

@pytest.mark.parametrize("model", ["reduced", "extended"])
@pytest.mark.parametrize("grade", [0.0, 0.05])
def test_energy_balance_closes_over_a_launch(model, grade):
    p = DrivelineParams(plant_model=model, grade=grade)
    plant = Driveline(p)
    plant.reset()
    samples = run(plant, open_loop_profile, LAUNCH_SAMPLES)
    assert samples[-1].locked, "the open-loop launch must reach lock-up within 3 s"
    e = plant.energy()
    assert e.engine_work > 10e3
    assert e.clutch_dissipation > 1e3
    assert e.damping_loss > 0.0
    if grade:
        assert e.road_loss > 0.0
    if model == "extended":
        assert e.tyre_loss > 0.0
    assert abs(e.residual) < 5e-3 * e.engine_work, e


def test_energy_balance_closes_through_a_stall():
    p = DrivelineParams()
    plant = Driveline(p)
    plant.reset(engine_speed=p.idle_speed)
    run(plant, lambda t: Command(clutch_torque=p.clutch_torque_max, engine_torque=0.0), 300)
    e = plant.energy()
    assert plant.sample().stalled
    assert e.engine_friction_loss > 0.0
    assert abs(e.residual) < 5e-3 * (e.engine_work + abs(e.kinetic)), e


# -- independent reference: solve_ivp with event location -------------------------------------

class ReferencePlant:
    """The reduced plant integrated by solve_ivp, with terminal events for lock and breakaway.

    The held inputs per sample come from the same ECU helpers as the plant
    core; the integration and the switching logic are independent of it.
    """

    def __init__(self, p: DrivelineParams, engine_speed: float, vehicle_speed: float) -> None:
        self.p = p
        w_v = vehicle_speed / p.wheel_radius
        self.x = np.array([engine_speed, p.gear_ratio * w_v, w_v, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        slip = engine_speed - self.x[1]
        if abs(slip) < 1e-9:
            slip, self.x[1] = 0.0, engine_speed
        self.clutch = STICK if slip == 0.0 else SLIP_POSITIVE if slip > 0.0 else SLIP_NEGATIVE
        self.load = p.vehicle_mass * p.gravity * math.sin(p.grade) * p.wheel_radius
        self.t = 0.0
        self.events: list[tuple[float, str]] = []
        if self.clutch == STICK and abs(self.stuck_torque(self.x)) > self.static_capacity(self.x) + 1e-8:
            self.clutch = SLIP_POSITIVE if self.stuck_torque(self.x) > 0 else SLIP_NEGATIVE

    def stuck_torque(self, x) -> float:
        return stuck_clutch_torque(x[1], x[2], x[3], engine_torque=x[6], engine_stopped=False, p=self.p)

    def static_capacity(self, x) -> float:
        return x[7] * self.p.static_mu / self.p.clutch_mu_nominal

    def step(self, command: Command) -> np.ndarray:
        p = self.p
        dt = p.sample_time
        goal = min(max(command.clutch_torque, 0.0), p.clutch_torque_max)
        next_demand = rate_limit(self.x[8], goal, p.clutch_rate_max * dt)
        u = [engine_request(p, command.engine_torque, self.x[0]), (next_demand - self.x[8]) / dt, self.load, 0.0]
        t_end = self.t + dt
        while t_end - self.t > 1e-13:
            clutch = self.clutch

            def f(t, x, clutch=clutch):
                return reduced_rhs(x, u, clutch=clutch, engine=RUNNING, p=p)

            if clutch == STICK:
                guards = [lambda t, x: self.static_capacity(x) - self.stuck_torque(x) + 1e-8,
                          lambda t, x: self.static_capacity(x) + self.stuck_torque(x) + 1e-8]
            else:
                s = 1.0 if clutch == SLIP_POSITIVE else -1.0
                guards = [lambda t, x, s=s: s * (x[0] - x[1])]
            for g in guards:
                g.terminal, g.direction = True, -1
            sol = solve_ivp(f, (self.t, t_end), self.x, method="DOP853", rtol=1e-11, atol=1e-9, events=guards)
            self.x, self.t = sol.y[:, -1].copy(), sol.t[-1]
            if sol.status != 1:
                break
            if clutch == STICK:
                self.clutch = SLIP_POSITIVE if len(sol.t_events[0]) else SLIP_NEGATIVE
                self.events.append((self.t, "breakaway"))
            else:
                self.x[1] = self.x[0]
                torque = self.stuck_torque(self.x)
                if abs(torque) <= self.static_capacity(self.x) + 1e-8:
                    self.clutch = STICK
                    self.events.append((self.t, "lock"))
                else:
                    self.clutch = SLIP_POSITIVE if torque > 0 else SLIP_NEGATIVE
                    self.events.append((self.t, "reversal"))
        self.t = t_end
        self.x[8] = next_demand
        return self.x


def hold_and_release(p: DrivelineParams):
    """Clamp, hold on a grade that balances 40 Nm, then open the clutch slowly."""
    def commands(t: float) -> Command:
        clutch = p.clutch_torque_max if t < 0.6 else max(10.0, p.clutch_torque_max - 150.0 * (t - 0.6))
        return Command(clutch_torque=clutch, engine_torque=40.0)
    return commands


SCENARIOS = {
    "launch": (DrivelineParams(), open_loop_profile, None, 200),
    "launch_low_mu": (DrivelineParams(clutch_mu=0.17, static_friction_ratio=1.3), open_loop_profile, None, 200),
    "hold_release": (DrivelineParams(grade=grade_for(DrivelineParams(), 40.0), clutch_mu=0.22),
                     hold_and_release(DrivelineParams()), 2000 * RPM, 250),
}


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_agrees_with_event_located_solve_ivp(name):
    p, commands, engine_speed, samples = SCENARIOS[name]
    engine_speed = p.initial_engine_speed if engine_speed is None else engine_speed
    vehicle_speed = 0.0 if name.startswith("launch") else 0.9 * engine_speed * p.wheel_radius / p.gear_ratio
    plant = Driveline(p)
    plant.reset(engine_speed=engine_speed, vehicle_speed=vehicle_speed)
    reference = ReferencePlant(p, engine_speed, vehicle_speed)
    got, want = [], []
    for k in range(samples):
        command = commands(k * p.sample_time)
        s = plant.step(command)
        x = reference.step(command)
        got.append([s.engine_speed, s.clutch_speed, s.wheel_speed, s.shaft_torque, s.engine_angle,
                    s.clutch_angle, s.engine_torque, s.clutch_capacity * p.clutch_mu_nominal / p.clutch_mu,
                    s.clutch_demand])
        want.append(x.copy())
    got, want = np.array(got), np.array(want)
    scale = np.abs(want).max(axis=0) + 1e-9
    np.testing.assert_allclose(got / scale, want / scale, rtol=0, atol=1e-3)
    np.testing.assert_allclose(got, want, rtol=1e-3, atol=1e-6 * scale.max())
    kinds = [e.kind for e in plant.events]
    assert kinds == [kind for _, kind in reference.events]
    assert "lock" in kinds
    np.testing.assert_allclose([e.time for e in plant.events], [t for t, _ in reference.events], atol=1e-7)
    if name == "hold_release":
        assert kinds[-1] == "breakaway"


def test_exact_map_does_not_depend_on_the_substep():
    """One 10 ms matrix exponential or eight 1.25 ms ones: the same launch, the same lock instant."""
    p = DrivelineParams(grade=0.03)
    results, locks = [], []
    for substeps in (1, 4, 8):
        plant = Driveline(p, substeps=substeps)
        plant.reset()
        samples = run(plant, open_loop_profile, LAUNCH_SAMPLES)
        results.append(np.array([[s.engine_speed, s.clutch_speed, s.wheel_speed, s.shaft_torque, s.engine_angle,
                                  s.clutch_angle, s.wheel_angle] for s in samples]))
        locks.append([e.time for e in plant.events])
    for other, lock in zip(results[1:], locks[1:]):
        np.testing.assert_allclose(other, results[0], rtol=1e-9, atol=1e-9 * np.abs(results[0]).max())
        np.testing.assert_allclose(lock, locks[0], atol=1e-12)


@pytest.mark.parametrize("seed", range(8))
def test_switches_do_not_depend_on_the_guard_check_grid(seed):
    """Wobbling clutch demands with many switches: checking guards every 2.5 ms or every 0.3 ms
    finds the same switches at the same instants."""
    rng = np.random.default_rng(seed)
    p = DrivelineParams(clutch_mu=float(rng.uniform(0.12, 0.25)), static_friction_ratio=float(rng.uniform(1.0, 1.4)),
                        grade=float(rng.uniform(-0.05, 0.15)))
    base, wobble, frequency = rng.uniform(50, 90), rng.uniform(50, 80), rng.uniform(1, 3)
    engine = rng.uniform(30, 60)

    def commands(t: float) -> Command:
        clutch = base * min(1.0, t / 0.5) + wobble * math.sin(2 * math.pi * frequency * t)
        return Command(clutch_torque=max(0.0, clutch), engine_torque=engine * min(1.0, t / 0.3))

    events = []
    for substeps in (4, 32):
        plant = Driveline(p, substeps=substeps)
        plant.reset()
        run(plant, commands, 500)
        events.append(plant.events)
    assert len(events[0]) >= 7
    assert [e.kind for e in events[0]] == [e.kind for e in events[1]]
    np.testing.assert_allclose([e.time for e in events[0]], [e.time for e in events[1]], atol=1e-9)


def test_lock_is_located_inside_a_step():
    p = DrivelineParams()
    plant = Driveline(p)
    plant.reset()
    samples = run(plant, open_loop_profile, 200)
    locks = [e for e in plant.events if e.kind == "lock"]
    assert len(locks) == 1
    t_lock = locks[0].time
    k = int(t_lock / p.sample_time)
    before, after = samples[k], samples[k + 1]
    assert not before.locked and after.locked
    assert before.time < t_lock < after.time
    h = p.sample_time / 4
    assert min(t_lock % h, h - t_lock % h) > 1e-6, "the lock time must not snap to a substep boundary"
    # at the located lock the clutch carries less than its static capacity
    assert 0.0 < locks[0].clutch_torque < locks[0].capacity
    assert after.engine_speed == after.clutch_speed


def test_breakaway_when_carried_torque_exceeds_static_capacity():
    p = DrivelineParams(grade=grade_for(DrivelineParams(), 40.0))
    plant = Driveline(p)
    w = 2000 * RPM
    plant.reset(engine_speed=w, vehicle_speed=w * p.wheel_radius / p.gear_ratio)
    samples = run(plant, hold_and_release(p), 250)
    breakaway = [e for e in plant.events if e.kind == "breakaway"][-1]
    # at the located instant the stuck torque equals mu_0 F_n R_a
    np.testing.assert_allclose(abs(breakaway.clutch_torque), breakaway.capacity, rtol=1e-9)
    # stuck before it, within the static capacity at every sample
    for s in samples:
        if s.locked and s.time > 0.3:
            assert abs(s.clutch_torque) <= s.clutch_capacity * p.static_friction_ratio + 1e-9
    after = [s for s in samples if s.time > breakaway.time]
    assert after and not any(s.locked for s in after)
    # slipping, it transmits the dynamic capacity
    np.testing.assert_allclose(abs(after[-1].clutch_torque), after[-1].clutch_capacity, rtol=1e-12)


@pytest.mark.parametrize("model", ["reduced", "extended"])
@pytest.mark.parametrize("ratio", [1.0, 1.2])
@pytest.mark.parametrize("margin", [+1e-3, -1e-3], ids=["above", "below"])
def test_no_chatter_at_the_friction_limit(model, ratio, margin):
    """Hold for seconds with the static capacity a hair above or below the carried torque."""
    # no rolling resistance or drag: the grade alone balances the engine torque
    base = DrivelineParams(clutch_mu=0.18, static_friction_ratio=ratio, plant_model=model,
                           rolling_resistance=0.0, drag_area=0.0)
    engine_torque = 40.0
    p = base.replace(grade=grade_for(base, engine_torque))
    plant = Driveline(p)
    w = 2000 * RPM
    plant.reset(engine_speed=w, vehicle_speed=w * p.wheel_radius / p.gear_ratio)
    # settle at full clamp until the driveline oscillation has died out
    run(plant, lambda t: Command(clutch_torque=p.clutch_torque_max, engine_torque=engine_torque), 2500)
    s = plant.sample()
    assert s.locked
    np.testing.assert_allclose(s.clutch_torque, engine_torque, rtol=1e-6)
    # the demand that puts mu_0 F_n R_a at (1 + margin) times the carried torque
    demand = engine_torque * (1.0 + margin) * p.clutch_mu_nominal / p.static_mu
    switches = plant.mode_switches
    hold = run(plant, lambda t: Command(clutch_torque=demand, engine_torque=engine_torque), 500)
    count = plant.mode_switches - switches
    if margin > 0:
        assert count == 0
        assert all(s.locked for s in hold)
        return
    events = plant.events[len(plant.events) - count:]
    assert events[0].kind == "breakaway" and events[-1].kind == "breakaway"
    if ratio == 1.0:
        assert count == 1
    else:
        # mu_0 > mu: the torque drop at breakaway rings the driveline, which may
        # catch up with the engine once more (stick-slip), but never at the sample
        # or substep rate, and the clutch settles into slip
        assert count <= 5
        assert min(np.diff([e.time for e in events]), default=1.0) > 0.02
    assert events[-1].time < hold[0].time + 1.0
    assert not any(s.locked for s in hold[-400:])
    slip = np.array([s.slip_speed for s in hold[-400:]])
    assert np.all(slip > 0.0) and np.all(np.diff(slip) > 0.0)


# -- engine ----------------------------------------------------------------------------------

@pytest.mark.parametrize("model", ["reduced", "extended"])
def test_engine_stalls_when_the_clutch_closes_hard_at_low_speed(model):
    p = DrivelineParams(plant_model=model)
    plant = Driveline(p)
    plant.reset(engine_speed=p.idle_speed)
    samples = run(plant, lambda t: Command(clutch_torque=p.clutch_torque_max, engine_torque=0.0), 300)
    assert samples[-1].stalled
    k = next(n for n, s in enumerate(samples) if s.stalled)
    assert samples[k - 1].engine_speed < p.stall_speed
    assert all(s.stalled for s in samples[k:]), "stall is latched"
    assert all(s.engine_torque == 0.0 for s in samples[k:])
    assert min(s.engine_speed for s in samples) >= 0.0
    assert samples[-1].engine_speed == 0.0, "a stalled engine runs down and stops"
    assert [e.kind for e in plant.events if e.kind in ("stall", "engine_stop")] == ["stall", "engine_stop"]


@pytest.mark.parametrize("model", ["reduced", "extended"])
@pytest.mark.parametrize("start_rpm", [600.0, 800.0, 1200.0])
def test_idle_governor_holds_idle_with_the_clutch_open(model, start_rpm):
    p = DrivelineParams(plant_model=model)
    plant = Driveline(p)
    plant.reset(engine_speed=start_rpm * RPM)
    samples = run(plant, lambda t: Command(clutch_torque=0.0, engine_torque=0.0), 400)
    assert not samples[-1].stalled
    speeds = np.array([s.engine_speed for s in samples])
    if start_rpm == 800.0:
        np.testing.assert_allclose(speeds, p.idle_speed, rtol=1e-12)
    elif start_rpm < 800.0:
        # the proportional governor lifts the engine to idle; the torque still in
        # the lag carries it a little above, where the governor stops acting
        assert speeds.min() > p.stall_speed
        assert speeds[-1] > p.idle_speed - 1.0 * RPM
        assert speeds.max() < p.idle_speed + 150 * RPM
        np.testing.assert_allclose(samples[-1].engine_torque, 0.0, atol=1e-3)
    else:  # above idle the governor does nothing and the free engine holds its speed
        np.testing.assert_allclose(speeds, start_rpm * RPM, rtol=1e-12)


@pytest.mark.parametrize("request_torque", [1000.0, -200.0, 50.0])
def test_engine_request_is_limited_and_lagged(request_torque):
    p = DrivelineParams()
    plant = Driveline(p)
    w0 = 1000 * RPM
    plant.reset(engine_speed=w0)
    s = plant.step(Command(clutch_torque=0.0, engine_torque=request_torque))
    target = min(max(request_torque, p.engine_torque_min), p.engine_torque_limit(w0))
    # first-order lag from zero towards the clipped request, held over the sample
    np.testing.assert_allclose(s.engine_torque, target * (1.0 - math.exp(-p.sample_time / p.engine_tau)),
                               rtol=1e-12)
    for _ in range(100):
        s = plant.step(Command(clutch_torque=0.0, engine_torque=request_torque))
        assert s.engine_torque <= p.engine_torque_max
        assert s.engine_torque >= p.engine_torque_min - 1e-9


def test_precomputed_full_load_curve_matches_the_parameters():
    from clutch_ros.plant.base import TorqueLimit

    for p in (DrivelineParams(), DrivelineParams(engine_curve_speed=(50.0, 120.0, 300.0),
                                                 engine_curve_factor=(0.5, 1.0, 0.8), engine_torque_max=210.0)):
        limit = TorqueLimit(p)
        speeds = np.concatenate([np.linspace(-10.0, 800.0, 997), p.engine_curve_speed])
        np.testing.assert_allclose([limit(w) for w in speeds], [p.engine_torque_limit(w) for w in speeds],
                                   rtol=1e-14)


# -- actuator, stamps, API -------------------------------------------------------------------

def test_clutch_actuator_rate_limit_and_true_friction():
    p = DrivelineParams(clutch_mu=0.15)
    plant = Driveline(p)
    plant.reset()
    samples = run(plant, lambda t: Command(clutch_torque=500.0, engine_torque=0.0), 40)
    demands = np.array([s.clutch_demand for s in samples])
    np.testing.assert_allclose(np.diff(demands[:20]), p.clutch_rate_max * p.sample_time, rtol=1e-12)
    assert demands.max() == p.clutch_torque_max, "the demand is clipped to clutch_torque_max"
    capacity = np.array([s.clutch_capacity for s in samples])
    assert np.all(capacity[1:] < demands[1:] * p.clutch_mu / p.clutch_mu_nominal)  # the lag trails the ramp
    # slipping, the transmitted torque is the capacity with the true mu
    slipping = [s for s in samples[1:] if not s.locked]
    assert len(slipping) > 20
    np.testing.assert_allclose([s.clutch_torque for s in slipping], [s.clutch_capacity for s in slipping],
                               rtol=1e-12)


def test_stamps_sample_and_measurement():
    p = DrivelineParams()
    plant = Driveline(p)
    s0 = plant.reset()
    assert s0.stamp_ns == 0 and plant.stamp_ns == 0
    for k in range(1, 151):
        s = plant.step(open_loop_profile(s0.time))
        assert s.stamp_ns == plant.stamp_ns == k * 10_000_000
    assert plant.sample() is s
    m = plant.measurement()
    assert isinstance(m, Measurement)
    assert (m.stamp_ns, m.engine_speed, m.clutch_speed, m.wheel_speed, m.engine_torque, m.clutch_torque,
            m.shaft_torque) == (s.stamp_ns, s.engine_speed, s.clutch_speed, s.wheel_speed, s.engine_torque,
                                s.clutch_torque, s.shaft_torque)
    np.testing.assert_allclose(s.vehicle_speed, s.wheel_speed * p.wheel_radius)
    np.testing.assert_allclose(s.clutch_speed / p.gear_ratio - s.wheel_speed, 0.0, atol=0.5)
    with pytest.raises(AttributeError):
        s.engine_speed = 0.0  # frozen


@pytest.mark.parametrize("field", ["clutch_torque", "engine_torque"])
def test_non_finite_command_is_refused(field):
    plant = Driveline(DrivelineParams())
    plant.reset()
    values = {"clutch_torque": 10.0, "engine_torque": 10.0, field: float("nan")}
    with pytest.raises(CommandError, match=field):
        plant.step(Command(**values))


def test_reset_restores_the_initial_state():
    p = DrivelineParams()
    plant = Driveline(p)
    first = run(plant, open_loop_profile, 150)
    plant.reset()
    again = run(plant, open_loop_profile, 150)
    assert first == again
    s = plant.reset(engine_speed=1500 * RPM, vehicle_speed=2.0)
    assert s.engine_speed == 1500 * RPM and s.vehicle_speed == pytest.approx(2.0)
    assert s.clutch_speed == pytest.approx(p.gear_ratio * 2.0 / p.wheel_radius)


# -- parameters ------------------------------------------------------------------------------

@pytest.mark.parametrize("field,value", [("engine_inertia", -1.0), ("clutch_mu", 5.0), ("sample_time", 0.0),
                                         ("plant_model", "full"), ("gear_ratio", "13")])
def test_parameter_validation_names_the_field(field, value):
    with pytest.raises(ParameterError) as info:
        DrivelineParams(**{field: value})
    assert info.value.name == field
    assert field in str(info.value)


def test_parameter_cross_checks_and_unknown_names():
    with pytest.raises(ParameterError, match="stall_speed"):
        DrivelineParams(stall_speed=90.0, idle_speed=80.0)
    with pytest.raises(ParameterError, match="clutch_radius_typo"):
        DrivelineParams.from_mapping({"clutch_radius_typo": 0.1})


def test_yaml_and_mapping_give_the_same_parameters(tmp_path):
    values = {"clutch_mu": 0.17, "vehicle_mass": 1300.0, "plant_model": "extended", "grade": 0.03,
              "engine_curve_speed": [50.0, 100.0, 200.0, 400.0], "engine_curve_factor": [0.7, 0.9, 1.0, 0.9]}
    path = tmp_path / "plant.yaml"
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"sample_time": 0.01}},
                                    "plant": {"ros__parameters": values}}))
    from_yaml = DrivelineParams.from_yaml(path)
    from_dict = DrivelineParams.from_mapping(values)
    assert from_yaml == from_dict
    assert from_yaml.engine_curve_speed == (50.0, 100.0, 200.0, 400.0)
    # and both build the same plant
    a, b = Driveline(from_yaml), Driveline(from_dict)
    a.reset(), b.reset()
    assert run(a, open_loop_profile, 20) == run(b, open_loop_profile, 20)


# -- extended model --------------------------------------------------------------------------

def test_extended_converges_with_the_substep():
    p = DrivelineParams(plant_model="extended")
    results = []
    for substeps in (10, 40):
        plant = Driveline(p, substeps=substeps)
        plant.reset()
        samples = run(plant, open_loop_profile, 150)
        results.append(np.array([[s.engine_speed, s.clutch_speed, s.disc_speed, s.wheel_speed, s.shaft_torque,
                                  s.vehicle_speed, s.tyre_slip, s.damper_twist] for s in samples]))
    coarse, fine = results
    scale = np.abs(fine).max(axis=0)
    np.testing.assert_allclose(coarse / scale, fine / scale, atol=1e-3)


def test_extended_tends_to_the_reduced_model_when_stiff():
    """Stiff damper, light disc, stiff and grippy tyre, no road loads: the extended plant is the reduced one."""
    stiff = DrivelineParams(plant_model="extended", damper_stiffness_1=1e5, damper_stiffness_2=1e5,
                            disc_inertia=1e-3, tyre_b=100.0, tyre_d=3.0, tyre_relaxation_length=0.01,
                            rolling_resistance=0.0, drag_area=0.0)
    i = stiff.gear_ratio
    reduced = DrivelineParams(driveline_inertia=stiff.driveline_inertia + stiff.disc_inertia * i**2)
    a, b = Driveline(stiff, substeps=100), Driveline(reduced)
    a.reset(), b.reset()
    ext = run(a, open_loop_profile, 140)
    red = run(b, open_loop_profile, 140)
    for name in ("engine_speed", "clutch_speed", "wheel_speed", "vehicle_speed", "shaft_torque"):
        x = np.array([getattr(s, name) for s in ext])
        y = np.array([getattr(s, name) for s in red])
        np.testing.assert_allclose(x, y, atol=0.01 * np.abs(y).max(), err_msg=name)
    lock_ext = next(e.time for e in a.events if e.kind == "lock")
    lock_red = next(e.time for e in b.events if e.kind == "lock")
    assert abs(lock_ext - lock_red) < 2e-3


def test_extended_vehicle_at_rest_stays_at_rest():
    p = DrivelineParams(plant_model="extended")
    plant = Driveline(p)
    plant.reset(engine_speed=p.idle_speed)
    samples = run(plant, lambda t: Command(clutch_torque=0.0, engine_torque=0.0), 200)
    for s in samples:
        assert abs(s.vehicle_speed) < 1e-9 and abs(s.wheel_speed) < 1e-9 and abs(s.tyre_slip) < 1e-9


def test_extended_vehicle_rolls_back_on_a_grade_with_the_clutch_open():
    """From standstill through zero speed: the tyre slip state stays bounded and the rolling
    acceleration is the analytic one, (m g sin(grade) - f_r m g cos(grade)) / m_eff."""
    p = DrivelineParams(plant_model="extended", grade=0.05)
    plant = Driveline(p)
    plant.reset(engine_speed=p.idle_speed)
    samples = run(plant, lambda t: Command(clutch_torque=0.0, engine_torque=0.0), 300)
    i, R, m, g = p.gear_ratio, p.wheel_radius, p.vehicle_mass, p.gravity
    rotating = p.wheel_inertia + p.driveline_inertia + p.disc_inertia * i**2  # all turn with the wheel
    m_eff = m + rotating / R**2
    expected = -(m * g * math.sin(p.grade) - p.rolling_resistance * m * g * math.cos(p.grade)) / m_eff
    v1, v2 = samples[100].vehicle_speed, samples[300].vehicle_speed
    np.testing.assert_allclose((v2 - v1) / 2.0, expected, rtol=2e-3)
    assert max(abs(s.tyre_slip) for s in samples) < 0.01
    assert all(s.wheel_speed <= 1e-9 for s in samples[1:])


# -- batch -----------------------------------------------------------------------------------

def test_batch_agrees_with_scalar_launches():
    from clutch_ros.plant.driveline import DrivelineBatch

    plist = [DrivelineParams(), DrivelineParams(clutch_mu=0.17, static_friction_ratio=1.1),
             DrivelineParams(vehicle_mass=1500.0, grade=0.05), DrivelineParams(),
             DrivelineParams(grade=grade_for(DrivelineParams(), 40.0))]
    w = 2000 * RPM
    speeds = [w, w, w, 800 * RPM, w]
    vehicle = [0.0, 0.0, 0.0, 0.0, 0.9 * w * DrivelineParams().wheel_radius / DrivelineParams().gear_ratio]
    release = hold_and_release(DrivelineParams())
    batch = DrivelineBatch(plist)
    batch.reset(engine_speed=speeds, vehicle_speed=vehicle)
    scalar = [Driveline(p) for p in plist]
    for plant, e, v in zip(scalar, speeds, vehicle):
        plant.reset(engine_speed=e, vehicle_speed=v)
    for k in range(250):
        t = k * 0.01
        launch = open_loop_profile(t)
        commands = [launch, launch, launch, Command(clutch_torque=195.0, engine_torque=0.0), release(t)]
        b = batch.step([c.clutch_torque for c in commands], [c.engine_torque for c in commands])
        got = np.array([b.engine_speed, b.clutch_speed, b.wheel_speed, b.shaft_torque, b.clutch_torque,
                        b.clutch_capacity, b.engine_torque, b.vehicle_accel]).T
        want = np.array([[s.engine_speed, s.clutch_speed, s.wheel_speed, s.shaft_torque, s.clutch_torque,
                          s.clutch_capacity, s.engine_torque, s.vehicle_accel]
                         for s in (plant.step(c) for plant, c in zip(scalar, commands))])
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-8)
        assert list(b.locked) == [plant.sample().locked for plant in scalar]
        assert list(b.stalled) == [plant.sample().stalled for plant in scalar]
    for n, plant in enumerate(scalar):
        mine = [(e.kind, e.time) for e in batch.events if e.launch == n]
        assert [kind for kind, _ in mine] == [e.kind for e in plant.events]
        np.testing.assert_allclose([t for _, t in mine], [e.time for e in plant.events], atol=1e-12)
    energy = batch.energy()
    np.testing.assert_allclose(energy["residual"], [plant.energy().residual for plant in scalar], atol=1e-6)
    assert "breakaway" in [e.kind for e in scalar[4].events] and scalar[3].sample().stalled


def test_batch_rejects_bad_input():
    from clutch_ros.plant.driveline import DrivelineBatch

    with pytest.raises(ValueError, match="plant_model"):
        DrivelineBatch(DrivelineParams(plant_model="extended"), 3)
    batch = DrivelineBatch(DrivelineParams(), 3)
    batch.reset()
    with pytest.raises(ValueError, match="launch 1"):
        batch.step([1.0, float("nan"), 1.0], 0.0)


def test_shaft_law_holds_on_the_samples():
    """T_s' = k_s (w_c / i - w_v): the shaft torque is the integral of the sampled twist rate.

    Reduced model only: in the extended one the damper rings above the 50 Hz
    Nyquist rate of the samples, so their quadrature cannot follow it.
    """
    from scipy.integrate import cumulative_simpson

    p = DrivelineParams()
    plant = Driveline(p)
    plant.reset()
    samples = run(plant, open_loop_profile, LAUNCH_SAMPLES)
    t = np.array([s.time for s in samples])
    twist_rate = np.array([s.clutch_speed / p.gear_ratio - s.wheel_speed for s in samples])
    shaft = np.array([s.shaft_torque for s in samples])
    integrated = p.shaft_stiffness * cumulative_simpson(twist_rate, x=t, initial=0.0)
    np.testing.assert_allclose(integrated, shaft - shaft[0], atol=2e-3 * np.abs(shaft).max())
