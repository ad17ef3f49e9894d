import pytest

from aligner.motion import RestDetector
from aligner.service.config import load_sensor_profile
from sim.scenario import simulate


def _detector(sensor, rate):
    return RestDetector(sensor.rest_window, sensor.rest_max_rotation, sensor.rest_max_accel_change,
                        sensor.gyro_sample_sigma(rate), sensor.accel_sample_sigma(rate))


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


@pytest.mark.parametrize("name", ["gusty", "self-tactical", "nav-grade"])
def test_no_alarm_at_rest_with_sway_or_without(name):
    r = simulate(name, seed=0, duration_s=300.0)
    s = load_sensor_profile(r.scenario.sensor)
    d = _detector(s, r.scenario.rate_hz)
    d.feed(r.imu.t, r.imu.gyro, r.imu.accel)
    assert d.events == []
    assert all(d.history_rest)
