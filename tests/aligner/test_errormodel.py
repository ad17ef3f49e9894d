"""Tests of aligner.errormodel: every block of F against a Jacobian of the mechanization.

The reference is the error dynamics built from :func:`aligner.errormodel.nav_rhs` alone:
the estimate is the truth perturbed by the error state x (``r^ = r + dr``,
``v^ = v + dv``, ``C^ = (I - [eps x]) C``, the mechanization is fed ``f + db_a`` and
``w + db_g``), and

    ``d(dr)/dt = r^' - r'``, ``d(dv)/dt = v^' - v'``,
    ``[eps' x] = -(C^' C^T + C^ C'^T)``   (from ``[eps x] = I - C^ C^T``),
    ``d(db)/dt = 0``.

Its Jacobian at x = 0 is taken by complex-step differentiation (``Im f(x + i t e_k) / t``,
``t = 1e-30``: no subtraction, so exact to machine precision), and once more by central
differences with the exact ``C^ = exp(-[eps x]) C`` perturbation.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from aligner import earth
from aligner import errormodel as em
from aligner.attitude import euler_to_dcm, rotvec_to_dcm, skew

DEG = np.pi / 180.0
H = 1100.0
LON = 58.68 * DEG
BLOCKS = {"dr": em.DR, "dv": em.DV, "eps": em.EPS, "ba": em.BA, "bg": em.BG}
REL_TOL = 1e-6
ZERO_TOL = 1e-14


# --------------------------------------------------------------------------------------
# truth states
# --------------------------------------------------------------------------------------
def rest_state(lat_deg, euler_deg=(2.0, -1.5, 45.0), g=None):
    lat = lat_deg * DEG
    C = euler_to_dcm(*(np.asarray(euler_deg) * DEG))
    gv = earth.gravity(lat, H) if g is None else g
    r = np.array([LON, lat, H])
    v = np.zeros(3)
    f_b = C.T @ np.array([0.0, 0.0, -gv])
    w_b = C.T @ earth.omega_ie_n(lat)
    return r, v, C, f_b, w_b


def moving_state(lat_deg):
    lat = lat_deg * DEG
    C = euler_to_dcm(12.0 * DEG, -25.0 * DEG, 130.0 * DEG)
    r = np.array([LON, lat, H])
    v = np.array([40.0, -25.0, 3.0])
    f_b = np.array([1.3, -0.7, -9.6])
    w_b = np.array([0.02, -0.05, 0.3])
    return r, v, C, f_b, w_b


STATES = {
    "rest-34N": lambda: rest_state(34.0),
    "rest-60S": lambda: rest_state(-60.0, (-3.0, 4.0, -120.0)),
    "moving-34N": lambda: moving_state(34.0),
    "moving-60S": lambda: moving_state(-60.0),
}


# --------------------------------------------------------------------------------------
# reference error dynamics and Jacobians
# --------------------------------------------------------------------------------------
def vex(S):
    """Vector of the skew-symmetric part of S (complex-safe: no conj)."""
    A = 0.5 * (S - S.T)
    return np.array([A[2, 1], A[0, 2], A[1, 0]])


def err_dot(x, state, g=None, exact_rotation=False):
    """Derivative of the error state when the estimate is the truth perturbed by x."""
    r, v, C, f_b, w_b = state
    dr, dv, eps, dba, dbg = x[em.DR], x[em.DV], x[em.EPS], x[em.BA], x[em.BG]
    if exact_rotation:
        C_hat = rotvec_to_dcm(-eps) @ C  # exp(-[eps x]) C, real arithmetic only
    else:
        C_hat = (np.eye(3) - skew(eps)) @ C
    rd_h, vd_h, Cd_h = em.nav_rhs(r + dr, v + dv, C_hat, f_b + dba, w_b + dbg, g)
    rd, vd, Cd = em.nav_rhs(r, v, C, f_b, w_b, g)
    eps_dot = -vex(Cd_h @ C.T + C_hat @ Cd.T)
    out = np.zeros(em.N_STATES, dtype=np.result_type(x, float))
    out[em.DR] = rd_h - rd
    out[em.DV] = vd_h - vd
    out[em.EPS] = eps_dot
    return out


def jacobian_complex_step(fun, n=em.N_STATES, t=1e-30):
    J = np.empty((n, n))
    for k in range(n):
        x = np.zeros(n, dtype=complex)
        x[k] = 1j * t
        J[:, k] = fun(x).imag / t
    return J


# per-state steps for central differences: rad, rad, m | m/s | rad | m/s^2 | rad/s
CD_STEPS = np.array([1e-5, 1e-5, 10.0] + [1e-3] * 3 + [1e-5] * 3 + [1e-4] * 3 + [1e-6] * 3)


def jacobian_central(fun, steps=CD_STEPS):
    n = len(steps)
    J = np.empty((n, n))
    for k in range(n):
        x = np.zeros(n)
        x[k] = steps[k]
        J[:, k] = (fun(x) - fun(-x)) / (2.0 * steps[k])
    return J


def block_errors(F, J):
    """{(row, col): (relative or absolute error, is_zero_block)} over the 5x5 blocks."""
    scale = np.abs(J).max()
    res = {}
    for (rn, rs), (cn, cs) in itertools.product(BLOCKS.items(), BLOCKS.items()):
        ref = J[rs, cs]
        nref = np.linalg.norm(ref)
        diff = np.linalg.norm(F[rs, cs] - ref)
        if nref <= ZERO_TOL * scale:
            res[(rn, cn)] = (diff / scale, True)
        else:
            res[(rn, cn)] = (diff / nref, False)
    return res


def entry_violations(F, J, rel_tol=REL_TOL, zero_tol=ZERO_TOL):
    """Entries with ``|F - J| > rel_tol |J| + zero_tol max|J[row]|``.

    The per-block Frobenius norm alone is blind to small entries next to large ones
    (``F_rv`` holds 1.9e-7 rad/m beside the -1 of ``h' = -v_D``: moving the former to
    the wrong column changes the block norm by 3e-7 only), so each entry is held to its
    own relative tolerance as well, with an absolute floor scaled by its row.
    """
    tol = rel_tol * np.abs(J) + zero_tol * np.abs(J).max(axis=1, keepdims=True)
    bad = np.argwhere(np.abs(F - J) > tol)
    names = [f"{b}[{k}]" for b, s in BLOCKS.items() for k in range(s.stop - s.start)]
    return [f"{names[i]},{names[j]}: F {F[i, j]:.6e} vs J {J[i, j]:.6e}" for i, j in bad]


def assert_blocks_match(F, J, rel_tol=REL_TOL, zero_tol=ZERO_TOL):
    bad = []
    for key, (err, is_zero) in block_errors(F, J).items():
        tol = zero_tol if is_zero else rel_tol
        if not err <= tol:
            bad.append(f"{key}: {'abs/scale' if is_zero else 'rel'} error {err:.2e} > {tol:.0e}")
    bad += entry_violations(F, J, rel_tol, zero_tol)
    assert not bad, "; ".join(bad)


# --------------------------------------------------------------------------------------
# F against the Jacobian of the mechanization
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(STATES))
def test_F_blocks_match_complex_step_jacobian(name):
    state = STATES[name]()
    r, v, C, f_b, _ = state
    J = jacobian_complex_step(lambda x: err_dot(x, state))
    F = em.F_matrix(r, v, C, f_b)
    assert_blocks_match(F, J)


@pytest.mark.parametrize("name", ["rest-34N", "moving-60S"])
def test_F_blocks_match_with_measured_gravity(name):
    """g given as a number: nav_rhs uses it as a constant, F has no gravity gradient."""
    g = 9.7953
    state = rest_state(34.0, g=g) if name.startswith("rest") else STATES[name]()
    r, v, C, f_b, _ = state
    J = jacobian_complex_step(lambda x: err_dot(x, state, g=g))
    F = em.F_matrix(r, v, C, f_b, g=g)
    assert_blocks_match(F, J)
    F_normal = em.F_matrix(r, v, C, f_b)
    np.testing.assert_array_equal(F[:2], F_normal[:2])
    dg_dL, dg_dh = earth.gravity_derivatives(r[1], r[2])
    np.testing.assert_allclose(F_normal[5, 1:3] - F[5, 1:3], [dg_dL, dg_dh], rtol=1e-6)


@pytest.mark.parametrize("name", ["rest-60S", "moving-34N"])
def test_F_blocks_match_central_differences_exact_rotation(name):
    """Independent of complex arithmetic and of the linear attitude perturbation."""
    state = STATES[name]()
    r, v, C, f_b, _ = state
    J = jacobian_central(lambda x: err_dot(x, state, exact_rotation=True))
    F = em.F_matrix(r, v, C, f_b)
    assert_blocks_match(F, J, rel_tol=REL_TOL, zero_tol=1e-10)  # round-off ~ 0.3 eps_mach / 1e-5


def test_complex_step_is_not_trivially_zero():
    """Guard against a Jacobian that passes because the imaginary part was dropped."""
    state = STATES["moving-34N"]()
    J = jacobian_complex_step(lambda x: err_dot(x, state))
    assert np.count_nonzero(J) > 40
    assert np.linalg.norm(J[em.DV, em.EPS]) > 1.0


# --------------------------------------------------------------------------------------
# at-rest reductions (method.md section 3)
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("lat_deg", [34.0, -60.0])
def test_rest_reductions(lat_deg):
    r, v, C, f_b, _ = rest_state(lat_deg)
    lat = r[1]
    M, N = earth.radii(lat)
    W = earth.OMEGA_E
    Wn, Wd = W * np.cos(lat), -W * np.sin(lat)
    F = em.F_matrix(r, v, C, f_b)

    np.testing.assert_array_equal(F[em.DR, em.DR], np.zeros((3, 3)))
    F_rv = np.array([[0, 1 / ((N + H) * np.cos(lat)), 0], [1 / (M + H), 0, 0], [0, 0, -1]])
    np.testing.assert_allclose(F[em.DR, em.DV], F_rv, rtol=1e-15, atol=0)

    F_vr = F[em.DV, em.DR]
    np.testing.assert_array_equal(F_vr[:2], np.zeros((2, 3)))
    dg_dL, dg_dh = earth.gravity_derivatives(lat, H)  # independent central differences
    np.testing.assert_allclose(F_vr[2], [0.0, dg_dL, dg_dh], rtol=1e-6)
    assert abs(F_vr[2, 2] + 2 * earth.gravity(lat, H) / earth.R_E) < 0.01 * abs(F_vr[2, 2])

    F_vv = np.array([[0, 2 * Wd, 0], [-2 * Wd, 0, 2 * Wn], [0, -2 * Wn, 0]])
    np.testing.assert_allclose(F[em.DV, em.DV], F_vv, rtol=1e-15, atol=1e-20)
    np.testing.assert_allclose(F[em.DV, em.DV], -2 * skew(earth.omega_ie_n(lat)), rtol=1e-15, atol=1e-20)

    F_ev = np.array([[0, 1 / (N + H), 0], [-1 / (M + H), 0, 0], [0, -np.tan(lat) / (N + H), 0]])
    np.testing.assert_allclose(F[em.EPS, em.DV], F_ev, rtol=1e-15, atol=0)

    F_er = F[em.EPS, em.DR]
    np.testing.assert_array_equal(F_er[:, 0], np.zeros(3))
    np.testing.assert_allclose(F_er[:, 1], [Wd, 0.0, -Wn], rtol=1e-15, atol=1e-25)
    np.testing.assert_array_equal(F_er[:, 2], np.zeros(3))
    # the paper's F_er32 typo (+W_n) would give the opposite sign
    assert F_er[2, 1] < 0.0

    fn = C @ f_b
    np.testing.assert_allclose(fn, [0, 0, -earth.gravity(lat, H)], atol=1e-12)
    np.testing.assert_allclose(F[em.DV, em.EPS], skew(fn), rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(F[em.EPS, em.EPS], -skew(earth.omega_ie_n(lat)), rtol=1e-15, atol=1e-22)
    np.testing.assert_array_equal(F[em.DV, em.BA], C)
    np.testing.assert_array_equal(F[em.EPS, em.BG], -C)
    np.testing.assert_array_equal(F[9:, :], np.zeros((6, 15)))


def test_measured_gravity_removes_gravity_gradient():
    r, v, C, f_b, _ = rest_state(34.0, g=9.7953)
    F = em.F_matrix(r, v, C, f_b, g=9.7953)
    np.testing.assert_array_equal(F[em.DV, em.DR], np.zeros((3, 3)))


@pytest.mark.parametrize("lat_deg", [34.0, -60.0])
def test_nav_rhs_at_rest_is_stationary(lat_deg):
    r, v, C, f_b, w_b = rest_state(lat_deg)
    rd, vd, Cd = em.nav_rhs(r, v, C, f_b, w_b)
    np.testing.assert_array_equal(rd, np.zeros(3))
    np.testing.assert_allclose(vd, 0.0, atol=1e-14)
    np.testing.assert_allclose(Cd, 0.0, atol=1e-19)


def test_nav_rhs_position_rates():
    r, v, C, f_b, w_b = moving_state(34.0)
    M, N = earth.radii(r[1])
    rd, _, _ = em.nav_rhs(r, v, C, f_b, w_b)
    np.testing.assert_allclose(rd, [v[1] / ((N + H) * np.cos(r[1])), v[0] / (M + H), -v[2]], rtol=1e-15)


# --------------------------------------------------------------------------------------
# G, Gauss-Markov rows, 6-state model
# --------------------------------------------------------------------------------------
def test_G_matrix_structure():
    C = euler_to_dcm(0.1, -0.2, 2.0)
    G = em.G_matrix(C)
    assert G.shape == (15, 12)
    expected = np.zeros((15, 12))
    expected[em.DV, em.NA] = C
    expected[em.EPS, em.NG] = -C
    expected[em.BA, em.WBA] = np.eye(3)
    expected[em.BG, em.WBG] = np.eye(3)
    np.testing.assert_array_equal(G, expected)
    # the bias rows are NOT driven by the white sensor noise (the paper's eq. 16 is)
    np.testing.assert_array_equal(G[9:, :6], np.zeros((6, 6)))
    # the noise enters exactly as the bias does (same columns of F)
    r, v, C, f_b, _ = rest_state(34.0)
    G = em.G_matrix(C)
    F = em.F_matrix(r, v, C, f_b)
    np.testing.assert_array_equal(G[:9, em.NA], F[:9, em.BA])
    np.testing.assert_array_equal(G[:9, em.NG], F[:9, em.BG])


def test_gauss_markov_rows():
    r, v, C, f_b, _ = rest_state(34.0)
    F = em.F_matrix(r, v, C, f_b, accel_tau=300.0, gyro_tau=[100.0, 200.0, np.inf])
    np.testing.assert_array_equal(np.diag(F)[em.BA], [-1 / 300.0] * 3)
    np.testing.assert_array_equal(np.diag(F)[em.BG], [-1 / 100.0, -1 / 200.0, 0.0])
    F0 = em.F_matrix(r, v, C, f_b)
    D = F - F0
    D[np.arange(9, 15), np.arange(9, 15)] = 0.0
    np.testing.assert_array_equal(D, np.zeros((15, 15)))
    with pytest.raises(ValueError):
        em.F_matrix(r, v, C, f_b, accel_tau=0.0)
    Phi, _ = em.van_loan(F, em.G_matrix(C), np.zeros(12), 0.1)
    np.testing.assert_allclose(np.diag(Phi)[em.BA], np.exp(-0.1 / 300.0), rtol=1e-14)


@pytest.mark.parametrize("name", ["rest-34N", "moving-60S"])
def test_six_state_model(name):
    r, v, C, f_b, _ = STATES[name]()
    F = em.F_matrix(r, v, C, f_b)
    F6 = em.F6_matrix(r, v, C, f_b)
    B6 = em.B6_matrix(C)
    assert F6.shape == (6, 6) and B6.shape == (6, 6)
    sub = np.r_[3:9]
    np.testing.assert_array_equal(F6, F[np.ix_(sub, sub)])
    np.testing.assert_array_equal(B6[em.DV6, :3], F[em.DV, em.BA])
    np.testing.assert_array_equal(B6[em.EPS6, 3:], F[em.EPS, em.BG])
    np.testing.assert_array_equal(B6[em.DV6, 3:], np.zeros((3, 3)))
    np.testing.assert_array_equal(B6[em.EPS6, :3], np.zeros((3, 3)))
    if name.startswith("rest"):
        w_ie = earth.omega_ie_n(r[1])
        np.testing.assert_allclose(F6[em.DV6, em.DV6], -2 * skew(w_ie), rtol=1e-15, atol=1e-20)
        np.testing.assert_allclose(F6[em.EPS6, em.EPS6], -skew(w_ie), rtol=1e-15, atol=1e-22)
        np.testing.assert_allclose(F6[em.DV6, em.EPS6], skew(C @ f_b), rtol=1e-15, atol=1e-15)


# --------------------------------------------------------------------------------------
# discretization
# --------------------------------------------------------------------------------------
def tactical_qc():
    """Paper/tactical IMU: VRW 10 ug/rtHz, ARW 0.005 deg/rth, small bias random walks."""
    qa = (10e-6 * 9.80665) ** 2
    qg = (0.005 * DEG / 60.0) ** 2
    return np.array([qa] * 3 + [qg] * 3 + [(1e-7) ** 2] * 3 + [(1e-9) ** 2] * 3)


def mems_qc():
    qa = (70e-6 * 9.80665) ** 2
    qg = (0.2 * DEG / 60.0) ** 2
    return np.array([qa] * 3 + [qg] * 3 + [(1e-5) ** 2] * 3 + [(1e-6) ** 2] * 3)


def disc_case(name):
    """(F, G) at rest, on a turntable turning at 18 deg/s, and in a vehicle turn."""
    lat = 34.35 * DEG
    g = earth.gravity(lat, H)
    r = np.array([LON, lat, H])
    C = euler_to_dcm(2.0 * DEG, -1.5 * DEG, 45.0 * DEG)
    if name == "rest":
        v = np.zeros(3)
        fn = np.array([0.0, 0.0, -g])
    elif name == "turntable":  # two-position: 18 deg/s yaw about the IMU, mid-turn
        C = euler_to_dcm(2.0 * DEG, -1.5 * DEG, 135.0 * DEG)
        v = np.zeros(3)
        fn = np.array([0.0, 0.0, -g])
    else:  # vehicle turning at 18 deg/s at 18 m/s: centripetal 5.7 m/s^2
        v = np.array([15.0, 10.0, 0.0])
        fn = np.array([0.0, 0.0, -g]) + np.cross([0.0, 0.0, 18.0 * DEG], v)
    F = em.F_matrix(r, v, C, C.T @ fn)
    return F, em.G_matrix(C)


def rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


@pytest.mark.parametrize("qc", ["tactical", "mems"])
@pytest.mark.parametrize("dt", [0.02, 0.1])
@pytest.mark.parametrize("case", ["rest", "turntable", "vehicle-turn"])
def test_discretize_agrees_with_van_loan(case, dt, qc):
    F, G = disc_case(case)
    Qc = tactical_qc() if qc == "tactical" else mems_qc()
    Phi0, Qd0 = em.van_loan(F, G, Qc, dt)
    Phi1, Qd1 = em.discretize(F, G @ np.diag(Qc) @ G.T, dt)
    assert rel(Phi1, Phi0) < 1e-10
    assert rel(Qd1, Qd0) < 1e-10


def test_discretize_order_converges_and_out_buffers():
    F, G = disc_case("vehicle-turn")
    Qc = tactical_qc()
    Q = G @ np.diag(Qc) @ G.T
    Phi0, Qd0 = em.van_loan(F, G, Qc, 0.1)
    errs = [rel(em.discretize(F, Q, 0.1, order=k)[1], Qd0) for k in (1, 2, 3, 4, 5)]
    assert all(b < a for a, b in zip(errs, errs[1:]))
    out = (np.full((15, 15), np.nan), np.full((15, 15), np.nan))
    Phi, Qd = em.discretize(F, Q, 0.1, out=out)
    assert Phi is out[0] and Qd is out[1]
    Phi2, Qd2 = em.discretize(F, Q, 0.1)
    np.testing.assert_array_equal(Phi, Phi2)
    np.testing.assert_array_equal(Qd, Qd2)
    with pytest.raises(ValueError):
        em.discretize(F, Q, 0.1, order=0)


def test_van_loan_matches_expm_for_phi_and_qd_by_quadrature():
    """Van Loan's Qd against a direct quadrature of int e^{Fs} Q e^{F^T s} ds."""
    from scipy.linalg import expm

    F, G = disc_case("vehicle-turn")
    Qc = tactical_qc()
    Q = G @ np.diag(Qc) @ G.T
    dt = 0.1
    Phi, Qd = em.van_loan(F, G, Qc, dt)
    np.testing.assert_allclose(Phi, expm(F * dt), rtol=0, atol=1e-14)
    s, w = np.polynomial.legendre.leggauss(12)
    s = 0.5 * dt * (s + 1.0)
    Qq = sum(wi * 0.5 * dt * expm(F * si) @ Q @ expm(F * si).T for si, wi in zip(s, w))
    assert rel(Qd, Qq) < 1e-12


