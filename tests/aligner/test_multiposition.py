"""Eq. 23's joint solve over two orientations (aligner.multiposition) on constructed,
noise-free rest data with known biases: it returns them, and the attitude, where one
orientation cannot."""

from __future__ import annotations

import numpy as np

from aligner import earth
from aligner.attitude import attitude_error, euler_to_dcm, rot3
from aligner.multiposition import RestModel, joint_solve
from aligner.strapdown import Intervals

LAT = np.deg2rad(34.0)
G = 9.79
T = 0.2
VRW, ARW = 5e-4, 3e-6  # m/s/sqrt(s), rad/sqrt(s)
B_A = np.array([250e-6, -200e-6, -250e-6]) * 9.80665
B_G = np.deg2rad(np.array([2.0, 1.5, 2.5]) / 3600.0)
PRIOR = np.array([1e-7, 1e-7, 1.0] + [0.01] * 3 + [0.02, 0.02, 0.5] + [0.01] * 3 + [1e-4] * 3)


def _intervals(C1, n_rest, turn=None):
    """n_rest rest intervals at C1; with ``turn`` (a body rotation vector) one interval
    of it, then n_rest at the attitude it leads to."""
    g_n, w_ie = np.array([0.0, 0.0, G]), earth.omega_ie_n(LAT)
    rows_f, rows_w, rest = [], [], []

    def rest_rows(C):
        for _ in range(n_rest):
            rows_f.append((C.T @ -g_n + B_A) * T)
            rows_w.append((C.T @ w_ie + B_G) * T)
            rest.append(True)

    rest_rows(C1)
    C2 = None
    if turn is not None:
        # one interval that turns the body by `turn` (the gyros read it with their bias)
        rows_f.append((C1.T @ -g_n + B_A) * T)
        rows_w.append(np.asarray(turn) + B_G * T)
        rest.append(False)
        C2 = rot3(-w_ie * T) @ C1 @ rot3(turn)
        rest_rows(C2)
    K = len(rest)
    z = np.zeros((K, 3))
    iv = Intervals(t_end=T * np.arange(1, K + 1), T=np.full(K, T), alpha=np.array(rows_w), beta=z.copy(),
                   dv_sum=np.array(rows_f), dv_rot=z.copy(), s_tdv=z.copy(), s_thdt=z.copy(), c_con=z.copy(),
                   mag=np.full((K, 3), np.nan), n=np.full(K, 20))
    return iv, np.array(rest), C2


def _model(K):
    return RestModel(lat=LAT, g=G, vrw=VRW, arw=ARW, prior=PRIOR, thin=np.ones(K))


def test_two_orientations_give_the_biases_and_the_attitude():
    C1 = euler_to_dcm(*np.deg2rad([2.0, -1.5, 45.0]))
    iv, rest, C2 = _intervals(C1, 1500, turn=[0.0, 0.0, np.pi / 2])
    e_true = np.deg2rad([0.3, -0.2, 2.0])
    C0 = rot3(-e_true) @ C1  # the solve starts 2 deg off in heading
    C_start, b_a, b_g, cov, C_end = joint_solve(C0, iv, rest, np.zeros(3), 4, _model(len(iv)), tol=1e-10)
    np.testing.assert_allclose(b_a, B_A, rtol=0, atol=2e-7)  # 0.02 micro-g of 2.5 mg
    np.testing.assert_allclose(b_g, B_G, rtol=0, atol=1e-10)  # 2e-5 deg/h of 2 deg/h
    # (the priors' pull: well below an arcsecond)
    assert np.linalg.norm(attitude_error(C_start, C1)) < 2e-6
    assert np.linalg.norm(attitude_error(C_end, C2)) < 2e-6
    sig = np.sqrt(np.diag(cov))
    assert cov.shape == (9, 9) and np.all(sig[6:8] < 0.01 * PRIOR[12:14])  # horizontal gyros pinned


def test_one_orientation_leaves_the_east_gyro_to_its_prior():
    """The contrast: at rest in one orientation the east gyro bias and the heading are
    one combination (method.md section 8), so the solve cannot pin the horizontal gyro
    biases (their sigma stays where the gyro prior and the heading prior, through
    W cos L, put it: about 2e-5 rad/s here); the turn above pins them 100 times better."""
    C1 = euler_to_dcm(*np.deg2rad([2.0, -1.5, 45.0]))
    iv, rest, _ = _intervals(C1, 3001)
    _, _, _, cov, _ = joint_solve(C1, iv, rest, np.zeros(3), 2, _model(len(iv)))
    sig = np.sqrt(np.diag(cov))
    assert np.min(sig[6:8]) > 0.1 * PRIOR[12]
