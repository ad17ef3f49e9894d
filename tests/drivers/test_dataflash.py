"""ArduPilot DataFlash (.bin): the sim writer, read back by pymavlink and by read_dataflash."""


import numpy as np
import pytest
from pymavlink.DFReader import DFReader_binary

from aligner.earth import Site
from aligner.errors import BadInputError, NoDataError
from aligner.imu import ImuBatch
from aligner.service.replay import ReplayOptions, replay
from drivers.decode import StreamKey
from drivers.logs import read_dataflash, read_log
from sim.dataflash import write_dataflash
from sim.scenario import load_scenario, simulate
from sim.tlog import write_tlog

F32 = np.float32


@pytest.fixture(scope="module")
def mems():
    return simulate(load_scenario("mems"), 0, duration_s=60)  # 400 Hz, 24000 samples, magnetometer


@pytest.fixture(scope="module")
def two_position():
    sc = load_scenario("two-position")
    return sc, simulate(sc, 0)


def _f32(x):
    return np.asarray(x).astype(F32).astype(float)


def _site(r):
    s = r.truth.site.as_dict()
    return Site(s["lat_deg"], s["lon_deg"], s["alt_m"])


def _euler_err(doc, r):
    e = np.deg2rad([doc["attitude"]["roll_deg"], doc["attitude"]["pitch_deg"], doc["attitude"]["yaw_deg"]]) - r.truth.euler_rad[-1]
    e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi
    return e


def _batch(n=2000, rate=200.0, seed=1, mag=True):
    rng = np.random.default_rng(seed)
    t = np.arange(1, n + 1) / rate
    g = rng.normal(0, 1e-3, (n, 3))
    a = rng.normal(0, 1e-2, (n, 3)) + [0.1, -0.2, -9.8]
    m = rng.normal(0, 1e-6, (n, 3)) + [2.5e-5, 1e-6, 4e-5] if mag else None
    return ImuBatch(t, g, a, m)


# --------------------------------------------------------------------------- the writer


def test_pymavlink_reads_the_writer(tmp_path, mems):
    path = tmp_path / "m.bin"
    info = write_dataflash(path, mems.imu, armed_at=[30.0])
    assert info["IMU"] == len(mems.imu) == info["MAG"] and info["EV"] == 1
    df = DFReader_binary(str(path))
    assert {"FMT", "IMU", "MAG", "EV"} <= set(df.name_to_id)
    fmt = df.formats[df.name_to_id["IMU"]]
    assert fmt.format == "QBffffff" and fmt.columns == ["TimeUS", "I", "GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ"]
    imu = [df.recv_match(type="IMU") for _ in range(3)]
    for k, m in enumerate(imu):
        assert m.TimeUS == round(mems.imu.t[k] * 1e6) and m.I == 0
        assert [m.GyrX, m.GyrY, m.GyrZ] == list(_f32(mems.imu.gyro[k]))
        assert [m.AccX, m.AccY, m.AccZ] == list(_f32(mems.imu.accel[k]))
    df.rewind()
    mg = df.recv_match(type="MAG")
    assert np.allclose([mg.MagX, mg.MagY, mg.MagZ], mems.imu.mag[0] / 1e-7, rtol=1e-6)  # milligauss
    df.rewind()
    ev = df.recv_match(type="EV")
    assert ev.Id == 10 and ev.TimeUS == 30_000_000
    df.close()


def test_messages_are_interleaved_in_time_order(tmp_path):
    path = tmp_path / "o.bin"
    write_dataflash(path, [_batch(500), _batch(500, seed=2)], armed_at=[1.0])
    df = DFReader_binary(str(path))
    seen = []
    while (m := df.recv_msg()) is not None:
        if m.get_type() != "FMT":
            seen.append((m.TimeUS, m.get_type()))
    df.close()
    assert len(seen) == 500 * 2 * 2 + 1
    assert [s[0] for s in seen] == sorted(s[0] for s in seen)
    assert seen[:4] == [(5000, "IMU"), (5000, "IMU"), (5000, "MAG"), (5000, "MAG")]


