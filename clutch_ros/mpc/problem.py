"""The launch MPC problem (paper eq 17) over the PWA design model, condensed per mode sequence.

The controller minimises, over the horizon ``N``,

.. math::

    J = \\sum_{k=1}^{N-1} \\|Q (x_k - x_{ref})\\|_\\infty
        + \\|P_N (x_N - x_{ref})\\|_\\infty
        + \\sum_{k=0}^{N-1} \\|R \\Delta u_k\\|_\\infty
        + \\rho \\sum_{k=1}^{N} s_k

subject to :math:`x_{k+1} = A_{\\sigma_k} x_k + B_{\\sigma_k} u_k`,
:math:`u_{min} \\le u_k \\le u_{max}`,
:math:`\\Delta u_{min} \\le u_k - u_{k-1} \\le \\Delta u_{max}` (``u_{-1}`` is the
previous applied input), and the softened state constraints
:math:`w_{e,k} \\ge w_{e,min} + \\delta - s_k` (``delta`` a back-off for the
engine lag the design model omits), :math:`(w_e - w_c)_k \\ge -s_k`, :math:`s_k \\ge 0`.
The stage term at ``k = 0`` depends on the parameter only, is the same for
every input sequence and is left out. The quadratic option replaces each norm
by the squared weighted 2-norm.

The mode ``\\sigma_k`` of every predicted step follows the stick band of paper
eq 19: slip while the slip speed ``x_k[1] >= eta``, stick while ``x_k[1] <= eta``.
Each sequence ``\\sigma`` is one convex program; the optimum of the hybrid
problem is the cheapest feasible sequence. Of the ``2^N`` sequences only
``N + 1`` can occur: the stuck model keeps the slip speed constant, so stick is
never followed by slip.

Parameter vector (seven entries, see :data:`PARAMETER_NAMES`):
``theta = [w_e, w_e - w_c, w_c/i - w_v, T_s, T_c(-1), T_e(-1), r]``. With
``Q = diag(0, 1, 300, 0.1)`` the references that carry weight are the slip
speed (always 0), the shaft twist rate and the drive-shaft torque. The
twist-rate reference ``r'/k_s`` is at most 0.5 rad/s (at the reference's rate
limit of 3000 Nm/s), is weighted like a drive-shaft torque error of 1500 Nm, and
is set to 0; only ``r`` varies, so one reference entry suffices and the
multiparametric problem keeps seven dimensions instead of nine.

The problem is returned as, per sequence, the parametric program

.. math::

    \\min_z \\; \\tfrac12 z^T H z + (f + F \\hat\\theta)^T z
    \\quad \\text{s.t.} \\quad G z \\le w + S \\hat\\theta,

in the normalised parameter :math:`\\hat\\theta = (\\theta - c) / h \\in [-1, 1]^7`
of the parameter box. For the infinity-norm cost ``H`` is a small exact
regularisation (``regularization`` times the squared, scaled input moves plus
the epigraph and slack variables): for a small enough weight its minimiser is
an optimum of the LP, the one with the smallest input moves, which makes the
first move unique and continuous.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from clutch_ros.core.params import RPM, DrivelineParams, ParameterError, ParamsBase, spec
from clutch_ros.plant.pwa import SLIP, STICK, mpc_model

__all__ = ["EmpcConfig", "MpcProblem", "SequenceProgram", "PARAMETER_NAMES", "MODEL_PARAMETERS", "MODEL_FORMAT_VERSION",
           "COSTS", "EMPC_HORIZON_MAX", "PAPER_DESIGN", "parameter_vector", "model_inputs", "model_digest"]

PARAMETER_NAMES = ("w_e", "slip_speed", "shaft_twist_rate", "T_s", "T_c_prev", "T_e_prev", "r", "r_d1")
"""Entries of the parameter vector theta (rad/s, rad/s, rad/s, Nm, Nm, Nm, Nm, Nm/s)."""

NX, NU, NTHETA = 4, 2, 8

EMPC_HORIZON_MAX = 50
"""Longest horizon the design accepts: the paper's remark on N = 50 (online; explicit partitions stay short)."""

