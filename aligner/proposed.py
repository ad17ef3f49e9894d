"""The paper's proposed fine alignment (method.md section 6): eq. 24's bias means and
eq. 25's 6-state step.

1. Eq. 23 per sample, ``b_a = f~ + C_n^b g_n`` and ``b_g = w~ - C_n^b w_ie``, summed
   over the rest intervals into running means (eq. 24): :func:`add_interval` adds an
   interval to a pass's sums, :func:`bias_means` reads the means from them.
2. The 6-state EKF on ``[dv, eps]`` (eq. 25) with those means as its input ``U``:
   :func:`transition6` is its discrete step.

:func:`means_cov` is the covariance the report gives the means in one orientation
(eq. 23's error carried from the attitude covariance, plus the means' own noise).

Pure numpy; the pass (``aligner.fine._Pass``) is read and written by attribute.
"""

from __future__ import annotations

import numpy as np

from . import earth
from . import errormodel as em
from .attitude import skew


def bias_means(sum_f, sum_w, sum_T, A, T_ref, C_ref, g_n, w_ie):
    """Eq. 24: the means of eq. 23 over the rest time ``sum_T``.

    ``sum_f``, ``sum_w`` (3,): the integrals of the specific force and the rate over the
    rest intervals; ``A`` (3, 3): ``sum_j T_j C_j^T`` over the rest time spent without
    the reference (``C_j`` the attitude the interval is read with), ``T_ref`` the rest
    time spent while the reference attitude ``C_ref`` held. Returns ``(b_a, b_g)``:
    ``b_a = (sum_f + C g_n) / T`` and ``b_g = (sum_w - C w_ie) / T`` with
    ``C = A + T_ref C_ref^T``."""
    Cn_b = A  # read only
    if T_ref > 0:
        Cn_b = Cn_b + T_ref * C_ref.T
    b_a = (sum_f + Cn_b @ g_n) / sum_T
    b_g = (sum_w - Cn_b @ w_ie) / sum_T
    return b_a, b_g


def pass_means(p, g_n, w_ie, C_ref):
    """Eq. 23-24 for a pass: bias means over its rest intervals, with ``C_n^b`` from the
    reference (while valid) or from the current estimate through the recorded motion;
    on a swaying base (before any motion) the means of the motion-removed data. The
    pass's own biases before any rest."""
    if p.sum_T <= 0:
        return p.b_a, p.b_g
    if p.sway is not None and p.segments == 0 and p.sway.T > 0:
        return p.sway.means(g_n)
    return bias_means(p.sum_f, p.sum_w, p.sum_T, p.A, p.T_ref, C_ref, g_n, w_ie)


def add_interval(p, T, dv, alpha, thin, with_ref):
    """Eq. 24's sums: one rest interval (``T`` s, velocity increment ``dv`` and angle
    ``alpha``, both raw; ``thin`` its noise-variance factor) joins the pass's running
    sums, read with the reference attitude (``with_ref``) or with the rest segment's
    linearization attitude ``p.C_lin``."""
    p.sum_f += dv
    p.sum_w += alpha
    p.sum_T += T
    p.sum_Tthin += T * thin
    if with_ref:
        p.T_ref += T
    else:
        # C_n^b "from the current estimate": the rest segment's first estimate (the
        # linearization attitude). Using the attitude as the 6-state filter corrects it
        # would make the loop neutral: means and attitude would agree at any tilt, and
        # the tilt would wander.
        p.A += T * p.C_lin.T


def transition6(r, v_n, C_lin, f_b, g, Qc6, T, thin=1.0):
    """Eq. 25's discrete step over ``T`` s at the linearization attitude ``C_lin``:
    ``(Phi6, Qd6)`` of ``x' = F6 x + B6 [n_a; n_g]`` (:func:`aligner.errormodel.F6_matrix`,
    :func:`~aligner.errormodel.B6_matrix`), ``Qc6`` the (6, 6) white-noise densities,
    the noise scaled by ``thin`` on a thinned stream."""
    F6 = em.F6_matrix(r, v_n, C_lin, f_b, g=g)
    B6 = em.B6_matrix(C_lin)
    Phi6, Q6 = em.discretize(F6, B6 @ Qc6 @ B6.T, T)
    if thin > 1.0:
        Q6 = Q6 * thin
    return Phi6, Q6


def means_cov(P, C, g, lat, sum_T, sum_Tthin, vrw, arw):
    """Covariance of the proposed method's own estimate (one orientation).

    Eq. 23 with the attitude it used, ``C_u = (I - [eps x]) C``: the means err by
    ``b^_a - b_a = n_a - C^T [g_n x] eps`` and ``b^_g - b_g = n_g + C^T [w_ie x] eps``,
    with ``n`` the mean noise over the rest time (VRW^2/T, ARW^2/T). The attitude
    covariance is the 15-state one, ``P`` (the audit's). (The 15-state bias covariance
    would not do: eq. 23 takes the true rate at rest to be exactly Earth rate, which pins
    the vertical gyro bias far better than the 15-state model, where it is only weakly
    observable.) Returns ``P`` with its ``[eps, db_a, db_g]`` block replaced."""
    g_n = np.array([0.0, 0.0, g])
    w_ie = earth.omega_ie_n(lat)
    Ja = C.T @ skew(g_n)  # filter convention db = b - b^ = C^T [g x] eps - n
    Jg = -C.T @ skew(w_ie)
    J = np.vstack([np.eye(3), Ja, Jg])  # [eps; db_a; db_g] = J eps + noise
    Pe = P[em.EPS, em.EPS]
    Pb = J @ Pe @ J.T
    # the variance of a time-weighted mean: density^2 sum(T_k thin_k) / T^2 (1 / T when
    # every interval held its samples)
    T = sum_T * sum_T / max(sum_Tthin, sum_T)
    arw2 = arw ** 2
    Pb[em.REP_BA, em.REP_BA] += np.eye(3) * vrw ** 2 / T
    Pb[em.REP_BG, em.REP_BG] += np.eye(3) * arw2 / T
    # a thinned stream's noisier means turn the heading too (through the east gyro's
    # mean, over W cos L), beyond what the audit's gyrocompassing carries
    extra = arw2 * (1.0 / T - 1.0 / sum_T)
    if extra > 0.0 and abs(np.cos(lat)) > 1e-3:
        Pb[2, 2] += extra / (earth.OMEGA_E * np.cos(lat)) ** 2
    P = P.copy()
    P[em.ATT_BIAS, :] = 0.0
    P[:, em.ATT_BIAS] = 0.0
    P[em.ATT_BIAS, em.ATT_BIAS] = Pb
    return P
