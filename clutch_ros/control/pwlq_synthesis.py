"""Piecewise quadratic (Rantzer-Johansson) synthesis of the PWLQ launch controller.

The error model of the PWLQ design (:func:`clutch_ros.plant.pwa.pwlq_model` around the
feedforward of :mod:`clutch_ros.control.feedforward`) has two cells in the slip speed
:math:`x_1 = \\omega_e - \\omega_c` (which equals :math:`\\tilde x_1`, since
:math:`x_{1,ref} = 0`):

.. math::

    X_{slip} = \\{x_1 \\ge \\eta\\}, \\qquad E_{slip} = [1\\ 0\\ 0\\ 0\\ {-\\eta}], \\qquad
    X_{stick} = \\{|x_1| \\le \\eta\\}, \\qquad
    E_{stick} = \\begin{bmatrix} -1 & 0 & 0 & 0 & \\eta \\\\ 1 & 0 & 0 & 0 & \\eta \\end{bmatrix},

with :math:`E_i [x; 1] \\ge 0` in cell i. The value function is piecewise
quadratic, :math:`V_i(x) = \\bar x^T \\bar P_i \\bar x` with :math:`\\bar x = [x; 1]`.
The stick cell holds the origin, so :math:`V_{stick} = x^T P x` has no affine
part and :math:`V_{stick}(0) = 0`. Continuity across :math:`x_1 = \\eta` is built in,

.. math::

    \\bar P_{slip} = \\bar P_{stick} + \\tfrac12 (c h^T + h c^T), \\qquad c = [1, 0, 0, 0, -\\eta]^T,

so that :math:`V_{slip} - V_{stick} = (x_1 - \\eta)\\, h^T \\bar x` vanishes on the boundary.

Discrete time (the 100 Hz sampled-data loop, ZOH model ``x+ = A_i x + B_i u``,
stage cost :math:`x^T Q_i x\\,dt + u^T R_i u\\,dt`). The Bellman inequality
:math:`V_i(x) \\le x^T Q_i x\\,dt + u^T R_i u\\,dt + V_j(A_i x + B_i u)` for all
``u`` and every transition slip->slip, slip->stick and stick->stick is imposed
with the S-procedure on :math:`z = [x; u; 1]`,

.. math::

    \\Pi_+^T \\bar P_j \\Pi_+ - \\Pi_x^T \\bar P_i \\Pi_x + \\mathrm{diag}(Q_i dt, R_i dt, 0)
        - G_{ij}^T W_{ij} G_{ij} \\succeq 0, \\qquad W_{ij} \\ge 0 \\text{ elementwise},

where :math:`G_{ij}` stacks :math:`E_i \\Pi_x` and :math:`E_j \\Pi_+`
(:math:`\\Pi_x z = \\bar x`, :math:`\\Pi_+ z = [A_i x + B_i u; 1]`). The stick
transition contains the origin and is imposed without multipliers on ``[x; u]``.
Summed along any trajectory the inequalities give
:math:`V_{slip}(x_0) \\le J^*(x_0)`: the solution certifies a lower bound on the
optimal cost from the launch state :math:`x_0 = [\\omega_{e,0}, 0, 0, 0]`.
The objective maximizes :math:`V_{slip}(x_0) + \\mathrm{tr}\\,\\bar P_{slip,xx}`
in scaled coordinates: the bound at the launch, plus the mean of the slip
value over unit-variance states, which fixes the directions the launch bound
leaves free. (Adding the stick cell's trace as well pulls the shared
quadratic form towards the stick cell and, measured, gives a slip law that
oscillates on the plant.) The gains minimize the right-hand side of the
Bellman inequality with the value of the cell,

.. math::

    u = L_i \\bar x, \\qquad L_i = -(R_i dt + B_i^T P_{i,xx} B_i)^{-1} B_i^T [P_{i,xx} A_i \\;\\; p_i].

The slip law uses :math:`V_{slip}`. The stick law uses the stick cell's own
value: the maximal solution of the stick->stick inequality alone, which is
the optimal stick cost because the design model never leaves the stick cell.
The continuous V cannot serve there. Every boundary is a hyperplane
:math:`x_1 = \\text{const}`, and a quadratic that is continuous across one has
the same form in :math:`x_2, x_3, x_4` on both sides. So :math:`V_{stick}`
inherits the slip cell's small curvature in those states (in slip the clutch
regulates them cheaply, in stick only the lagging engine does). With the
paper's weights the stick law derived from it has a spectral radius of 2.96
at 100 Hz (four-state model): unstable.

Stick is the clutch stuck: the band :math:`|x_1| \\le \\eta` stands for
:math:`x_1 = 0`. In discrete time the stick model maps the slip to zero (the
first row of the stick matrix A is zero), otherwise any residual slip inside
the band would cost :math:`Q_{2,11} x_1^2 dt` forever and the problem would be
unbounded. In continuous time (:func:`synthesize_continuous`, the paper's own
setting) :math:`\\dot x_1 = 0` in stick and, for the same reason,
:math:`V_{stick}` does not depend on :math:`x_1`. There the inequality is
:math:`\\nabla V_i (A_i x + B_i u) + x^T Q_i x + u^T R_i u \\ge 0` in cell i,
with the S-procedure on the cell, and :math:`L_i = -R_i^{-1} B_i^T \\bar P_i[{:}n, :]`.

States and inputs are scaled before solving: in raw units the weights span
eight decades and Clarabel stops at ``optimal_inaccurate`` or fails. The
discrete LMIs use typical magnitudes (``state_scale``, ``input_scale``), the
single-cell and continuous ones Bryson scaling (unit scaled weights). The
discrete joint problem is solved in several scalings (typical magnitudes
capped by Bryson's, each alone) and the solution whose numbers violate the
LMIs least is kept (ties by the larger bound): the optimum is not unique, and
which scaling Clarabel solves accurately differs between CPUs. The gains file
names the kept scaling and lists every one tried. The trace terms of the
objective are taken in the scaled coordinates.

Clutch actuator state (``actuator_model``, on by default). The plant's clutch
actuator follows its demand through a 20 ms lag (and a rate limit). Sampled at
100 Hz, that lag is two samples, and a clutch loop designed without it is
unstable once the friction coefficient is twice the nominal one. The
discrete design can therefore carry the transmitted clutch torque as a fifth
state, :math:`\\dot x_5 = (u_1 - x_5)/\\tau_a`, acting in place of :math:`u_1`
in the slip dynamics. The controller measures it (the clutch effort of
``/driveline/joint_states`` while slipping). Its reference is
:math:`x_{5,ref} = u_{1,ref}` and the demand feedforward is
:math:`u_{1,ref} + \\tau_a \\dot u_{1,ref}`, which needs r''' (which the reference
provides). The gains are then 2 x 6. The paper's configuration and the
continuous-time synthesis keep the four-state model.

Integral action (:func:`synthesize_integral`) augments the slip model with
:math:`z_1 = \\int x_1 dt` and :math:`z_2 = \\int (T_s - r) dt`,
:math:`z^+ = z + dt\\,[x_1; \\tilde x_3]` (after the actuator state when there is one), and solves the same
discrete Bellman LMI for that one cell; the integrators act only while slipping (in the stick
cell the controller uses the stick gains of the plain design and drops the
integrator state). For one cell the LMI's maximum is the DARE solution, which
the tests check.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from clutch_ros import __version__
from clutch_ros.core.params import RPM, DrivelineParams, ParameterError, ParamsBase, spec
from clutch_ros.core.provenance import git_revision
from clutch_ros.plant.pwa import LinearMode, PwaModel, pwlq_model

__all__ = [
    "PAPER_WEIGHTS", "PAPER_GAINS", "PwlqSynthesisParams", "PwqSolution", "IntegralSolution", "ScalingTrial",
    "SynthesisError", "design_model", "synthesize_discrete", "synthesize_continuous", "synthesize_integral",
    "design_cost", "compare_to_paper", "gains_document", "main",
]

NINPUTS = 2
STATE_NAMES = ("slip_speed", "shaft_twist_rate", "T_s", "T_e", "T_c")

PAPER_WEIGHTS: dict[str, tuple[float, ...]] = {
    "q_slip": (2e-3, 1e3, 2.5e3, 1e-4),
    "q_stick": (1e-4, 1e4, 2.5e4, 1e-2),
    "r_slip": (2.5e-3, 5e-2),
    "r_stick": (2.5e-3, 2.5e-3),
}
"""Q_1, Q_2, R_1, R_2 of the paper (section 3.4.3), diagonals."""

PAPER_GAINS: dict[str, list[list[float]]] = {
    "slip": [[-0.0010, -0.1701, -17.7256, -0.0064, 1.07e-8],
             [-0.1999, -5.1784, -0.0179, -0.1036, 2.00e-6]],
    "stick": [[0.0, 0.0, 0.0, 0.0, 0.0],
              [0.0052, -103.5683, -0.3581, -2.0728, 0.0]],
}
"""The published L_1 (slip) and L_2 (stick), 2 x 5, on [x - x_ref; 1]."""


class SynthesisError(RuntimeError):
    """The LMI solver did not return a usable solution (names the status)."""


@dataclasses.dataclass(frozen=True)
class PwlqSynthesisParams(ParamsBase):
    """Weights and settings of the PWLQ synthesis (``config/pwlq.yaml``, section ``pwlq_synthesis``)."""

    node_name: ClassVar[str] = "pwlq_synthesis"

    q_slip: tuple[float, ...] = spec(PAPER_WEIGHTS["q_slip"], "diagonal of Q_1 (slip) on [x1, x2, x3, x4]", lo=0.0)
    q_stick: tuple[float, ...] = spec(PAPER_WEIGHTS["q_stick"], "diagonal of Q_2 (stick)", lo=0.0)
    r_slip: tuple[float, ...] = spec(PAPER_WEIGHTS["r_slip"], "diagonal of R_1 (slip) on [T_c, T_e_hat]", lo=1e-12)
    r_stick: tuple[float, ...] = spec(PAPER_WEIGHTS["r_stick"], "diagonal of R_2 (stick)", lo=1e-12)
    actuator_model: bool = spec(True, "carry the transmitted clutch torque (actuator lag) as a fifth design state")
    q_clutch: float = spec(0.0, "weight on the clutch torque state x5 while slipping", unit="1/Nm^2", lo=0.0)
    q_integral: tuple[float, ...] = spec((0.0, 0.0), "weights on the integrals of the slip speed and of T_s - r",
                                         lo=0.0)
    sample_time: float = spec(0.01, "controller sample time of the discrete design", unit="s", lo=1e-4, hi=0.1)
    lock_band: float = spec(0.5, "stick band eta on the slip speed", unit="rad/s", lo=1e-3, hi=50.0)
    state_scale: tuple[float, ...] = spec(
        (100.0, 1.0, 100.0, 10.0, 10.0),
        "typical magnitudes of x1..x5 for the discrete LMIs (rad/s, rad/s, Nm, Nm, Nm)", lo=1e-6)
    input_scale: tuple[float, ...] = spec((10.0, 10.0), "typical magnitudes of T_c and T_e_hat for the discrete LMIs",
                                          unit="Nm", lo=1e-6)
    launch_slip_speed: float = spec(2000 * RPM, "slip speed of the launch state at which the bound is certified",
                                    unit="rad/s", lo=1.0, hi=800.0)
    retune_reason: str = spec("", "why the weights differ from the paper's; empty when they are the paper's")

    def check(self) -> None:
        for name, size in (("q_slip", 4), ("q_stick", 4), ("r_slip", 2), ("r_stick", 2), ("q_integral", 2),
                           ("state_scale", 5), ("input_scale", 2)):
            if len(getattr(self, name)) != size:
                raise ParameterError(name, f"needs {size} entries, got {len(getattr(self, name))}")
        if min(self.q_slip) <= 0.0:
            raise ParameterError("q_slip",
                                 f"every slip weight must be positive (they set the scaling), got {self.q_slip!r}")
        if not self.is_paper() and not self.retune_reason.strip():
            raise ParameterError("retune_reason", "the weights differ from the paper's: give the reason")

    def weights(self) -> dict[str, tuple[float, ...]]:
        return {k: getattr(self, k) for k in PAPER_WEIGHTS}

    def is_paper(self) -> bool:
        return self.weights() == PAPER_WEIGHTS

    def paper(self) -> PwlqSynthesisParams:
        """The same settings with the paper's weights."""
        return dataclasses.replace(self, retune_reason="", **PAPER_WEIGHTS)

    @property
    def nstates(self) -> int:
        return 5 if self.actuator_model else 4