COSTS = ("inf", "one", "quadratic")
"""Stage costs: the paper's infinity norm over the stacked state errors, the weighted 1-norm, the squared 2-norm."""

MODEL_PARAMETERS = ("engine_inertia", "driveline_inertia", "vehicle_inertia", "locked_inertia", "shaft_stiffness",
                    "shaft_damping", "gear_ratio")
"""The driveline values the design model (:func:`clutch_ros.plant.pwa.mpc_model`) is built from."""

MODEL_FORMAT_VERSION = 1
"""Version of the design model's construction from :data:`MODEL_PARAMETERS`; part of the model digest."""
PAPER_DESIGN: dict[str, object] = {"cost": "inf", "state_weight": (0.0, 1.0, 300.0, 0.1),
                                   "terminal_weight": (0.0, 1.0, 300.0, 0.1)}
"""The paper's weights (section 3.3): infinity norm over the stacked state errors, Q = P_N = diag(0, 1, 300, 0.1);
with the defaults otherwise, config/empc_paper.yaml."""

_U_PREV = slice(4, 6)
_R = 6
_R_D1 = 7


@dataclasses.dataclass(frozen=True)
class EmpcConfig(ParamsBase):
    """Design of the launch MPC: horizon, weights, constraints and the parameter box."""

    node_name: ClassVar[str] = "empc_build"

    horizon: int = spec(2, "prediction horizon N", unit="samples", lo=1, hi=EMPC_HORIZON_MAX)
    cost: str = spec("one", "stage cost: infinity norm over the stacked state errors (LP, paper), weighted 1-norm "
                     "(LP, a sum of per-state errors) or squared 2-norm (QP)", choices=COSTS)
    state_weight: tuple[float, ...] = spec((0.0, 1.0, 10.0, 0.1), "diagonal of Q", lo=0.0)
    terminal_weight: tuple[float, ...] = spec((0.0, 3.0, 30.0, 0.3), "diagonal of the terminal weight P_N", lo=0.0)
    input_rate_weight: tuple[float, ...] = spec((0.0, 0.0), "diagonal of R on the input moves", lo=0.0)
    slack_weight: float = spec(1.0e4, "weight rho of the state-constraint slack", lo=1.0, hi=1e9)
    soft_constraints: bool = spec(True, "state constraints softened by a slack (false: hard, the problem can be "
                                  "infeasible)")
    regularization: float = spec(1.0e-3, "exact-regularisation weight on the scaled input moves", lo=1e-12, hi=1e-1)
    stick_band: float = spec(0.5, "stick band eta of the mode switch (eq 19)", unit="rad/s", lo=0.0, hi=20.0)
    engine_speed_min: float = spec(1100 * RPM, "minimum engine speed w_e,min the launch must respect", unit="rad/s",
                                   lo=0.0, hi=800.0)
    engine_speed_margin: float = spec(60 * RPM, "back-off added to w_e,min in the soft state constraint, for the "
                                      "engine lag and actuator dynamics the design model omits", unit="rad/s",
                                      lo=0.0, hi=200.0)
    input_min: tuple[float, ...] = spec((0.0, 0.0), "u_min = [T_c, T_e]", unit="Nm", lo=-1000.0, hi=5000.0)
    input_max: tuple[float, ...] = spec((195.0, 120.0), "u_max = [T_c, T_e]", unit="Nm", lo=-1000.0, hi=5000.0)
    input_rate_min: tuple[float, ...] = spec((-780.0, -1000.0), "lower rate limit of [T_c, T_e]", unit="Nm/s",
                                             lo=-1e6, hi=0.0)
    input_rate_max: tuple[float, ...] = spec((780.0, 1000.0), "upper rate limit of [T_c, T_e]", unit="Nm/s",
                                             lo=0.0, hi=1e6)
    sample_time: float = spec(0.01, "sample time t_s of the design model", unit="s", lo=1e-4, hi=0.1)
    parameter_min: tuple[float, ...] = spec(
        (60.0, -20.0, -8.0, -1000.0, 0.0, 0.0, 0.0, -3000.0),
        "lower corner of the parameter box, in the order of PARAMETER_NAMES", lo=-1e5, hi=1e5)
    parameter_max: tuple[float, ...] = spec(
        (700.0, 450.0, 8.0, 3500.0, 195.0, 120.0, 2000.0, 3000.0),
        "upper corner of the parameter box, in the order of PARAMETER_NAMES", lo=-1e5, hi=1e5)

    def check(self) -> None:
        for name, size in (("state_weight", NX), ("terminal_weight", NX), ("input_rate_weight", NU),
                           ("input_min", NU), ("input_max", NU), ("input_rate_min", NU), ("input_rate_max", NU),
                           ("parameter_min", NTHETA), ("parameter_max", NTHETA)):
            if len(getattr(self, name)) != size:
                raise ParameterError(name, f"needs {size} entries, got {len(getattr(self, name))}")
        for k in range(NU):
            if self.input_max[k] <= self.input_min[k]:
                raise ParameterError("input_max", f"entry {k} ({self.input_max[k]!r}) must exceed input_min")
        for k, name in enumerate(PARAMETER_NAMES):
            if self.parameter_max[k] <= self.parameter_min[k]:
                raise ParameterError("parameter_max", f"{name}: {self.parameter_max[k]!r} must exceed parameter_min")
        for k, name in ((4, "T_c_prev"), (5, "T_e_prev")):
            lo, hi = self.input_min[k - 4], self.input_max[k - 4]
            if self.parameter_min[k] < lo or self.parameter_max[k] > hi:
                raise ParameterError("parameter_min",
                                     f"the {name} range must lie inside [input_min, input_max] = [{lo}, {hi}]")

    @property
    def step_min(self) -> NDArray[np.float64]:
        """Lower bound of one input move (Nm per sample)."""
        return np.asarray(self.input_rate_min) * self.sample_time

    @property
    def step_max(self) -> NDArray[np.float64]:
        """Upper bound of one input move (Nm per sample)."""
        return np.asarray(self.input_rate_max) * self.sample_time


