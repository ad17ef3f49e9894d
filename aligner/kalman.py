"""Kalman filter steps as plain functions (textbook names x, P, F, Q, H, R, K, S).

The correction uses the Joseph form and a Cholesky solve (never ``inv(S)``), and
returns the normalized innovation squared so callers can gate and audit consistency.
"""

from __future__ import annotations

import math
from typing import NamedTuple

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


class Correction(NamedTuple):
    """Outcome of one measurement update (a named tuple: one is made per filter step)."""

    accepted: bool
    nis: float  # normalized innovation squared  y^T S^-1 y
    dof: int
    #: each row's share of the NIS, ``y_i (S^-1 y)_i`` (they sum to it; a group of rows'
    #: shares sum to its dof on average, so one aid's inconsistency shows apart), or None
    parts: np.ndarray | None = None


def chi2_ppf(prob, dof):
    """The chi-square quantile (``scipy.stats.chi2.ppf`` to 2e-16), array-valued in
    ``prob``, through scipy.special: scipy.stats takes over a second to import."""
    from scipy.special import chdtri

    return chdtri(dof, 1.0 - np.asarray(prob, dtype=float))


def chi2_gate(dof: int, prob: float = 0.9999) -> float:
    """The chi-square threshold that a consistent innovation exceeds with ``1 - prob``."""
    return float(chi2_ppf(prob, dof))


def correct(x, P, y, H, R, gate: float | None = None, nis_rows: int | None = None):
    """Measurement update in Joseph form.

    Parameters
    ----------
    x : (n,) prior state
    P : (n, n) prior covariance
    y : (m,) innovation ``z - H x`` (computed by the caller, who knows the model)
    H : (m, n) measurement matrix
    R : (m, m) measurement noise covariance
    gate : reject the update when the NIS exceeds this (None: always accept)
    nis_rows : the NIS (and ``dof``) of the first ``nis_rows`` rows only (None: all). For
        two independent filters stacked block-diagonally into one (``P``, ``H`` and ``R``
        block-diagonal, so ``S`` is too), it is the first filter's own NIS.

    Returns
    -------
    x, P, Correction

    ``S`` must be positive definite: the gain and the NIS come from a Cholesky solve of
    ``S [a, b] = [y, H P]`` (LAPACK ``dposv``, which refuses an indefinite ``S``), never
    from ``inv(S)``.

    The Joseph form ``(I - K H) P (I - K H)^T + K R K^T`` is evaluated expanded, as
    ``A - (A H^T - K R) K^T`` with ``A = (I - K H) P``: the same expression for any gain
    (so a gain's rounding error still enters only to second order), with one product of
    size n x n fewer and no identity matrix.
    """
    if type(y) is not np.ndarray or y.ndim != 1 or y.dtype != np.float64:
        y = np.atleast_1d(np.asarray(y, dtype=float))
    # (a NaN or Inf makes the square sum non-finite; so may a huge finite value, which
    # the exact check then lets through)
    if not math.isfinite(float(y @ y)) and not np.isfinite(y).all():
        raise BadInputError("non-finite innovation: a measurement holds NaN or Inf")
    PHt = P @ H.T
    S = H @ PHt + R
    m = len(y)
    M = np.empty((m, 1 + P.shape[0]))
    M[:, 0] = y
    M[:, 1:] = PHt.T
    _, Z, info = _dposv(S, M, lower=1)  # Cholesky factor and solve in one LAPACK call
    k = m if nis_rows is None else nis_rows
    if info != 0:  # info > 0: S is not positive definite
        return x, P, Correction(False, float("inf"), k)
    parts = y[:k] * Z[:k, 0]
    nis = float(y[:k] @ Z[:k, 0])
    if gate is not None and nis > gate:
        return x, P, Correction(False, nis, k, parts)
    K = Z[:, 1:].T  # K = P H^T S^-1
    x = x + K @ y
    A = P - K @ PHt.T  # (I - K H) P
    P = A - (A @ H.T - K @ R) @ K.T  # Joseph form, expanded
    return x, 0.5 * (P + P.T), Correction(True, nis, k, parts)


def blockdiag(mats):
    """The block-diagonal matrix of the square ``mats``."""
    n = sum(m.shape[0] for m in mats)
    out = np.zeros((n, n))
    i = 0
    for m in mats:
        j = i + m.shape[0]
        out[i:j, i:j] = m
        i = j
    return out


#: an aid's recent NIS share per dof (an exponential mean over about ten updates) beyond
#: this marks when its updates went wrong: the first aid to go wrong is the cause, the
#: others may follow it (a lying compass turns the attitude, and the zero-velocity
#: updates then see gravity)
NIS_ONSET = 25.0


def add_nis_parts(acc: dict, groups, parts, t: float) -> None:
    """Add one update's per-row NIS shares to ``acc`` (aid -> [share sum, rows, recent
    share per dof, onset time]) by the stack's ``groups`` (name, first row, end row)."""
    if parts is None:
        return
    pl = parts.tolist()  # (a few rows: Python's floats are cheaper than numpy's slices here)
    n = len(pl)
    for name, r0, r1 in groups:
        if r1 <= n:
            v = acc.get(name)
            if v is None:
                v = acc[name] = [0.0, 0, 0.0, None]
            share = sum(pl[r0:r1])
            v[0] += share
            v[1] += r1 - r0
            v[2] += 0.1 * (share / (r1 - r0) - v[2])
            if v[2] > NIS_ONSET and v[3] is None:
                v[3] = t
