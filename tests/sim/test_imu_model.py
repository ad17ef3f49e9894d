"""Sensor error model: truth at rest, noise statistics, Gauss-Markov, quantization,
saturation, scale factor and misalignment, interval means, magnetometer."""

from dataclasses import replace

import numpy as np
import pytest

from aligner import units as u
from aligner.earth import Site
from sim import imu_model as im
from sim import wgs84
from sim.motion import Motion, YawTurn, euler_to_dcm

SITE = Site(34.35, 58.68, 1100.0)


def _rest(euler=(0.0, 0.0, 0.0), n=1000, rate=100.0, site=SITE):
    t = np.arange(1, n + 1) / rate
    return im.true_imu(Motion(euler), site, t, 1.0 / rate)


def test_level_rest_reads_minus_g_and_earth_rate():
    w, f, kin = _rest()
    g = wgs84.normal_gravity(SITE.lat, SITE.alt)
    np.testing.assert_allclose(f, np.tile([0, 0, -g], (len(f), 1)), atol=1e-12)
    assert f[0, 2] == pytest.approx(-9.7934, abs=1e-3)  # a level resting IMU reads about -9.8
    np.testing.assert_allclose(w, np.tile(wgs84.earth_rate_n(SITE.lat), (len(w), 1)), atol=1e-18)


def test_measured_gravity_of_the_site_is_the_truths():
    site = Site(34.35, 58.68, 1100.0, gravity_m_s2=9.79)
    _, f, _ = _rest(n=10, site=site)
    np.testing.assert_allclose(f[:, 2], -9.79, rtol=0, atol=1e-12)


def test_tilted_rest_is_rotated_gravity_and_earth_rate():
    e = np.deg2rad([2.0, -1.5, 45.0])
    w, f, kin = _rest(tuple(e))
    C = euler_to_dcm(e)
    np.testing.assert_allclose(f[0], C.T @ [0, 0, -wgs84.normal_gravity(SITE.lat, SITE.alt)], atol=1e-12)
    np.testing.assert_allclose(w[0], C.T @ wgs84.earth_rate_n(SITE.lat), atol=1e-18)
    np.testing.assert_allclose(kin.C_b_n[-1], C, atol=1e-15)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_noise_mean_and_std(seed):
    rate = 100.0
    n = 40000
    w, f, _ = _rest(n=n, rate=rate)
    errs = im.ErrorModel(
        accel_bias=np.array([250.0, -200.0, -250.0]) * u.UG,
        gyro_bias=np.array([2.0, 1.5, 2.5]) * u.DPH,
        arw=0.005 * u.ARW_DEG_RTH,
        vrw=10.0 * u.VRW_UG_RTHZ,
    )
    out = im.apply_errors(w, f, errs, rate, np.random.default_rng(seed))
    for key, true, bias, dens in (
        ("gyro", w, errs.gyro_bias, errs.arw),
        ("accel", f, errs.accel_bias, errs.vrw),
    ):
        e = out[key] - true
        sigma = dens * np.sqrt(rate)
        # mean within 4.5 standard errors, std within 4.5 standard errors of a std
        assert np.all(np.abs(e.mean(axis=0) - bias) < 4.5 * sigma / np.sqrt(n)), key
        assert np.all(np.abs(e.std(axis=0) / sigma - 1) < 4.5 / np.sqrt(2 * n)), key
        np.testing.assert_array_equal(out[f"{key}_bias"], np.tile(bias, (n, 1)))


def test_noise_is_white():
    w, f, _ = _rest(n=50000)
    out = im.apply_errors(w, f, im.ErrorModel(arw=1e-4, vrw=1e-3), 100.0, np.random.default_rng(7))
    e = out["gyro"][:, 0] - w[:, 0]
    r1 = np.corrcoef(e[1:], e[:-1])[0, 1]
    assert abs(r1) < 4.5 / np.sqrt(len(e))