@pytest.mark.parametrize("case", ["rest", "vehicle-turn"])
@pytest.mark.parametrize("method", ["van_loan", "discretize"])
def test_qd_symmetric_psd(case, method):
    F, G = disc_case(case)
    Qc = mems_qc()
    if method == "van_loan":
        _, Qd = em.van_loan(F, G, Qc, 0.1)
    else:
        _, Qd = em.discretize(F, G @ np.diag(Qc) @ G.T, 0.1)
    np.testing.assert_array_equal(Qd, Qd.T)
    d = np.sqrt(np.diag(Qd))
    assert np.all(d > 0)
    corr = Qd / np.outer(d, d)  # scale-free: the dr variances are 1e-20 of the dv ones
    assert np.linalg.eigvalsh(corr).min() > -1e-10


@pytest.mark.parametrize("method", ["van_loan", "discretize"])
def test_constant_bias_rows_stay_identity(method):
    F, G = disc_case("vehicle-turn")
    Qc = tactical_qc()
    Qc[6:] = 0.0  # random constants
    if method == "van_loan":
        Phi, Qd = em.van_loan(F, G, Qc, 0.1)
    else:
        Phi, Qd = em.discretize(F, G @ np.diag(Qc) @ G.T, 0.1)
    expected = np.zeros((6, 15))
    expected[:, 9:] = np.eye(6)
    np.testing.assert_allclose(Phi[9:], expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(Qd[9:], 0.0, atol=1e-30)
    np.testing.assert_allclose(Qd[:, 9:], 0.0, atol=1e-30)
    # and the biases do feed the navigation errors: Phi[dv, ba] ~ C dt
    C = G[em.DV, em.NA]
    np.testing.assert_allclose(Phi[em.DV, em.BA], C * 0.1, rtol=1e-3, atol=1e-6)
