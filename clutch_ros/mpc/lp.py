"""One small linear program through DAQP, for the explicit MPC's offline geometry.

The multiparametric solver (:mod:`~clutch_ros.mpc.mpqp`), the search tree of
the quadratic cost (:mod:`~clutch_ros.mpc.locate`) and the feasible-set
halfspaces of the compiled locator (:mod:`~clutch_ros.mpc.region_tree`) ask
the same kind of question: the minimiser of a linear cost over a polytope,
sometimes on one of its hyperplanes.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["solve_lp"]

_INF = 1e30
"""Stands for an absent lower bound (DAQP takes finite bounds)."""


def solve_lp(cost: NDArray[np.float64], A: NDArray[np.float64], upper: NDArray[np.float64], *,
             equality: tuple[NDArray[np.float64], float] | None = None) -> NDArray[np.float64] | None:
    """Minimiser of ``cost' x`` subject to ``A x <= upper``, or ``None`` if DAQP finds none.

    Parameters
    ----------
    cost : (n,) array
        Linear cost.
    A, upper : (m, n) and (m,) arrays
        The inequality rows.
    equality : (a, beta), optional
        One more row, held with equality: ``a' x = beta``.

    Returns
    -------
    (n,) array or None
        A minimiser; ``None`` if the program is infeasible or unbounded, or DAQP fails.
    """
    import daqp

    n = A.shape[1]
    sense = np.zeros(A.shape[0], dtype=np.int32)
    lower = np.full(A.shape[0], -_INF)
    if equality is not None:
        A = np.vstack([equality[0][None, :], A])
        upper = np.concatenate([[equality[1]], upper])
        lower = np.concatenate([[equality[1]], lower])
        sense = np.concatenate([np.array([5], dtype=np.int32), sense])
    x, _, flag, _ = daqp.solve(np.zeros((n, n)), cost, np.ascontiguousarray(A), upper, lower, sense, eps_prox=1e-6)
    return x if flag >= 1 else None