def test_gauss_markov_statistics():
    sigma, tau, dt = 3.0, 0.5, 0.01
    rng = np.random.default_rng(11)
    x = im.gauss_markov(200000, sigma, tau, dt, rng)
    assert x.shape == (200000, 3)
    assert np.all(np.abs(x.std(axis=0) / sigma - 1) < 0.05)
    phi = np.exp(-dt / tau)
    r1 = np.mean([np.corrcoef(x[1:, i], x[:-1, i])[0, 1] for i in range(3)])
    assert r1 == pytest.approx(phi, abs=0.003)
    # stationary from the first sample: across realizations the first value has std sigma
    first = np.array([im.gauss_markov(1, sigma, tau, dt, np.random.default_rng(s))[0] for s in range(2000)])
    assert first.std() == pytest.approx(sigma, rel=0.05)


def test_gauss_markov_in_truth_bias():
    w, f, _ = _rest(n=20000)
    errs = im.ErrorModel(gyro_bias=(1e-5, 0, 0), gyro_bias_instability=2e-6, gyro_bias_tau=10.0)
    out = im.apply_errors(w, f, errs, 100.0, np.random.default_rng(0))
    np.testing.assert_allclose(out["gyro"], w + out["gyro_bias"], atol=1e-20)
    assert out["gyro_bias"][:, 0].std() > 0.5e-6
    assert np.all(out["accel_bias"] == 0)


def test_quantization_on_grid_after_noise():
    w, f, _ = _rest(n=5000)
    lsb_a, lsb_g = u.MG, u.MRAD_S
    errs = im.ErrorModel(arw=0.2 * u.ARW_DEG_RTH, vrw=70 * u.VRW_UG_RTHZ, accel_lsb=lsb_a, gyro_lsb=lsb_g)
    out = im.apply_errors(w, f, errs, 200.0, np.random.default_rng(0))
    for key, lsb in (("accel", lsb_a), ("gyro", lsb_g)):
        q = out[key] / lsb
        np.testing.assert_allclose(q, np.rint(q), atol=1e-9)
    # noise dithers: several distinct levels on each axis, and the mean survives
    assert len(np.unique(out["accel"][:, 0])) > 3
    assert out["accel"][:, 2].mean() == pytest.approx(-SITE.g, abs=3 * u.MG / np.sqrt(5000) + 1e-4)


def test_quantize_rounds_to_nearest():
    x = np.array([0.49, 0.51, -0.49, -0.51, 1.5001]) * 2.0
    np.testing.assert_array_equal(im.quantize(x, 2.0), [0.0, 2.0, 0.0, -2.0, 4.0])
    np.testing.assert_array_equal(im.quantize(x, 0.0), x)


def test_saturation():
    w = np.array([[0.0, 5.0, -5.0]])
    f = np.array([[0.0, 0.0, -200.0]])
    errs = im.ErrorModel(gyro_range=2.0, accel_range=160.0, gyro_lsb=0.3)
    out = im.apply_errors(w, f, errs, 100.0, np.random.default_rng(0))
    np.testing.assert_allclose(out["gyro"], [[0.0, 1.8, -1.8]])  # largest grid point inside 2.0
    np.testing.assert_allclose(out["accel"], [[0.0, 0.0, -160.0]])
    assert out["gyro_saturated"] == 1 and out["accel_saturated"] == 1


def test_scale_factor_and_misalignment_exact():
    rng = np.random.default_rng(5)
    w = rng.normal(size=(10, 3))
    f = rng.normal(size=(10, 3))
    mis = im.misalignment_matrix(np.array([1.0, -2.0, 0.5]) * 1e-3)
    np.testing.assert_allclose(mis, -mis.T)
    errs = im.ErrorModel(
        gyro_scale=(100e-6, -200e-6, 300e-6),
        accel_scale=(50e-6, 0, 0),
        gyro_misalignment=mis,
        accel_misalignment=im.misalignment_matrix([1e-3, 0, 0, 0, 0, 2e-3]),
        gyro_bias=(1.0, 2.0, 3.0),
    )
    out = im.apply_errors(w, f, errs, 100.0, np.random.default_rng(0))
    Mg = np.eye(3) + np.diag([100e-6, -200e-6, 300e-6]) + mis
    np.testing.assert_allclose(out["gyro"], w @ Mg.T + [1.0, 2.0, 3.0], atol=1e-14)
    Ma = np.eye(3) + np.diag([50e-6, 0, 0])
    Ma[0, 1], Ma[2, 1] = 1e-3, 2e-3
    np.testing.assert_allclose(out["accel"], f @ Ma.T, atol=1e-14)
    with pytest.raises(ValueError):
        im.misalignment_matrix([1, 2])


