import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aligner import kalman


def _random_spd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T + n * np.eye(n))


def test_joseph_update_matches_textbook():
    rng = np.random.default_rng(1)
    n, m = 6, 3
    P = _random_spd(rng, n)
    H = rng.normal(size=(m, n))
    R = _random_spd(rng, m, 0.1)
    x = rng.normal(size=n)
    y = rng.normal(size=m)
    x1, P1, c = kalman.correct(x, P, y, H, R)
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    assert np.allclose(x1, x + K @ y, atol=1e-12)
    assert np.allclose(P1, (np.eye(n) - K @ H) @ P, atol=1e-10)
    assert c.accepted and np.isclose(c.nis, y @ np.linalg.solve(S, y))


def test_gate_rejects_outlier_and_keeps_state():
    P = np.eye(2)
    H = np.eye(2)
    R = 0.01 * np.eye(2)
    x, P1, c = kalman.correct(np.zeros(2), P, np.array([50.0, 0.0]), H, R, gate=kalman.chi2_gate(2))
    assert not c.accepted and np.all(x == 0) and P1 is P


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 10_000))
def test_covariance_stays_symmetric_positive_definite(seed):
    rng = np.random.default_rng(seed)
    n = 15
    P = _random_spd(rng, n, 1e-2)
    for _ in range(30):
        Phi = np.eye(n) + 0.05 * rng.normal(size=(n, n))
        Q = _random_spd(rng, n, 1e-6)
        P = kalman.predict_cov(P, Phi, Q)
        m = rng.integers(1, 7)
        H = rng.normal(size=(m, n))
        R = _random_spd(rng, m, 10.0 ** rng.uniform(-12, 0))
        _, P, _ = kalman.correct(np.zeros(n), P, rng.normal(size=m), H, R)
        assert np.allclose(P, P.T, atol=0)
        assert np.linalg.eigvalsh(P).min() > 0


def test_an_indefinite_innovation_covariance_is_refused_not_used():
    P = np.diag([1.0, 1.0])
    H = np.eye(2)
    R = np.diag([-3.0, 1.0])  # S = P + R has a negative eigenvalue
    x, P1, c = kalman.correct(np.zeros(2), P, np.array([1.0, 0.0]), H, R)
    assert not c.accepted and c.nis == float("inf") and P1 is P and np.all(x == 0)


def test_expanded_joseph_form_is_the_textbook_joseph_form_on_ill_conditioned_covariances():
    # the update is evaluated as A - (A H^T - K R) K^T with A = (I - K H) P; written out,
    # (I - K H) P (I - K H)^T + K R K^T, on covariances spanning 14 decades (a stationary
    # alignment's: tilt of 1e-10 rad^2 beside an unobservable bias of 1e-4)
    rng = np.random.default_rng(7)
    for _ in range(20):
        n, m = 15, int(rng.integers(1, 7))
        Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
        P = Q @ np.diag(10.0 ** rng.uniform(-14, 0, n)) @ Q.T
        P = 0.5 * (P + P.T)
        H = np.zeros((m, n))
        H[np.arange(m), rng.choice(n, m, replace=False)] = 1.0
        R = np.diag(10.0 ** rng.uniform(-12, -2, m))
        _, P1, c = kalman.correct(np.zeros(n), P, rng.normal(size=m), H, R)
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        IKH = np.eye(n) - K @ H
        ref = IKH @ P @ IKH.T + K @ R @ K.T
        assert c.accepted
        assert np.max(np.abs(P1 - 0.5 * (ref + ref.T))) <= 1e-9 * np.max(np.abs(P))


def _spd(rng, n):
    A = rng.normal(size=(n, n))
    return A @ A.T + n * np.eye(n)


