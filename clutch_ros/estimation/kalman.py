"""The linear Kalman filter's two steps, on plain arrays.

.. math::

    \\text{predict:}\\quad x^- = F x + w, \\qquad P^- = F P F^T + Q,

    \\text{update:}\\quad \\nu = z - H x^-, \\quad S = H P^- H^T + R, \\quad K = P^- H^T S^{-1},

    x = x^- + K \\nu, \\qquad P = (I - K H) P^- (I - K H)^T + K R K^T

(Joseph form, which keeps ``P`` symmetric and positive semi-definite for any
gain). Rows of ``z`` that are NaN are left out of the update: a measurement
that did not arrive changes nothing. The normalised innovation squared
:math:`\\nu^T S^{-1} \\nu` (NIS) of the rows used is returned with their count.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["KalmanError", "predict", "update"]

Array = NDArray[np.float64]


class KalmanError(ValueError):
    """An argument of a Kalman step has the wrong shape or is not finite (names it)."""

    def __init__(self, name: str, message: str) -> None:
        super().__init__(f"Kalman argument '{name}': {message}")
        self.name = name


def predict(x: Array, P: Array, F: Array, Q: Array, w: Array | None = None) -> tuple[Array, Array]:
    """One time update: ``x- = F x + w`` and ``P- = F P F^T + Q``.

    ``w`` is the known input term (``B u``), zero when ``None``.
    """
    x_next = F @ x
    if w is not None:
        x_next = x_next + w
    return x_next, F @ P @ F.T + Q


def update(x: Array, P: Array, z: Array, H: Array, R: Array) -> tuple[Array, Array, Array, Array, float, int]:
    """One measurement update with the finite rows of ``z``.

    Parameters
    ----------
    x, P : arrays (n,), (n, n)
        Prior state and covariance.
    z : array (m,)
        Measurements; NaN entries are skipped (with their rows of ``H`` and
        rows and columns of ``R``).
    H, R : arrays (m, n), (m, m)
        Measurement matrix and noise covariance.

    Returns
    -------
    x, P : the posterior state and covariance (the prior when no row is finite);
    innovation : array (m,), NaN where skipped;
    S : array (k, k), the innovation covariance of the ``k`` rows used;
    nis : float, :math:`\\nu^T S^{-1} \\nu` over the rows used (0 when none);
    rows : int, ``k``.

    Raises
    ------
    KalmanError
        When the shapes do not fit, or ``S`` is singular, has a diagonal entry
        that is not positive, or gives a negative NIS.
    """
    z = np.asarray(z, dtype=float)
    if z.ndim != 1 or H.shape != (z.size, x.size) or R.shape != (z.size, z.size):
        raise KalmanError("z", f"shapes z {z.shape}, H {H.shape}, R {R.shape} do not fit a state of {x.size}")
    used = np.isfinite(z)
    innovation = np.full(z.size, np.nan)
    k = int(used.sum())
    if k == 0:
        return x, P, innovation, np.zeros((0, 0)), 0.0, 0
    if k < z.size:
        z, H, R = z[used], H[used], R[np.ix_(used, used)]
    nu = z - H @ x
    PHt = P @ H.T
    S = H @ PHt + R
    try:
        S_inv = np.linalg.inv(S)
    except np.linalg.LinAlgError:
        raise KalmanError("S", "the innovation covariance is singular") from None
    nis = float(nu @ S_inv @ nu)
    if not nis >= 0.0 or np.any(np.diagonal(S) <= 0.0):
        raise KalmanError("S", "the innovation covariance is not positive definite")
    K = PHt @ S_inv
    x_post = x + K @ nu
    I_KH = np.eye(x.size) - K @ H
    P_post = I_KH @ P @ I_KH.T + K @ R @ K.T
    innovation[used] = nu
    return x_post, P_post, innovation, S, nis, k