def test_writing_60k_samples_is_vectorized(tmp_path, python_calls):
    b = _batch(60000, rate=400.0)
    write_dataflash(tmp_path / "warm.bin", _batch(100, rate=400.0))  # (imports outside the count)
    info = {}
    short = python_calls(lambda: write_dataflash(tmp_path / "short.bin", _batch(6000, rate=400.0)))
    calls = python_calls(lambda: info.update(write_dataflash(tmp_path / "big.bin", b)))
    assert calls <= short + 20, (short, calls)  # no Python call per sample
    assert info["bytes"] == 89 * 3 + 60000 * (3 + 33) + 60000 * (3 + 21)


# --------------------------------------------------------------------------- the reader


def test_round_trip(tmp_path, mems):
    path = tmp_path / "m.bin"
    write_dataflash(path, mems.imu)
    log = read_log(path)
    assert log.autopilot == "ArduPilot" and log.warnings == [] and log.corrupt == 0
    assert list(log.streams) == [StreamKey(1, 1, "IMU", 0)]
    b = log.streams[StreamKey(1, 1, "IMU", 0)]
    assert len(b) == len(mems.imu) and b.accel_lsb == 0.0 and b.gyro_lsb == 0.0
    assert np.max(np.abs(b.t - mems.imu.t)) < 0.5e-6
    np.testing.assert_array_equal(b.gyro, _f32(mems.imu.gyro))
    np.testing.assert_array_equal(b.accel, _f32(mems.imu.accel))
    np.testing.assert_allclose(b.mag, mems.imu.mag, rtol=1e-6, atol=1e-13)  # tesla
    assert 2e-5 < np.median(np.linalg.norm(b.mag, axis=1)) < 7e-5  # Earth's field, not milligauss
    assert log.armed_at == [] and not log.disarmed_seen
    key, picked = log.pick("IMU")
    assert key.instance == 0 and picked is b


def test_the_vectorized_decode_agrees_with_pymavlinks_own_parse(tmp_path):
    path = tmp_path / "v.bin"
    b = _batch(300)
    write_dataflash(path, b)
    df = DFReader_binary(str(path))
    ref = []
    while (m := df.recv_match(type="IMU")) is not None:
        ref.append([m.TimeUS * 1e-6, m.GyrX, m.GyrY, m.GyrZ, m.AccX, m.AccY, m.AccZ])
    df.close()
    got = read_dataflash(path).streams[StreamKey(1, 1, "IMU", 0)]
    np.testing.assert_array_equal(np.column_stack([got.t, got.gyro, got.accel]), np.array(ref))


def test_mag_is_held_from_the_next_sample_of_a_slower_compass(tmp_path):
    b = _batch(1000, rate=200.0)  # compass every 10th sample: 20 Hz
    write_dataflash(tmp_path / "m.bin", b, mag_every=10)
    got = read_log(tmp_path / "m.bin").streams[StreamKey(1, 1, "IMU", 0)].mag
    k = np.arange(1000)
    src = np.minimum(np.ceil(k / 10).astype(int) * 10, 990)
    np.testing.assert_allclose(got, b.mag[src], rtol=1e-6)
    assert not np.allclose(got[1], b.mag[1], rtol=1e-3)  # really held, not the sample's own


def test_no_mag_and_far_mag_give_nan(tmp_path):
    write_dataflash(tmp_path / "n.bin", _batch(400), mag=False)
    b = read_log(tmp_path / "n.bin").streams[StreamKey(1, 1, "IMU", 0)]
    assert b.mag is None
    m = _batch(400).mag.copy()
    m[100:] = np.nan  # compass lost after 0.5 s
    write_dataflash(tmp_path / "f.bin", ImuBatch(_batch(400).t, _batch(400).gyro, _batch(400).accel, m))
    got = read_log(tmp_path / "f.bin").streams[StreamKey(1, 1, "IMU", 0)].mag
    ok = np.isfinite(got).all(axis=1)
    dt = _batch(400).t - _batch(400).t[99]
    assert ok[:100].all() and not ok[np.flatnonzero(dt >= 0.1)].any()


@pytest.mark.parametrize("how", ["EV", "ARM"])
def test_armed_at(tmp_path, how):
    path = tmp_path / "a.bin"
    write_dataflash(path, _batch(4000), armed_at=[12.5, 3.25], arm_message=how)
    log = read_log(path)
    assert log.armed_at == [3.25, 12.5]
    assert all(isinstance(x, float) for x in log.armed_at)