def parameter_vector(w_e: float, w_c: float, w_v: float, shaft_torque: float, u_prev: NDArray[np.float64],
                     r: float, r_d1: float, gear_ratio: float) -> NDArray[np.float64]:
    """``theta`` from measured speeds (rad/s), shaft torque (Nm), previous input, reference (Nm) and its rate (Nm/s)."""
    return np.array([w_e, w_e - w_c, w_c / gear_ratio - w_v, shaft_torque, u_prev[0], u_prev[1], r, r_d1])


@dataclasses.dataclass(frozen=True)
class SequenceProgram:
    """The parametric program of one mode sequence, in the normalised parameter.

    ``min 1/2 z'Hz + (f + F th)'z  s.t.  G z <= w + S th`` and the parameter-only
    rows ``T th <= t`` (the mode of step 0). ``cost`` is the comparison value
    ``V(z, th) = 1/2 [z; th]' C [z; th] + c'[z; th]`` used to pick the cheapest
    sequence (the LP objective for the infinity norm). The first ``2`` entries of
    ``z`` are the first move ``u_0``.
    """

    modes: tuple[int, ...]
    H: NDArray[np.float64]
    f: NDArray[np.float64]
    F: NDArray[np.float64]
    G: NDArray[np.float64]
    w: NDArray[np.float64]
    S: NDArray[np.float64]
    T: NDArray[np.float64]
    t: NDArray[np.float64]
    cost_quadratic: NDArray[np.float64]
    cost_linear: NDArray[np.float64]
    cost_constant: float

    @property
    def nz(self) -> int:
        return self.H.shape[0]

    def value(self, z: NDArray[np.float64], th: NDArray[np.float64]) -> float:
        v = np.concatenate([z, th])
        return float(0.5 * v @ self.cost_quadratic @ v + self.cost_linear @ v + self.cost_constant)

    def admits(self, th: NDArray[np.float64], tol: float = 0.0) -> bool:
        """Whether the mode of step 0 matches this sequence at ``th``."""
        return bool(np.all(self.T @ th <= self.t + tol))


