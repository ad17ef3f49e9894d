"""The IMU fast decode against pymavlink's own decode, frame by frame."""

import numpy as np
import pytest

from drivers.fastdecode import BAD, IDS, decode_imu
from drivers.links import mavlink2

rng = np.random.default_rng(7)


def _random_imu(kind):
    i16 = lambda: int(rng.integers(-32768, 32768))  # noqa: E731
    f = lambda: float(np.float32(rng.normal(0, 10)))  # noqa: E731
    if kind == "HIGHRES_IMU":
        return mavlink2.MAVLink_highres_imu_message(int(rng.integers(0, 2**63)), *(f() for _ in range(13)),
                                                    int(rng.integers(0, 2**16)), int(rng.integers(0, 256)))
    if kind == "RAW_IMU":
        return mavlink2.MAVLink_raw_imu_message(int(rng.integers(0, 2**63)), *(i16() for _ in range(9)),
                                                int(rng.integers(0, 256)), i16())
    cls = {"SCALED_IMU": mavlink2.MAVLink_scaled_imu_message, "SCALED_IMU2": mavlink2.MAVLink_scaled_imu2_message,
           "SCALED_IMU3": mavlink2.MAVLink_scaled_imu3_message}[kind]
    return cls(int(rng.integers(0, 2**32)), *(i16() for _ in range(9)), i16())


def _same(a, b):
    assert type(a) is type(b)
    assert a.to_dict() == b.to_dict()
    assert vars(a.get_header()) == vars(b.get_header())
    assert (a.get_msgbuf(), a.get_payload(), a.get_crc(), a._signed) == (b.get_msgbuf(), b.get_payload(), b.get_crc(), b._signed)
    assert a.get_srcSystem() == b.get_srcSystem() and a.get_srcComponent() == b.get_srcComponent()


KINDS = ["HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU"]


def test_it_covers_exactly_the_imu_messages():
    assert {mavlink2.mavlink_map[i].msgname for i in IDS} == set(KINDS)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("v1", [False, True])
def test_the_same_message_as_pymavlink(kind, v1):
    enc = mavlink2.MAVLink(None, srcSystem=17, srcComponent=42)
    dec = mavlink2.MAVLink(None)
    for k in range(200):
        m = _random_imu(kind)
        if k % 5 == 0:  # trailing zero fields: MAVLink 2 cuts the payload short
            for name in m.get_fieldnames()[-4:]:
                setattr(m, name, 0)
        enc.seq = k % 256
        buf = bytearray(m.pack(enc, force_mavlink1=v1))
        _same(decode_imu(bytearray(buf)), dec.decode(bytearray(buf)))


@pytest.mark.parametrize("kind", KINDS)
def test_a_damaged_frame_is_bad_where_pymavlink_refuses_it(kind):
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    dec = mavlink2.MAVLink(None)
    for k in range(100):
        buf = bytearray(_random_imu(kind).pack(enc))
        i = int(rng.integers(1, len(buf)))
        if i in (1, 7, 8, 9, 2):  # (length, id and flag bytes: the framer would not cut such a frame)
            continue
        buf[i] ^= 1 << int(rng.integers(0, 8))
        try:
            dec.decode(bytearray(buf))
            refused = False
        except mavlink2.MAVError:
            refused = True
        assert refused and decode_imu(bytearray(buf)) is BAD


def test_signed_and_other_frames_are_left_to_pymavlink():
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    enc.signing.secret_key = bytes(range(32))
    enc.signing.sign_outgoing = True
    assert decode_imu(bytearray(_random_imu("HIGHRES_IMU").pack(enc))) is None
    plain = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    assert decode_imu(bytearray(hb.pack(plain))) is None
    assert decode_imu(bytearray(b"\x00" * 20)) is None
