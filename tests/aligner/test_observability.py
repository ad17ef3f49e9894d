"""The report's honesty when the heading is unknown (issue 19, point 2), its flag on a bias
outside the profile's prior, and the session's consistency gate (point 5)."""

import warnings
from dataclasses import replace

import numpy as np
import pytest

from aligner import units as u
from aligner.attitude import attitude_error, euler_to_dcm
from aligner.coarse import CoarseResult, heading_check
from aligner.configfiles import load_sensor_profile
from aligner.earth import omega_ie_n
from aligner.errors import HeadingUnavailableWarning
from aligner.fine import Aiding, AlignConfig, align
from aligner.kalman import chi2_ppf
from aligner.observability import report
from sim.scenario import load_scenario, simulate

LAT = np.deg2rad(34.35)
W = omega_ie_n(LAT)
PRIOR = np.concatenate([np.full(3, 1e-7), np.full(3, 0.01), [0.03, 0.03, 1.0], np.full(3, 30000 * u.UG),
                        np.full(3, 1800 * u.DPH)])


def _report(C, b_a, b_g, P, source="none", prior=PRIOR):
    hc = heading_check(LAT, 30.0, prior[12], 0.2 * u.ARW_DEG_RTH)
    co = CoarseResult(C, source, np.array([0.03, 0.03, np.inf]), "analytic", hc)
    return report(C_b_n=C, b_a=b_a, b_g=b_g, P=P, prior=prior, coarse=co, gravity_sigma=30 * u.UG, mag_sigma=None,
                  method="proposed", phase="done", t=100.0, n_samples=1, duration=100.0, fine_rest_s=70.0,
                  warnings=[], detector=None, nis=1.0, w_ie_n=W)


def _linear_cov(C, sig_tilt=1e-3, sig_head=1.0, sig_bg=0.05 * u.DPH):
    """A covariance linearized at ``C``: tilt, heading, and gyro biases tied to the
    heading through Earth rate (the tight radial direction the issue measured)."""
    P = np.diag(np.r_[np.full(6, 1e-12), sig_tilt**2, sig_tilt**2, 0.0, np.full(3, (50 * u.UG) ** 2),
                      np.full(3, sig_bg**2)])
    t = np.zeros(15)
    t[8] = 1.0
    t[12:15] = C.T @ np.cross([0.0, 0.0, 1.0], W)  # the gyro bias moves with the heading through Earth rate
    return P + sig_head**2 * np.outer(t, t)


def test_with_no_heading_the_gyro_bias_is_the_circle_whatever_the_linearization_heading():
    # the same data (mean gyro reading, level) linearized at two headings 130 deg apart:
    # the printed gyro biases, their sigmas and the circle must not depend on which
    rng = np.random.default_rng(4)
    C_true = euler_to_dcm(np.deg2rad(3.0), np.deg2rad(-2.0), np.deg2rad(250.0))
    b_true = rng.standard_normal(3) * 3 * u.DPH
    omega_b = C_true.T @ W + b_true
    outs = []
    for yaw in (0.0, 130.0):
        C = euler_to_dcm(np.deg2rad(3.0), np.deg2rad(-2.0), np.deg2rad(yaw))
        est = _report(C, np.zeros(3), omega_b - C.T @ W, _linear_cov(C))
        assert est.euler[2] is None
        outs.append(est)
        circ = est.raw["gyro_bias_circle"]
        # the truth lies on the circle: radius W cos L about the centre, normal to down
        r = b_true - circ["center"]
        assert abs(r @ circ["normal"]) < 1e-3 * u.DPH
        assert abs(np.linalg.norm(r) - circ["radius"]) < 1e-3 * u.DPH
        for i, a in enumerate(est.gyro_bias):
            h = np.sqrt(1.0 - circ["normal"][i] ** 2)  # the axis's horizontal part
            assert a.sigma >= W[0] * h / np.sqrt(2.0) - 1e-12  # never tighter than the circle allows
            if a.value is not None:
                assert abs(a.value - b_true[i]) <= 1.5 * a.sigma + 1e-9
    a0, a1 = ([(x.value, x.sigma) for x in e.gyro_bias] for e in outs)
    assert np.allclose(np.array(a0, dtype=float), np.array(a1, dtype=float), rtol=1e-6, atol=1e-4 * u.DPH)


def test_with_no_heading_a_tactical_gyros_horizontal_biases_are_null():
    prior = PRIOR.copy()
    prior[9:12], prior[12:15] = 500 * u.UG, 3 * u.DPH
    C = euler_to_dcm(0.02, -0.01, np.deg2rad(250.0))
    est = _report(C, np.zeros(3), 0.5 * u.DPH * np.ones(3), _linear_cov(C), prior=prior)
    assert [a.observable for a in est.gyro_bias] == [False, False, True]
    assert all(a.sigma > 8 * u.DPH for a in est.gyro_bias[:2])  # about W cos L / sqrt(2)