class _Affine:
    """An affine expression ``Z z + P theta + c`` (rows) in the decision and parameter vectors."""

    def __init__(self, Z: NDArray[np.float64], P: NDArray[np.float64], c: NDArray[np.float64]) -> None:
        self.Z, self.P, self.c = Z, P, c

    def __add__(self, other: _Affine) -> _Affine:
        return _Affine(self.Z + other.Z, self.P + other.P, self.c + other.c)

    def __sub__(self, other: _Affine) -> _Affine:
        return _Affine(self.Z - other.Z, self.P - other.P, self.c - other.c)

    def scale(self, M: NDArray[np.float64]) -> _Affine:
        return _Affine(M @ self.Z, M @ self.P, M @ self.c)

    def rows(self, index: list[int] | slice) -> _Affine:
        return _Affine(self.Z[index], self.P[index], self.c[index])


class MpcProblem:
    """The launch MPC of :class:`EmpcConfig` for the plant ``plant``.

    Builds :class:`SequenceProgram` for every realisable mode sequence and
    carries the parameter normalisation ``theta = center + halfwidth * th``.
    """

    def __init__(self, plant: DrivelineParams, config: EmpcConfig) -> None:
        self.plant = plant
        self.config = config
        self.model = mpc_model(plant, dt=config.sample_time)
        lo, hi = np.asarray(config.parameter_min), np.asarray(config.parameter_max)
        self.center = 0.5 * (lo + hi)
        self.halfwidth = 0.5 * (hi - lo)
        self.N = config.horizon
        self.nz_u = NU * self.N
        self.quadratic = config.cost == "quadratic"
        self._layout()
        self.sequences = self._build_sequences()

    # -- parameter normalisation ---------------------------------------------------------------
    def normalize(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        return (np.asarray(theta, dtype=float) - self.center) / self.halfwidth

    def denormalize(self, th: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.center + self.halfwidth * np.asarray(th, dtype=float)

    # -- variable layout ---------------------------------------------------------------------
    def _layout(self) -> None:
        cfg, N = self.config, self.N
        self.state_rows = [i for i in range(NX) if cfg.state_weight[i] > 0]
        self.terminal_rows = [i for i in range(NX) if cfg.terminal_weight[i] > 0]
        self.rate_rows = [j for j in range(NU) if cfg.input_rate_weight[j] > 0]
        names: list[str] = [f"u{k}_{j}" for k in range(N) for j in range(NU)]
        if cfg.cost == "inf":
            names += [f"t_x{k}" for k in range(1, N) if self.state_rows]
            names += ["t_xN"] if self.terminal_rows else []
            names += [f"t_du{k}" for k in range(N) if self.rate_rows]
        elif cfg.cost == "one":
            names += [f"t_x{k}_{i}" for k in range(1, N) for i in self.state_rows]
            names += [f"t_xN_{i}" for i in self.terminal_rows]
            names += [f"t_du{k}_{j}" for k in range(N) for j in self.rate_rows]
        if cfg.soft_constraints:
            names += [f"s{k}" for k in range(1, N + 1)]
        self.variable_names = tuple(names)
        self.nz = len(names)
        self._index = {n: k for k, n in enumerate(names)}

    def _var(self, name: str) -> _Affine:
        Z = np.zeros((1, self.nz))
        Z[0, self._index[name]] = 1.0
        return _Affine(Z, np.zeros((1, NTHETA)), np.zeros(1))

    def _input(self, k: int) -> _Affine:
        """u_k, or the previous input (a parameter) for k = -1."""
        Z = np.zeros((NU, self.nz))
        P = np.zeros((NU, NTHETA))
        if k < 0:
            P[:, _U_PREV] = np.eye(NU)
        else:
            Z[:, NU * k:NU * (k + 1)] = np.eye(NU)
        return _Affine(Z, P, np.zeros(NU))

    def _reference(self) -> _Affine:
        """The feedforward's reference state (:mod:`clutch_ros.control.feedforward`): slip 0, twist rate
        ``r'/k_s``, shaft torque ``r``; the engine speed (weight 0) is referred to 0."""
        P = np.zeros((NX, NTHETA))
        P[2, _R_D1] = 1.0 / self.plant.shaft_stiffness
        P[3, _R] = 1.0
        return _Affine(np.zeros((NX, self.nz)), P, np.zeros(NX))

    def predict(self, modes: tuple[int, ...]) -> list[_Affine]:
        """Predicted states ``x_0 .. x_N`` as affine expressions of ``z`` and ``theta``."""
        P0 = np.zeros((NX, NTHETA))
        P0[:, :NX] = np.eye(NX)
        x = _Affine(np.zeros((NX, self.nz)), P0, np.zeros(NX))
        states = [x]
        for k, mode in enumerate(modes):
            m = self.model.modes[mode]
            x = x.scale(m.A) + self._input(k).scale(m.B)
            states.append(x)
        return states

    # -- one sequence --------------------------------------------------------------------------
    def program(self, modes: tuple[int, ...]) -> SequenceProgram:
        """The parametric program of the mode sequence ``modes`` (``N`` entries of SLIP/STICK)."""
        cfg, N = self.config, self.N
        xs = self.predict(modes)
        ref = self._reference()
        rows: list[_Affine] = []   # each row: expression <= 0
        theta_rows: list[_Affine] = []

        def le(expr: _Affine) -> None:
            rows.append(expr)

        eta = cfg.stick_band
        for k, mode in enumerate(modes):
            slip = xs[k].rows([1])
            const = _Affine(np.zeros((1, self.nz)), np.zeros((1, NTHETA)), np.array([eta]))
            expr = (const - slip) if mode == SLIP else (slip - const)   # slip >= eta, or slip <= eta
            (theta_rows if k == 0 else rows).append(expr)

        umin, umax = np.asarray(cfg.input_min), np.asarray(cfg.input_max)
        zero_u = np.zeros((NU, self.nz)), np.zeros((NU, NTHETA))
        for k in range(N):
            u = self._input(k)
            le(u - _Affine(*zero_u, umax))
            le(_Affine(*zero_u, umin) - u)
            du = u - self._input(k - 1)
            le(du - _Affine(*zero_u, cfg.step_max))
            le(_Affine(*zero_u, cfg.step_min) - du)

        one = _Affine(np.zeros((1, self.nz)), np.zeros((1, NTHETA)), np.ones(1))
        no_slack = _Affine(np.zeros((1, self.nz)), np.zeros((1, NTHETA)), np.zeros(1))
        w_bound = cfg.engine_speed_min + cfg.engine_speed_margin
        for k in range(1, N + 1):
            if cfg.soft_constraints:
                s = self._var(f"s{k}")
                le(_Affine(s.Z * -1, s.P, s.c))                             # s >= 0
            else:
                s = no_slack
            we = xs[k].rows([0])
            le(one.scale(np.array([[w_bound]])) - we - s)                   # w_e >= w_e,min + margin - s
            le(_Affine(-xs[k].Z[[1]], -xs[k].P[[1]], -xs[k].c[[1]]) - s)    # slip >= -s

        Qd, Pd, Rd = (np.asarray(v) for v in (cfg.state_weight, cfg.terminal_weight, cfg.input_rate_weight))
        c_lin = np.zeros(self.nz + NTHETA)
        C = np.zeros((self.nz + NTHETA, self.nz + NTHETA))
        if cfg.soft_constraints:
            for k in range(1, N + 1):
                c_lin[self._index[f"s{k}"]] = cfg.slack_weight

        if cfg.cost == "inf":
            def epigraph(err: _Affine, weights: NDArray[np.float64], t_name: str) -> None:
                t = self._var(t_name)
                W = np.diag(weights)
                e = err.scale(W)
                for i in range(e.Z.shape[0]):
                    r = e.rows([i])
                    le(r - t)
                    le(_Affine(-r.Z, -r.P, -r.c) - t)
                c_lin[self._index[t_name]] = 1.0

            for k in range(1, N):
                if self.state_rows:
                    epigraph((xs[k] - ref).rows(self.state_rows), Qd[self.state_rows], f"t_x{k}")
            if self.terminal_rows:
                epigraph((xs[N] - ref).rows(self.terminal_rows), Pd[self.terminal_rows], "t_xN")
            for k in range(N):
                if self.rate_rows:
                    du = self._input(k) - self._input(k - 1)
                    epigraph(du.rows(self.rate_rows), Rd[self.rate_rows], f"t_du{k}")
        elif cfg.cost == "one":
            def absolute(err: _Affine, weight: float, t_name: str) -> None:
                t = self._var(t_name)
                e = err.scale(np.array([[weight]]))
                le(e - t)
                le(_Affine(-e.Z, -e.P, -e.c) - t)
                c_lin[self._index[t_name]] = 1.0

            for k in range(1, N):
                for i in self.state_rows:
                    absolute((xs[k] - ref).rows([i]), float(Qd[i]), f"t_x{k}_{i}")
            for i in self.terminal_rows:
                absolute((xs[N] - ref).rows([i]), float(Pd[i]), f"t_xN_{i}")
            for k in range(N):
                for j in self.rate_rows:
                    du = self._input(k) - self._input(k - 1)
                    absolute(du.rows([j]), float(Rd[j]), f"t_du{k}_{j}")
        else:
            def quad(err: _Affine, weights: NDArray[np.float64]) -> None:
                M = np.hstack([err.Z, err.P])
                C[:] += 2.0 * M.T @ np.diag(weights) @ M
                c_lin[:] += 2.0 * M.T @ np.diag(weights) @ err.c

            for k in range(1, N):
                quad(xs[k] - ref, Qd)
            quad(xs[N] - ref, Pd)
            for k in range(N):
                quad(self._input(k) - self._input(k - 1), Rd)

        # Exact regularisation on the scaled moves, the epigraph and the slack variables.
        reg = np.zeros((self.nz + NTHETA, self.nz + NTHETA))
        step_scale = np.maximum(np.abs(cfg.step_min), np.abs(cfg.step_max))
        for k in range(N):
            du = self._input(k) - self._input(k - 1)
            M = np.hstack([du.Z, du.P]) / step_scale[:, None]
            reg += M.T @ M
        for k in range(self.nz_u, self.nz):
            reg[k, k] += 1e-4
        total = C + cfg.regularization * reg

        # Normalise theta: theta = center + D th.
        D = np.diag(self.halfwidth)
        Gz = np.vstack([r.Z for r in rows])
        Gp = np.vstack([r.P for r in rows])
        gc = np.concatenate([r.c for r in rows])
        # expr = Gz z + Gp (center + D th) + gc <= 0  ->  Gz z <= -(gc + Gp center) - Gp D th
        G, w, S = Gz, -(gc + Gp @ self.center), -Gp @ D
        Tp = np.vstack([r.P for r in theta_rows])
        tc = np.concatenate([r.c for r in theta_rows])
        T, t = Tp @ D, -(tc + Tp @ self.center)

        nz = self.nz
        E = np.zeros((nz + NTHETA, nz + NTHETA))     # [z; theta] -> [z; th]
        E[:nz, :nz] = np.eye(nz)
        E[nz:, nz:] = D
        offset = np.concatenate([np.zeros(nz), self.center])

        def to_normalised(Mq: NDArray[np.float64],
                          ml: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
            # v = offset + E v_hat; 1/2 v'Mv + m'v = 1/2 v_hat' E'ME v_hat + (E'M offset + E'm)' v_hat + const
            return E.T @ Mq @ E, E.T @ (Mq @ offset + ml)

        Hq, hl = to_normalised(total, c_lin)
        H, F, f = Hq[:nz, :nz], Hq[nz:, :nz].T, hl[:nz]
        H = 0.5 * (H + H.T)
        Cq, cl = to_normalised(C, c_lin)
        c0 = float(0.5 * offset @ C @ offset + c_lin @ offset)
        G, w, S = self._normalise_rows(G, w, S)
        return SequenceProgram(modes=modes, H=H, f=f, F=F, G=G, w=w, S=S, T=T, t=t,
                               cost_quadratic=Cq, cost_linear=cl, cost_constant=c0)

    @staticmethod
    def _normalise_rows(G: NDArray[np.float64], w: NDArray[np.float64],
                        S: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        """Scale every row to unit norm of ``[G, S]`` and drop duplicate rows."""
        scale = np.linalg.norm(np.hstack([G, S]), axis=1)
        scale[scale == 0] = 1.0
        G, w, S = G / scale[:, None], w / scale, S / scale[:, None]
        key = np.round(np.hstack([G, S, w[:, None]]), 12)
        _, keep = np.unique(key, axis=0, return_index=True)
        keep = np.sort(keep)
        return G[keep], w[keep], S[keep]

    def _build_sequences(self) -> list[SequenceProgram]:
        """The ``N + 1`` realisable sequences (slip for ``k`` steps, then stick), ``k = N .. 0``: the order in
        which they appear among all ``2^N`` sequences (slip before stick, step 0 first)."""
        out = []
        for slipping in range(self.N, -1, -1):
            modes = (SLIP,) * slipping + (STICK,) * (self.N - slipping)
            assert self._realisable(modes)
            out.append(self.program(modes))
        return out

    def _realisable(self, modes: tuple[int, ...]) -> bool:
        """The design model keeps the slip speed constant once stuck: stick is never followed by slip."""
        return all(not (a == STICK and b == SLIP) for a, b in zip(modes, modes[1:]))

    # -- identity ------------------------------------------------------------------------------
    def model_digest(self) -> str:
        """SHA-256 of the design model's inputs (:func:`model_inputs`), the same on every CPU."""
        return model_digest(self.plant, self.config.sample_time)

    def identity(self, solver_version: str) -> dict[str, object]:
        """Fields that identify an explicit solution of this problem, and their joint ``digest``."""
        fields: dict[str, object] = {
            "solver_version": solver_version,
            "model_sha256": self.model_digest(),
            "config": self.config.to_dict(),
        }
        fields["digest"] = hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()
        return fields


def model_inputs(plant: DrivelineParams, sample_time: float) -> dict[str, object]:
    """What the discrete design model is computed from: the driveline values that
    :func:`clutch_ros.plant.pwa.mpc_model` reads, the sample time and :data:`MODEL_FORMAT_VERSION`.

    The digest of a partition is taken over these rather than over the matrices:
    the ZOH matrices come from a matrix exponential whose last digits differ
    between CPUs (and LAPACK builds), and a hash of them, even rounded, can
    change with those digits. The inputs are exact numbers.
    """
    return {
        "model": "clutch_ros.plant.pwa.mpc_model",
        "model_format_version": MODEL_FORMAT_VERSION,
        "sample_time": float(sample_time),
        "driveline": {name: float(getattr(plant, name)) for name in MODEL_PARAMETERS},
    }


def model_digest(plant: DrivelineParams, sample_time: float) -> str:
    """SHA-256 of :func:`model_inputs` (JSON with sorted keys; floats by their shortest exact repr)."""
    return hashlib.sha256(json.dumps(model_inputs(plant, sample_time), sort_keys=True).encode()).hexdigest()


def load_config(path: str | Path) -> EmpcConfig:
    """Read an :class:`EmpcConfig` from a ROS parameter file (``/**`` or ``empc_build`` section)."""
    return EmpcConfig.from_yaml(path)