def test_armed_early_ends_the_replay_as_motion(tmp_path, mems):
    path = tmp_path / "a.bin"
    write_dataflash(path, mems.imu, armed_at=[5.0])
    doc = replay(path, _site(mems), mems.scenario.sensor_model(), ReplayOptions())
    assert doc["status"] == "motion" and "armed" in doc["message"]


def test_two_instances_give_two_streams(tmp_path):
    b0, b1 = _batch(1000, seed=1), _batch(1000, seed=2)
    for legacy in (False, True):
        path = tmp_path / f"two{legacy}.bin"
        write_dataflash(path, [b0, b1], legacy=legacy)
        log = read_log(path)
        assert list(log.streams) == [StreamKey(1, 1, "IMU", 0), StreamKey(1, 1, "IMU", 1)], legacy
        for i, b in enumerate((b0, b1)):
            s = log.streams[StreamKey(1, 1, "IMU", i)]
            np.testing.assert_array_equal(s.gyro, _f32(b.gyro))
            np.testing.assert_array_equal(s.accel, _f32(b.accel))
            # one compass for every IMU: the lowest instance logged (ArduPilot's default primary)
            np.testing.assert_allclose(s.mag, b0.mag, rtol=1e-6)
    df = DFReader_binary(str(tmp_path / "twoTrue.bin"))
    assert {"IMU", "IMU2"} <= set(df.name_to_id) and "I" not in df.formats[df.name_to_id["IMU2"]].columns
    df.close()


def test_a_reboot_keeps_the_longest_run(tmp_path):
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    write_dataflash(a, _batch(1000))
    write_dataflash(b, _batch(300, seed=5))
    both = tmp_path / "both.bin"
    both.write_bytes(a.read_bytes() + b.read_bytes())  # the clock restarts in the middle
    log = read_log(both)
    s = log.streams[StreamKey(1, 1, "IMU", 0)]
    assert len(s) == 1000 and np.all(np.diff(s.t) > 0)
    assert any("clock went back" in w for w in log.warnings)


def test_bin_extension_in_either_case_and_content_sniffing(tmp_path):
    data_src = tmp_path / "x.bin"
    write_dataflash(data_src, _batch(200))
    for name in ("00000042.BIN", "flight.dat", "noext"):
        p = tmp_path / name
        p.write_bytes(data_src.read_bytes())
        assert len(read_log(p).streams[StreamKey(1, 1, "IMU", 0)]) == 200, name


# --------------------------------------------------------------------------- replay


@pytest.mark.slow
@pytest.mark.parametrize("method", ["conventional", "proposed"])
def test_replay_two_position_bin(tmp_path, two_position, method):
    sc, r = two_position
    path = tmp_path / "two-position.bin"
    write_dataflash(path, r.imu)
    doc = replay(path, _site(r), sc.sensor_model(), ReplayOptions(method=method))
    assert doc["status"] == "aligned", doc["message"]
    assert doc["input"]["message"] == "IMU" and doc["input"]["autopilot"] == "ArduPilot"
    e = _euler_err(doc, r)
    sig = np.deg2rad(doc["attitude"]["sigma_deg"])
    assert sig[2] < np.deg2rad(0.5) and abs(e[2]) < 3 * sig[2], (np.rad2deg(e), np.rad2deg(sig))


def test_same_samples_as_the_telemetry_log(tmp_path):
    """HIGHRES_IMU in a tlog and IMU in a .bin are both float32: the replay sees the same batch."""
    r = simulate(load_scenario("mems"), 2, duration_s=5)
    write_tlog(tmp_path / "m.tlog", r.imu, message="HIGHRES_IMU")
    write_dataflash(tmp_path / "m.bin", r.imu)
    _, a = read_log(tmp_path / "m.tlog").pick()
    _, b = read_log(tmp_path / "m.bin").pick()
    for f in ("t", "gyro", "accel"):
        np.testing.assert_allclose(getattr(b, f), getattr(a, f), rtol=0, atol=1e-12, err_msg=f)
    np.testing.assert_allclose(b.mag, a.mag, rtol=1e-6)


# --------------------------------------------------------------------------- bad files