def test_a_bias_far_outside_the_prior_is_flagged_and_its_sigma_widened():
    prior = PRIOR.copy()
    prior[9:12] = 500 * u.UG
    C = euler_to_dcm(0.02, -0.01, 0.3)
    P = np.diag(np.r_[np.full(6, 1e-12), 1e-8, 1e-8, 1e-4, np.full(3, (30 * u.UG) ** 2), np.full(3, (1 * u.DPH) ** 2)])
    est = _report(C, np.array([0.0, 0.0, 7091 * u.UG]), np.zeros(3), P, source="gyrocompass", prior=prior)
    z = est.accel_bias[2]
    assert z.observable and abs(z.value / u.UG - 7091) < 1e-6
    inside = _report(C, np.array([0.0, 0.0, 700 * u.UG]), np.zeros(3), P, source="gyrocompass", prior=prior)
    assert not any("prior" in w for w in inside.warnings)
    k = 7091 / 500 / 3  # the prior widened until the estimate is 3 of its sigmas out
    assert z.sigma == pytest.approx(inside.accel_bias[2].sigma * k, rel=1e-9)
    assert np.sqrt(est.P[5, 5]) == pytest.approx(z.sigma, rel=1e-9)
    assert any("outside the profile's prior: wrong `--sensor`?" in w and "accelerometer z" in w for w in est.warnings)
    assert not any("accelerometer x" in w for w in est.warnings)


# ---------------------------------------------------------------- the property test

def _property_run(prof, method, seed):
    """A rest at a random heading, roll and pitch (10 deg), latitude (85 deg), biases
    from the profile's prior: errors, sigmas and the printed components."""
    rng = np.random.default_rng(1000 + seed)
    lat = rng.uniform(-85.0, 85.0)
    att = tuple(np.deg2rad([rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(-180, 180)]))
    sc = load_scenario("self-tactical")
    sc = replace(sc, attitude=att, duration_s=120.0, rate_hz=50.0, site=replace(sc.site, lat_deg=lat), sensor=prof)
    sens = load_sensor_profile(prof)
    r = simulate(sc, seed, randomize_biases=True, sensor=sens)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HeadingUnavailableWarning)
        est = align(r.imu, r.truth.site, sens, AlignConfig(method=method), Aiding(zupt=True, position=True))
    tr = r.truth
    vals = [a.value for a in est.accel_bias + est.gyro_bias]
    err = np.concatenate([attitude_error(est.C_b_n, tr.C_b_n[-1]),
                          np.array([np.nan if v is None else v for v in vals]) - np.r_[tr.accel_bias[-1], tr.gyro_bias[-1]]])
    printed = [0, 1] + ([2] if est.euler[2] is not None else []) + [3 + i for i, v in enumerate(vals) if v is not None]
    return est, err, printed


@pytest.mark.slow
@pytest.mark.parametrize("prof", ["tactical", "industrial-mems"])
def test_printed_components_are_within_their_sigmas_at_any_heading_attitude_and_latitude(prof):
    # 2 methods x 10 seeds per profile. Every printed component within 4 sigmas; the NEES
    # of the attitude and the printed gyro biases (what the heading decides) inside its
    # two-sided 99 % chi-square interval over the seeds, and each seed's below its own
    # 99.9 % quantile. (The accelerometer biases are left out of the NEES: with 10 deg of
    # tilt the projection ties the tilt to a body accelerometer's horizontal share, and the
    # joint covariance of [tilt, b_a,z] is near singular; they are in the 4-sigma check.)
    total, dof = 0.0, 0
    for method in ("proposed", "conventional"):
        for seed in range(10):
            est, err, printed = _property_run(prof, method, seed)
            sig = np.sqrt(np.diag(est.P))
            z = err[printed] / sig[printed]
            assert np.all(np.abs(z) < 4.0), (method, seed, printed, np.round(z, 2))
            if est.euler[2] is None:
                # heading unknown: no horizontal gyro axis printed tighter than the circle
                circ = est.raw["gyro_bias_circle"]
                for i, a in enumerate(est.gyro_bias):
                    assert a.sigma >= circ["radius"] * np.sqrt(1 - circ["normal"][i] ** 2) / np.sqrt(2) - 1e-15
            k = [i for i in printed if i < 3 or i >= 6]
            x = err[k]
            nees = float(x @ np.linalg.solve(est.P[np.ix_(k, k)], x))
            assert nees < chi2_ppf(0.999, len(k)), (method, seed, nees, len(k))
            total, dof = total + nees, dof + len(k)
    lo, hi = chi2_ppf([0.005, 0.995], dof)
    assert lo < total < hi, (total / dof, dof, lo / dof, hi / dof)
