"""Kalman filter steps as plain functions (textbook names x, P, F, Q, H, R, K, S).

The correction uses the Joseph form and a Cholesky solve (never ``inv(S)``), and
returns the normalized innovation squared so callers can gate and audit consistency.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dposv as _dposv

from .errors import BadInputError


def predict(x, P, Phi, Qd):
    """Time update. x (n,), P (n, n), Phi (n, n), Qd (n, n) -> x, P."""
    x = Phi @ x
    P = Phi @ P @ Phi.T + Qd
    return x, 0.5 * (P + P.T)


def predict_cov(P, Phi, Qd):
    """Covariance-only time update (closed-loop error-state filters keep x = 0)."""
    P = Phi @ P @ Phi.T + Qd
    return 0.5 * (P + P.T)


@dataclass(frozen=True)
class Correction:
    """Outcome of one measurement update."""

    accepted: bool
    nis: float  # normalized innovation squared  y^T S^-1 y
    dof: int


def chi2_gate(dof: int, prob: float = 0.9999) -> float:
    """The chi-square threshold that a consistent innovation exceeds with ``1 - prob``."""
    from scipy.stats import chi2  # imported here: scipy.stats takes over a second to import

    return float(chi2.ppf(prob, dof))


_EYE: dict = {}


def correct(x, P, y, H, R, gate: float | None = None):
    """Measurement update in Joseph form.

    Parameters
    ----------
    x : (n,) prior state
    P : (n, n) prior covariance
    y : (m,) innovation ``z - H x`` (computed by the caller, who knows the model)
    H : (m, n) measurement matrix
    R : (m, m) measurement noise covariance
    gate : reject the update when the NIS exceeds this (None: always accept)

    Returns
    -------
    x, P, Correction

    ``S`` must be positive definite: the gain and the NIS come from a Cholesky solve of
    ``S [a, b] = [y, H P]`` (LAPACK ``dposv``, which refuses an indefinite ``S``), never
    from ``inv(S)``.
    """
    y = np.atleast_1d(np.asarray(y, dtype=float))
    if not np.isfinite(y).all():
        raise BadInputError("non-finite innovation: a measurement holds NaN or Inf")
    PHt = P @ H.T
    S = H @ PHt + R
    M = np.empty((len(y), 1 + P.shape[0]))
    M[:, 0] = y
    M[:, 1:] = PHt.T
    _, Z, info = _dposv(S, M, lower=1)  # Cholesky factor and solve in one LAPACK call
    if info != 0:  # info > 0: S is not positive definite
        return x, P, Correction(False, float("inf"), len(y))
    nis = float(y @ Z[:, 0])
    if gate is not None and nis > gate:
        return x, P, Correction(False, nis, len(y))
    K = Z[:, 1:].T  # K = P H^T S^-1
    x = x + K @ y
    n = P.shape[0]
    eye = _EYE.get(n)
    if eye is None:
        eye = _EYE[n] = np.eye(n)
    IKH = eye - K @ H
    P = IKH @ P @ IKH.T + K @ R @ K.T
    return x, 0.5 * (P + P.T), Correction(True, nis, len(y))
