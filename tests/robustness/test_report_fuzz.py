"""Fuzzing the alignment report (issue 19, "never a traceback"): rank-deficient and
semidefinite covariances, degenerate bases (zero rows, duplicated directions), huge and
tiny scales and absurd sites go into :func:`aligner.observability.report`; no exception
comes out, and every number it prints is finite (a value it cannot give is None).
Non-finite input is refused with :class:`aligner.errors.NumericalError`, which the session
turns into status ``failed`` with its own exit code."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from aligner import units as u
from aligner.attitude import euler_to_dcm
from aligner.coarse import CoarseResult, heading_check
from aligner.earth import omega_ie_n
from aligner.errors import NumericalError
from aligner.observability import report, trading_directions, unobservable_basis

FUZZ = settings(derandomize=True, max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _coarse(C, source):
    hc = heading_check(0.5, 30.0, 3 * u.DPH, 0.005 * u.ARW_DEG_RTH)
    return CoarseResult(C, source, np.array([1e-3, 1e-3, 0.1 if source != "none" else np.inf]), "analytic", hc)


def _report(C, b_a, b_g, P, prior, source, lat, mag=False):
    return report(C_b_n=C, b_a=b_a, b_g=b_g, P=P, prior=prior, coarse=_coarse(C, source),
                  gravity_sigma=30 * u.UG, mag_sigma=np.deg2rad(1.0) if mag else None,
                  mag_tilt=(0.5, -0.3) if mag else None, method="conventional", phase="done", t=100.0,
                  n_samples=1000, duration=100.0, fine_rest_s=70.0, warnings=[], detector=None, nis=1.0,
                  w_ie_n=omega_ie_n(lat))


def _assert_finite_or_none(est):
    for x in est.euler:
        assert x is None or np.isfinite(x)
    assert np.all(np.isfinite(est.euler_sigma[:2]))
    assert (est.euler[2] is None) or np.isfinite(est.euler_sigma[2])
    assert np.all(np.isfinite(est.C_b_n)) and np.all(np.isfinite(est.P))
    for a in est.accel_bias + est.gyro_bias:
        assert a.value is None or np.isfinite(a.value)
        assert np.isfinite(a.sigma) and a.sigma >= 0


scale = st.floats(min_value=-12.0, max_value=6.0)  # log10 of a scale


@st.composite
def cases(draw):
    """A covariance of 15 states from a random factor of random rank, with rows zeroed,
    directions duplicated and scales from 1e-12 to 1e6 of the prior's, at any site."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    lat = np.deg2rad(draw(st.sampled_from([0.0, 1e-9, 34.35, 60.0, 85.0, 89.9, -89.9, 90.0, -45.0])))
    rpy = np.deg2rad([draw(st.floats(-20, 20)), draw(st.floats(-20, 20)), draw(st.floats(-180, 180))])
    C = euler_to_dcm(*rpy)
    prior = np.concatenate([np.full(3, 1e-7), np.full(3, 0.01), [1e-3, 1e-3, 1.0],
                            np.full(3, 10 ** draw(st.floats(-6, -1))), np.full(3, 10 ** draw(st.floats(-9, -4)))])
    rank = draw(st.integers(0, 15))
    A = rng.standard_normal((15, rank)) * prior[:, None]
    kind = draw(st.sampled_from(["factor", "zero_rows", "duplicate", "scaled", "prior", "zero", "prior_like"]))
    if kind == "zero_rows":
        A[rng.choice(15, size=rng.integers(1, 15), replace=False)] = 0.0
    elif kind == "duplicate" and rank >= 2:
        A[:, 1] = A[:, 0] * (1 + 1e-15)
    P = A @ A.T
    if kind == "scaled":
        s = 10 ** draw(scale)
        P = P * s * s
    elif kind == "prior":
        P = np.diag(prior**2)
    elif kind == "zero":
        P = np.zeros((15, 15))
    elif kind == "prior_like":
        # the prior exactly on six directions (the unobservable ones), nothing elsewhere:
        # a basis of six degenerate eigenvalues
        Q, _ = np.linalg.qr(rng.standard_normal((9, 6)))
        P = np.zeros((15, 15))
        P[6:15, 6:15] = (Q @ Q.T) * np.outer(prior[6:15], prior[6:15])
    b_a = rng.standard_normal(3) * prior[9:12] * 10 ** draw(st.floats(-3, 3))
    b_g = rng.standard_normal(3) * prior[12:15] * 10 ** draw(st.floats(-3, 3))
    source = draw(st.sampled_from(["gyrocompass", "none", "magnetometer", "reference"]))
    return C, b_a, b_g, P, prior, source, lat


