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
    imu = r.imu[i0:]
    b_g = np.array([3e-3, -2e-3, 4e-3])  # rad/s: a MEMS-sized bias
    b_a = np.array([0.2, -0.1, 0.3])
    dt = imu.dt()
    starts = sd.interval_starts(imu.t, imu.t[0] - dt[0], 0.1)
    raw = sd.preintegrate(imu.t, imu.gyro, imu.accel, dt, starts)
    exact = sd.preintegrate(imu.t, imu.gyro - b_g, imu.accel - b_a, dt, starts)
    for k in range(len(raw)):
        phi, dvb = sd.compensate(raw, k, b_a, b_g)
        phi0, dv0 = sd.compensate(exact, k, np.zeros(3), np.zeros(3))
        assert np.max(np.abs(phi - phi0)) < 1e-8
        assert np.max(np.abs(dvb - dv0)) < 2e-6


def test_carry_back_inverts_the_forward_attitude():
    r = simulate("two-position", seed=2, duration_s=320.0)
    tr = r.truth
    i0 = np.searchsorted(tr.t, 295.0)
    imu = r.imu[i0:]
    C0 = tr.C_b_n[i0 - 1]
    iv, nav, _ = _run(imu, C0, site=tr.site, gyro=tr.gyro_true[i0:], accel=tr.accel_true[i0:])
    Cb = sd.carry_back(nav.C_b_n, iv, np.zeros(3), tr.site.lat)
    assert np.max(np.abs(attitude_error(Cb, C0))) < 1e-9