def test_two_filters_stacked_block_diagonally_step_as_each_alone():
    """The proposed method steps its 15-state audit and its 6-state filter as one
    block-diagonal covariance: each block must come out as its own filter would, the
    zero blocks must stay exactly zero, and ``nis_rows`` must give the first filter's
    NIS and degrees of freedom."""
    rng = np.random.default_rng(4)
    n1, n2, m1, m2 = 15, 6, 6, 3
    P1, P2 = _spd(rng, n1), _spd(rng, n2)
    F1, F2 = np.eye(n1) + 0.01 * rng.normal(size=(n1, n1)), np.eye(n2) + 0.01 * rng.normal(size=(n2, n2))
    Q1, Q2 = 0.1 * _spd(rng, n1), 0.1 * _spd(rng, n2)
    H1, H2 = rng.normal(size=(m1, n1)), rng.normal(size=(m2, n2))
    R1, R2 = _spd(rng, m1), _spd(rng, m2)
    y1, y2 = rng.normal(size=m1), rng.normal(size=m2)

    def bd(a, b):
        out = np.zeros((a.shape[0] + b.shape[0], a.shape[1] + b.shape[1]))
        out[:a.shape[0], :a.shape[1]] = a
        out[a.shape[0]:, a.shape[1]:] = b
        return out

    P = kalman.predict_cov(bd(P1, P2), bd(F1, F2), bd(Q1, Q2))
    x, P, c = kalman.correct(np.zeros(n1 + n2), P, np.concatenate([y1, y2]), bd(H1, H2), bd(R1, R2), nis_rows=m1)
    xa, Pa, ca = kalman.correct(np.zeros(n1), kalman.predict_cov(P1, F1, Q1), y1, H1, R1)
    xb, Pb, _ = kalman.correct(np.zeros(n2), kalman.predict_cov(P2, F2, Q2), y2, H2, R2)
    np.testing.assert_allclose(P[:n1, :n1], Pa, rtol=1e-12, atol=0)
    np.testing.assert_allclose(P[n1:, n1:], Pb, rtol=1e-12, atol=0)
    assert not P[:n1, n1:].any() and not P[n1:, :n1].any()
    np.testing.assert_allclose(x, np.concatenate([xa, xb]), rtol=1e-12, atol=1e-15)
    assert c.dof == m1 and ca.dof == m1
    assert abs(c.nis - ca.nis) <= 1e-12 * ca.nis
    # without nis_rows the NIS is the sum of both filters' (the blocks are independent)
    _, _, c_all = kalman.correct(np.zeros(n1 + n2), bd(Pa, Pb), np.concatenate([y1, y2]), bd(H1, H2), bd(R1, R2))
    _, _, c1 = kalman.correct(np.zeros(n1), Pa, y1, H1, R1)
    _, _, c2 = kalman.correct(np.zeros(n2), Pb, y2, H2, R2)
    assert c_all.dof == m1 + m2 and abs(c_all.nis - (c1.nis + c2.nis)) <= 1e-12 * c_all.nis


def test_nis_parts_sum_to_the_nis_and_each_group_to_its_dof():
    """Each row's share y_i (S^-1 y)_i: they sum to the NIS, and a group's shares average
    its number of rows when y ~ N(0, S), whatever the correlations between groups."""
    rng = np.random.default_rng(5)
    n, m = 6, 5
    A = rng.normal(size=(n, n))
    P = A @ A.T + np.eye(n)
    H = rng.normal(size=(m, n))
    R = np.diag(rng.uniform(0.5, 2.0, m))
    S = H @ P @ H.T + R
    L = np.linalg.cholesky(S)
    shares = []
    for _ in range(4000):
        y = L @ rng.normal(size=m)
        _, _, c = kalman.correct(np.zeros(n), P, y, H, R)
        assert c.parts.sum() == pytest.approx(c.nis, rel=1e-12)
        shares.append([c.parts[:2].sum(), c.parts[2:].sum()])
    mean = np.mean(shares, axis=0)
    se = np.std(shares, axis=0) / np.sqrt(len(shares))
    assert np.all(np.abs(mean - [2.0, 3.0]) < 4 * se), (mean, se)