def test_truncated_in_the_middle_of_a_message(tmp_path):
    full = tmp_path / "full.bin"
    b = _batch(1000)
    write_dataflash(full, b, mag=False)
    data = full.read_bytes()
    head = 89 * 2
    rec = 3 + 33
    for keep, n_ok in ((head + 500 * rec + 17, 500), (head + 500 * rec + 1, 500), (head + 500 * rec, 500)):
        p = tmp_path / "cut.bin"
        p.write_bytes(data[:keep])
        log = read_log(p)
        s = log.streams[StreamKey(1, 1, "IMU", 0)]
        assert len(s) == n_ok
        np.testing.assert_array_equal(s.gyro, _f32(b.gyro[:n_ok]))
        cut_warned = any("cut off" in w for w in log.warnings)
        assert cut_warned == (keep != head + 500 * rec)


def test_corrupt_bytes_in_the_middle_are_skipped_and_counted(tmp_path, capfd):
    full = tmp_path / "full.bin"
    write_dataflash(full, _batch(1000), mag=False)
    data = full.read_bytes()
    at = 89 * 2 + 400 * 36  # message 400, header and all, becomes 199 bytes of garbage
    p = tmp_path / "bad.bin"
    p.write_bytes(data[:at] + bytes(range(1, 200)) + data[at + 36:])
    log = read_log(p)
    s = log.streams[StreamKey(1, 1, "IMU", 0)]
    assert len(s) == 999 and log.corrupt == 1
    assert any("corrupt" in w for w in log.warnings)
    err = capfd.readouterr().err
    assert "bad header" not in err  # pymavlink's per-byte noise is held back


def test_random_bytes(tmp_path, capfd):
    p = tmp_path / "junk.bin"
    p.write_bytes(np.random.default_rng(3).bytes(50000))
    with pytest.raises(BadInputError, match="not an ArduPilot DataFlash log"):
        read_log(p)
    doc = replay(p, Site(34.0, 58.0, 0.0), load_scenario("mems").sensor_model())
    assert doc["status"] == "bad_input" and "not an ArduPilot DataFlash log" in doc["message"]
    assert capfd.readouterr().err == ""


@pytest.mark.parametrize("seed", range(5))
def test_random_bytes_after_a_fmt_header_do_not_crash(tmp_path, seed, capfd):
    p = tmp_path / "junk.bin"
    p.write_bytes(b"\xa3\x95\x80" + np.random.default_rng(seed).bytes(20000))
    with pytest.raises((BadInputError, NoDataError), match="DataFlash log") as exc:
        read_log(p)
    assert str(exc.value).isprintable()
    assert capfd.readouterr() == ("", "")


def test_empty_file_and_a_log_without_imu(tmp_path):
    p = tmp_path / "empty.bin"
    p.write_bytes(b"")
    with pytest.raises(NoDataError, match="empty"):
        read_log(p)
    doc = replay(p, Site(34.0, 58.0, 0.0), load_scenario("mems").sensor_model())
    assert doc["status"] == "no_data" and "empty" in doc["message"]
    full = tmp_path / "full.bin"
    write_dataflash(full, _batch(100), mag=False)
    fmt_only = tmp_path / "fmt.bin"
    fmt_only.write_bytes(full.read_bytes()[: 89 * 2])  # the FMT messages, no data
    with pytest.raises(NoDataError, match="no IMU messages"):
        read_log(fmt_only)
    doc = replay(fmt_only, Site(34.0, 58.0, 0.0), load_scenario("mems").sensor_model())
    assert doc["status"] == "no_data" and "no IMU" in doc["message"]
    with pytest.raises(BadInputError, match="no such file"):
        read_log(tmp_path / "missing.bin")


def test_an_imu_format_too_short_for_its_columns_says_so(tmp_path):
    full = tmp_path / "full.bin"
    write_dataflash(full, _batch(200), mag=False)
    d = bytearray(full.read_bytes())
    assert d[89:92] == b"\xa3\x95\x80" and d[93] == 36  # the IMU FMT: Type, then Length
    d[93] = 20
    p = tmp_path / "short.bin"
    p.write_bytes(bytes(d))
    with pytest.raises(NoDataError, match="needs 33 bytes but the FMT gives 17"):
        read_log(p)
