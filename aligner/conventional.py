"""The conventional fine alignment (method.md section 5): the 15-state error-state
step of eq. 16 and its closed-loop feedback.

:func:`transition` is the discrete step of the 15-state model (18 with the reference
attitude's own constant error), linearized at a given attitude; the proposed method's
15-state audit takes the same step. :func:`feedback` moves a closed-loop correction
into the nominal state; :func:`totals` reads an open-loop pass's estimate.

Pure numpy; the pass (``aligner.passes.Pass``) is read and written by attribute.
"""

from __future__ import annotations

import numpy as np

from . import errormodel as em
from . import kalman
from . import earth
from .attitude import attitude_error, rot3, skew
from .strapdown import forward_trajectory, held_trajectory


def transition(r, v_n, C_lin, f_lin, g, tau_a, tau_g, Qc, T, thin=1.0, n=em.N_STATES):
    """``(Phi, Qd)`` of the error model over ``T`` s at the linearization attitude
    ``C_lin`` and specific force ``f_lin`` (body): :func:`aligner.errormodel.F_matrix`
    and :func:`~aligner.errormodel.G_matrix` with the noise densities ``Qc`` (12, 12),
    discretized; the noise scaled by ``thin`` on a thinned stream; with ``n`` = 18 the
    reference attitude's error appended as three constant states."""
    F = em.F_matrix(r, v_n, C_lin, f_lin, g=g, accel_tau=tau_a, gyro_tau=tau_g)
    G = em.G_matrix(C_lin)
    Phi, Qd = em.discretize(F, G @ Qc @ G.T, T)
    if thin > 1.0:
        Qd = Qd * thin
    if n == em.N_STATES_REF:
        Phi, Qd = augment(Phi, Qd, em.N_STATES_REF - em.N_STATES)
    return Phi, Qd


def augment(Phi, Qd, k):
    """Append k constant states (identity transition, no process noise)."""
    n = Phi.shape[0]
    P2 = np.eye(n + k)
    P2[:n, :n] = Phi
    Q2 = np.zeros((n + k, n + k))
    Q2[:n, :n] = Qd
    return P2, Q2


def mean_coupled(P, C_lin, C_mean, g, lat):
    """The filter's covariance ``P`` with the trade of its attitude against its biases
    moved from the attitude it was linearized at, ``C_lin``, to ``C_mean``.

    At rest the data see ``db_a - C^T [g_n x] eps`` and ``db_g + C^T [w_ie x] eps``
    (eq. 16, filter convention ``db = b - b^``) at every attitude the base took, so on a
    swaying base at the sway's time-mean attitude, while F frozen at the rest's first
    estimate puts them at ``C_lin``. To first order the filter is then exact for
    ``db' = db + (J_lin - J_mean) eps`` (``J`` those two slopes), and the errors it makes
    are ``db = db' + (J_mean - J_lin) eps``: ``P`` is carried through that map. Only the
    bias rows change (docs/accuracy.md has the slopes measured on `sway`). Linearizing
    along the measured sway instead gets the same slope, but lets the filter read the
    horizontal biases from the sway's modulation of them, and its level was then
    overconfident."""
    D = np.asarray(C_mean, dtype=float) - np.asarray(C_lin, dtype=float)
    T = np.eye(P.shape[0])
    T[em.BA, em.EPS] = D.T @ skew(np.array([0.0, 0.0, g]))
    T[em.BG, em.EPS] = -D.T @ skew(earth.omega_ie_n(lat))
    return T @ P @ T.T


def feedback(p, x):
    """Closed loop: the correction ``x`` (errormodel's order) into the pass's nominal
    position, velocity, attitude, biases (and the reference attitude's estimate)."""
    p.nav.r = p.nav.r - x[em.DR]
    p.nav.v_n = p.nav.v_n - x[em.DV]
    p.nav.C_b_n = rot3(x[em.EPS]) @ p.nav.C_b_n
    if p.rest_att is not None:
        p.rest_att = rot3(x[em.EPS]) @ p.rest_att
    p.b_a = p.b_a + x[em.BA]
    p.b_g = p.b_g + x[em.BG]
    if len(x) == em.N_STATES_REF:
        p.C_ref = rot3(x[em.REF]) @ p.C_ref



