"""The measurement kit's limits (sim/accuracy.py) against method.md section 9, computed here
by hand from the scenario file's datasheet figures, not from the kit's own helpers."""

import math

import numpy as np
import pytest

from aligner.fine import AlignConfig, align
from sim.accuracy import aiding_for, limits
from sim.scenario import load_scenario, simulate

W_IE = 7.292115e-5  # rad/s, Earth rate (WGS-84)


def _rot(roll, pitch, yaw):
    """C_b_n = Rz(yaw) Ry(pitch) Rx(roll), angles in degrees."""
    r, p, y = np.radians([roll, pitch, yaw])
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def test_the_single_position_limits_of_self_tactical_are_section_9s():
    # config/scenarios/self-tactical.toml: 34.35 N, attitude (2, -1.5, 45) deg, HIGHRES_IMU
    # (float: no quantization), biases [250, -200, -250] micro-g and [2, 1.5, 2.5] deg/h
    # (fixed: no draw), ARW 0.005 deg/sqrt(h), VRW 10 micro-g/sqrt(Hz); cut to T = 120 s
    T = 120.0
    sc = load_scenario("self-tactical")
    r = simulate(sc, 0, duration_s=T)
    sc, tr = r.scenario, r.truth
    assert sc.duration_s == T and sc.errors.accel_lsb == 0 and sc.errors.gyro_lsb == 0
    est = align(r.imu, tr.site, sc.sensor_model(), AlignConfig(), aiding_for(sc, tr))
    # one orientation, gyrocompassing: only the vertical biases are seen
    assert est.heading_source == "gyrocompass"
    assert [a.observable for a in est.accel_bias] == [False, False, True]
    assert [b.observable for b in est.gyro_bias] == [False, False, True]

    lim, noise, _ = limits(est, sc, tr)

    g = tr.site.g  # the simulator's gravity at the site (an input here, not a limit)
    lat = math.radians(34.35)
    wc = W_IE * math.cos(lat)
    vrw = 10.0 * 9.80665e-6  # m/s^2/sqrt(Hz) = m/s/sqrt(s)
    arw = math.radians(0.005) / 60.0  # rad/sqrt(s)
    C = _rot(2.0, -1.5, 45.0)
    da = C @ (np.array([250.0, -200.0, -250.0]) * 9.80665e-6)  # NED, m/s^2
    dg = C @ np.radians(np.array([2.0, 1.5, 2.5]) / 3600.0)  # NED, rad/s

    # noise-limited (section 9): tilt VRW/(g sqrt T), gyrocompass heading
    # ARW/(W cos L sqrt T), biases VRW/sqrt T and ARW/sqrt T
    tilt_noise = vrw / (g * math.sqrt(T))
    assert noise[0] == pytest.approx(tilt_noise, rel=1e-9)
    assert noise[1] == pytest.approx(tilt_noise, rel=1e-9)
    assert noise[2] == pytest.approx(arw / (wc * math.sqrt(T)), rel=1e-9)
    assert noise[5] == pytest.approx(vrw / math.sqrt(T), rel=1e-9)
    assert noise[8] == pytest.approx(arw / math.sqrt(T), rel=1e-9)
    for i in (3, 4, 6, 7):  # unobservable: no limit
        assert lim[i] is None and noise[i] is None

    # single position (section 9, root-sum-square with the noise): level error Da_h/g,
    # eps = [Da_E/g, -Da_N/g]; heading Dg_E/(W cos L) in the small angle, here taken
    # exactly, atan2(Dg_E, W cos L + Dg_N) (10.48 deg; the small angle would say 10.91),
    # less the tilt's share tan L Da_E/g (0.002 deg)
    eps_n, eps_e = da[1] / g, -da[0] / g
    heading = math.atan2(dg[1], wc + dg[0]) - math.tan(lat) * da[1] / g
    assert math.degrees(heading) == pytest.approx(10.48, abs=0.01)
    assert lim[0] == pytest.approx(math.hypot(tilt_noise, eps_n), rel=1e-6)
    assert lim[1] == pytest.approx(math.hypot(tilt_noise, eps_e), rel=1e-6)
    assert lim[2] == pytest.approx(math.hypot(arw / (wc * math.sqrt(T)), heading), rel=1e-6)
    # the vertical accelerometer bias takes, at the tilt, what the levelling left of the
    # horizontal bias in the body's z axis: -(C^T [Da_N, Da_E, 0])_z
    leak_z = -(C.T @ np.array([da[0], da[1], 0.0]))[2]
    assert lim[5] == pytest.approx(math.hypot(vrw / math.sqrt(T), leak_z), rel=1e-6)
