import numpy as np
import pytest

from drivers.decode import StreamAssembler
from drivers.links import mavlink2 as mv


def _scaled(ms, name="SCALED_IMU2", sysid=1):
    cls = {"SCALED_IMU": mv.MAVLink_scaled_imu_message, "SCALED_IMU2": mv.MAVLink_scaled_imu2_message}[name]
    m = cls(ms % 2**32, 0, 0, -1000, 0, 0, 0, 0, 0, 0, 0)
    enc = mv.MAVLink(None, sysid, 1)
    return mv.MAVLink(None).parse_buffer(m.pack(enc))[0]


def _highres(us, sysid=1):
    m = mv.MAVLink_highres_imu_message(us, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0b111111111, 0)
    return mv.MAVLink(None).parse_buffer(m.pack(mv.MAVLink(None, sysid, 1)))[0]


def test_time_boot_ms_wrap_is_unwrapped():
    a = StreamAssembler()
    start = 2**32 - 50
    for k in range(100):
        key = a.add(_scaled(start + 5 * k))
    b = a.take(key)
    assert len(b) == 100 and np.all(np.diff(b.t) == pytest.approx(0.005))
    assert a.reboots == {}


def test_reboot_restarts_the_stream_and_is_counted():
    a = StreamAssembler()
    for k in range(50):
        key = a.add(_scaled(600_000 + 5 * k))
    for k in range(20):
        a.add(_scaled(1_000 + 5 * k))  # the clock restarted
    b = a.take(key)
    assert a.reboots[key] == 1 and len(b) == 20 and b.t[0] == pytest.approx(1.0)


def test_repeats_dropped_and_best_stream_picked():
    a = StreamAssembler()
    for k in range(10):
        a.add(_scaled(1000 + 5 * k))
        a.add(_scaled(1000 + 5 * k))  # duplicate
        a.add(_highres(1_000_000 + 4000 * k, sysid=2))
    k2 = a.best()
    assert k2.message == "HIGHRES_IMU" and k2.sysid == 2  # float SI over the int16 messages
    assert a.best(sysid=1).message == "SCALED_IMU2"
    assert a.dropped[a.best(sysid=1)] == 10
    b = a.take(a.best(sysid=1))
    assert len(b) == 10 and b.accel_lsb > 0 and np.allclose(b.accel[:, 2], -9.80665)
    assert a.take(a.best(sysid=1)) is None


def test_missing_and_repeated_samples_are_counted():
    a = StreamAssembler()
    rng = np.random.default_rng(0)
    lost = {7, 8, 9, 120, 300}  # a run of three and two single ones
    for k in range(400):
        if k in lost:
            continue
        us = 10_000 * k + int(rng.integers(-300, 300))  # 100 Hz with 3 % jitter
        key = a.add(_highres(us))
        if k in (50, 51, 200):
            a.add(_highres(us))  # a duplicate
    assert a.missing[key] == len(lost)
    assert a.repeated[key] == 3 and a.dropped[key] == 3
    assert len(a.take(key)) == 400 - len(lost)


def test_one_early_sample_does_not_make_every_later_step_a_gap():
    """A 1 kHz stream with one extra sample 400 us after its predecessor (an out-of-cadence
    frame) and a five-sample gap later: exactly five samples never came."""
    a = StreamAssembler()
    stamps = [1000 * k for k in range(1, 50)] + [49_400] + [1000 * k for k in range(50, 200) if not 120 <= k < 125]
    for us in stamps:
        key = a.add(_highres(us))
    assert a.missing[key] == 5


def test_a_faster_stream_sets_the_new_period_and_its_gaps_count():
    """100 Hz, then the stream asked up to 200 Hz: the new period is taken after a few
    steps of it, and a three-sample gap at 200 Hz counts three."""
    a = StreamAssembler()
    stamps = [10_000 * k for k in range(1, 100)] + [990_000 + 5_000 * k for k in range(1, 200) if not 100 <= k < 103]
    for us in stamps:
        key = a.add(_highres(us))
    assert a.missing.get(key, 0) == 3
