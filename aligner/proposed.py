"""The paper's proposed fine alignment (method.md section 6): eq. 24's bias means and
eq. 25's 6-state step.

1. Eq. 23 per sample, ``b_a = f~ + C_n^b g_n`` and ``b_g = w~ - C_n^b w_ie``, summed
   over the rest intervals into running means (eq. 24): :func:`add_interval` adds an
   interval to a pass's sums, :func:`bias_means` reads the means from them.
2. The 6-state EKF on ``[dv, eps]`` (eq. 25) with those means as its input ``U``:
   :func:`transition6` is its discrete step, :class:`Steps` the method's part of a pass
   over the stored intervals (the loop itself is ``aligner.fine.Aligner._run``).

:func:`means_cov` is the covariance the report gives the means in one orientation
(eq. 23's error carried from the attitude covariance, plus the means' own noise).

Pure numpy; the pass (``aligner.passes.Pass``) is read and written by attribute.
"""

from __future__ import annotations

import numpy as np

from . import earth
from . import errormodel as em
from . import kalman
from .attitude import rot3, skew
from .strapdown import held_trajectory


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
    with ``n`` the mean noise over the rest time (VRW^2/T, ARW^2/T); ``C`` is the attitude
    the means were read over (the report's; on a swaying base the rest's time-mean
    attitude, where the sway's data trade the tilt against the biases). The attitude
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


class Steps:
    """The proposed method's part of a pass over intervals: the 15-state audit (``p.P``)
    and the 6-state filter of eq. 25 (``p.P6``) are two filters on the same
    measurements; within a call they are stepped as one block-diagonal covariance (one
    prediction and one correction a step instead of two each; the zero blocks stay
    exactly zero). The intervals are compensated with eq. 24's means (``U``), or with
    the means a second pass fixed."""

    def __init__(self, p, rc):
        self.p, self.rc = p, rc
        self.PJ = kalman.blockdiag([p.P, p.P6])
        self.zeros_j = np.zeros(rc.n + em.N_STATES6)

    def _means(self):
        p, rc = self.p, self.rc
        return p.fixed_U if p.fixed_U is not None else pass_means(p, rc.g_n, rc.w_ie, rc.C_ref)

    def biases(self):
        """Eq. 25's input ``U``: the means so far (kept as the pass's biases)."""
        p = self.p
        b_a, b_g = self._means()
        p.b_a, p.b_g = b_a, b_g
        return b_a, b_g

    def predict(self, Phi, Qd, key, C_lin, f_b, T, thin, g):
        """The audit's step ``(Phi, Qd)`` and eq. 25's, as one (cached with the audit's)."""
        p = self.p
        if key is not None and p.cache6 is not None and p.cache6[0] == key and p.cache6[3] is p.cache_val:
            PhiJ, QJ = p.cache6[1], p.cache6[2]
        else:
            Phi6, Q6 = transition6(p.nav.r, p.nav.v_n, C_lin, f_b, g, self.rc.Qc[:6, :6], T, thin)
            PhiJ, QJ = kalman.blockdiag([Phi, Phi6]), kalman.blockdiag([Qd, Q6])
            p.cache6 = (key, PhiJ, QJ, p.cache_val)
        self.PJ = kalman.predict_cov(self.PJ, PhiJ, QJ)

    def rest_interval(self, T, dv, alpha, thin, t_end):
        """Eq. 24: a rest interval joins the running means (eq. 23 per sample, summed
        over the interval), unless the coarse window already put it there."""
        p = self.p
        if t_end > p.t_preloaded + 1e-9:
            add_interval(p, T, dv, alpha, thin, self.rc.C_ref is not None and p.ref_valid)

    def correct(self, y, stack, t_end):
        """One correction of both: S is block-diagonal, so the gain, the covariances and
        the audit's NIS are each filter's own. The 6-state filter's dv and eps rows feed
        back; the position is known."""
        p, n = self.p, self.rc.n
        _, _, keep6, H_j, R_j, rows_j, groups = stack
        x, self.PJ, corr = kalman.correct(self.zeros_j, self.PJ, y[rows_j], H_j, R_j, gate=None, nis_rows=len(y))
        p.nis_sum += corr.nis
        p.nis_n += corr.dof
        kalman.add_nis_parts(p.nis_aid, groups, corr.parts, t_end)
        if len(keep6):
            x6 = x[n:]
            p.nav.v_n = p.nav.v_n - x6[em.DV6]
            p.nav.C_b_n = rot3(x6[em.EPS6]) @ p.nav.C_b_n
            if p.rest_att is not None:
                p.rest_att = rot3(x6[em.EPS6]) @ p.rest_att
        p.nav.r = self.rc.site_r.copy()

    def finish(self):
        """The two covariances back into the pass, and the means as its biases."""
        p, n = self.p, self.rc.n
        p.P, p.P6 = self.PJ[:n, :n].copy(), self.PJ[n:, n:].copy()
        p.b_a, p.b_g = self._means()


def second_pass(al, iv, rest, p):
    """The proposed method's pass over every stored rest interval after a turn. ``al``:
    the aligner whose passes these are (its ``_joint_solve``, ``_new_pass``, ``_run``);
    ``iv``, ``rest``: every stored interval and its verdict; ``p``: the streamed pass.
    Returns the new pass and the joint solve ``(end attitude, (9, 9) covariance [eps,
    b_a, b_g])``, which no compass or reference entered."""
    # eq. 23 over every rest interval of every orientation, solved jointly
    # for the biases, one attitude correction of the carried-back trajectory
    # and one attitude error per motion; then the 6-state filter once with
    # those means fixed. The report is the solve's: its end attitude (held
    # through rest, where the truth does not move; the 6-state filter's
    # random-walks with the gyro noise there, its tilt 2-3 of the solve's
    # sigmas off on two-position, NEES 6.3 for 3 dof) and its covariance
    # (the 15-state audit's, reported before, put the heading sigma at 3
    # times and the vertical gyro bias's at 170 times the errors made)
    C0 = held_trajectory(p.nav.C_b_n, iv, rest, p.b_g, al.site.lat)[0]
    C0, b_a, b_g, ls_cov, C_end = al._joint_solve(iv, rest, C0, p.b_g, 3, hold_still=True)
    p2 = al._new_pass(C0, b_a, b_g)
    p2.fixed_U = (b_a, b_g)
    if not al.aiding.magnetometer and al.aiding.reference_rpy is None:
        # (eq. 23 knows the gyros and accelerometers only: a compass or a
        # reference tells the heading far better than its solve, which would
        # then hand back the coarse heading; there the 6-state filter's
        # attitude, with those updates, and the audit's covariance stand)
        p2.ls_solution = (C_end, ls_cov)
    al._run(p2, iv, rest)
    return p2, (C_end, ls_cov)