@dataclasses.dataclass(frozen=True)
class ScalingTrial:
    """One scaling tried by :func:`synthesize_discrete`: its name, Clarabel's status, the measured
    LMI violation (scaled units) and the certified bound; the last two are None when the solve failed."""

    name: str
    status: str
    max_violation: float | None
    bound: float | None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class PwqSolution:
    """Result of one piecewise quadratic synthesis, in raw units.

    ``slip_gain`` and ``stick_gain`` are L_1 and L_2 (2 x (n + 1), on
    ``[x - x_ref; 1]``); ``slip_value`` and ``stick_value`` the matrices of V
    (the joint, continuous one); ``bound`` is V_slip at the launch state (cost
    units: the integral, or the sum times dt, of the weighted squares);
    ``max_violation`` the largest violation of any LMI or multiplier sign by
    the returned numbers, in scaled units; ``scalings_tried`` every scaling
    the discrete synthesis solved in (empty for the other syntheses).
    """

    slip_gain: NDArray[np.float64]
    stick_gain: NDArray[np.float64]
    slip_value: NDArray[np.float64]
    stick_value: NDArray[np.float64]
    bound: float
    launch_state: NDArray[np.float64]
    dt: float | None
    status: str
    solver: str
    solver_version: str
    solve_time_s: float
    max_violation: float
    scaling: str = "bryson"
    scalings_tried: tuple[ScalingTrial, ...] = ()


