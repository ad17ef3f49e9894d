"""A swaying base is a base at rest: the rotation the gyros measured is taken out before
anything is averaged (aligner.swayfree), and both methods align on it with sigmas that
cover their errors."""

import warnings
from dataclasses import replace

import numpy as np
import pytest

from aligner import earth
from aligner import units as u
from aligner.errors import HeadingUnavailableWarning
from aligner.fine import AlignConfig, Aligner
from aligner.strapdown import interval_starts, preintegrate, sample_steps
from aligner.attitude import euler_to_dcm, rot3, skew
from aligner.swayfree import SwayMeans, base_velocity_sigma, rest_rate
from sim.imu_model import ErrorModel
from sim.scenario import load_scenario, simulate

from _runs import aiding_for, euler_error


def _window(name, seed, duration_s, errors=None):
    sc = load_scenario(name)
    sc = replace(sc, duration_s=duration_s, **({"errors": errors} if errors is not None else {}))
    r = simulate(sc, seed)
    b = r.imu
    t0 = float(b.t[0]) - 1.0 / sc.rate_hz
    iv = preintegrate(b.t, b.gyro, b.accel, sample_steps(b.t, t0), interval_starts(b.t, t0, 0.2))
    # the truth at the window's start (before the first sample): the frame rest_rate reads in
    C0 = sc.motion_model.evaluate(np.array([0.0])).C_b_n[0]
    w_true = C0.T @ earth.omega_ie_n(r.truth.site.lat) + r.truth.gyro_bias[-1]
    return sc, r, iv, C0, w_true


@pytest.mark.parametrize("duration_s", [30.0, 300.0])
def test_the_rate_seen_on_a_sway_is_earth_rate_and_the_bias(duration_s):
    """0.3 deg of sway at 0.35 Hz: the raw mean rate over a coarse window is tens of deg/h
    off; with the rotation taken out the rate is within its own sigma of Earth rate plus
    the bias, on every axis (the rectified coning of 4.3 deg/h along the vertical too)."""
    z, raw_off = [], []
    for seed in range(6):
        sc, r, iv, C0, w_true = _window("sway", seed, duration_s)
        rr = rest_rate(iv, sc.errors.arw)
        z.append((rr.w_b - w_true) / np.sqrt(np.diag(rr.cov_w)))
        raw_off.append(np.max(np.abs(r.imu.gyro.mean(axis=0) - w_true)) / u.DPH)
    z = np.array(z)
    assert np.all(np.abs(z) < 3.5), z
    assert np.sqrt(np.mean(z**2)) < 1.6, z
    assert min(raw_off) > 1.0, raw_off  # deg/h: what the raw mean would have said


def test_the_rate_seen_on_a_still_base_is_the_mean_rate():
    """No sway: the rate with the rotation taken out is the raw mean rate within their joint
    sigma (the gyros' own noise in both)."""
    for seed in range(4):
        sc, r, iv, C0, w_true = _window("nav-grade", seed, 300.0)
        rr = rest_rate(iv, sc.errors.arw)
        raw = r.imu.gyro.mean(axis=0)
        s_raw = sc.errors.arw / np.sqrt(300.0)
        joint = np.sqrt(np.diag(rr.cov_w) + s_raw**2)
        assert np.all(np.abs(rr.w_b - raw) < 3.0 * joint), ((rr.w_b - raw) / u.DPH, joint / u.DPH)
        assert abs(rr.horizontal_rate - earth.OMEGA_E * np.cos(r.truth.site.lat)) < 4.0 * rr.horizontal_sigma()


def test_sway_means_read_the_accelerometer_bias_where_the_carried_frame_is_the_start():
    """Noise-free rest, the carried frame started half a degree off in heading: it turns
    away from the start attitude at W cos L times that error, so the carried specific
    force turns across gravity. The bias is read at the rest's start, where the carried
    frame is the start attitude, not at mid-rest (180 micro-g off horizontally there after
    900 s, and 0.46 along the body's z through the tilt)."""
    lat = np.deg2rad(34.0)
    g_n = np.array([0.0, 0.0, 9.79])
    w_ie = earth.omega_ie_n(lat)
    C = euler_to_dcm(np.deg2rad(2.0), np.deg2rad(-1.5), np.deg2rad(40.0))
    b_a = np.array([30.0, -20.0, 50.0]) * u.UG
    sm = SwayMeans(rot3(np.array([0.0, 0.0, np.deg2rad(0.5)])) @ C, np.zeros(3), lat)
    T = 0.2
    for _ in range(4500):
        sm.add(T, C.T @ w_ie * T, (b_a - C.T @ g_n) * T)
    est, _ = sm.means(g_n)
    err = (est - b_a) / u.UG
    assert np.all(np.abs(err[:2]) < 2.0) and abs(err[2]) < 0.15, err


def test_a_pure_rotation_leaves_the_zero_velocity_update_no_base_velocity():
    """Noise-free sway about the sensor: the velocity the update sees is zero once the
    rotation is out (the raw specific force swings by 0.3 deg of g, 50 mg); the engine's
    vibration leaves its millimetres per second."""
    sc, r, iv, C0, _ = _window("sway", 0, 60.0, errors=ErrorModel())
    assert base_velocity_sigma(iv, C0, r.truth.site.lat, r.truth.site.g, 0.0) < 1e-5
    assert np.ptp(r.imu.accel[:, 0]) > 0.02
    sc, r, iv, C0, _ = _window("engine", 0, 60.0)
    v = base_velocity_sigma(iv, C0, r.truth.site.lat, r.truth.site.g, sc.errors.vrw)
    assert 2e-4 < v < 5e-3, v


