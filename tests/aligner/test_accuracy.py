"""Accuracy of both fine-alignment methods on the reference scenarios (issue 2), over
five seeds each, against the limits of method.md sections 8-9."""

import numpy as np
import pytest

from aligner import units as u
from _runs import SEEDS, errors, euler_error, run, single_position_prediction

pytestmark = pytest.mark.slow

METHODS = ["conventional", "proposed"]
Z_MAX = 3.5


@pytest.mark.parametrize("method", METHODS)
def test_paper_bias_errors_scale_with_their_sigmas(method):
    z = []
    for seed in SEEDS:
        est, tr, _ = run("paper", method, seed, measured_gravity=True)
        _, ba, bg = errors(est, tr)
        z += [ba[i] / est.accel_bias[i].sigma for i in range(3)] + [bg[i] / est.gyro_bias[i].sigma for i in range(3)]
    rms = float(np.sqrt(np.mean(np.square(z))))
    assert 0.6 <= rms <= 1.5, rms  # 30 values: the RMS of unit normals lies there with >99% probability


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", SEEDS)
def test_paper_biases_within_three_sigma_at_the_noise_limit(method, seed):
    # the paper's setting: reference attitude (truth, sigma 1e-5 deg), zero velocity,
    # known position; a measured local gravity (else the normal-gravity model's 30
    # micro-g floor would dominate the vertical accelerometer bias)
    est, tr, sc = run("paper", method, seed, measured_gravity=True)
    _, ba, bg = errors(est, tr)
    T = sc.duration_s
    lim_a = sc.errors.vrw / np.sqrt(T)
    lim_g = sc.errors.arw / np.sqrt(T)
    for i in range(3):
        a, g = est.accel_bias[i], est.gyro_bias[i]
        assert a.observable and g.observable
        # 3.5 rather than 3 sigma per value: with 30 values per method over these seeds a
        # consistent estimator passes 3 sigma only about 92% of the time (seed 0's
        # accelerometer x is at 3.08 sigma; over 20 seeds the z-scores have RMS 0.99-1.09
        # and means within +-0.35). Consistency itself is tested below and by NEES.
        assert abs(ba[i]) <= Z_MAX * a.sigma, (i, ba[i] / u.UG, a.sigma / u.UG)
        assert abs(bg[i]) <= Z_MAX * g.sigma, (i, bg[i] / u.DPH, g.sigma / u.DPH)
        assert 0.5 * lim_a <= a.sigma <= 2.0 * lim_a, (i, a.sigma / u.UG, lim_a / u.UG)
        assert 0.5 * lim_g <= g.sigma <= 2.0 * lim_g, (i, g.sigma / u.DPH, lim_g / u.DPH)
    assert est.heading_source == "reference"


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", SEEDS)
def test_self_tactical_matches_the_single_position_prediction(method, seed):
    est, tr, _ = run("self-tactical", method, seed)
    eps, _, _ = errors(est, tr)
    lin, exact = single_position_prediction(tr)
    tol = np.maximum(0.1 * np.abs(lin[:2]), np.deg2rad(0.002))
    assert np.all(np.abs(eps[:2] - lin[:2]) <= tol), np.rad2deg([eps, lin])
    # heading: about 11 deg here, no single-position filter removes it
    assert abs(eps[2] - lin[2]) <= 0.1 * abs(lin[2]), np.rad2deg([eps[2], lin[2]])
    assert abs(eps[2] - exact) <= 0.1 * abs(exact)
    # the heading sigma is the gyro prior against Earth rate, and covers the error
    assert est.euler_sigma[2] > abs(euler_error(est, tr)[2])
    for i in (0, 1):
        assert est.accel_bias[i].value is None and not est.accel_bias[i].observable
        assert est.gyro_bias[i].value is None and not est.gyro_bias[i].observable
    assert est.unobservable_dims == 3


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", SEEDS)
def test_two_position_observes_everything(method, seed):
    est, tr, _ = run("two-position", method, seed)
    _, ba, bg = errors(est, tr)
    for i in range(3):
        assert est.accel_bias[i].observable and est.gyro_bias[i].observable
        assert abs(ba[i]) <= 3 * est.accel_bias[i].sigma
        assert abs(bg[i]) <= 3 * est.gyro_bias[i].sigma
    e = euler_error(est, tr)
    assert est.euler_sigma[2] < np.deg2rad(0.5)
    assert abs(e[2]) <= 3 * est.euler_sigma[2], np.rad2deg([e[2], est.euler_sigma[2]])
    assert np.all(np.abs(e[:2]) <= 3 * est.euler_sigma[:2] + np.deg2rad(1e-3))
    # the final attitude is the one after the turn
    assert abs(np.rad2deg(est.euler[2]) % 360 - 225.0) < 1.0


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", SEEDS)
def test_nav_grade_gyrocompass(method, seed):
    est, tr, _ = run("nav-grade", method, seed)
    e = euler_error(est, tr)
    assert est.heading_source == "gyrocompass"
    assert abs(np.rad2deg(e[2])) < 0.05
    assert abs(e[2]) <= 3 * est.euler_sigma[2]


