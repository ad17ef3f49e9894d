"""Eq. 24's bias means (aligner.proposed) on constructed rest data, and eq. 25's 6-state
step against finite differences of the nonlinear error dynamics."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
from scipy.linalg import expm

from aligner import earth
from aligner import errormodel as em
from aligner.attitude import euler_to_dcm
from aligner.proposed import add_interval, bias_means, pass_means, transition6
from test_errormodel import err_dot, jacobian_central, rest_state

LAT = np.deg2rad(34.0)
G = 9.79
W = earth.OMEGA_E


def _pass(C_lin):
    return SimpleNamespace(sum_f=np.zeros(3), sum_w=np.zeros(3), sum_T=0.0, sum_Tthin=0.0, A=np.zeros((3, 3)),
                           T_ref=0.0, C_lin=C_lin, sway=None, segments=0, b_a=np.full(3, -1.0), b_g=np.full(3, -1.0))


def test_means_level_and_north_by_hand():
    """Level, facing north: C_n^b = I, so eq. 23 reads b_a = f~ + [0, 0, g] and
    b_g = w~ - [W cos L, 0, -W sin L]: with f~ = [b1, b2, -g + b3] and
    w~ = [W cos L + c1, c2, -W sin L + c3] the means are (b1, b2, b3) and (c1, c2, c3),
    whatever the interval lengths."""
    b = np.array([250e-6, -200e-6, -250e-6]) * 9.80665
    c = np.deg2rad(np.array([2.0, 1.5, 2.5]) / 3600.0)
    f = np.array([b[0], b[1], -G + b[2]])
    w = np.array([W * np.cos(LAT) + c[0], c[1], -W * np.sin(LAT) + c[2]])
    p = _pass(np.eye(3))
    g_n, w_ie = np.array([0.0, 0.0, G]), earth.omega_ie_n(LAT)
    assert np.array_equal(pass_means(p, g_n, w_ie, None)[0], p.b_a)  # no rest yet: the pass's own
    for T in (0.2, 0.2, 0.15, 1.0):
        add_interval(p, T, f * T, w * T, 1.0, with_ref=False)
    assert np.isclose(p.sum_T, 1.55)
    b_a, b_g = pass_means(p, g_n, w_ie, None)
    np.testing.assert_allclose(b_a, b, rtol=1e-9)
    np.testing.assert_allclose(b_g, c, rtol=1e-9)


def test_means_weight_the_attitudes_by_time():
    """Two attitudes (the reference for the first 3 s, then the estimate for 1 s): the
    means are the time-weighted means of eq. 23 at each, b = (3 b_1 + 1 b_2) / 4."""
    C1 = euler_to_dcm(*np.deg2rad([2.0, -1.5, 45.0]))
    C2 = euler_to_dcm(*np.deg2rad([2.5, -1.0, 47.0]))  # what the interval is read with
    g_n, w_ie = np.array([0.0, 0.0, G]), earth.omega_ie_n(LAT)
    b_true = np.array([1e-3, -2e-3, 3e-3])
    # the sensor sits at C1 throughout; reading the last second with C2 errs by
    # eq. 23's (C2 - C1)^T g_n there
    f = C1.T @ -g_n + b_true
    w = C1.T @ w_ie + b_true * 1e-3
    p = _pass(C2)
    add_interval(p, 3.0, 3.0 * f, 3.0 * w, 1.0, with_ref=True)
    add_interval(p, 1.0, 1.0 * f, 1.0 * w, 2.0, with_ref=False)
    assert p.T_ref == 3.0 and p.sum_Tthin == 5.0
    b_a, b_g = bias_means(p.sum_f, p.sum_w, p.sum_T, p.A, p.T_ref, C1, g_n, w_ie)
    np.testing.assert_allclose(b_a, b_true + 0.25 * (C2 - C1).T @ g_n, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(b_g, b_true * 1e-3 - 0.25 * (C2 - C1).T @ w_ie, rtol=1e-12, atol=1e-18)


def test_six_state_step_matches_finite_differences():
    """Eq. 25's transition: expm of the [dv, eps] block of the error dynamics' Jacobian."""
    r, v, C, f_b, w_b = rest_state(34.0)
    J = jacobian_central(lambda x: err_dot(x, (r, v, C, f_b, w_b)))[em.NAV6, em.NAV6]
    Qc6 = np.diag([(5e-4) ** 2] * 3 + [(3e-6) ** 2] * 3)
    T = 0.2
    Phi6, Q6 = transition6(r, v, C, f_b, None, Qc6, T)
    Phi_fd = expm(J * T)
    scale = np.maximum(np.abs(Phi_fd).max(axis=0), 1e-12)
    assert np.max(np.abs(Phi6 - Phi_fd) / scale) < 1e-5
    B6 = em.B6_matrix(C)
    _, Q_vl = em.van_loan(J, B6, Qc6, T)
    d = np.sqrt(np.outer(np.diag(Q_vl), np.diag(Q_vl)))
    assert np.max(np.abs(Q6 - Q_vl) / d) < 1e-6
    _, Q6t = transition6(r, v, C, f_b, None, Qc6, T, thin=3.0)
    np.testing.assert_array_equal(Q6t, 3.0 * Q6)
