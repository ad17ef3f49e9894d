"""Eq. 16's 15-state step (aligner.conventional.transition) against finite differences
of the nonlinear error dynamics (test_errormodel's err_dot, from errormodel.nav_rhs)."""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from aligner import errormodel as em
from aligner.conventional import augment, feedback, transition
from test_errormodel import err_dot, jacobian_central, rest_state

T = 0.2


def _qc():
    vrw, arw = 5e-4, 3e-6  # m/s/sqrt(s), rad/sqrt(s)
    return np.diag([vrw**2] * 3 + [arw**2] * 3 + [1e-14] * 3 + [1e-18] * 3)


def test_transition_matches_finite_differences_of_the_error_dynamics():
    r, v, C, f_b, w_b = rest_state(34.0)
    J = jacobian_central(lambda x: err_dot(x, (r, v, C, f_b, w_b)))
    Phi, Qd = transition(r, v, C, f_b, None, None, None, _qc(), T)
    Phi_fd = expm(J * T)
    # relative to each column's scale (the states mix rad, m and m/s)
    scale = np.maximum(np.abs(Phi_fd).max(axis=0), 1e-12)
    assert np.max(np.abs(Phi - Phi_fd) / scale) < 1e-5
    # the coupling the paper's eq. 16 is about: attitude into velocity through gravity,
    # gyro bias into attitude through -C_b^n
    assert abs(Phi[4, 6]) > 0.5 * 9.7 * T
    assert np.allclose(Phi[em.EPS, em.BG], -C * T, rtol=1e-3, atol=1e-9)
    # the process noise: Van Loan's, from the same F
    G = em.G_matrix(C)
    _, Qd_vl = em.van_loan(J, G, _qc(), T)
    d = np.sqrt(np.outer(np.diag(Qd_vl), np.diag(Qd_vl)))
    assert np.max(np.abs(Qd - Qd_vl) / d) < 1e-6


def test_transition_thinned_and_with_the_reference_state():
    r, v, C, f_b, w_b = rest_state(-60.0, (-3.0, 4.0, -120.0))
    Phi, Qd = transition(r, v, C, f_b, None, None, None, _qc(), T)
    Phi2, Qd2 = transition(r, v, C, f_b, None, None, None, _qc(), T, thin=2.5)
    assert np.array_equal(Phi, Phi2) and np.allclose(Qd2, 2.5 * Qd, rtol=0, atol=0)
    Phi18, Qd18 = transition(r, v, C, f_b, None, None, None, _qc(), T, n=em.N_STATES_REF)
    assert Phi18.shape == (18, 18)
    assert np.array_equal(Phi18[:15, :15], Phi) and np.array_equal(Phi18[em.REF, em.REF], np.eye(3))
    assert not Qd18[em.REF].any() and not Phi18[em.REF, :15].any()
    P2, Q2 = augment(np.eye(2), np.ones((2, 2)), 1)
    assert P2.shape == (3, 3) and Q2[2].sum() == 0


def test_feedback_moves_the_error_into_the_nominal():
    from types import SimpleNamespace

    from aligner.attitude import rot3
    from aligner.strapdown import NavState

    C = np.eye(3)
    p = SimpleNamespace(nav=NavState(C.copy(), np.zeros(3), np.array([1.0, 0.5, 100.0])), b_a=np.zeros(3),
                        b_g=np.zeros(3), C_ref=C.copy(), rest_att=2.0 * C)
    x = np.arange(1, 19, dtype=float) * 1e-3
    feedback(p, x)
    # the rest's attitude sum (Pass.rest_att, a swaying base's) takes the correction as the attitude does
    assert np.allclose(p.rest_att, 2.0 * rot3(x[em.EPS]))
    assert np.allclose(p.nav.r, [1.0 - 1e-3, 0.5 - 2e-3, 100.0 - 3e-3])
    assert np.allclose(p.nav.v_n, -x[em.DV])
    assert np.allclose(p.nav.C_b_n, rot3(x[em.EPS]))
    assert np.allclose(p.b_a, x[em.BA]) and np.allclose(p.b_g, x[em.BG])
    assert np.allclose(p.C_ref, rot3(x[em.REF]))