def test_interval_mean_of_a_yaw_turn_is_the_angle_increment():
    # at the pole omega_ie_n = [0, 0, -W] stays fixed in a level body turning in yaw, so the
    # mean z rate times dt must be the exact yaw increment of each interval minus W dt
    site = Site(90.0, 0.0, 0.0)
    rate = 100.0
    t = np.arange(1, 1501) / rate
    m = Motion((0, 0, 0), (YawTurn(1.003, 180.0, 18.0),))  # ramp ends fall inside intervals
    w, f, kin = im.true_imu(m, site, t, 1 / rate)
    yaw_prev = m.evaluate(t - 1 / rate).euler[:, 2]
    dpsi = kin.euler[:, 2] - yaw_prev
    np.testing.assert_allclose(w[:, 2] / rate, dpsi - wgs84.OMEGA / rate, atol=2e-9)
    assert np.sum(w[:, 2] + wgs84.OMEGA) / rate == pytest.approx(np.pi, abs=1e-8)
    np.testing.assert_allclose(w[:, :2], 0, atol=1e-15)


def test_earth_field_and_declination():
    field, dec = im.earth_field(34.35, 58.68, 1100.0, 2026.5)
    assert field.shape == (3,)
    assert 40e-6 < np.linalg.norm(field) < 60e-6  # tesla
    assert field[2] > 0  # northern hemisphere: field points down
    assert dec == pytest.approx(np.arctan2(field[1], field[0]), abs=1e-9)
    assert np.rad2deg(dec) == pytest.approx(4.13, abs=0.1)


def test_magnetometer_rotates_field_into_body():
    field, dec = im.earth_field(34.35, 58.68, 1100.0)
    C = euler_to_dcm(np.deg2rad([[0, 0, 0], [0, 0, 90], [2, -1.5, 45]]))
    hi = np.array([30.0, -20.0, 10.0]) * u.MGAUSS_T
    mm = im.MagModel(field, dec, hi, 0.0)
    m = im.magnetometer(C, mm, np.random.default_rng(0))
    np.testing.assert_allclose(m[0], field + hi, atol=1e-15)
    np.testing.assert_allclose(m[1], [field[1], -field[0], field[2]] + hi, atol=1e-15)
    np.testing.assert_allclose(m[2], C[2].T @ field + hi, atol=1e-15)
    noisy = im.magnetometer(np.repeat(C[:1], 20000, axis=0), im.MagModel(field, dec, hi, 2 * u.MGAUSS_T),
                            np.random.default_rng(1))
    assert noisy.std(axis=0) == pytest.approx(np.full(3, 2 * u.MGAUSS_T), rel=0.05)


def test_rate_random_walk_has_its_density_and_leaves_the_other_draws_alone():
    # the walk's increments over a lag of L samples have variance K^2 L dt on every axis
    # (checked here without the noise module's fit); and the white noise drawn with a walk
    # is the one drawn without it (the walk takes streams of its own)
    n, rate, K = 40_000, 100.0, 3e-5
    w = np.zeros((n, 3))
    f = np.tile([0.0, 0.0, -9.8], (n, 1))
    base = im.ErrorModel(arw=1e-4, vrw=1e-3)
    plain = im.apply_errors(w, f, base, rate, np.random.default_rng(7))
    walk = im.apply_errors(w, f, replace(base, gyro_rrw=K, accel_rrw=2 * K), rate, np.random.default_rng(7))
    for key, dens in (("gyro", K), ("accel", 2 * K)):
        b = walk[f"{key}_bias"]
        np.testing.assert_array_equal(b[0], 0.0)
        np.testing.assert_allclose(walk[key] - b, plain[key], rtol=0, atol=1e-12)
        L = 100
        d = b[L:] - b[:-L]
        v = np.mean(d[::L] ** 2, axis=0)  # (non-overlapping lags: independent increments)
        assert np.all(np.abs(v / (dens**2 * L / rate) - 1.0) < 0.25), v / (dens**2 * L / rate)


