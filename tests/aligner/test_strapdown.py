import numpy as np

from aligner import strapdown as sd
from aligner.attitude import attitude_error
from sim.scenario import simulate


def _run(imu, C0, period=0.1, b_a=np.zeros(3), b_g=np.zeros(3), site=None, gyro=None, accel=None):
    gyro = imu.gyro if gyro is None else gyro
    accel = imu.accel if accel is None else accel
    dt = imu.dt()
    starts = sd.interval_starts(imu.t, imu.t[0] - dt[0], period)
    iv = sd.preintegrate(imu.t, gyro, accel, dt, starts)
    nav = sd.NavState(C0.copy(), np.zeros(3), site.r.copy())
    out = []
    for k in range(len(iv)):
        phi, dvb = sd.compensate(iv, k, b_a, b_g)
        nav = sd.nav_step(nav, phi, dvb, iv.T[k])
        out.append(nav.C_b_n)
    return iv, nav, np.array(out)


def test_mechanization_follows_a_180_deg_turn_at_the_filter_rate():
    r = simulate("two-position", seed=0, duration_s=330.0)
    tr = r.truth
    i0 = np.searchsorted(tr.t, 290.0)
    imu = r.imu[i0:]
    C0 = tr.C_b_n[i0 - 1]
    iv, nav, Cs = _run(imu, C0, site=tr.site, gyro=tr.gyro_true[i0:], accel=tr.accel_true[i0:])
    err = np.rad2deg(attitude_error(nav.C_b_n, tr.C_b_n[-1]))
    assert np.max(np.abs(err)) < 1e-4  # 40 s through a 180 deg turn on exact increments
    assert np.max(np.abs(nav.v_n)) < 2e-3


def test_first_order_bias_compensation_matches_re_integration():
    r = simulate("bumped", seed=1, duration_s=205.0)
    i0 = np.searchsorted(r.truth.t, 199.0)
    b_g = np.array([3e-3, -2e-3, 4e-3])  # rad/s: a MEMS-sized bias
    b_a = np.array([0.2, -0.1, 0.3])
    for dphi, ddv, _ in _compensation_errors(r.imu[i0:], b_a, b_g, 0.1):
        assert dphi < 1e-8
        assert ddv < 2e-6


def _compensation_errors(imu, b_a, b_g, period):
    """Per interval: the largest difference of the compensated rotation vector (rad) and
    velocity increment (m/s) from those of the samples re-integrated without the biases,
    and the interval's length."""
    dt = imu.dt()
    starts = sd.interval_starts(imu.t, imu.t[0] - dt[0], period)
    raw = sd.preintegrate(imu.t, imu.gyro, imu.accel, dt, starts)
    exact = sd.preintegrate(imu.t, imu.gyro - b_g, imu.accel - b_a, dt, starts)
    for k in range(len(raw)):
        phi, dvb = sd.compensate(raw, k, b_a, b_g)
        phi0, dv0 = sd.compensate(exact, k, np.zeros(3), np.zeros(3))
        yield float(np.max(np.abs(phi - phi0))), float(np.max(np.abs(dvb - dv0))), float(raw.T[k])


def test_the_sculling_terms_bias_product_is_compensated():
    # MEMS-sized biases (0.46 deg/s, 30-40 mg) with a large cross product, over 0.2-s
    # intervals at rest: (b_g x b_a) T^2 / 2 is 39 micro-g of specific force, which the
    # first-order compensation left in (and the conventional filter read into the vertical
    # accelerometer bias after a turn). With it the re-integration is matched to 0.3 micro-g.
    r = simulate("mems", seed=1, duration_s=60.0)
    b_g = np.array([8e-3, -6e-3, 5e-3])
    b_a = np.array([0.3, 0.25, -0.3])
    worst = max(ddv / T for _, ddv, T in _compensation_errors(r.imu, b_a, b_g, 0.2))
    assert np.max(np.abs(np.cross(b_g, b_a))) * 0.1 > 3e-4  # the term is there to be missed
    assert worst < 1e-5, worst  # m/s^2 (1 micro-g)


def test_carry_back_inverts_the_forward_attitude():
    r = simulate("two-position", seed=2, duration_s=320.0)
    tr = r.truth
    i0 = np.searchsorted(tr.t, 295.0)
    imu = r.imu[i0:]
    C0 = tr.C_b_n[i0 - 1]
    iv, nav, _ = _run(imu, C0, site=tr.site, gyro=tr.gyro_true[i0:], accel=tr.accel_true[i0:])
    Cb = sd.carry_back(nav.C_b_n, iv, np.zeros(3), tr.site.lat)
    assert np.max(np.abs(attitude_error(Cb, C0))) < 1e-9


def test_merged_rest_intervals_equal_preintegration_over_the_union():
    """merge_rest of 10-Hz intervals = preintegrate at 1 s over the same samples (a MEMS
    gyro with a large bias, so the second-order terms are not zero)."""
    r = simulate("mems", seed=3, duration_s=40.0)
    imu = r.imu
    dt = imu.dt()
    t0 = imu.t[0] - dt[0]
    fine = sd.preintegrate(imu.t, imu.gyro + 5e-3, imu.accel, dt, sd.interval_starts(imu.t, t0, 0.1), imu.mag)
    rest = np.ones(len(fine), bool)
    merged, mrest = sd.merge_rest(fine, rest, 1.0)
    assert mrest.all() and 39 <= len(merged) <= 41 and np.all(merged.T <= 1.1 + 1e-9)
    # the same samples preintegrated directly in the merged groups
    starts = np.concatenate([[0], np.cumsum(merged.n)[:-1]])
    coarse = sd.preintegrate(imu.t, imu.gyro + 5e-3, imu.accel, dt, starts, imu.mag)
    for f in ("t_end", "T", "alpha", "beta", "dv_sum", "s_tdv", "s_thdt", "c_con", "n"):
        np.testing.assert_allclose(getattr(merged, f), getattr(coarse, f), rtol=1e-9, atol=1e-13, err_msg=f)
    # second order, exact for constant rate and force within each part: here 1e-8 m/s per
    # second (an accelerometer bias of 1e-3 micro-g), under the noise of a MEMS sensor
    np.testing.assert_allclose(merged.dv_rot, coarse.dv_rot, rtol=0, atol=5e-8)
    assert np.max(np.abs(coarse.dv_rot)) > 1e-4  # (and it is not zero)
    np.testing.assert_allclose(merged.mag, coarse.mag, rtol=1e-9)


def test_motion_intervals_are_never_merged():
    r = simulate("two-position", seed=0, duration_s=330.0)
    imu = r.imu[np.searchsorted(r.imu.t, 280.0):]
    dt = imu.dt()
    iv = sd.preintegrate(imu.t, imu.gyro, imu.accel, dt, sd.interval_starts(imu.t, imu.t[0] - dt[0], 0.1))
    moving = np.array([any(a <= t <= b + 0.1 for a, b in r.truth.motion_intervals) for t in iv.t_end])
    assert moving.sum() > 50
    merged, mrest = sd.merge_rest(iv, ~moving, 1.0)
    assert (~mrest).sum() == moving.sum()  # every motion interval kept as it was
    np.testing.assert_array_equal(merged.T[~mrest], iv.T[moving])
    assert mrest.sum() < 0.15 * (~moving).sum()  # rest in ~1-s pieces
    np.testing.assert_allclose(merged.alpha.sum(axis=0), iv.alpha.sum(axis=0), atol=1e-12)
    assert merged.t_end[-1] == iv.t_end[-1]