@pytest.mark.parametrize("name", ["mems", "mems-scaled"])
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", SEEDS)
def test_mems_heading_from_the_magnetometer(name, method, seed):
    est, tr, _ = run(name, method, seed)
    e = euler_error(est, tr)
    assert est.heading_source == "magnetometer"
    assert any("cannot see Earth rate" in w for w in est.warnings)
    assert abs(np.rad2deg(e[2])) < 1.0
    _, _, bg = errors(est, tr)
    for i in range(3):
        assert est.gyro_bias[i].observable
        assert abs(bg[i]) <= 3 * est.gyro_bias[i].sigma, (i, bg[i] / u.DPH, est.gyro_bias[i].sigma / u.DPH)
    # level to about the accelerometer bias over g
    lin, _ = single_position_prediction(tr)
    eps, _, _ = errors(est, tr)
    assert np.all(np.abs(eps[:2] - lin[:2]) < np.deg2rad(0.1))


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", SEEDS)
def test_gusty_within_twice_self_tactical(method, seed):
    est, tr, _ = run("gusty", method, seed)
    ref, rtr, _ = run("self-tactical", method, seed)
    e, r = np.abs(euler_error(est, tr)), np.abs(euler_error(ref, rtr))
    assert np.all(e <= 2 * r + np.deg2rad(0.002)), np.rad2deg([e, r])


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", SEEDS)
def test_bumped_flags_the_push_and_reports_the_attitude_after_it(method, seed):
    est, tr, _ = run("bumped", method, seed)
    ev = est.motion_events
    assert len(ev) == 1 and 199.5 <= ev[0].t_start <= 201.0
    assert any("carried through" in w for w in est.warnings)
    ref, rtr, _ = run("self-tactical", method, seed)
    e, r = np.abs(euler_error(est, tr)), np.abs(euler_error(ref, rtr))
    assert np.all(e[:2] <= 2 * r[:2] + np.deg2rad(0.005))
    assert e[2] <= 1.1 * r[2]
    assert abs(np.rad2deg(est.euler[2]) - 50.0) < 12.0  # 45 + 5 deg push, within the gyrocompass limit


@pytest.mark.parametrize("seed", [0, 2])
def test_bumped_conventional_follows_the_heading_that_the_push_reveals(seed):
    """Biases drawn from the prior (seeds 0 and 2 put the first orientation's heading 7
    and 10 deg off): the 5 deg push makes the heading partly observable, and the closed-
    loop estimate then moves by tens of degrees within the new rest. With F frozen at the
    segment's first estimate the filter projected the biases along the wrong axes and
    ran away (heading 31 and 29 deg off at a printed sigma of 0.08, vertical gyro bias
    thousands of deg/h off); it re-linearizes once the estimate is 1 deg away."""
    est, tr, _ = run("bumped", "conventional", seed, randomize=True, measured_gravity=True)
    eps, ba, bg = errors(est, tr)
    sig = np.sqrt(np.diag(est.P))
    z = np.concatenate([eps, ba, bg]) / sig
    assert np.all(np.abs(z[np.isfinite(z)]) < 4.0), np.round(z, 1)
    assert 0.5 < np.rad2deg(est.euler_sigma[2]) < 3.0  # partly observable: 1.4 deg, not 0.08
