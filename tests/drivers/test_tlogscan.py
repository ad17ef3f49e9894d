"""The vectorized tlog reader gives exactly what pymavlink's reader gives, and steps aside
(returns None) for any file it does not understand completely."""

import mmap
import os
import struct

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink.dialects.v10 import ardupilotmega as v1  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as v2  # noqa: E402

from drivers import logs  # noqa: E402
from drivers.tlogscan import scan_tlog  # noqa: E402
from sim.scenario import simulate  # noqa: E402
from shared_data import shared_data  # noqa: E402
from sim.tlog import write_tlog  # noqa: E402


def _both(p):
    fast_out, slow_out = logs.LogData(str(p)), logs.LogData(str(p))
    with open(p, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        fast = logs._tlog_fast(mm, fast_out)
    slow = logs._tlog_slow(p, slow_out)
    return fast, slow, fast_out, slow_out


def _assert_same(fast, slow, fo, so):
    assert fast is not None, "the fast reader refused a clean log"
    assert list(fast[0]) == list(slow[0])
    assert fast[1] == slow[1]
    assert (fo.autopilot, fo.disarmed_seen) == (so.autopilot, so.disarmed_seen)
    for k in fast[0]:
        for a, b in zip(fast[0][k], slow[0][k]):
            assert a.shape == b.shape
            np.testing.assert_array_equal(a, b)  # bit for bit, NaN where pymavlink has none


@pytest.fixture(scope="module")
def mems():
    return simulate("mems", seed=2, duration_s=4.0)  # with magnetometer


@pytest.mark.parametrize("message", ["HIGHRES_IMU", "SCALED_IMU", "RAW_IMU"])
def test_same_as_pymavlink(tmp_path, mems, message):
    p = tmp_path / "a.tlog"
    write_tlog(p, mems.imu, message, sysid=3, compid=1)
    fast, slow, fo, so = _both(p)
    _assert_same(fast, slow, fo, so)
    assert sum(len(v[0]) for v in fast[0].values()) == len(mems.imu)


def test_same_as_pymavlink_on_the_ardupilot_recording():
    p = shared_data() / "ardupilot-sitl-vtol.tlog"
    fast, slow, fo, so = _both(p)
    _assert_same(fast, slow, fo, so)
    assert len(fast[0]) == 2  # RAW_IMU and SCALED_IMU2


def _record(t_us: int, frame: bytes) -> bytes:
    return struct.pack(">Q", t_us) + frame


def _highres(mav, t_us, inst=None, upd=0x1FF):
    args = [t_us, 0.01, -0.02, -9.8, 1e-4, 2e-4, -3e-4, 0.2, 0.0, 0.4, 1013.0, 0.0, 0.0, 25.0, upd]
    return mav.highres_imu_encode(*args, *([] if inst is None else [inst])).pack(mav)


def test_v1_v2_signed_mixed_and_truncated_payloads(tmp_path):
    """MAVLink 1 and 2 frames in one log, signed frames, two IMU instances, payloads whose
    trailing zeros MAVLink 2 truncates, and a HIGHRES_IMU without gyro fields (skipped)."""
    m1 = v1.MAVLink(None, srcSystem=1, srcComponent=1)
    m2 = v2.MAVLink(None, srcSystem=1, srcComponent=1)
    ms = v2.MAVLink(None, srcSystem=2, srcComponent=1)
    ms.signing.secret_key = bytes(range(32))
    ms.signing.link_id = 1
    ms.signing.sign_outgoing = True
    ms.signing.timestamp = 1
    blob = []
    for k in range(50):
        t = 10_000 * k
        blob.append(_record(t, _highres(m1, 2000 * k)))  # MAVLink 1 (no instance field)
        blob.append(_record(t + 1, _highres(m2, 2000 * k + 1000, inst=0)))  # the instance byte truncated
        blob.append(_record(t + 2, _highres(m2, 2000 * k, inst=1)))
        blob.append(_record(t + 3, _highres(ms, 2000 * k, inst=0)))  # signed
        blob.append(_record(t + 4, _highres(m2, 2000 * k, inst=2, upd=0b111)))  # accelerometer only
        if k % 10 == 0:
            blob.append(_record(t + 5, m2.heartbeat_encode(2, 12, 128, 0, 4).pack(m2)))
    p = tmp_path / "mixed.tlog"
    p.write_bytes(b"".join(blob))
    fast, slow, fo, so = _both(p)
    _assert_same(fast, slow, fo, so)
    assert {str(k) for k in fast[0]} == {"HIGHRES_IMU[0] from 1/1", "HIGHRES_IMU[1] from 1/1",
                                         "HIGHRES_IMU[0] from 2/1"}
    assert len(fast[0][next(k for k in fast[0] if k.instance == 0 and k.sysid == 1)][0]) == 100  # v1 and v2 interleaved
    assert fo.autopilot == "PX4" and len(fast[1]) == 5  # (as the live service names it)


@pytest.mark.parametrize("damage", ["crc", "junk", "truncated", "unknown id"])
def test_any_damage_steps_aside_and_the_slow_reader_keeps_the_good_frames(tmp_path, mems, damage):
    p = tmp_path / "d.tlog"
    write_tlog(p, mems.imu, "HIGHRES_IMU")
    raw = bytearray(p.read_bytes())
    assert scan_tlog(bytes(raw)) is not None
    if damage == "crc":
        raw[5000] ^= 0x40
    elif damage == "junk":
        raw[5000:5000] = os.urandom(37)
    elif damage == "truncated":
        raw = raw[:-7]
    else:  # a frame with a message id no dialect has (and a good length)
        m2 = v2.MAVLink(None, srcSystem=1, srcComponent=1)
        fr = bytearray(m2.heartbeat_encode(2, 12, 0, 0, 4).pack(m2))
        fr[7:10] = (0xABCDEF).to_bytes(3, "little")
        raw += _record(10**9, bytes(fr))
    p.write_bytes(bytes(raw))
    assert scan_tlog(bytes(raw)) is None
    data = logs.read_tlog(p)  # the slow path: every frame it can find
    n = sum(len(b) for b in data.streams.values())
    assert len(mems.imu) - 3 <= n <= len(mems.imu)


def _walk_one_by_one(buf: bytes):
    """The record walk as it was, a Python step per record: the reference for the vectorized one."""
    n, i, out = len(buf), 0, []
    while i + 8 < n:
        j = i + 8
        if buf[j] == 0xFD:
            if j + 10 > n:
                return None
            size, mid = 12 + buf[j + 1] + (13 if buf[j + 2] & 1 else 0), buf[j + 7] | (buf[j + 8] << 8) | (buf[j + 9] << 16)
        elif buf[j] == 0xFE:
            if j + 6 > n:
                return None
            size, mid = 8 + buf[j + 1], buf[j + 5]
        else:
            return None
        out.append((j, mid, size))
        i = j + size
    return out if i == n else None


def test_vectorized_walk_is_the_record_by_record_walk(tmp_path, mems):
    from drivers.tlogscan import walk_records

    p = tmp_path / "w.tlog"
    write_tlog(p, mems.imu, "HIGHRES_IMU")
    raw = p.read_bytes()
    # payload bytes that look like a magic are candidates the walk must not follow
    assert raw.count(b"\xfd") + raw.count(b"\xfe") > 1.2 * len(mems.imu)
    rng = np.random.default_rng(5)
    cases = [raw, raw[:-7], raw[:-1], raw[:9], raw[:8], b"", raw + b"\x00" * 9]
    for _ in range(20):  # random damage: a flipped byte, bytes inserted or cut
        b = bytearray(raw)
        k = int(rng.integers(0, len(b)))
        if rng.random() < 0.5:
            b[k] ^= int(rng.integers(1, 256))
        else:
            b[k:k] = rng.integers(0, 256, int(rng.integers(1, 40))).astype(np.uint8).tobytes()
        cases.append(bytes(b))
    for c in cases:
        ref, got = _walk_one_by_one(c), walk_records(c)
        if ref is None:
            assert got is None
        else:
            assert got is not None
            np.testing.assert_array_equal(np.column_stack(got) if len(ref) else np.zeros((0, 3)),
                                          np.array(ref, dtype=np.int64).reshape(-1, 3))
    assert walk_records(raw) is not None and len(walk_records(raw)[0]) > len(mems.imu)


def test_crc_tables_are_mavlinks_x25():
    from pymavlink.generator.mavcrc import x25crc

    from drivers.tlogscan import _crc_block

    rng = np.random.default_rng(1)
    for m in (5, 6, 9, 40, 71):  # odd and even lengths
        rows = rng.integers(0, 256, (64, m + 3)).astype(np.uint8)
        extra = rng.integers(0, 256, 64).astype(np.uint8)
        for r, e in zip(rows, extra):
            c = x25crc(bytes(r[1:1 + m]))
            c.accumulate(bytes([int(e)]))
            r[1 + m], r[2 + m] = c.crc & 0xFF, c.crc >> 8
        rows[::3, 2 + m] ^= 1  # a third of them wrong
        a = rows.reshape(-1)
        ok = _crc_block(a, np.arange(64) * (m + 3), m, extra)
        np.testing.assert_array_equal(ok, np.arange(64) % 3 != 0)


def test_chunked_scan_gives_the_whole_file_scan(tmp_path, mems):
    from drivers.tlogscan import scan_chunks

    p = tmp_path / "c.tlog"
    write_tlog(p, mems.imu, "SCALED_IMU")
    raw = p.read_bytes()
    whole = scan_tlog(raw)
    for chunk in (4 * 288, 5000, 1 << 20):  # chunks that cut records, and one chunk
        sc = scan_chunks(raw, chunk)
        assert sc.counts == {k: len(v[0]) for k, v in whole.messages.items()}
        for mid, ref in whole.messages.items():
            got = [sc.unpack(i, mid) for i, c in enumerate(sc.chunks) if mid in c[2]]
            for j in range(5):
                a = np.concatenate([g[j] for g in got])
                assert a.tobytes() == ref[j].tobytes()
    raw2 = bytearray(raw)
    raw2[len(raw) // 2] ^= 0x40
    with pytest.raises(Exception, match="not all clean records"):
        scan_chunks(bytes(raw2), 5000)


def test_without_the_magnetometer_the_same_imu_samples(tmp_path, mems):
    p = tmp_path / "m.tlog"
    write_tlog(p, mems.imu, "HIGHRES_IMU")
    full, lean = logs.read_tlog(p), logs.read_tlog(p, mag=False)
    assert list(full.streams) == list(lean.streams)
    for k, b in full.streams.items():
        c = lean.streams[k]
        assert c.mag is None and b.mag is not None and np.isfinite(b.mag).all()
        for x, y in ((b.t, c.t), (b.gyro, c.gyro), (b.accel, c.accel)):
            np.testing.assert_array_equal(x, y)
    seen = []
    logs.read_tlog(p, progress=seen.append)
    assert seen and seen == sorted(seen) and seen[-1] == 1.0