@dataclasses.dataclass(frozen=True)
class IntegralSolution:
    """Slip-cell gain on ``[x - x_ref; z1; z2; 1]`` (2 x (n + 3)) with integral states, raw units."""

    slip_gain: NDArray[np.float64]
    value: NDArray[np.float64]
    status: str
    max_violation: float


def design_model(plant: DrivelineParams, dt: float | None = None, *, actuator: bool = False) -> PwaModel:
    """The PWLQ design model, with the clutch actuator state when ``actuator``.

    Without it this is :func:`clutch_ros.plant.pwa.pwlq_model`. With it the state is
    ``[x1, x2, x3, x4, T_c]``: the slip dynamics see the transmitted torque
    ``T_c`` instead of the demand ``u1``, and ``T_c' = (u1 - T_c)/tau_a``.
    In stick ``T_c`` acts on nothing. ZOH-discretized when ``dt`` is given.
    """
    base = pwlq_model(plant)
    if not actuator:
        return base if dt is None else base.discretize(dt)
    rate = 1.0 / plant.clutch_actuator_tau
    modes = []
    for k, mode in enumerate(base.modes):
        A = np.zeros((5, 5))
        B = np.zeros((5, NINPUTS))
        A[:4, :4] = mode.A
        if k == 0:
            A[:4, 4] = mode.B[:, 0]
        A[4, 4] = -rate
        B[4, 0] = rate
        B[:4, 1] = mode.B[:, 1]
        modes.append(LinearMode(A, B))
    model = PwaModel(modes=(modes[0], modes[1]), state_names=base.state_names + ("T_c",),
                     input_names=base.input_names)
    return model if dt is None else model.discretize(dt)


