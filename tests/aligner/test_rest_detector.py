"""The rest detector: sway and vibration are rest, turns, drifts and drives are motion."""

from dataclasses import replace

import numpy as np
import pytest

from aligner import units as u
from aligner.configfiles import load_sensor_profile
from aligner.motion import RestDetector
from aligner.sensor import sensor_from_dict
from sim.disturbance import Sway
from sim.motion import Drive, YawTurn
from sim.scenario import load_scenario, simulate


def _detector(sensor, rate, **kw):
    return RestDetector(sensor.rest_window, sensor.rest_max_rotation, sensor.rest_max_accel_change,
                        sensor.gyro_sample_sigma(rate), sensor.accel_sample_sigma(rate), **kw)


def _run(scenario, seed=0, duration_s=300.0, chunk=None, **kw):
    r = simulate(scenario, seed=seed, duration_s=duration_s)
    d = _detector(load_sensor_profile(r.scenario.sensor), r.scenario.rate_hz, **kw)
    b = r.imu
    step = chunk or len(b)
    for i in range(0, len(b), step):
        d.feed(b.t[i:i + step], b.gyro[i:i + step], b.accel[i:i + step])
    return r, d


def _with(name, *motion):
    sc = load_scenario(name)
    return replace(sc, motion=sc.motion + tuple(motion))


@pytest.mark.parametrize("seed", range(3))
def test_push_is_flagged_within_one_second(seed):
    r = simulate("bumped", seed=seed, duration_s=260.0)
    d = _detector(load_sensor_profile("tactical"), 100.0)
    for i in range(0, len(r.imu), 137):  # arbitrary batch sizes
        sl = r.imu[i:i + 137]
        d.feed(sl.t, sl.gyro, sl.accel)
    assert len(d.events) == 1
    ev = d.events[0]
    assert 200.0 <= ev.t_start + 0.5 <= 201.0  # the window that saw it ends within 1 s
    assert ev.t_end is not None and ev.t_end < 203.5
    assert ev.max_excursion_deg == pytest.approx(5.0, abs=0.2)


@pytest.mark.parametrize("name", ["gusty", "self-tactical", "nav-grade"])
def test_no_alarm_at_rest_with_sway_or_without(name):
    r = simulate(name, seed=0, duration_s=300.0)
    s = load_sensor_profile(r.scenario.sensor)
    d = _detector(s, r.scenario.rate_hz)
    d.feed(r.imu.t, r.imu.gyro, r.imu.accel)
    assert d.events == []
    assert all(d.history_rest)


@pytest.mark.parametrize("name", ["sway", "engine", "gusty"])
@pytest.mark.parametrize("seed", range(2))
def test_sway_and_vibration_are_rest_throughout_and_seen(name, seed):
    r, d = _run(name, seed=seed, duration_s=240.0, chunk=173)
    assert d.events == [] and not d.moving
    assert all(d.history_rest) and len(d.history_rest) == 480
    dist = d.disturbance()
    assert d.swaying and dist.swaying
    assert dist.rest_s == pytest.approx(230.0, abs=0.6)  # after the 10-s warm-up
    # the excursion is the sway's, as the true attitude has it about its mean
    e = r.truth.euler_rad - r.truth.euler_rad.mean(axis=0)
    amplitude = np.degrees(np.max(np.linalg.norm(e, axis=1)))
    assert amplitude * 0.7 < np.degrees(dist.excursion_max) < amplitude * 1.3
    rms_true = np.degrees(np.std(r.truth.euler_rad[:, :2], axis=0))
    np.testing.assert_allclose(np.degrees(dist.excursion_rms[:2]), rms_true, rtol=0.25)


@pytest.mark.parametrize("name", ["self-tactical", "nav-grade", "paper"])
def test_a_still_base_is_not_swaying(name):
    _, d = _run(name, duration_s=120.0)
    dist = d.disturbance()
    assert not d.swaying and not dist.swaying
    assert np.max(dist.excursion_rms) < 3 * dist.excursion_noise


def test_noise_beyond_the_profile_shows_as_rotation():
    # 30 times the declared ARW: the gyros see more than the profile's noise explains
    _, d = _run("noise-mismatch", duration_s=120.0)
    assert d.events == [] and all(d.history_rest)
    assert d.swaying


def test_the_reference_rate_keeps_the_coning_not_the_sway():
    r, d = _run("sway", duration_s=120.0)
    # the rectified coning (4.3 deg/h about z) is in the long-mean rate the reference follows
    np.testing.assert_allclose(d.reference_rate, r.imu.gyro.mean(axis=0), atol=2.0 * u.DPH)


def test_two_position_turn_is_motion_and_its_end_is_found():
    r, d = _run("two-position", duration_s=400.0, chunk=250)
    (a, b), = r.truth.motion_intervals
    assert len(d.events) == 1
    ev = d.events[0]
    assert a - 1e-9 <= ev.t_start <= a + 0.5
    assert b <= ev.t_end <= b + 1.5
    assert ev.max_excursion_deg == pytest.approx(180.0, abs=1.0)
    assert all(d.history_rest[i] for i, t in enumerate(d.history_t) if t > ev.t_end)