def test_flicker_takes_streams_of_its_own_and_starts_at_the_constant():
    # every draw without the flicker (white noise, Gauss-Markov, random walk) is the one
    # drawn with it, and the flicker drawn beside a random walk is the one drawn without
    n, rate = 5000, 100.0
    w = np.zeros((n, 3))
    f = np.tile([0.0, 0.0, -9.8], (n, 1))
    base = im.ErrorModel(arw=1e-4, vrw=1e-3, gyro_bias=(1e-5, 0, 0), gyro_bias_instability=2e-6,
                         gyro_bias_tau=10.0, accel_bias_instability=1e-4, accel_bias_tau=5.0)
    flk = dict(gyro_flicker=3e-5, accel_flicker=2e-4)
    rrw = dict(gyro_rrw=3e-5, accel_rrw=6e-5)

    def run(**kw):
        return im.apply_errors(w, f, replace(base, **kw), rate, np.random.default_rng(7))

    plain, with_f, with_r, with_rf = run(), run(**flk), run(**rrw), run(**flk, **rrw)
    for key in ("gyro", "accel"):
        part = with_f[f"{key}_bias"] - plain[f"{key}_bias"]  # the flicker alone
        assert np.all(np.std(part, axis=0) > 0)
        np.testing.assert_array_equal(part[0], 0.0)
        np.testing.assert_allclose(with_f[key] - part, plain[key], rtol=0, atol=1e-12)
        np.testing.assert_allclose(with_rf[key] - part, with_r[key], rtol=0, atol=1e-12)
        np.testing.assert_allclose(with_rf[f"{key}_bias"] - with_r[f"{key}_bias"], part, rtol=0, atol=1e-15)


def _plain_avar(x, m):
    """Non-overlapping Allan variance of each column at an averaging of m samples, from
    the definition: half the mean square difference of successive m-sample means."""
    k = len(x) // m
    means = x[: k * m].reshape(k, m, -1).mean(axis=1)
    return 0.5 * np.mean(np.diff(means, axis=0) ** 2, axis=0)


def _ar1_avar(m, u):
    """Exact Allan variance at m samples of a unit-variance sampled first-order Gauss-Markov
    process, ``R(k) = exp(-u |k|)``: ``(1 / m^2) sum_{k>=1} w_k (R(k) - 1)``, with w the
    autocorrelation of the difference of two successive m-sample sums."""
    k = np.arange(1, 2 * m)
    w = np.where(k < m, 2 * m - 3 * k, k - 2 * m)
    return np.sum(w * np.expm1(-k * u)) / m**2


def test_flicker_band_allan_deviation_is_0664_b():
    # 60 independent records (20 seeds x 3 axes): at each averaging time the mean of their
    # Allan variances is (2 ln 2 / pi) B^2 to within 4 standard errors of that mean (from
    # their spread); there the band departs from flat by less than 0.6 % in variance
    n, rate, B = 20_000, 100.0, 2e-5
    ms = (4, 64, 256, 1024)
    av = np.array([[_plain_avar(im.flicker(n, B, 1.0 / rate, np.random.default_rng(s)), m) for m in ms]
                   for s in range(20)]).transpose(1, 0, 2).reshape(len(ms), -1)
    floor = 2.0 * np.log(2.0) / np.pi * B**2
    tcs, sig = im.flicker_band(n, 1.0 / rate)
    exact = np.array([sum((sig * B) ** 2 * _ar1_avar(m, 1.0 / (rate * tc)) for tc in tcs) for m in ms])
    mean = av.mean(axis=1)
    se = av.std(axis=1, ddof=1) / np.sqrt(av.shape[1])
    assert np.all(np.abs(mean - exact) < 4.0 * se), (mean - exact) / se
    assert np.all(np.abs(mean[1:] - floor) < 4.0 * se[1:]), ((mean - floor) / se, np.sqrt(mean / floor))
    assert np.all(se / floor < [0.005, 0.02, 0.04, 0.1]), se / floor  # the check has teeth
    # the documented flatness, from the exact variance: ADEV 0.971-1.002 of 0.664 B from one
    # sample to half the record (lowest at two samples, where members shorter than a sample alias)
    m_all = np.unique(np.geomspace(1, (n - 1) // 2, 80).astype(int))
    ratio = np.sqrt([sum(sig**2 * _ar1_avar(m, 1.0 / (rate * tc)) for tc in tcs) for m in m_all]
                    / (2.0 * np.log(2.0) / np.pi))
    assert 0.97 < ratio.min() < 0.972 and ratio.max() < 1.0025, (ratio.min(), ratio.max())
