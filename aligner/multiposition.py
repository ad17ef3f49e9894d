"""Eq. 23 over several orientations: the joint solve for the biases and the attitude.

In one orientation eq. 23's means (:mod:`aligner.proposed`) need ``C_n^b`` from outside;
over two or more orientations the rest intervals determine the biases and the attitude
together (method.md sections 6 and 8): the bias means and the attitude agree only at the
truth. :func:`multiposition_means` is one weighted least-squares solve of eq. 23 at every
rest interval along the trajectory the gyros carry; :func:`joint_solve` iterates it
(Gauss-Newton on the attitude correction). The fine filter's second pass starts from it
(both methods) and the proposed method reports it after a turn.

Pure numpy, no state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import earth
from . import errormodel as em
from .attitude import rot3, skew
from .strapdown import Intervals, body_rotations, forward_trajectory


# the solve's unknowns: (b_a, b_g, e, d_1, ..., d_m); e and each d_j three angles
_BA = slice(0, 3)
_BG = slice(3, 6)
_B = slice(0, 6)
_E = slice(6, 9)
_REP_B = slice(em.REP_BA.start, em.REP_BG.stop)  # [b_a, b_g] in the report's order


@dataclass(frozen=True)
class RestModel:
    """What the solve takes of the site, the sensor and the filter's prior.

    Attributes
    ----------
    lat : rad, the site's latitude
    g : m/s^2, gravity at the site
    vrw, arw : the accelerometers' and gyros' white-noise densities (SI)
    prior : (15,) the filter's prior sigmas (errormodel's order; the biases' and the
        attitude's enter as the solve's prior)
    thin : (K,) factor on each interval's noise variance (a thinned stream), 1 if not
    """

    lat: float
    g: float
    vrw: float
    arw: float
    prior: np.ndarray
    thin: np.ndarray


def joint_solve(C0, iv: Intervals, rest, b_g, steps, m: RestModel, tol=0.0, hold_still=False):
    """Start attitude and biases from :func:`multiposition_means` iterated from ``C0``
    (Gauss-Newton on the attitude correction; it stops early once a step is below
    ``tol`` rad). Returns ``(C0, b_a, b_g, cov, C_end)``: the corrected start attitude,
    the biases, and the last solve's covariance and end attitude."""
    b_a = np.zeros(3)
    cov = C_end = None
    for _ in range(steps):
        b_a, b_g, e, cov, C_end = multiposition_means(C0, iv, rest, b_g, m, hold_still)
        C0 = rot3(e) @ C0
        if np.linalg.norm(e) < tol:
            break
    return C0, b_a, b_g, cov, C_end


