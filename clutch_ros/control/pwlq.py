"""Piecewise-linear quadratic (PWLQ) launch controllers (paper section 3.4).

Every PWLQ controller applies

.. math::

    u = u_{ref} + L_i \\begin{bmatrix} x - x_{ref} \\\\ 1 \\end{bmatrix}, \\qquad
    i = \\begin{cases} \\text{slip} & |x_1| > \\eta \\\\ \\text{stick} & |x_1| \\le \\eta \\end{cases}

with ``x = [w_e - w_c, w_c/i - w_v, T_s, T_e]`` from the measurement,
``u = [T_c, T_e_hat]``, and ``x_ref``, ``u_ref`` from the reference
(:class:`~clutch_ros.control.feedforward.Feedforward`). The mode follows the slip
speed itself, not its error (paper 3.4.2; x_1,ref = 0 anyway). A negative slip
beyond the band counts as slip.

Strategies:

``pwlq`` (:class:`PwlqController`)
    Gains from the discrete-time synthesis for the 100 Hz loop
    (``clutch_ros synthesize-pwlq``), loaded from a gains file. The packaged
    design carries the transmitted clutch torque as a fifth state (the
    actuator lag), so its gains are 2 x 6.
``pwlq_paper`` (:class:`PaperPwlqController`)
    The published continuous-time L_1, L_2. They are unstable when sampled
    at 100 Hz; this configuration exists to reproduce the paper in fast or
    continuous-time simulations.
``pwlq_integral`` (:class:`IntegralPwlqController`)
    The slip gains extended by integrals of the slip speed and of the
    shaft-torque error, for linings with less friction than the nominal,
    with conditional-integration anti-windup against the actuator limits.

The step is written with plain floats and tuples: a few microseconds in CPython.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from clutch_ros.control.feedforward import Feedforward
from clutch_ros.core.params import DrivelineParams
from clutch_ros.core.provenance import DATA_DIR
from clutch_ros.core.signals import Command, ControlOutput, Measurement, ReferenceSample

__all__ = ["GainsFileError", "PwlqGains", "load_gains", "DEFAULT_GAINS_FILE", "PAPER_GAINS_FILE",
           "PwlqController", "PaperPwlqController", "IntegralPwlqController"]

DEFAULT_GAINS_FILE = DATA_DIR / "pwlq_gains.json"
PAPER_GAINS_FILE = DATA_DIR / "pwlq_paper.json"
GAINS_FORMAT = "clutch_ros.pwlq_gains"

Row = tuple[float, ...]


class GainsFileError(ValueError):
    """A PWLQ gains file is missing, unreadable or malformed (names the file)."""

    def __init__(self, path: str | Path, reason: str) -> None:
        super().__init__(f"PWLQ gains file {str(path)!r}: {reason}")
        self.path = str(path)
        self.reason = reason


class PwlqGains:
    """Gains read from a file.

    ``slip`` and ``stick`` are 2 x (n + 1) on ``[x - x_ref; 1]`` with n = 4, or
    n = 5 when the design carries the clutch actuator state (``actuator_tau``
    is then its time constant in s); ``integral`` is 2 x (n + 3) or ``None``.
    """

    def __init__(self, *, slip: tuple[Row, Row], stick: tuple[Row, Row], lock_band: float,
                 integral: tuple[Row, Row] | None, actuator_tau: float | None, path: str,
                 document: dict[str, Any]) -> None:
        self.slip, self.stick, self.lock_band = slip, stick, lock_band
        self.integral, self.actuator_tau = integral, actuator_tau
        self.path, self.document = path, document

    @property
    def nstates(self) -> int:
        return len(self.slip[0]) - 1


def _matrix(path: Path, document: dict[str, Any], key: str, rows: int, cols: int) -> tuple[Row, ...]:
    node: Any = document
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise GainsFileError(path, f"missing '{key}'")
        node = node[part]
    if not isinstance(node, list) or len(node) != rows:
        raise GainsFileError(path, f"'{key}' must be a list of {rows} rows")
    out = []
    for k, row in enumerate(node):
        if not isinstance(row, list) or len(row) != cols:
            raise GainsFileError(path, f"row {k} of '{key}' must have {cols} numbers")
        try:
            values = tuple(float(v) for v in row)
        except (TypeError, ValueError):
            raise GainsFileError(path, f"row {k} of '{key}' holds a non-number") from None
        if not all(math.isfinite(v) for v in values):
            raise GainsFileError(path, f"row {k} of '{key}' holds a non-finite number")
        out.append(values)
    return tuple(out)


def load_gains(path: str | Path, *, need_integral: bool = False, strategies: tuple[str, ...] = ()) -> PwlqGains:
    """Read and validate a gains file; raise :class:`GainsFileError` naming it if unusable.

    ``strategies``, when given, lists the values of the document's ``strategy``
    field that the caller accepts.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise GainsFileError(path, "no such file") from None
    except OSError as exc:
        raise GainsFileError(path, f"cannot be read ({exc.strerror or exc})") from None
    try:
        document = json.loads(text)
    except json.JSONDecodeError as exc:
        raise GainsFileError(path, f"is not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(document, dict) or document.get("format") != GAINS_FORMAT:
        raise GainsFileError(path, f"is not a '{GAINS_FORMAT}' document")
    if strategies and document.get("strategy") not in strategies:
        raise GainsFileError(path, f"holds gains for strategy {document.get('strategy')!r}, "
                                   f"not {' or '.join(repr(x) for x in strategies)}")
    actuator = document.get("actuator_model", False)
    if not isinstance(actuator, bool):
        raise GainsFileError(path, f"'actuator_model' must be true or false, got {actuator!r}")
    n = 5 if actuator else 4
    tau = None
    if actuator:
        tau = document.get("clutch_actuator_tau")
        if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not tau > 0.0:
            raise GainsFileError(path, f"'clutch_actuator_tau' must be a positive number, got {tau!r}")
        tau = float(tau)
    slip = _matrix(path, document, "gains.slip", 2, n + 1)
    stick = _matrix(path, document, "gains.stick", 2, n + 1)
    band = document.get("lock_band")
    if isinstance(band, bool) or not isinstance(band, (int, float)) or not band > 0.0:
        raise GainsFileError(path, f"'lock_band' must be a positive number, got {band!r}")
    integral = None
    if isinstance(document.get("gains"), dict) and "integral" in document["gains"]:
        integral = _matrix(path, document, "gains.integral.slip", 2, n + 3)
    elif need_integral:
        raise GainsFileError(path, "has no 'gains.integral' section for the integral controller")
    return PwlqGains(slip=slip, stick=stick, lock_band=float(band), integral=integral,  # type: ignore[arg-type]
                     actuator_tau=tau, path=str(path), document=document)


class PwlqController:
    """PWLQ with gains from a synthesis gains file (strategy ``pwlq``).

    Parameters
    ----------
    plant : DrivelineParams
        Nominal design parameters (feedforward and limits).
    gains_file : str or Path, optional
        Gains file; default the packaged ``clutch_ros/data/pwlq_gains.json``.
    lock_band : float, optional
        Stick band eta (rad/s) of the switching rule; default the file's.

    With a five-state gains file the fifth state is the transmitted clutch
    torque, measured while slipping, with reference ``u1_ref``; the clutch demand
    then adds the actuator lead ``tau_a du1_ref/dt``. In the stick band that
    state is not the actuator's (the stuck clutch carries what the driveline
    asks), so its error counts as zero there.
    """

    name = "pwlq"
    default_file: Path = DEFAULT_GAINS_FILE
    file_strategies: tuple[str, ...] = ("pwlq",)
    need_integral = False

    def __init__(self, plant: DrivelineParams, *, gains_file: str | Path | None = None,
                 lock_band: float | None = None) -> None:
        self.plant = plant
        self.gains = load_gains(gains_file or self.default_file, need_integral=self.need_integral,
                                strategies=self.file_strategies)
        if lock_band is not None and not lock_band > 0.0:
            raise ValueError(f"lock_band must be positive, got {lock_band!r}")
        self.lock_band = float(lock_band) if lock_band is not None else self.gains.lock_band
        self.feedforward = Feedforward(plant)
        self._laws = (self.gains.slip, self.gains.stick)
        self._actuator = self.gains.actuator_tau is not None
        self._lead = self.gains.actuator_tau or 0.0
        self._inv_ratio = 1.0 / plant.gear_ratio
        self.reset()

    def reset(self) -> None:
        """The plain PWLQ law is static: nothing to forget."""

    def initialize(self, y: Measurement, ref: ReferenceSample, previous: Command | None) -> None:
        """A static law takes over as it is; the supervisor blends the command in."""

    def error(self, y: Measurement, ref: ReferenceSample) -> tuple[float, float, float, float, float, float, float]:
        """``(e1, e2, e3, e4, e5, u1_ref, u2_ref)``: state error x - x_ref and reference input.

        ``e5`` is the clutch torque error of the five-state design (0 for the
        four-state one); ``u1_ref`` includes the actuator lead when there is one.
        """
        ff = self.feedforward
        _, x2r, _, x4r, u1r, u2r = ff(ref.r, ref.r_d1, ref.r_d2, ref.r_d3)
        e1 = y.engine_speed - y.clutch_speed
        e5 = 0.0
        if self._actuator:
            e5 = y.clutch_torque - u1r
            u1r += self._lead * ff.clutch_torque_rate(ref.r_d1, ref.r_d2, ref.r_d3)
        return (e1, y.clutch_speed * self._inv_ratio - y.wheel_speed - x2r,
                y.shaft_torque - ref.r, y.engine_torque - x4r, e5, u1r, u2r)

    def step(self, y: Measurement, ref: ReferenceSample) -> ControlOutput:
        e1, e2, e3, e4, e5, u1, u2 = self.error(y, ref)
        mode = 0 if (e1 > self.lock_band or e1 < -self.lock_band) else 1
        a, b = self._laws[mode]
        if self._actuator:
            if mode:
                e5 = 0.0
            u1 += a[0] * e1 + a[1] * e2 + a[2] * e3 + a[3] * e4 + a[4] * e5 + a[5]
            u2 += b[0] * e1 + b[1] * e2 + b[2] * e3 + b[3] * e4 + b[4] * e5 + b[5]
        else:
            u1 += a[0] * e1 + a[1] * e2 + a[2] * e3 + a[3] * e4 + a[4]
            u2 += b[0] * e1 + b[1] * e2 + b[2] * e3 + b[3] * e4 + b[4]
        return ControlOutput(Command(u1 if u1 > 0.0 else 0.0, u2), mode=mode)


class PaperPwlqController(PwlqController):
    """The paper's published L_1, L_2 (strategy ``pwlq_paper``), continuous-time gains.

    Only a ``pwlq_paper`` document is accepted as ``gains_file``, so a file of
    synthesized gains cannot pass for the published configuration.
    """

    name = "pwlq_paper"
    default_file = PAPER_GAINS_FILE
    file_strategies = ("pwlq_paper",)


class IntegralPwlqController(PwlqController):
    """PWLQ with integral action while slipping (strategy ``pwlq_integral``).

    .. math::

        u = u_{ref} + L_I [x - x_{ref};\\ z_1;\\ z_2;\\ 1], \\qquad
        z_1^+ = z_1 + dt\\, x_1, \\qquad z_2^+ = z_2 + dt\\,(T_s - r),

    with the slip gain ``L_I`` of the gains file (``gains.integral.slip``). In
    the stick band the stick gains apply and the integrators reset. Anti-windup
    by conditional integration: a step that would push a saturated input (T_c
    outside ``[0, T_c,max]``, T_e_hat outside ``[T_e,min, T_e,max(w_e)]``)
    further out is not integrated.
    """

    name = "pwlq_integral"
    need_integral = True

    def __init__(self, plant: DrivelineParams, *, gains_file: str | Path | None = None,
                 lock_band: float | None = None) -> None:
        super().__init__(plant, gains_file=gains_file, lock_band=lock_band)
        # Rows padded to the five-state layout [e1..e5, z1, z2, 1] and [e1..e5, 1] (e5 = 0 without
        # the actuator state), so that one unrolled expression serves both.
        def pad(row: Row) -> Row:
            return row if self._actuator else row[:4] + (0.0,) + row[4:]
        a, b = self.gains.integral  # type: ignore[misc]
        self._integral = (pad(a), pad(b))
        sa, sb = self.gains.stick
        self._stick = (pad(sa), pad(sb))
        self.dt = plant.sample_time
        self._engine_floor = plant.engine_torque_max * min(plant.engine_curve_factor)

    def reset(self) -> None:
        self.z1 = 0.0
        self.z2 = 0.0

    def _slip_law(self, e1: float, e2: float, e3: float, e4: float, e5: float,
                  u1: float, u2: float) -> tuple[float, float]:
        a, b = self._integral
        z1, z2 = self.z1, self.z2
        u1 += a[0] * e1 + a[1] * e2 + a[2] * e3 + a[3] * e4 + a[4] * e5 + a[5] * z1 + a[6] * z2 + a[7]
        u2 += b[0] * e1 + b[1] * e2 + b[2] * e3 + b[3] * e4 + b[4] * e5 + b[5] * z1 + b[6] * z2 + b[7]
        return u1, u2

    def initialize(self, y: Measurement, ref: ReferenceSample, previous: Command | None) -> None:
        """Set the integrators so that the slip law reproduces ``previous`` (bumpless take-over)."""
        self.reset()
        if previous is None:
            return
        e1, e2, e3, e4, e5, u1, u2 = self.error(y, ref)
        if -self.lock_band <= e1 <= self.lock_band:
            return
        a, b = self._integral
        base1, base2 = self._slip_law(e1, e2, e3, e4, e5, u1, u2)
        d1, d2 = previous.clutch_torque - base1, previous.engine_torque - base2
        det = a[5] * b[6] - a[6] * b[5]
        if abs(det) < 1e-12:
            return
        self.z1 = (d1 * b[6] - a[6] * d2) / det
        self.z2 = (a[5] * d2 - b[5] * d1) / det

    def step(self, y: Measurement, ref: ReferenceSample) -> ControlOutput:
        e1, e2, e3, e4, e5, u1, u2 = self.error(y, ref)
        if -self.lock_band <= e1 <= self.lock_band:
            self.z1 = self.z2 = 0.0
            a, b = self._stick
            u1 += a[0] * e1 + a[1] * e2 + a[2] * e3 + a[3] * e4 + a[5]
            u2 += b[0] * e1 + b[1] * e2 + b[2] * e3 + b[3] * e4 + b[5]
            return ControlOutput(Command(u1 if u1 > 0.0 else 0.0, u2), mode=1)
        u1, u2 = self._slip_law(e1, e2, e3, e4, e5, u1, u2)
        a, b = self._integral
        dz1, dz2 = self.dt * e1, self.dt * e3
        du1 = a[5] * dz1 + a[6] * dz2
        du2 = b[5] * dz1 + b[6] * dz2
        plant = self.plant
        saturated = ((u1 >= plant.clutch_torque_max and du1 > 0.0) or (u1 <= 0.0 and du1 < 0.0)
                     or (u2 <= plant.engine_torque_min and du2 < 0.0))
        if not saturated and du2 > 0.0 and u2 >= self._engine_floor:
            saturated = u2 >= plant.engine_torque_limit(y.engine_speed)
        if not saturated:
            self.z1, self.z2 = self.z1 + dz1, self.z2 + dz2
        return ControlOutput(Command(u1 if u1 > 0.0 else 0.0, u2), mode=0)
