import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aligner import coarse, earth
from aligner import units as u
from aligner.attitude import attitude_error, dcm_to_euler, euler_to_dcm, orthonormalize
from aligner.errors import HeadingUnavailableWarning
from sim.scenario import simulate

LAT = np.deg2rad(34.35)
G = float(earth.gravity(LAT, 1100.0))


def _resting(C_b_n, lat=LAT, g=G):
    f_b = C_b_n.T @ np.array([0.0, 0.0, -g])
    w_b = C_b_n.T @ earth.omega_ie_n(lat)
    return f_b, w_b


def test_eq22_is_the_inverse_transpose():
    for lat in np.deg2rad([-60.0, 0.5, 34.35, 75.0]):
        g_n = np.array([0.0, 0.0, G])
        w = earth.omega_ie_n(lat)
        A = np.column_stack([g_n, w, np.cross(g_n, w)])
        assert np.allclose(coarse.eq22_inverse_transpose(lat, G), np.linalg.inv(A).T, rtol=1e-12, atol=0)


def test_eq21_on_noiseless_data_recovers_the_attitude():
    C = euler_to_dcm(*np.deg2rad([2.0, -1.5, 45.0]))
    f, w = _resting(C)
    assert np.allclose(coarse.analytic_raw(f, w, LAT, G), C, atol=1e-12)
    assert np.allclose(coarse.analytic(f, w, LAT, G), C, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(
    st.floats(-np.pi, np.pi),
    st.floats(-1.4, 1.4),
    st.floats(-np.pi, np.pi),
    st.floats(-80.0, 80.0),
)
def test_coarse_recovers_random_attitudes_from_noiseless_data(r, p, y, lat_deg):
    lat = np.deg2rad(lat_deg)
    C = euler_to_dcm(r, p, y)
    f, w = _resting(C, lat)
    assert np.allclose(coarse.analytic(f, w, lat, G), C, atol=1e-9)


def test_projection_keeps_the_tilt_when_gyros_are_biased():
    # method.md section 4: a plain SVD smears the gyro error into the tilt
    C = euler_to_dcm(*np.deg2rad([2.0, -1.5, 45.0]))
    f, w = _resting(C)
    w_biased = w + np.array([2.0, 1.5, 2.5]) * u.DPH * 3
    lev = np.array(coarse.level(f))
    ours = np.array(dcm_to_euler(coarse.analytic(f, w_biased, LAT, G)))[:2]
    svd = np.array(dcm_to_euler(orthonormalize(coarse.analytic_raw(f, w_biased, LAT, G))))[:2]
    assert np.allclose(ours, lev, atol=1e-12)  # tilt untouched by the gyro error
    assert np.max(np.abs(svd - lev)) > 100 * np.max(np.abs(ours - lev)) + 1e-6


def test_levelling_formula_and_sign():
    C = euler_to_dcm(*np.deg2rad([3.0, -7.0, 120.0]))
    f, _ = _resting(C)
    assert np.allclose(np.rad2deg(coarse.level(f)), [3.0, -7.0], atol=1e-10)
    assert f[2] < -9.0  # a level resting accelerometer reads -g on z (FRD)


def test_heading_check():
    assert coarse.heading_check(LAT, 30.0, 3 * u.DPH, 0.005 * u.ARW_DEG_RTH).available
    mems = coarse.heading_check(LAT, 30.0, 1800 * u.DPH, 0.2 * u.ARW_DEG_RTH)
    assert not mems.available and "Earth rate" in mems.reason
    pole = coarse.heading_check(np.deg2rad(89.5), 300.0, 0.001 * u.DPH, 0.001 * u.ARW_DEG_RTH)
    assert not pole.available and "pole" in pole.reason


def test_mems_raises_its_own_warning_and_takes_magnetic_heading():
    C = euler_to_dcm(*np.deg2rad([2.0, -1.5, 45.0]))
    f, w = _resting(C)
    B_n = np.array([20e-6, 1.5e-6, 40e-6])  # tesla, some field with declination
    decl = np.arctan2(B_n[1], B_n[0])
    m_b = C.T @ B_n
    t = np.arange(1, 1001) / 100.0
    with pytest.warns(HeadingUnavailableWarning):
        cr = coarse.coarse_align(t, np.tile(w + 0.3 * u.DPS, (1000, 1)), np.tile(f, (1000, 1)), LAT, G,
                                 gyro_bias_sigma=1800 * u.DPH, arw=0.2 * u.ARW_DEG_RTH, vrw=70 * u.VRW_UG_RTHZ,
                                 accel_bias_sigma=30e3 * u.UG, mag_b=m_b, declination=decl)
    assert cr.heading_source == "magnetometer"
    assert np.rad2deg(abs(dcm_to_euler(cr.C_b_n)[2] - np.deg2rad(45.0))) < 1e-9
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HeadingUnavailableWarning)
        cr2 = coarse.coarse_align(t, np.tile(w + 0.3 * u.DPS, (1000, 1)), np.tile(f, (1000, 1)), LAT, G,
                                  gyro_bias_sigma=1800 * u.DPH, arw=0.2 * u.ARW_DEG_RTH, vrw=70 * u.VRW_UG_RTHZ,
                                  accel_bias_sigma=30e3 * u.UG)
    assert cr2.heading_source == "none" and not np.isfinite(cr2.sigma[2])


def test_magnetic_heading_inverts_the_field_model():
    for yaw in np.deg2rad([-170.0, -30.0, 0.0, 45.0, 179.0]):
        C = euler_to_dcm(0.05, -0.03, yaw)
        B_n = np.array([22e-6, -2e-6, 41e-6])
        psi = coarse.magnetic_heading(C.T @ B_n, 0.05, -0.03, np.arctan2(B_n[1], B_n[0]))
        assert abs((psi - yaw + np.pi) % (2 * np.pi) - np.pi) < 1e-12


def test_inertial_frame_alignment_through_sway():
    r = simulate("gusty", seed=3, duration_s=60.0)
    imu = r.imu
    C = coarse.inertial_frame(imu.t, imu.gyro, imu.accel, r.truth.site.lat, r.truth.site.g)
    err = np.rad2deg(attitude_error(C, r.truth.C_b_n[-1]))
    # tilt at the accelerometer-bias limit (~0.02 deg), heading at the gyro-bias limit (~11 deg)
    assert np.all(np.abs(err[:2]) < 0.1)
    assert 5.0 < abs(err[2]) < 16.0