def test_the_window_before_a_turn_is_not_rest_and_its_verdict_waits():
    """The window in which a turn's ramp begins stays under the thresholds; the onset guard
    takes it out of the rest, and a rest verdict is final only once the next is in."""
    r = simulate("two-position", seed=0, duration_s=400.0)
    b = r.imu[23:]  # windows out of phase with the turn's start (it ramps up inside one)
    d = _detector(load_sensor_profile(r.scenario.sensor), r.scenario.rate_hz)
    finals = []
    for i in range(0, len(b), 10):
        d.feed(b.t[i:i + 10], b.gyro[i:i + 10], b.accel[i:i + 10])
        finals.append(d.final_until)
    (a, _), = r.truth.motion_intervals
    ht, hr = np.array(d.history_t), np.array(d.history_rest)
    assert not hr[(ht > a) & (ht < a + 0.5)].any()  # the window the ramp starts in
    assert not hr[(ht > a - 0.5) & (ht <= a + 0.5)].all()
    first_moving = ht[np.flatnonzero(~hr)[0]]
    assert first_moving <= a + 0.5  # the motion reaches back to the onset
    finals = np.array(finals)
    finals = finals[np.isfinite(finals)]
    assert len(finals) and np.all(np.diff(finals) >= 0)
    assert finals[-1] in (ht[-1], ht[-2])  # the last rest verdict waits for the next window


@pytest.mark.parametrize("base", ["self-tactical", "sway"])
def test_a_slow_drift_is_motion(base):
    # 10 deg of yaw over 20 s, 0.5 deg/s: never more than 0.25 deg in a window
    r, d = _run(_with(base, YawTurn(100.0, 10.0, 0.5, 0.5)), duration_s=200.0, chunk=97)
    (a, b), = r.truth.motion_intervals
    assert len(d.events) == 1
    ev = d.events[0]
    assert a - 1e-9 <= ev.t_start <= a + 3.0  # the excursion passes 1 deg 2 s in
    assert b <= ev.t_end <= b + 7.0
    assert ev.max_excursion_deg > 9.0
    t, rest = np.asarray(d.history_t), np.asarray(d.history_rest)
    assert not rest[(t > a + 3.0) & (t < b)].any()
    assert rest[t > ev.t_end].all() and rest[t < a].all()


@pytest.mark.parametrize("base", ["self-tactical", "sway"])
def test_driving_off_is_motion(base):
    # 0.5 m/s^2 for 3 s, then on at constant speed (which no IMU tells from rest)
    r, d = _run(_with(base, Drive(100.0, 0.5, 3.0)), duration_s=200.0, chunk=61)
    assert len(d.events) == 1
    ev = d.events[0]
    assert 100.0 - 1e-9 <= ev.t_start <= 100.5
    assert ev.t_end >= 103.0
    assert ev.max_accel_change_m_s2 == pytest.approx(0.5, rel=0.1)
    t, rest = np.asarray(d.history_t), np.asarray(d.history_rest)
    assert not rest[(t > 100.5) & (t < 103.0)].any()


def test_a_turn_on_a_swaying_base_ends_once_the_sway_is_alone():
    r, d = _run(_with("sway", YawTurn(100.0, 90.0, 18.0)), duration_s=200.0)
    (a, b), = r.truth.motion_intervals
    assert len(d.events) == 1
    ev = d.events[0]
    assert a - 1e-9 <= ev.t_start <= a + 0.5
    assert b <= ev.t_end <= b + d.settle_s + 1.0
    assert ev.max_excursion_deg == pytest.approx(90.0, abs=2.0)
    assert d.swaying  # the new rest sways too


def test_the_excursion_limit_is_the_profiles():
    big = _with("nav-grade", Sway((1.2, 1.0, 0.1), 0.4, (0.0, 90.0, 30.0)))
    _, d = _run(big, duration_s=60.0)
    assert d.events and not all(d.history_rest)  # beyond the 1-deg default
    prof = sensor_from_dict({"accel": {"bias_sigma_ug": 50.0, "vrw_ug_rthz": 5.0},
                             "gyro": {"bias_sigma_dph": 0.01, "arw_deg_rth": 0.001},
                             "rest": {"max_excursion_deg": 2.5}})
    assert prof.rest_max_excursion == pytest.approx(2.5 * u.DEG)
    _, d = _run(big, duration_s=60.0, max_excursion=prof.rest_max_excursion)
    assert d.events == [] and all(d.history_rest)


def test_batches_do_not_change_the_verdicts():
    sc = _with("sway", YawTurn(60.0, 30.0, 10.0))
    _, whole = _run(sc, duration_s=100.0)
    for chunk in (7, 100, 1001):
        _, d = _run(sc, duration_s=100.0, chunk=chunk)
        assert d.history_rest == whole.history_rest
        np.testing.assert_allclose(d.history_t, whole.history_t)
        assert len(d.events) == len(whole.events) == 1
        assert d.events[0].t_start == pytest.approx(whole.events[0].t_start, abs=1e-9)
        assert d.events[0].t_end == pytest.approx(whole.events[0].t_end, abs=1e-9)