def _scaling(q: Sequence[float], r: Sequence[float],
             dt: float | None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Bryson scaling: raw x = Sx xs, u = Su us, with unit scaled weights.

    A state without weight takes the scale of the first input (the clutch torque).
    """
    w = 1.0 if dt is None else dt
    su = 1.0 / np.sqrt(np.asarray(r, dtype=float) * w)
    q = np.asarray(q, dtype=float)
    sx = np.where(q > 0.0, 1.0 / np.sqrt(np.where(q > 0.0, q, 1.0) * w), su[0])
    return np.diag(sx), np.diag(su)


def _solve(problem: Any) -> tuple[str, float]:
    import cvxpy as cp
    started = time.perf_counter()
    try:
        problem.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:
        raise SynthesisError(f"Clarabel failed: {exc}") from exc
    elapsed = time.perf_counter() - started
    if problem.status not in ("optimal", "optimal_inaccurate"):
        raise SynthesisError(f"Clarabel returned status {problem.status!r}")
    return str(problem.status), elapsed


def _clarabel_version() -> str:
    import clarabel
    return str(getattr(clarabel, "__version__", "unknown"))


def _sym(M: Any) -> Any:
    return (M + M.T) / 2


def _min_eig(M: NDArray[np.float64]) -> float:
    return float(np.linalg.eigvalsh((M + M.T) / 2).min())


def _cells(n: int, eta: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    c = np.zeros(n + 1)
    c[0], c[n] = 1.0, -eta
    e_stick = np.zeros((2, n + 1))
    e_stick[0, 0], e_stick[1, 0] = -1.0, 1.0
    e_stick[:, n] = eta
    return c, c[None, :], e_stick


def _extend(S: NDArray[np.float64]) -> NDArray[np.float64]:
    n = S.shape[0]
    T = np.eye(n + 1)
    T[:n, :n] = np.linalg.inv(S)
    return T


def _discrete_gain(P: NDArray[np.float64], A: NDArray[np.float64], B: NDArray[np.float64],
                   R: NDArray[np.float64]) -> NDArray[np.float64]:
    n = A.shape[0]
    Pxx, p = P[:n, :n], P[:n, n:]
    H = R + B.T @ Pxx @ B
    return -np.linalg.solve(H, B.T @ np.hstack([Pxx @ A, p]))


def _stick_discrete(model: PwaModel) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    A = model.stick.A.copy()
    A[0, :] = 0.0  # stuck: the slip is zero after the step
    return A, model.stick.B


def _weights(params: PwlqSynthesisParams) -> tuple[tuple[float, ...], tuple[float, ...]]:
    if params.actuator_model:
        return tuple(params.q_slip) + (params.q_clutch,), tuple(params.q_stick) + (0.0,)
    return tuple(params.q_slip), tuple(params.q_stick)


def _stick_own_value(A: NDArray[np.float64], B: NDArray[np.float64], q: Sequence[float], r: Sequence[float],
                     dt: float, Tx: NDArray[np.float64], Tu: NDArray[np.float64],
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64], str, float, float]:
    """Stick law from the stick cell's own Bellman LMI (scaled by ``Tx``, ``Tu``)."""
    import cvxpy as cp

    n, m = B.shape
    iTx = np.linalg.inv(Tx)
    As, Bs = iTx @ A @ Tx, iTx @ B @ Tu
    Q = Tx @ np.diag(q) @ Tx * dt
    R = Tu @ np.diag(r) @ Tu * dt
    P = cp.Variable((n, n), symmetric=True)
    AB = np.hstack([As, Bs])
    X = np.hstack([np.eye(n), np.zeros((n, m))])
    stage = np.zeros((n + m, n + m))
    stage[:n, :n], stage[n:, n:] = Q, R
    M = AB.T @ P @ AB - X.T @ P @ X + stage
    status, elapsed = _solve(cp.Problem(cp.Maximize(cp.trace(P)), [_sym(M) >> 0]))
    Pv = np.zeros((n + 1, n + 1))
    Pv[:n, :n] = np.asarray(P.value)
    gain = Tu @ _discrete_gain(Pv, As, Bs, R) @ _extend(Tx)
    return gain, _extend(Tx).T @ Pv @ _extend(Tx), status, elapsed, max(0.0, -_min_eig(np.asarray(M.value)))


def _scalings(params: PwlqSynthesisParams) -> list[tuple[str, NDArray[np.float64], NDArray[np.float64]]]:
    """Candidate scalings, in the order they are tried: typical magnitudes capped by Bryson's, then each alone."""
    n = params.nstates
    q_slip, _ = _weights(params)
    Bx, Bu = _scaling(q_slip, params.r_slip, params.sample_time)
    Tx, Tu = np.diag(params.state_scale[:n]), np.diag(params.input_scale)
    return [("capped", np.minimum(Bx, Tx), np.minimum(Bu, Tu)), ("typical", Tx, Tu), ("bryson", Bx, Bu)]


def synthesize_discrete(plant: DrivelineParams, params: PwlqSynthesisParams) -> PwqSolution:
    """Discrete-time PWQ synthesis for the sampled-data loop (module docstring).

    The LMIs are solved in every scaling of :func:`_scalings`; the solution
    kept is the one whose numbers violate the LMIs least (measured, in scaled
    units, whatever status Clarabel reports), ties going to the larger
    certified bound. The LMI optimum is not unique, and which scaling Clarabel
    solves most accurately differs between CPUs, so the status alone does not
    choose. :attr:`PwqSolution.scaling` names the kept scaling and
    :attr:`PwqSolution.scalings_tried` lists every attempt.
    """
    solutions: list[PwqSolution] = []
    tried: list[ScalingTrial] = []
    for name, Sx, Su in _scalings(params):
        try:
            solution = _synthesize_discrete_scaled(plant, params, Sx, Su, name)
        except SynthesisError as exc:
            tried.append(ScalingTrial(name=name, status=f"failed: {exc}", max_violation=None, bound=None))
            continue
        solutions.append(solution)
        tried.append(ScalingTrial(name=name, status=solution.status, max_violation=solution.max_violation,
                                  bound=solution.bound))
    if not solutions:
        raise SynthesisError("no scaling gave a solution ("
                             + "; ".join(f"{t.name}: {t.status}" for t in tried) + ")")
    kept = min(solutions, key=lambda s: (_finite_or_inf(s.max_violation), _finite_or_inf(-s.bound)))
    return dataclasses.replace(kept, scalings_tried=tuple(tried))


def _finite_or_inf(value: float) -> float:
    """``value``, or +inf when it is not a finite number (a NaN must not rank first)."""
    return float(value) if np.isfinite(value) else float("inf")


def _synthesize_discrete_scaled(plant: DrivelineParams, params: PwlqSynthesisParams, Sx: NDArray[np.float64],
                                Su: NDArray[np.float64], scaling: str) -> PwqSolution:
    import cvxpy as cp

    dt = params.sample_time
    model = design_model(plant, dt, actuator=params.actuator_model)
    n, m = model.nstates, NINPUTS
    q_slip, q_stick = _weights(params)
    iSx = np.linalg.inv(Sx)
    A1, B1 = iSx @ model.slip.A @ Sx, iSx @ model.slip.B @ Su
    A2r, B2r = _stick_discrete(model)
    A2, B2 = iSx @ A2r @ Sx, iSx @ B2r @ Su
    Q1 = Sx @ np.diag(q_slip) @ Sx * dt
    R1 = Su @ np.diag(params.r_slip) @ Su * dt
    Q2 = Sx @ np.diag(q_stick) @ Sx * dt
    R2 = Su @ np.diag(params.r_stick) @ Su * dt
    c, e_slip, e_stick = _cells(n, params.lock_band / Sx[0, 0])
    N = n + m + 1
    Pi_x = np.zeros((n + 1, N))
    Pi_x[:n, :n] = np.eye(n)
    Pi_x[n, N - 1] = 1.0
    one = np.zeros((1, N))
    one[0, N - 1] = 1.0  # the row '1 >= 0': its products give the linear terms of the S-procedure

    def plus(A: NDArray[np.float64], B: NDArray[np.float64]) -> NDArray[np.float64]:
        M = np.zeros((n + 1, N))
        M[:n, :n], M[:n, n:n + m], M[n, N - 1] = A, B, 1.0
        return M

    def stage(Q: NDArray[np.float64], R: NDArray[np.float64]) -> NDArray[np.float64]:
        M = np.zeros((N, N))
        M[:n, :n], M[n:n + m, n:n + m] = Q, R
        return M

    Pk = cp.Variable((n, n), symmetric=True)
    h = cp.Variable(n + 1)
    P_stick = cp.bmat([[Pk, np.zeros((n, 1))], [np.zeros((1, n)), np.zeros((1, 1))]])
    ch = np.reshape(c, (n + 1, 1)) @ cp.reshape(h, (1, n + 1), order="F")
    P_slip = P_stick + _sym(ch)

    checks: list[tuple[Any, Any]] = []
    constraints = []
    Pp = plus(A1, B1)
    for P_j, E_j in ((P_slip, e_slip), (P_stick, e_stick)):
        G = np.vstack([e_slip @ Pi_x, E_j @ Pp, one])
        W = cp.Variable((G.shape[0], G.shape[0]), symmetric=True)
        M = Pp.T @ P_j @ Pp - Pi_x.T @ P_slip @ Pi_x + stage(Q1, R1) - G.T @ W @ G
        constraints += [_sym(M) >> 0, W >= 0]
        checks.append((M, W))
    AB = np.hstack([A2, B2])
    X = np.hstack([np.eye(n), np.zeros((n, m))])
    Mk = AB.T @ Pk @ AB - X.T @ Pk @ X + stage(Q2, R2)[: n + m, : n + m]
    constraints.append(_sym(Mk) >> 0)

    launch = np.zeros(n)
    launch[0] = params.launch_slip_speed
    xs0 = np.append(iSx @ launch, 1.0)
    objective = xs0 @ P_slip @ xs0 + cp.trace(P_slip[:n, :n])
    status, elapsed = _solve(cp.Problem(cp.Maximize(objective), constraints))

    Ps_slip, Ps_stick = np.asarray(P_slip.value), np.asarray(P_stick.value)
    measured = [-_min_eig(np.asarray(Mk.value))]
    for M, W in checks:
        measured += [-_min_eig(np.asarray(M.value)), -float(np.min(W.value))]
    violation = max([0.0, *measured]) if np.all(np.isfinite(measured)) else float("inf")
    L1 = Su @ _discrete_gain(Ps_slip, A1, B1, R1) @ _extend(Sx)
    L2, _, own_status, own_time, own_violation = _stick_own_value(A2r, B2r, q_stick, params.r_stick, dt, Sx, Su)
    if own_status != "optimal":
        status = own_status
    return PwqSolution(
        slip_gain=L1, stick_gain=L2,
        slip_value=_extend(Sx).T @ Ps_slip @ _extend(Sx), stick_value=_extend(Sx).T @ Ps_stick @ _extend(Sx),
        bound=float(xs0 @ Ps_slip @ xs0), launch_state=launch, dt=dt, status=status,
        solver="CLARABEL", solver_version=_clarabel_version(), solve_time_s=elapsed + own_time,
        max_violation=max(violation, own_violation), scaling=scaling,
    )


def synthesize_continuous(plant: DrivelineParams, params: PwlqSynthesisParams) -> PwqSolution:
    """Continuous-time PWQ synthesis on the four-state model (the paper's setting; module docstring)."""
    import cvxpy as cp

    model = pwlq_model(plant)
    n, m = 4, NINPUTS
    Sx, Su = _scaling(params.q_slip, params.r_slip, None)
    iSx = np.linalg.inv(Sx)
    mats = []
    for mode, q, r in ((model.slip, params.q_slip, params.r_slip), (model.stick, params.q_stick, params.r_stick)):
        mats.append((iSx @ mode.A @ Sx, iSx @ mode.B @ Su, Sx @ np.diag(q) @ Sx, Su @ np.diag(r) @ Su))
    c, e_slip, _ = _cells(n, params.lock_band / Sx[0, 0])
    N = n + m + 1
    Pi_x = np.zeros((n + 1, N))
    Pi_x[:n, :n] = np.eye(n)
    Pi_x[n, N - 1] = 1.0
    one = np.zeros((1, N))
    one[0, N - 1] = 1.0

    Pk = cp.Variable((n - 1, n - 1), symmetric=True)  # V_stick on x2..x4
    h = cp.Variable(n + 1)
    z1, z3 = np.zeros((1, 1)), np.zeros((1, n - 1))
    P_stick = cp.bmat([[z1, z3, z1], [z3.T, Pk, z3.T], [z1, z3, z1]])
    ch = np.reshape(c, (n + 1, 1)) @ cp.reshape(h, (1, n + 1), order="F")
    P_slip = P_stick + _sym(ch)

    constraints = []
    checks = []
    for k, (P_i, in_slip) in enumerate(((P_slip, True), (P_stick, False))):
        A, B, Q, R = mats[k]
        D = np.zeros((n + 1, N))  # d/dt [x; 1] = D z
        D[:n, :n], D[:n, n:n + m] = A, B
        stage = np.zeros((N, N))
        stage[:n, :n], stage[n:n + m, n:n + m] = Q, R
        M = Pi_x.T @ P_i @ D + D.T @ P_i @ Pi_x + stage
        if in_slip:
            G = np.vstack([e_slip @ Pi_x, one])
            W = cp.Variable((G.shape[0], G.shape[0]), symmetric=True)
            M = M - G.T @ W @ G
            constraints += [_sym(M) >> 0, W >= 0]
            checks.append((M, W))
        else:
            M = M[: n + m, : n + m]
            constraints.append(_sym(M) >> 0)
            checks.append((M, None))
    launch = np.array([params.launch_slip_speed, 0.0, 0.0, 0.0])
    xs0 = np.append(iSx @ launch, 1.0)
    objective = xs0 @ P_slip @ xs0 + cp.trace(P_slip[:n, :n]) + cp.trace(Pk)
    status, elapsed = _solve(cp.Problem(cp.Maximize(objective), constraints))

    violation = 0.0
    for M, W in checks:
        violation = max(violation, -_min_eig(np.asarray(M.value)))
        if W is not None:
            violation = max(violation, -float(np.min(W.value)))
    gains = []
    for k, P in enumerate((np.asarray(P_slip.value), np.asarray(P_stick.value))):
        _, B, _, R = mats[k]
        gains.append(Su @ -np.linalg.solve(R, B.T @ P[:n, :]) @ _extend(Sx))
    return PwqSolution(
        slip_gain=gains[0], stick_gain=gains[1],
        slip_value=_extend(Sx).T @ np.asarray(P_slip.value) @ _extend(Sx),
        stick_value=_extend(Sx).T @ np.asarray(P_stick.value) @ _extend(Sx),
        bound=float(xs0 @ np.asarray(P_slip.value) @ xs0), launch_state=launch, dt=None, status=status,
        solver="CLARABEL", solver_version=_clarabel_version(), solve_time_s=elapsed,
        max_violation=violation,
    )


def integral_model(plant: DrivelineParams,
                   params: PwlqSynthesisParams) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """ZOH slip model augmented with ``z1 = int x1 dt`` and ``z2 = int x3 dt`` (Euler, as the controller)."""
    dt = params.sample_time
    slip = design_model(plant, dt, actuator=params.actuator_model).slip
    n = slip.A.shape[0]
    A = np.zeros((n + 2, n + 2))
    A[:n, :n] = slip.A
    A[n, 0] = dt
    A[n + 1, 2] = dt
    A[n:, n:] = np.eye(2)
    B = np.vstack([slip.B, np.zeros((2, NINPUTS))])
    return A, B


def synthesize_integral(plant: DrivelineParams, params: PwlqSynthesisParams) -> IntegralSolution:
    """Discrete slip-cell synthesis with the integral states ``z = [int x1 dt, int (T_s - r) dt]``.

    One cell, no switching: the Bellman LMI
    :math:`\\Pi_+^T P \\Pi_+ - \\Pi_x^T P \\Pi_x + \\mathrm{diag}(Q dt, R dt) \\succeq 0`
    maximized in trace, whose solution is the DARE solution of the augmented model.
    """
    import cvxpy as cp

    if min(params.q_integral) <= 0.0:
        raise SynthesisError(f"q_integral must be positive for the integral design, got {params.q_integral!r}")
    dt = params.sample_time
    A, B = integral_model(plant, params)
    n, m = A.shape[0], NINPUTS
    q = _weights(params)[0] + tuple(params.q_integral)
    Sx, Su = _scaling(q, params.r_slip, dt)
    iSx = np.linalg.inv(Sx)
    As, Bs = iSx @ A @ Sx, iSx @ B @ Su
    Q = Sx @ np.diag(q) @ Sx * dt
    R = Su @ np.diag(params.r_slip) @ Su * dt
    P = cp.Variable((n, n), symmetric=True)
    AB = np.hstack([As, Bs])
    X = np.hstack([np.eye(n), np.zeros((n, m))])
    stage = np.zeros((n + m, n + m))
    stage[:n, :n], stage[n:, n:] = Q, R
    M = AB.T @ P @ AB - X.T @ P @ X + stage
    status, _ = _solve(cp.Problem(cp.Maximize(cp.trace(P)), [_sym(M) >> 0]))
    Pv = np.asarray(P.value)
    K = -np.linalg.solve(R + Bs.T @ Pv @ Bs, Bs.T @ Pv @ As)
    L = Su @ K @ iSx
    return IntegralSolution(slip_gain=np.hstack([L, np.zeros((m, 1))]), value=iSx.T @ Pv @ iSx,
                            status=status, max_violation=max(0.0, -_min_eig(np.asarray(M.value))))


def design_cost(plant: DrivelineParams, params: PwlqSynthesisParams, slip_gain: NDArray[np.float64],
                stick_gain: NDArray[np.float64], *, duration: float = 20.0) -> tuple[float, float | None]:
    """Cost of the closed loop on the discrete design model from the launch state, and its lock-up time.

    The trajectory of ``u = L_i [x; 1]`` on the ZOH error model (stick with the
    slip mapped to zero, as in the synthesis), summed with the stage cost of
    the synthesis. Any control law costs at least the certified bound.
    Returns ``(cost, time of entering the stick band in s or None)``.
    """
    dt = params.sample_time
    model = design_model(plant, dt, actuator=slip_gain.shape[1] == 6)
    A2, B2 = _stick_discrete(model)
    q_slip, q_stick = _weights(params.replace(actuator_model=slip_gain.shape[1] == 6))
    laws = ((model.slip.A, model.slip.B, slip_gain, np.diag(q_slip), np.diag(params.r_slip)),
            (A2, B2, stick_gain, np.diag(q_stick), np.diag(params.r_stick)))
    x = np.zeros(model.nstates)
    x[0] = params.launch_slip_speed
    cost, lock = 0.0, None
    for k in range(int(round(duration / dt))):
        mode = 0 if abs(x[0]) > params.lock_band else 1
        if mode == 1 and lock is None:
            lock = k * dt
        A, B, L, Q, R = laws[mode]
        u = L @ np.append(x, 1.0)
        cost += dt * float(x @ Q @ x + u @ R @ u)
        x = A @ x + B @ u
        if not np.all(np.isfinite(x)) or abs(x[0]) > 1e6:
            return float("inf"), lock
    return cost, lock


def _solution_summary(solution: PwqSolution) -> dict[str, Any]:
    return {
        "gains": {"slip": solution.slip_gain.tolist(), "stick": solution.stick_gain.tolist()},
        "status": solution.status,
        "certified_lower_bound": solution.bound,
        "launch_state": solution.launch_state.tolist(),
        "max_lmi_violation_scaled": solution.max_violation,
        "scaling": solution.scaling,
        "scalings_tried": [trial.to_dict() for trial in solution.scalings_tried],
        "solve_time_s": solution.solve_time_s,
    }


def compare_to_paper(solution: PwqSolution) -> dict[str, Any]:
    """Row-wise differences between synthesized continuous gains and the published L_1, L_2.

    The relative difference is the norm of the difference of the state gains
    over the norm of the paper's state gains, per row.
    """
    out: dict[str, Any] = {}
    for cell, gain in (("slip", solution.slip_gain), ("stick", solution.stick_gain)):
        paper = np.asarray(PAPER_GAINS[cell])
        rows = []
        for k in range(NINPUTS):
            norm = float(np.linalg.norm(paper[k, :4]))
            diff = float(np.linalg.norm(gain[k, :4] - paper[k, :4]))
            rows.append({"input": ("T_c", "T_e_hat")[k], "synthesized": gain[k].tolist(), "paper": paper[k].tolist(),
                         "relative_difference": diff / norm if norm > 0 else diff})
        out[cell] = rows
    return out


def gains_document(plant: DrivelineParams, params: PwlqSynthesisParams, *, command: str = "") -> dict[str, Any]:
    """Run every synthesis of the configuration and return the gains file content."""
    import cvxpy

    discrete = synthesize_discrete(plant, params)
    cost, lock = design_cost(plant, params, discrete.slip_gain, discrete.stick_gain)
    n = params.nstates
    gains: dict[str, Any] = {"slip": discrete.slip_gain.tolist(), "stick": discrete.stick_gain.tolist()}
    integral_info: dict[str, Any] | None = None
    if min(params.q_integral) > 0.0:
        integral = synthesize_integral(plant, params)
        gains["integral"] = {"slip": integral.slip_gain.tolist(),
                             "columns": list(STATE_NAMES[:n]) + ["slip_speed_integral",
                                                                 "shaft_torque_error_integral", "1"]}
        integral_info = {"status": integral.status, "max_lmi_violation_scaled": integral.max_violation,
                         "q_integral": list(params.q_integral)}
    paper = params.paper()
    continuous = synthesize_continuous(plant, paper)
    document: dict[str, Any] = {
        "format": "clutch_ros.pwlq_gains",
        "format_version": 1,
        "strategy": "pwlq",
        "description": ("Discrete-time piecewise quadratic (Rantzer-Johansson) PWLQ gains for the sampled-data "
                        "loop; u = u_ref + L_i [x - x_ref; 1], x = [w_e - w_c, w_c/i - w_v, T_s, T_e"
                        + (", T_c]" if params.actuator_model else "]") + ", u = [T_c demand, T_e_hat]."),
        "state": list(STATE_NAMES[:n]),
        "input": ["T_c", "T_e_hat"],
        "dt": params.sample_time,
        "lock_band": params.lock_band,
        "actuator_model": params.actuator_model,
        "clutch_actuator_tau": plant.clutch_actuator_tau if params.actuator_model else None,
        "weights": {**{k: list(v) for k, v in params.weights().items()}, "q_clutch": params.q_clutch},
        "weights_are_paper": params.is_paper(),
        "retune_reason": params.retune_reason,
        "gains": gains,
        "synthesis": {
            **_solution_summary(discrete),
            "design_model_closed_loop_cost": cost,
            "design_model_lockup_time_s": lock,
            "solver": discrete.solver,
            "solver_version": discrete.solver_version,
            "cvxpy_version": cvxpy.__version__,
            "integral": integral_info,
        },
        "continuous_time_paper_weights": {
            **_solution_summary(continuous),
            "comparison_with_paper": compare_to_paper(continuous),
        },
        "provenance": {
            "driveline": plant.to_dict(),
            "synthesis_parameters": params.to_dict(),
            "code_version": __version__,
            "git_commit": git_revision() or None,
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "command": command,
            "scaling_selection": {
                "rule": "every scaling is solved; kept: the smallest measured LMI violation, ties by the larger bound",
                "kept": discrete.scaling,
                "tried": [trial.to_dict() for trial in discrete.scalings_tried],
            },
        },
    }
    if not params.is_paper():
        for key, variant in (("discrete_paper_weights", paper),
                             ("discrete_paper_weights_four_states", paper.replace(actuator_model=False))):
            try:
                solution = synthesize_discrete(plant, variant)
            except SynthesisError as exc:
                document[key] = {"error": str(exc)}
                continue
            paper_cost, paper_lock = design_cost(plant, variant, solution.slip_gain, solution.stick_gain)
            document[key] = {**_solution_summary(solution), "actuator_model": variant.actuator_model,
                             "design_model_closed_loop_cost": paper_cost,
                             "design_model_lockup_time_s": paper_lock}
    return document


def main(argv: Sequence[str] | None = None) -> int:
    """``clutch_ros synthesize-pwlq --config config/pwlq.yaml --out clutch_ros/data/pwlq_gains.json``."""
    args_in = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog="clutch_ros synthesize-pwlq",
                                     description="PWLQ gains by piecewise quadratic LMI synthesis (cvxpy, Clarabel).")
    parser.add_argument("--config", type=Path, required=True, help="synthesis parameters (section pwlq_synthesis)")
    parser.add_argument("--out", type=Path, required=True, help="gains file to write (JSON)")
    parser.add_argument("--plant", type=Path, help="driveline parameter file (section plant); default the defaults")
    args = parser.parse_args(args_in)
    try:
        params = PwlqSynthesisParams.from_yaml(args.config)
        plant = DrivelineParams.from_yaml(args.plant) if args.plant else DrivelineParams()
    except ParameterError as exc:
        print(f"synthesize-pwlq: {exc}", file=sys.stderr)
        return 2
    try:
        document = gains_document(plant, params, command="clutch_ros synthesize-pwlq " + " ".join(args_in))
    except SynthesisError as exc:
        print(f"synthesize-pwlq: {exc}", file=sys.stderr)
        return 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(document, indent=2) + "\n")
    s = document["synthesis"]
    print(f"discrete PWQ synthesis (dt = {params.sample_time} s, {params.nstates} states): {s['status']}, "
          f"certified lower bound {s['certified_lower_bound']:.6g} from slip {params.launch_slip_speed:.1f} rad/s, "
          f"design-model closed-loop cost {s['design_model_closed_loop_cost']:.6g}, "
          f"stick band entered at {s['design_model_lockup_time_s']} s")
    for cell in ("slip", "stick"):
        for k, row in enumerate(document["gains"][cell]):
            print(f"  L_{cell}[{k}] = " + " ".join(f"{v:+.5g}" for v in row))
    for key in ("discrete_paper_weights", "discrete_paper_weights_four_states"):
        if key in document and "error" not in document[key]:
            pw = document[key]
            print(f"paper weights ({key}): bound {pw['certified_lower_bound']:.6g}, "
                  f"cost {pw['design_model_closed_loop_cost']:.6g}, stick band at {pw['design_model_lockup_time_s']} s")
    print("continuous-time synthesis with the paper's weights against the published gains:")
    for cell, rows in document["continuous_time_paper_weights"]["comparison_with_paper"].items():
        for row in rows:
            print(f"  {cell} {row['input']}: synthesized " + " ".join(f"{v:+.4g}" for v in row["synthesized"])
                  + f"  (relative difference {row['relative_difference']:.3g})")
    print(f"wrote {args.out}")
    return 0