class Steps:
    """The conventional method's part of a pass over intervals (``Aligner._run``): the
    15-state filter itself, closed loop (the correction fed back at once) or, for an
    iterated pass that carries its error state ``p.x``, open loop."""

    def __init__(self, p, rc):
        self.p, self.rc = p, rc

    def biases(self):
        """The biases the interval is compensated with: the filter's own."""
        return self.p.b_a, self.p.b_g

    def predict(self, Phi, Qd, key, C_lin, f_b, T, thin, g):
        self.p.P = kalman.predict_cov(self.p.P, Phi, Qd)

    def rest_interval(self, T, dv, alpha, thin, t_end):
        """Nothing: the biases are states of the filter."""

    def correct(self, y, stack, t_end):
        p = self.p
        H, R, _, _, _, _, groups = stack
        x0 = self.rc.zeros_n if p.x is None else p.x
        x, P, corr = kalman.correct(x0, p.P, y if p.x is None else y - H @ x0, H, R, gate=None)
        p.nis_sum += corr.nis
        p.nis_n += corr.dof
        kalman.add_nis_parts(p.nis_aid, groups, corr.parts, t_end)
        p.P = P
        if p.x is None:
            feedback(p, x)
        else:
            p.x = x

    def finish(self):
        """Nothing: the pass's state is the filter's."""


def second_pass(al, iv, rest, p):
    """The conventional filter's pass over every stored rest interval after a turn:
    re-run until the linearization point settles. ``al``: the aligner whose passes these
    are (its ``_joint_solve``, ``_new_pass``, ``_run``, ``_totals``); ``iv``, ``rest``:
    every stored interval and its verdict; ``p``: the streamed pass. Returns the last
    pass and the joint solve ``(end attitude, (9, 9) covariance [eps, b_a, b_g])``."""
    # The first linearization: eq. 23 over every rest interval, solved jointly for the biases and one
    # attitude correction (as the proposed method's second pass), Gauss-Newton
    # from the coarse attitude. The streamed pass's own end will not do as a
    # start: one orientation leaves its heading up to tens of degrees off, and
    # closed loop through a turn it can run away (bumped, prior-drawn biases:
    # headings 30-160 deg off). The joint solve converges from 50 deg in 3-4 steps.
    C0, b_a_tot, b_g_tot, ls_cov, C_ls = al._joint_solve(iv, rest, al.coarse.C_b_n, np.zeros(3), 6,
                                                           np.deg2rad(1e-4))
    traj = forward_trajectory(C0, iv, rest, b_g_tot, al.site.lat)
    C_start = None
    for i in range(al.config.max_passes):
        if i:
            C_end, b_a_tot, b_g_tot = al._totals(p)
            # the previous pass's trajectory: its final attitude carried back
            traj = held_trajectory(C_end, iv, rest, b_g_tot, al.site.lat)
        C0 = traj[0]
        # Iterated pass, open loop (a linearized filter, Gauss-Newton style): the
        # nominal is mechanized from the previous pass's start attitude and
        # biases with no feedback, F is linearized along that pass's trajectory,
        # and the prior stays where it was (zero-mean biases: the bias error
        # starts at -b_nominal). Closed loop, the first orientation alone is a
        # single-position problem whose prior split moves the running estimate
        # by degrees, and the second orientation would then be processed
        # degrees from the truth; re-centring the prior on the first pass
        # instead would count the data twice.
        p2 = al._new_pass(C0, b_a_tot, b_g_tot)
        p2.x = np.zeros(al._n_states)
        p2.x[em.BIAS] = -np.concatenate([b_a_tot, b_g_tot])  # prior mean of b - b_nominal
        p2.C_traj = traj
        al._run(p2, iv, rest)
        moved = np.inf if C_start is None else np.linalg.norm(attitude_error(C0, C_start))
        C_start, p = C0, p2
        if moved < np.deg2rad(0.001):
            break
    return p2, (C_ls, ls_cov)