@FUZZ
@given(cases())
def test_the_report_never_raises_on_finite_input_and_prints_finite_numbers(case):
    C, b_a, b_g, P, prior, source, lat = case
    est = _report(C, b_a, b_g, P, prior, source, lat, mag=source == "magnetometer")
    _assert_finite_or_none(est)
    assert 0 <= est.unobservable_dims <= 9


@FUZZ
@given(st.integers(0, 2**32 - 1), st.integers(1, 9))
def test_trading_directions_depend_on_the_span_only(seed, k):
    # the basis eigh returns for a repeated eigenvalue is arbitrary: the chosen
    # combinations, and the projection they define, must not be
    rng = np.random.default_rng(seed)
    V, _ = np.linalg.qr(rng.standard_normal((9, k)))
    if k >= 2:
        V[:, 0] = np.r_[1.0, 0, 0, np.zeros(6)]  # a pure-attitude direction in the span
        V, _ = np.linalg.qr(V)
    R, _ = np.linalg.qr(rng.standard_normal((k, k)))
    A, B = trading_directions(V), trading_directions(V @ R)
    assert A.shape == B.shape
    assert np.allclose(A @ A.T, B @ B.T, atol=1e-9)
    Vb = A[3:, :]
    assert np.all(np.linalg.eigvalsh(Vb.T @ Vb) > 0.2 - 1e-12) if A.shape[1] else True


def test_a_basis_of_six_degenerate_directions_with_a_pure_attitude_one_is_reported():
    # six unobservable directions (the data saw nothing of them) whose span holds a pure
    # attitude direction: picked column by column their bias parts were dependent and
    # inv(Vb^T Vb) raised "Singular matrix"
    rng = np.random.default_rng(3)
    prior = np.concatenate([np.full(3, 1e-7), np.full(3, 0.01), [1e-3, 1e-3, 1.0], np.full(3, 50 * u.UG),
                            np.full(3, 0.01 * u.DPH)])
    Q = np.zeros((9, 6))
    Q[2, 0] = 1.0  # heading alone
    Q[3:9, 1:6] = np.linalg.qr(rng.standard_normal((6, 5)))[0]
    Q = Q @ np.linalg.qr(rng.standard_normal((6, 6)))[0]  # mixed, as eigh may return them
    V, lam = unobservable_basis(np.pad((Q @ Q.T) * np.outer(prior[6:15], prior[6:15]) * (1 - 1e-9), ((6, 0), (6, 0))),
                                prior)
    assert V.shape[1] == 6
    # the case that failed: a mixed basis of the span, picked column by column by its bias
    # part, gives six dependent columns (which mix eigh returns for a degenerate span is
    # LAPACK's: the basis the report gets may be another, so the case is shown on Q)
    naive = Q[3:, (Q[3:] ** 2).sum(axis=0) > 0.2]
    assert naive.shape[1] == 6 and np.linalg.matrix_rank(naive.T @ naive, tol=1e-8) < 6
    P = np.zeros((15, 15))
    P[6:15, 6:15] = (Q @ Q.T) * np.outer(prior[6:15], prior[6:15])
    est = _report(euler_to_dcm(0.01, -0.02, 0.7), np.full(3, 10 * u.UG), np.full(3, 0.002 * u.DPH), P, prior,
                  "gyrocompass", np.deg2rad(34.35))
    _assert_finite_or_none(est)
    assert est.unobservable_dims == 5


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_input_is_a_numerical_error_not_a_traceback(bad):
    prior = np.concatenate([np.full(3, 1e-7), np.full(3, 0.01), [1e-3, 1e-3, 1.0], np.full(3, 1e-4), np.full(3, 1e-7)])
    P = np.diag(prior**2)
    P[9, 9] = bad
    with pytest.raises(NumericalError):
        _report(np.eye(3), np.zeros(3), np.zeros(3), P, prior, "gyrocompass", 0.6)