def _align(name, method, seed, duration_s=None):
    sc = load_scenario(name)
    r = simulate(sc, seed, randomize_biases=True, duration_s=duration_s)
    s = r.truth.site.as_dict()
    # gravity given (as the bench gives it), so that the vertical accelerometer's sigma is
    # the data's and not the normal gravity model's 30 micro-g
    site = earth.Site(s["lat_deg"], s["lon_deg"], s["alt_m"], gravity_m_s2=s["gravity_m_s2"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HeadingUnavailableWarning)
        al = Aligner(site, sc.sensor_model(), AlignConfig(method=method), aiding_for(sc, r.truth))
        al.feed(r.imu)
        return al.finalize(), r


@pytest.mark.slow
@pytest.mark.parametrize("method", ["proposed", "conventional"])
@pytest.mark.parametrize("name, seeds, duration_s", [("sway", 2, None), ("engine", 1, 300.0)])
def test_both_methods_align_on_a_swaying_base(name, seeds, duration_s, method):
    """`sway` (0.3 deg, 900 s) and `engine` (0.1 deg and broadband vibration; 300 s, its
    simulation is the slow part), navigation grade, biases drawn from the prior: a
    gyrocompass heading, and level and heading within 3.5 of their sigmas. Before, the
    coarse window refused the heading (the raw mean rate 77 deg/h against Earth's 12), the
    conventional level was 26-32 sigma off, the proposed heading 8.7 deg. (50 seeds of
    both at full length: docs/accuracy.md.)"""
    z = []
    for seed in range(seeds):
        est, r = _align(name, method, seed, duration_s)
        assert est.heading_source == "gyrocompass", est.warnings
        z.append(euler_error(est, r.truth) / np.asarray(est.euler_sigma))
        # the sway is not a wandering bias: the horizontal accelerometer sigmas stay the prior's
        sa = np.array([a.sigma for a in est.accel_bias[:2]])
        assert np.all(sa < 1.2 * load_scenario(name).sensor_model().accel_bias_sigma), sa / u.UG
        assert np.rad2deg(est.euler_sigma[2]) < 1.0  # (it was 170 deg: the floor took the sway for gyro noise)
        # the vertical accelerometer: in one orientation the data see the bias along down,
        # to VRW / sqrt(T); the body z axis, tilted from down, holds the unseen horizontal
        # biases' share of it (their prior). The engine's vibration, whose velocity stays
        # within a mm/s, adds nothing to that (its 1-s block means scatter 150 micro-g: a
        # floor taken from them put the sigma at 8 micro-g, four times this)
        sens = load_scenario(name).sensor_model()
        d = -r.imu.accel.mean(axis=0) / np.linalg.norm(r.imu.accel.mean(axis=0))
        T = float(r.imu.t[-1] - r.imu.t[0])
        bound = np.sqrt(sens.vrw**2 / T + sens.accel_bias_sigma**2 * (d[0] ** 2 + d[1] ** 2)) / abs(d[2])
        az = est.accel_bias[2]
        assert az.observable and az.sigma < 1.5 * bound, (az.sigma / u.UG, bound / u.UG)
        assert abs(az.value - r.truth.accel_bias[-1][2]) < 3.5 * az.sigma
    z = np.array(z)
    assert np.all(np.abs(z) < 3.5), z


def _level_accel_z_slope(P):
    """micro-g/mrad: the vertical accelerometer bias's error on the level error (eps N, E)
    as a covariance says it, ``P[b_az, eps_h] P[eps_h, eps_h]^-1`` (report order)."""
    return np.linalg.solve(P[0:2, 0:2], P[0:2, 5]) / u.UG / 1e3


@pytest.mark.parametrize("method", ["proposed", "conventional"])
def test_the_level_trades_against_the_vertical_accelerometer_at_the_sways_mean_attitude(method):
    """In one orientation the level trades against the accelerometer biases by
    ``b^_a - b_a = -C^T [g x] eps``; on a swaying base the data hold every attitude of the
    sway, and the trade is at their mean (over 50 seeds of `sway`, the vertical
    accelerometer's error on the level: 43.9, 6.2 micro-g/mrad; at the mean attitude
    43.1, 6.2). The report's covariance put it at the rest's start and end (40.1, 10.1,
    the same attitude: the sway's periods fit the 900 s), and the joint NEES of the level
    and that bias was 1.73 per dof (95 % interval 0.79-1.24) with each alone about 1."""
    est, r = _align("sway", method, 0)
    C_mean = euler_to_dcm(*np.asarray(r.truth.euler_rad).mean(axis=0))
    g_x = skew(np.array([0.0, 0.0, r.truth.site.g]))
    geo = -(C_mean.T @ g_x)[2, 0:2] / u.UG / 1e3
    at_end = -(r.truth.C_b_n[-1].T @ g_x)[2, 0:2] / u.UG / 1e3
    assert np.linalg.norm(geo - at_end) > 4.0, (geo, at_end)  # (the test's premise)
    slope = _level_accel_z_slope(np.asarray(est.P))
    assert np.linalg.norm(slope - geo) < 1.0, (slope, geo, at_end)
