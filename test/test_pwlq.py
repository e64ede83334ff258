"""PWLQ controllers: the published gains in continuous and sampled time, gains files, the step law."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

from clutch_ros.control.base import Controller, make_controller
from clutch_ros.control.feedforward import Feedforward
from clutch_ros.control.pwlq import (
    DEFAULT_GAINS_FILE,
    PAPER_GAINS_FILE,
    GainsFileError,
    IntegralPwlqController,
    PaperPwlqController,
    PwlqController,
    load_gains,
)
from clutch_ros.control.reference import ReferenceGenerator, ReferenceParams
from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.signals import Command, Measurement, ReferenceSample
from clutch_ros.plant.pwa import pwlq_model

PLANT = DrivelineParams()
PAPER = json.loads(PAPER_GAINS_FILE.read_text())["gains"]


def _paper_slip_loop() -> np.ndarray:
    model = pwlq_model(PLANT)
    return model.slip.A + model.slip.B @ np.asarray(PAPER["slip"])[:, :4]


# ---------------------------------------------------------------------------- published gains, linear analysis
def test_paper_slip_loop_poles_in_continuous_time() -> None:
    poles = np.linalg.eigvals(_paper_slip_loop())
    fast = poles[np.argmax(np.abs(poles.imag))]
    assert fast.real == pytest.approx(-18.9, abs=0.1)
    assert abs(fast.imag) == pytest.approx(1119.9, abs=0.5)
    slow = sorted(poles[np.abs(poles.imag) < 1e-9].real, reverse=True)
    assert slow[0] == pytest.approx(-1.093, abs=1e-3)  # the slip speed: tau = 0.92 s
    assert np.all(poles.real < 0)


@pytest.mark.parametrize("rate_hz, radius", [(100, 51.11), (200, 11.60), (1000, 1.254), (10000, 1.0012)])
def test_paper_slip_loop_is_unstable_with_zero_order_hold(rate_hz: int, radius: float) -> None:
    model = pwlq_model(PLANT, 1.0 / rate_hz)
    closed = model.slip.A + model.slip.B @ np.asarray(PAPER["slip"])[:, :4]
    rho = max(abs(np.linalg.eigvals(closed)))
    assert rho == pytest.approx(radius, rel=2e-3)
    assert rho > 1.0


def test_paper_stick_loop_is_stable_when_sampled() -> None:
    for rate_hz in (100, 1000):
        model = pwlq_model(PLANT, 1.0 / rate_hz)
        closed = model.stick.A + model.stick.B @ np.asarray(PAPER["stick"])[:, :4]
        eig = np.linalg.eigvals(closed)
        # the slip speed is frozen in stick (eigenvalue 1); every other mode decays
        assert sorted(abs(eig))[-1] == pytest.approx(1.0)
        assert sorted(abs(eig))[-2] < 1.0


# ---------------------------------------------------------------------------- published gains, continuous time
def continuous_launch(controller: Controller, *, mu: float, duration: float = 3.0, h: float = 2e-4,
                      lock_band: float = 0.5, clamp_rate: float = 780.0) -> np.ndarray:
    """Reduced model with the engine lag; the controller is evaluated inside RK4, with no sampling.

    Ideal clutch actuator (capacity = demand, transmitted torque scaled by the
    true over the nominal friction coefficient); the supervisor's post-lock
    ramp acts once the slip is inside the band. Rows: t, w_e, w_c, w_v, T_s,
    T_e, r, clutch demand, engine request, stuck.
    """
    p = PLANT
    Je, Jd, Jv, Jt = p.engine_inertia, p.driveline_inertia, p.vehicle_inertia, p.locked_inertia
    k, b, i, tau = p.shaft_stiffness, p.shaft_damping, p.gear_ratio, p.engine_tau
    gain, static = mu / p.clutch_mu_nominal, mu * p.static_friction_ratio / p.clutch_mu_nominal
    gen = ReferenceGenerator(ReferenceParams(), p)
    state = [p.initial_engine_speed, 0.0, 0.0, 0.0, 0.0]
    stuck, entry, clamp0 = False, None, 0.0

    def command(t: float, s: list[float]) -> tuple[float, float, float]:
        we, wc, wv, Ts, Te = s
        r = gen.evaluate(t)
        stamp = int(round(t * 1e9))
        out = controller.step(Measurement(stamp, we, wc, wv, Te, 0.0, Ts), ReferenceSample(stamp, *r))
        c, e = out.command.clutch_torque, out.command.engine_torque
        if entry is not None:
            c = max(c, min(p.clutch_torque_max, clamp0 + clamp_rate * (t - entry)))
        c = min(max(c, 0.0), p.clutch_torque_max)
        e = min(max(e, p.engine_torque_min), p.engine_torque_limit(we))
        return c, e, r[0]

    def rhs(t: float, s: list[float]) -> list[float]:
        we, wc, wv, Ts, Te = s
        c, e, _ = command(t, s)
        drive = Ts + b * (wc / i - wv)
        if stuck:
            dwe = dwc = (i / Jt) * (i * Te - drive)
        else:
            Tc = gain * c * (1.0 if we > wc else -1.0)
            dwe, dwc = (Te - Tc) / Je, (i / Jd) * (i * Tc - drive)
        return [dwe, dwc, drive / Jv, k * (wc / i - wv), (e - Te) / tau]

    rows = []
    steps = int(round(duration / h))
    for n in range(steps + 1):
        t = n * h
        c, e, r = command(t, state)
        rows.append((t, *state, r, c, e, float(stuck)))
        if n == steps:
            break
        k1 = rhs(t, state)
        k2 = rhs(t + h / 2, [a + h / 2 * d for a, d in zip(state, k1)])
        k3 = rhs(t + h / 2, [a + h / 2 * d for a, d in zip(state, k2)])
        k4 = rhs(t + h, [a + h * d for a, d in zip(state, k3)])
        before = state[0] - state[1]
        state = [a + h / 6 * (d1 + 2 * d2 + 2 * d3 + d4) for a, d1, d2, d3, d4 in zip(state, k1, k2, k3, k4)]
        we, wc, wv, Ts, Te = state
        carried = (Jd * Te + i * Je * (Ts + b * (wc / i - wv))) / Jt
        if stuck and abs(carried) > static * c:
            stuck = False
        elif not stuck and before > 0.0 >= we - wc and abs(carried) <= static * c:
            state[0] = state[1] = 0.5 * (we + wc)
            stuck = True
        if abs(state[0] - state[1]) < lock_band:
            if entry is None:
                entry, clamp0 = t + h, c
        else:
            entry = None
    return np.array(rows)


@pytest.fixture(scope="module")
def paper_continuous() -> dict[float, np.ndarray]:
    return {mu: continuous_launch(PaperPwlqController(PLANT), mu=mu) for mu in (0.2, 0.4)}


def test_paper_gains_track_the_shaft_torque_in_continuous_time(paper_continuous: dict[float, np.ndarray]) -> None:
    for mu, a in paper_continuous.items():
        t, Ts, r = a[:, 0], a[:, 4], a[:, 6]
        settled = t >= 0.8
        assert np.max(np.abs(Ts[settled] - r[settled])) < 0.01 * r[-1], mu
        # no chattering: the clutch demand moves smoothly (largest change per 0.2 ms step)
        assert np.max(np.abs(np.diff(a[:, 7]))) < 1.0, mu


def test_paper_gains_close_the_slip_at_the_slow_pole(paper_continuous: dict[float, np.ndarray]) -> None:
    slow = sorted(np.linalg.eigvals(_paper_slip_loop()).real)[-1]
    for mu, a in paper_continuous.items():
        t, slip = a[:, 0], a[:, 1] - a[:, 2]
        window = (t >= 1.5) & (t <= 3.0)
        rate = np.polyfit(t[window], np.log(slip[window]), 1)[0]
        assert rate == pytest.approx(slow, rel=0.1), mu
        # measured: the slip is still above 8 rad/s after 3 s, at either friction coefficient
        assert slip[-1] > 8.0 and not a[-1, 9], mu


def test_paper_gains_slip_does_not_depend_on_friction(paper_continuous: dict[float, np.ndarray]) -> None:
    """The stiff clutch loop cancels most of the friction error: at mu 0.4 the slip is only a little smaller.

    The paper's Fig. 6 shows an earlier lock-up at mu 0.4; here neither locks within 3 s.
    """
    a, b = paper_continuous[0.2], paper_continuous[0.4]
    slip_a, slip_b = a[:, 1] - a[:, 2], b[:, 1] - b[:, 2]
    assert slip_b[-1] < slip_a[-1]
    np.testing.assert_allclose(slip_b[::500], slip_a[::500], rtol=0.15, atol=0.5)
    assert b[-1, 7] == pytest.approx(0.5 * a[-1, 7], rel=0.01)  # the clutch demand halves instead


# ---------------------------------------------------------------------------- gains files
def _document(path: Path = DEFAULT_GAINS_FILE) -> dict:
    return json.loads(path.read_text())


@pytest.mark.parametrize("content, reason", [
    ("{not json", "not valid JSON"),
    (json.dumps({"format": "other"}), "is not a 'clutch_ros.pwlq_gains' document"),
    ("[]", "is not a 'clutch_ros.pwlq_gains' document"),
])
def test_corrupt_gains_files_are_refused_by_name(tmp_path: Path, content: str, reason: str) -> None:
    path = tmp_path / "gains.json"
    path.write_text(content)
    with pytest.raises(GainsFileError, match=reason) as info:
        PwlqController(PLANT, gains_file=path)
    assert str(path) in str(info.value) and info.value.path == str(path)


def test_missing_gains_file_is_refused_by_name(tmp_path: Path) -> None:
    path = tmp_path / "absent.json"
    with pytest.raises(GainsFileError, match="no such file") as info:
        make_controller("pwlq", PLANT, {"gains_file": str(path)})
    assert str(path) in str(info.value)


@pytest.mark.parametrize("edit, reason", [
    (lambda d: d["gains"]["slip"].pop(), "must be a list of 2 rows"),
    (lambda d: d["gains"]["stick"][0].pop(), "row 0 of 'gains.stick' must have 6 numbers"),
    (lambda d: d["gains"]["slip"][1].__setitem__(2, "x"), "non-number"),
    (lambda d: d["gains"]["slip"][1].__setitem__(2, float("nan")), "non-finite"),
    (lambda d: d.__setitem__("lock_band", -1.0), "'lock_band' must be a positive number"),
    (lambda d: d.__setitem__("clutch_actuator_tau", None), "'clutch_actuator_tau' must be a positive number"),
    (lambda d: d["gains"].pop("stick"), "missing 'gains.stick'"),
])
def test_malformed_gains_are_refused(tmp_path: Path, edit, reason: str) -> None:
    document = _document()
    edit(document)
    path = tmp_path / "gains.json"
    path.write_text(json.dumps(document))
    with pytest.raises(GainsFileError, match=reason):
        load_gains(path)


def test_integral_controller_needs_the_integral_section(tmp_path: Path) -> None:
    document = _document()
    del document["gains"]["integral"]
    path = tmp_path / "gains.json"
    path.write_text(json.dumps(document))
    PwlqController(PLANT, gains_file=path)
    with pytest.raises(GainsFileError, match=r"no 'gains\.integral'"):
        IntegralPwlqController(PLANT, gains_file=path)


def test_published_gains_cannot_be_replaced_by_synthesized_ones() -> None:
    with pytest.raises(GainsFileError, match="strategy 'pwlq'"):
        PaperPwlqController(PLANT, gains_file=DEFAULT_GAINS_FILE)
    with pytest.raises(GainsFileError, match="strategy 'pwlq_paper'"):
        PwlqController(PLANT, gains_file=PAPER_GAINS_FILE)


def test_packaged_files_load_with_their_shapes() -> None:
    paper, synthesized = load_gains(PAPER_GAINS_FILE), load_gains(DEFAULT_GAINS_FILE, need_integral=True)
    assert paper.nstates == 4 and paper.actuator_tau is None
    np.testing.assert_array_equal(np.asarray(paper.slip)[1, :4], [-0.1999, -5.1784, -0.0179, -0.1036])
    assert synthesized.nstates == 5 and synthesized.actuator_tau == pytest.approx(PLANT.clutch_actuator_tau)
    assert len(synthesized.integral[0]) == 8  # type: ignore[index]
    assert "Hybrid optimal control of dry clutch engagement" in paper.document["citation"]


# ---------------------------------------------------------------------------- the step law
@pytest.mark.parametrize("name", ["pwlq", "pwlq_paper", "pwlq_integral"])
def test_controllers_satisfy_the_protocol(name: str) -> None:
    controller = make_controller(name, PLANT)
    assert isinstance(controller, Controller) and controller.name == name


def _measurement_on(ref: ReferenceSample, *, slip: float, offsets: np.ndarray, stamp: int = 0) -> Measurement:
    """A measurement whose PWLQ state is x_ref + offsets (slip given, clutch torque on its reference)."""
    ff = Feedforward(PLANT)
    _, x2, x3, x4, u1, _ = ff(ref.r, ref.r_d1, ref.r_d2, ref.r_d3)
    w_c, w_v = 150.0, 0.0
    w_v = w_c / PLANT.gear_ratio - (x2 + offsets[1])
    return Measurement(stamp, w_c + slip, w_c, w_v, x4 + offsets[3], u1 + offsets[4], x3 + offsets[2])


@pytest.mark.parametrize("cls", [PwlqController, PaperPwlqController])
def test_step_is_the_affine_law_of_its_cell(cls: type) -> None:
    controller = cls(PLANT)
    ff = Feedforward(PLANT)
    gains = controller.gains
    rng = np.random.default_rng(3)
    ref = ReferenceSample(0, r=600.0, r_d1=1500.0, r_d2=-2000.0, r_d3=30000.0)
    _, _, _, _, u1, u2 = ff(ref.r, ref.r_d1, ref.r_d2, ref.r_d3)
    u1 += (gains.actuator_tau or 0.0) * ff.clutch_torque_rate(ref.r_d1, ref.r_d2, ref.r_d3)
    for slip, cell in ((40.0, 0), (-3.0, 0), (0.3, 1), (-0.3, 1)):
        offsets = rng.normal(scale=[0.0, 0.05, 20.0, 3.0, 2.0])
        y = _measurement_on(ref, slip=slip, offsets=offsets)
        out = controller.step(y, ref)
        assert out.mode == cell
        n = gains.nstates
        e = np.array([slip, *offsets[1:n]])
        if cell == 1 and n == 5:
            e[4] = 0.0
        L = np.asarray(gains.slip if cell == 0 else gains.stick)
        expected = np.array([u1, u2]) + L @ np.append(e, 1.0)
        assert out.command.engine_torque == pytest.approx(expected[1], rel=1e-9, abs=1e-9)
        assert out.command.clutch_torque == pytest.approx(max(expected[0], 0.0), rel=1e-9, abs=1e-9)


def test_integral_action_and_clamping_anti_windup() -> None:
    controller = IntegralPwlqController(PLANT)
    ref = ReferenceSample(0, r=800.0)
    y = _measurement_on(ref, slip=30.0, offsets=np.zeros(5))
    first = controller.step(y, ref)
    assert controller.z1 == pytest.approx(PLANT.sample_time * 30.0)
    second = controller.step(y, ref)
    n = 5
    _a, b = controller.gains.integral  # type: ignore[misc]
    assert second.command.engine_torque - first.command.engine_torque == pytest.approx(b[n] * 0.3, rel=1e-9)
    # the engine request saturated low: a step that would push it further down is not integrated
    controller.reset()
    low = dataclass_replace(y, engine_torque=y.engine_torque + 400.0)
    before = controller.step(low, ref)
    assert before.command.engine_torque < PLANT.engine_torque_min
    assert controller.z1 == 0.0
    # in the stick band the integrators reset and the stick law acts
    controller.step(y, ref)
    out = controller.step(_measurement_on(ref, slip=0.2, offsets=np.zeros(5)), ref)
    assert out.mode == 1 and controller.z1 == 0.0 and controller.z2 == 0.0


def dataclass_replace(y: Measurement, **changes: float) -> Measurement:
    import dataclasses
    return dataclasses.replace(y, **changes)


def test_integral_controller_takes_over_without_a_bump() -> None:
    controller = IntegralPwlqController(PLANT)
    ref = ReferenceSample(0, r=700.0, r_d1=800.0)
    y = _measurement_on(ref, slip=60.0, offsets=np.array([0.0, 0.02, -30.0, 5.0, 3.0]))
    previous = Command(clutch_torque=55.0, engine_torque=42.0)
    controller.initialize(y, ref, previous)
    out = controller.step(y, ref)
    assert out.command.clutch_torque == pytest.approx(previous.clutch_torque, abs=1e-9)
    assert out.command.engine_torque == pytest.approx(previous.engine_torque, abs=1e-9)


@pytest.mark.parametrize("name", ["pwlq", "pwlq_paper", "pwlq_integral"])
def test_step_is_fast(name: str) -> None:
    controller = make_controller(name, PLANT)
    gen = ReferenceGenerator(ReferenceParams(), PLANT)
    samples = [(Measurement(k, 200.0 - 0.05 * k, 0.1 * k, 0.007 * k, 50.0, 40.0, 0.5 * k), gen.sample(k * 10_000_000))
               for k in range(2000)]
    times = []
    clock = time.perf_counter_ns
    for y, ref in samples:
        start = clock()
        controller.step(y, ref)
        times.append(clock() - start)
    median_us = float(np.median(times)) * 1e-3
    assert median_us < 10.0, f"{name}: median step {median_us:.2f} us"


# ---------------------------------------------------------------------------- closed loop on the plant core
driveline = pytest.importorskip("clutch_ros.plant.driveline")


def _launch(controller: str, **plant: object):
    from clutch_ros.analysis.metrics import launch_metrics
    from clutch_ros.analysis.sim import simulate

    trace = simulate(controller=controller, plant=DrivelineParams(**plant), duration=3.0)
    metrics = launch_metrics(trace)
    lock = metrics["lockup_time_s"]
    rms = None
    if lock is not None:
        tail = trace.time >= lock + 0.2
        rms = float(np.sqrt(np.mean((trace.shaft_torque[tail] - trace.reference[tail]) ** 2)))
    return metrics, rms, float(trace.reference[-1])


@pytest.fixture(scope="module")
def nominal() -> tuple:
    return _launch("pwlq")


def test_pwlq_launch_from_2000_rpm(nominal: tuple) -> None:
    metrics, rms, final = nominal
    assert 0.4 <= metrics["lockup_time_s"] <= 1.5
    assert metrics["min_engine_rpm"] > 700.0 and not metrics["stalled"]
    assert rms <= 0.05 * final


def test_pwlq_locks_earlier_with_more_friction(nominal: tuple) -> None:
    metrics, _, _ = _launch("pwlq", clutch_mu=0.4)
    assert metrics["lockup_time_s"] < nominal[0]["lockup_time_s"]
    assert not metrics["stalled"] and metrics["min_engine_rpm"] > 500.0


def test_low_friction_needs_integral_action() -> None:
    plain, _, _ = _launch("pwlq", clutch_mu=0.15)
    assert plain["lockup_time_s"] is None and not plain["stalled"]
    integral, rms, final = _launch("pwlq_integral", clutch_mu=0.15)
    assert integral["lockup_time_s"] is not None and integral["lockup_time_s"] < 2.0
    assert not integral["stalled"] and rms <= 0.05 * final


@pytest.mark.parametrize("name", ["pwlq", "pwlq_integral"])
def test_extended_plant_locks_without_stalling(name: str) -> None:
    metrics, _rms, _final = _launch(name, plant_model="extended")
    assert metrics["lockup_time_s"] is not None and metrics["lockup_time_s"] < 1.5
    assert not metrics["stalled"] and metrics["min_engine_rpm"] > 600.0


def test_published_gains_chatter_at_100_hz() -> None:
    from clutch_ros.analysis.sim import simulate

    trace = simulate(controller="pwlq_paper", plant=PLANT, duration=1.0)
    demand = trace.clutch_demand[10:]
    at_limits = (demand <= 0.0) | (demand >= PLANT.clutch_torque_max)
    assert at_limits.mean() > 0.8  # bang-bang between the actuator limits
    assert math.isfinite(float(np.max(np.abs(trace.shaft_torque))))
