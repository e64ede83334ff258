"""The closed loop with the control law acting continuously: the reference run of continuous-time gains."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from clutch_ros import __version__
from clutch_ros.analysis.sim import design_parameters
from clutch_ros.control.base import make_controller
from clutch_ros.control.reference import ReferenceGenerator, ReferenceParams, launch_speed
from clutch_ros.control.supervisor import ControllerParams
from clutch_ros.core.params import DrivelineParams, ParameterError
from clutch_ros.core.signals import Measurement, ReferenceSample
from clutch_ros.core.trace import RunTrace
from clutch_ros.plant.base import engine_request
from clutch_ros.plant.reduced import reduced_mechanics, stuck_clutch_torque

__all__ = ["CONTINUOUS_STEP", "CONTINUOUS_STRATEGIES", "continuous_reference"]

CONTINUOUS_STRATEGIES: tuple[str, ...] = ("pwlq_paper",)
"""Strategies :func:`continuous_reference` accepts: static laws on the four-state PWLQ measurement."""

CONTINUOUS_STEP = 1e-4
"""RK4 step of :func:`continuous_reference` (s)."""


def continuous_reference(*, controller: str = "pwlq_paper", plant: DrivelineParams, duration: float,
                         reference: ReferenceParams | None = None, controller_params: ControllerParams | None = None,
                         step: float = CONTINUOUS_STEP) -> RunTrace:
    """The closed loop with the control law acting continuously: no sampling, no hold.

    The reduced driveline of :func:`clutch_ros.plant.reduced.reduced_mechanics`
    with the engine lag of the PWLQ design model, :math:`\\dot T_e = (\\hat T_e - T_e)/\\tau`,
    is integrated by fixed-step RK4 with step ``step`` (s), and the law is
    evaluated at every RK4 stage. The clutch actuator is ideal: the capacity
    equals the demand, so the transmitted slip torque is

    .. math::

        T_c = u_1 \\frac{\\mu}{\\mu_{nom}} \\mathrm{sign}(\\omega_e - \\omega_c).

    The clutch sticks when the slip enters the stick band
    :math:`|\\omega_e - \\omega_c| < \\eta` (paper eq 19, where the band stands
    for the stick mode) or crosses zero, with the torque a stuck clutch carries
    (paper eq 16) inside :math:`u_1 \\mu_0 / \\mu_{nom}`; the two speeds then
    merge into the one that keeps the angular momentum,
    :math:`\\omega = (J_e \\omega_e + J_d \\omega_c / i^2) / (J_e + J_d / i^2)`.
    It breaks away when the carried torque exceeds the static capacity.
    (Locking only at the zero crossing, the published stick law, whose clutch
    row is zero, drops the demand to the feedforward as soon as the slip
    enters the band, and the slip chatters along the band edge instead of
    closing.) The supervisor's limits act
    continuously as well: ``0 <= u_1 <= T_c,max``, the engine request through
    the engine controller (:func:`~clutch_ros.plant.base.engine_request`),
    and, once the slip has stayed inside the stick band for
    ``lock_confirm_samples`` sample times, the clutch demand rises to full
    clamp at ``clamp_rate``.

    Parameters
    ----------
    controller : str
        A static law on the four-state PWLQ measurement (:data:`CONTINUOUS_STRATEGIES`).
    plant : DrivelineParams
        The true plant (friction coefficient, initial engine speed); the law
        and the reference see :func:`clutch_ros.analysis.sim.design_parameters` of it.
    duration : float
        Simulated time (s).
    reference : ReferenceParams, optional
        Reference profile (``s_curve`` or ``step``); the default S-curve.
    controller_params : ControllerParams, optional
        Lock band, lock confirmation and clamp rate.
    step : float
        RK4 step (s); rows are recorded every ``plant.sample_time``.

    Returns
    -------
    RunTrace
        One row per ``plant.sample_time``, in the layout of :func:`clutch_ros.analysis.sim.simulate`;
        ``compute_time_us`` is not recorded.
    """
    if controller not in CONTINUOUS_STRATEGIES:
        raise ParameterError("controller", f"{controller!r} is not one of {', '.join(CONTINUOUS_STRATEGIES)}")
    if not duration > 0.0:
        raise ParameterError("duration", f"must be positive, got {duration!r}")
    ratio = plant.sample_time / step
    record_every = int(round(ratio))
    if record_every < 1 or abs(ratio - record_every) > 1e-9:
        raise ParameterError("step", f"{step!r} s must divide the sample time {plant.sample_time!r} s")
    reference = reference or ReferenceParams()
    settings = controller_params or ControllerParams()
    design = design_parameters(plant)
    law = make_controller(controller, design)
    generator = ReferenceGenerator(reference, design)
    p = plant
    gain = p.clutch_mu / p.clutch_mu_nominal
    static_gain = p.static_mu / p.clutch_mu_nominal
    load = p.vehicle_mass * p.gravity * math.sin(p.grade) * p.wheel_radius
    confirm = settings.lock_confirm_samples * p.sample_time
    band = settings.lock_band
    clutch_side = p.driveline_inertia / p.gear_ratio**2  # J_d referred to the clutch shaft (kg m^2)
    launch_speed_value = launch_speed(reference, reference.pedal)

    # state [w_e, w_c, w_v, T_s, T_e]
    x = [p.initial_engine_speed, p.initial_vehicle_speed * p.gear_ratio / p.wheel_radius,
         p.initial_vehicle_speed / p.wheel_radius, 0.0, 0.0]
    stuck = False
    band_since: float | None = None
    clamp_start: tuple[float, float] | None = None  # (time, demand) when the lock was confirmed
    transmitted = 0.0

    def command(t: float, s: Sequence[float]) -> tuple[float, float, ReferenceSample, int]:
        w_e, w_c, w_v, T_s, T_e = s
        r = generator.evaluate(t)
        stamp = int(round(t * 1e9))
        ref = ReferenceSample(stamp, *r, engine_launch_speed=launch_speed_value, pedal=reference.pedal)
        out = law.step(Measurement(stamp, w_e, w_c, w_v, T_e, transmitted, T_s), ref)
        demand = out.command.clutch_torque
        if clamp_start is not None:
            demand = max(demand, min(p.clutch_torque_max, clamp_start[1] + settings.clamp_rate * (t - clamp_start[0])))
        demand = min(max(demand, 0.0), p.clutch_torque_max)
        request = engine_request(p, out.command.engine_torque, w_e)
        return demand, request, ref, out.mode

    def rhs(t: float, s: Sequence[float]) -> list[float]:
        demand, request, _, _ = command(t, s)
        w_e, w_c, w_v, T_s, T_e = s
        slip_torque = 0.0 if stuck else gain * demand * (1.0 if w_e > w_c else -1.0)
        dw_e, dw_c, dw_v, dT_s = reduced_mechanics(w_e, w_c, w_v, T_s, clutch_torque=slip_torque, engine_torque=T_e,
                                                   load_torque=load, stuck=stuck, engine_stopped=False, p=p)
        return [dw_e, dw_c, dw_v, dT_s, (request - T_e) / p.engine_tau]

    rows: list[tuple[float, ...]] = []
    steps = int(round(duration / step))
    h = step
    for n in range(steps + 1):
        t = n * h
        if n % record_every == 0:
            demand, request, ref, mode = command(t, x)
            w_e, w_c, w_v, T_s, T_e = x
            if stuck:
                transmitted = stuck_clutch_torque(w_c, w_v, T_s, engine_torque=T_e, engine_stopped=False, p=p)
            else:
                transmitted = gain * demand * (1.0 if w_e > w_c else -1.0)
            accel = rhs(t, x)[2] * p.wheel_radius
            rows.append((t, w_e, w_c, w_v, T_e, transmitted, T_s, w_v * p.wheel_radius, accel,
                         ref.r, ref.r_d1, ref.r_d2, ref.r_d3, demand, request, float(stuck), float(mode),
                         float(w_e < p.stall_speed), ref.engine_launch_speed))
        if n == steps:
            break
        k1 = rhs(t, x)
        k2 = rhs(t + h / 2, [a + h / 2 * b for a, b in zip(x, k1)])
        k3 = rhs(t + h / 2, [a + h / 2 * b for a, b in zip(x, k2)])
        k4 = rhs(t + h, [a + h * b for a, b in zip(x, k3)])
        before = x[0] - x[1]
        x = [a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]
        t_next = t + h
        demand = command(t_next, x)[0]
        w_e, w_c, w_v, T_s, T_e = x
        carried = stuck_clutch_torque(w_c, w_v, T_s, engine_torque=T_e, engine_stopped=False, p=p)
        if stuck and abs(carried) > static_gain * demand:
            stuck = False
        elif (not stuck and (abs(w_e - w_c) < band or before * (w_e - w_c) <= 0.0)
              and abs(carried) <= static_gain * demand):
            x[0] = x[1] = (p.engine_inertia * w_e + clutch_side * w_c) / (p.engine_inertia + clutch_side)
            stuck = True
        transmitted = carried if stuck else gain * demand * (1.0 if x[0] > x[1] else -1.0)
        if abs(x[0] - x[1]) < band:
            band_since = t_next if band_since is None else band_since
            if clamp_start is None and t_next - band_since >= confirm - 1e-12:
                clamp_start = (t_next, demand)
        else:
            band_since = clamp_start = None

    table = np.array(rows)
    names = ("time", "engine_speed", "clutch_speed", "wheel_speed", "engine_torque", "clutch_torque",
             "shaft_torque", "vehicle_speed", "vehicle_accel", "reference", "reference_d1", "reference_d2",
             "reference_d3", "clutch_demand", "engine_request", "locked", "controller_mode", "stalled",
             "engine_launch_speed")
    columns: dict[str, Any] = {name: table[:, j] for j, name in enumerate(names)}
    for name in ("locked", "stalled"):
        columns[name] = columns[name] != 0.0
    columns["controller_mode"] = columns["controller_mode"].astype(np.int64)
    columns["strategy"] = np.full(len(rows), controller, dtype=object)
    metadata = {"source": "clutch_ros.experiments.paper.continuous_reference", "version": __version__,
                "controller": controller, "duration": duration, "step": step,
                "plant": dict(plant.__dict__), "reference": dict(reference.__dict__)}
    return RunTrace.from_columns(columns, metadata=metadata, lock_band=band)