def multiposition_means(C0, iv: Intervals, rest, b_g, model: RestModel, hold_still=False):
    """Eq. 23 at every rest interval k along the trajectory ``C_k`` that starts at
    ``C0`` and follows the recorded gyros, with the true attitude
    ``exp([(e + d_k) x]) C_k``: ``b_a - C_k^T [g_n x] (e + d_k) = f~_k + C_k^T g_n`` and
    ``b_g + C_k^T [w_ie x] (e + d_k) = w~_k - C_k^T w_ie``. ``d_k`` is the sum of one
    attitude error per motion segment before k (``d_j``): the gyro noise that the
    trajectory took through that motion, isotropic with variance ``ARW^2`` times its
    duration (the trajectory is held through rest, where the truth does not move).
    Weighted least squares over all intervals (weights T_k / noise density^2) with the
    prior for ``(b_a, b_g, e, d_1..d_m)``: in two or more orientations the means of
    eq. 24 and the attitude agree only at the truth. Without the ``d_j`` the second
    orientation's tilt would be taken as known from the first's, and the horizontal
    accelerometer biases as known to VRW/sqrt(T) (0.41 micro-g on `two-position`,
    where the 10 s of the turn leave 4.6e-6 rad: 4.5 micro-g).

    ``hold_still``: the trajectory is held also through the intervals of a flagged
    motion that did not turn (the rest detector's 0.5-s windows flag up to a window on
    either side of a motion: 2 s for the 1-s push of `bumped`); carried by the gyros
    there it would take their noise for nothing. Not turning: the interval's rotation,
    bias and Earth rate removed, within 5 sigma of the gyro noise (its norm over three
    axes; a rate of about 3 deg/h over 0.2 s for a tactical gyro). Those intervals
    stay out of the data.

    Returns ``b_a``, ``b_g``, ``e``, the covariance of the errors of the biases and of
    the attitude at the end (``e + sum d_j``), ordered ``[eps, b_a, b_g]``, and that
    attitude (the trajectory's end corrected by ``e + sum d_j``)."""
    w_ie = earth.omega_ie_n(model.lat)
    g_n = np.array([0.0, 0.0, model.g])
    rest = np.asarray(rest, dtype=bool)
    idx = np.flatnonzero(rest)
    # the trajectory held through rest (the true attitude is constant there) and
    # carried by the gyros through motion
    Cs = forward_trajectory(C0, iv, rest, b_g, model.lat)
    hold = rest
    if hold_still and not rest.all():
        mv = np.flatnonzero(~rest)
        turn = body_rotations(iv, b_g)[mv] - np.einsum("kji,j->ki", Cs[mv], w_ie) * iv.T[mv, None]
        still = np.einsum("ki,ki->k", turn, turn) <= 25.0 * model.arw ** 2 * iv.T[mv]
        if still.any():
            hold = rest.copy()
            hold[mv[still]] = True
            Cs = forward_trajectory(C0, iv, hold, b_g, model.lat)
    Ct = np.transpose(Cs[idx], (0, 2, 1))  # C_k^T
    T = iv.T[idx]
    ya = iv.dv_sum[idx] / T[:, None] + Ct @ g_n
    yg = iv.alpha[idx] / T[:, None] - Ct @ w_ie
    Ja = -Ct @ skew(g_n)  # d(b_a eq.)/de
    Jg = Ct @ skew(w_ie)
    thin = np.asarray(model.thin)[idx]
    wa = T / (model.vrw ** 2 * thin)
    wg = T / (model.arw ** 2 * thin)
    # motion segments: runs of intervals the trajectory is carried through; seg[k] of
    # them start at or before interval k
    moving = ~hold
    starts = moving & ~np.concatenate([[False], moving[:-1]])
    seg = np.cumsum(starts)
    m = int(seg[-1]) if len(seg) else 0
    dur = np.bincount(seg[moving] - 1, weights=iv.T[moving], minlength=m) if m else np.zeros(0)
    nx = 9 + 3 * m
    A = np.zeros((len(idx), 6, 9))  # over (b_a, b_g, the attitude error at interval k)
    A[:, _BA, _BA] = np.eye(3)
    A[:, _BG, _BG] = np.eye(3)
    A[:, _BA, _E] = Ja
    A[:, _BG, _E] = Jg
    y = np.concatenate([ya, yg], axis=1)
    Wt = np.concatenate([np.repeat(wa[:, None], 3, 1), np.repeat(wg[:, None], 3, 1)], axis=1)
    # the attitude error at k is e + d_1 + ... + d_s (s motions before k): sum the normal
    # equations per s, then spread them over (e, d_j) with suffix sums (group s adds to
    # every pair of e and d_j, j <= s), so the cost grows with m^2 blocks, not n x m^2
    grp = seg[idx]
    S = np.zeros((m + 1, 9, 9))
    R = np.zeros((m + 1, 9))
    np.add.at(S, grp, np.einsum("kij,ki,kil->kjl", A, Wt, A))
    np.add.at(R, grp, np.einsum("kij,ki,ki->kj", A, Wt, y))
    Ssuf = np.cumsum(S[::-1], axis=0)[::-1]  # Ssuf[t] = sum over s >= t
    Rsuf = np.cumsum(R[::-1], axis=0)[::-1]
    # attitude coordinates: e (the first), then d_1..d_m; d_j is in the groups s >= j
    first = np.arange(m + 1)
    both = np.maximum(first[:, None], first[None, :])
    N = np.zeros((nx, nx))
    N[_B, _B] = Ssuf[0, _B, _B]
    N[_B, _E.start:] = Ssuf[:, _B, _E].transpose(1, 0, 2).reshape(6, -1)
    N[_E.start:, _B] = N[_B, _E.start:].T
    N[_E.start:, _E.start:] = Ssuf[both][:, :, _E, _E].transpose(0, 2, 1, 3).reshape(3 * (m + 1), 3 * (m + 1))
    r = np.concatenate([Rsuf[0, _B], Rsuf[:, _E].reshape(-1)])
    # the prior, as in the filter: zero-mean biases, and the attitude correction of the
    # carried-back trajectory as uncertain as the coarse attitude; each motion's own
    # attitude error zero-mean with the gyro noise of its duration
    prior = model.prior
    arw2 = model.arw ** 2
    N += np.diag(np.concatenate([1.0 / np.concatenate([prior[em.BIAS], prior[em.EPS]]) ** 2,
                                 np.repeat(1.0 / np.maximum(arw2 * dur, 1e-30), 3)]))
    x = np.linalg.solve(N, r)
    # covariance of (eps at the end, b_a, b_g); as the filter's error [eps, b - b^,
    # ...] every component is minus the estimate's error, so it carries over unchanged
    cov = np.linalg.inv(N)
    L = np.zeros((9, nx))
    L[em.REP_EPS, _E] = np.eye(3)
    for j in range(m):
        L[em.REP_EPS, 9 + 3 * j:12 + 3 * j] = np.eye(3)
    L[_REP_B, _B] = np.eye(6)
    # the attitude at the end of the data: the trajectory's, after its last interval,
    # corrected by e and by every motion's own error
    C_last = Cs[-1]
    if moving[-1]:
        C_last = rot3(-w_ie * iv.T[-1]) @ C_last @ rot3(body_rotations(iv, b_g)[-1])
    C_end = rot3(x[_E] + (L[em.REP_EPS, 9:] @ x[9:] if m else 0.0)) @ C_last
    return x[_BA], x[_BG], x[_E], L @ cov @ L.T, C_end
