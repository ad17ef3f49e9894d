"""Replay of the real recordings in ../shared/data (read from there, never copied)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from aligner.configfiles import load_sensor_profile
from aligner.earth import Site
from aligner.errors import BadInputError, NoDataError
from aligner.service.replay import ReplayOptions, replay
from drivers.logs import read_log
from shared_data import shared_data

DATA = shared_data()
SITE = Site(47.4, 8.5, 400.0)  # the PX4 logs carry no position; levelling does not depend on it


def _data(name):
    p = DATA / name
    assert p.exists(), f"{p} is missing: the shared recordings must sit beside the repository"
    return p


def _px4_attitude_before(log, t):
    ta, r, p, y = log.attitude
    sel = (ta > t - 5.0) & (ta <= t)
    return np.rad2deg(np.mean(r[sel])), np.rad2deg(np.mean(p[sel]))


@pytest.mark.slow
@pytest.mark.parametrize("method", ["proposed", "conventional"])
def test_px4_bench_sample_levels_like_px4(method):
    path = _data("px4-bench-sample.ulg")
    doc = replay(path, SITE, load_sensor_profile("industrial-mems"), ReplayOptions(method=method, coarse_s=20.0))
    assert doc["status"] == "aligned", doc["message"]
    log = read_log(path)
    batch = log.streams[next(iter(log.streams))]
    # a level resting PX4 board reads about -g on z in FRD
    assert batch.accel[-2000:, 2].mean() < -9.0
    roll, pitch = _px4_attitude_before(log, batch.t[-1])
    assert abs(doc["attitude"]["roll_deg"] - roll) < 0.2, (doc["attitude"], roll)
    assert abs(doc["attitude"]["pitch_deg"] - pitch) < 0.2, (doc["attitude"], pitch)
    g = doc["gyro_bias"]
    assert all(g["observable"]) and all(v is not None for v in g["value_dph"])
    assert any("residuals" in w for w in doc["warnings"])  # PX4 calibrates its own IMU
    assert any("motion" in w for w in doc["warnings"])  # the handling at the start


def test_px4_takeoff_result_comes_from_the_rest_before_arming():
    path = _data("px4-sitl-takeoff.ulg")
    doc = replay(path, SITE, load_sensor_profile("industrial-mems"), ReplayOptions(coarse_s=10.0))
    assert doc["status"] == "aligned", doc["message"]
    assert any("armed at 14.9" in w for w in doc["warnings"]), doc["warnings"]
    assert any("not blended in" in w for w in doc["warnings"]), doc["warnings"]
    log = read_log(path)
    t0 = log.streams[next(iter(log.streams))].t[0]
    roll, pitch = _px4_attitude_before(log, t0 + 14.5)
    assert abs(doc["attitude"]["roll_deg"] - roll) < 0.3 and abs(doc["attitude"]["pitch_deg"] - pitch) < 0.3


def test_ardupilot_telemetry_log_is_refused_with_the_reason():
    doc = replay(_data("ardupilot-sitl-vtol.tlog"), Site(-35.36, 149.16, 584.0), load_sensor_profile("industrial-mems"))
    assert doc["status"] == "bad_input"
    assert "too low for the method" in doc["message"] and "armed" in doc["message"]
    assert doc["attitude"] is None and doc["gyro_bias"] is None  # no number
    assert doc["input"]["rate_hz"] < 5


def test_int16_messages_are_scaled_to_si():
    log = read_log(_data("ardupilot-sitl-vtol.tlog"))
    for key, b in log.streams.items():
        assert key.message in ("RAW_IMU", "SCALED_IMU2")
        f = np.linalg.norm(b.accel, axis=1)
        assert 8.0 < np.median(f) < 11.5  # milli-g became m/s^2
        assert b.accel_lsb == pytest.approx(9.80665e-3) and b.gyro_lsb == pytest.approx(1e-3)


@pytest.mark.parametrize("content", [None, b"", bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8))])
def test_replay_of_bad_files_is_one_sentence_and_a_nonzero_exit(tmp_path, content):
    p = tmp_path / "log.tlog"
    if content is not None:
        p.write_bytes(content)
    r = subprocess.run([sys.executable, "-m", "aligner", "replay", str(p), "--lat", "34", "--headless"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode in (3, 4), (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr + r.stdout
    doc = json.loads(r.stdout)
    assert doc["status"] in ("no_data", "bad_input") and doc["message"].count(".") <= 2


# ----------------------------------------------------------------------------- BROAD .mat and x-io .csv

REST = {"broad-28-stationary-magnet.mat": (0.0, 30.0), "broad-02-slow-rotation.mat": (0.0, 35.0),
        "xio-fusion-sensor-data.csv": (0.0, 12.0)}


@pytest.mark.parametrize("name", sorted(REST))
def test_new_readers_give_frd_si_and_a_northern_dip(name):
    log = read_log(_data(name))
    key, b = log.pick()
    sel = (b.t - b.t[0] >= REST[name][0]) & (b.t - b.t[0] < REST[name][1])
    f = b.accel[sel].mean(axis=0)
    # a resting, nearly level sensor: about [0, 0, -9.8] m/s^2 in FRD
    assert abs(f[0]) < 0.3 and abs(f[1]) < 0.3 and -9.9 < f[2] < -9.7, f
    assert np.degrees(np.linalg.norm(b.gyro[sel].mean(axis=0))) < 1.0  # rad/s, a MEMS bias, not deg/s
    # the field in a level NED sense: down component positive (northern site), dip 60-75 deg, tesla
    roll, pitch = np.arctan2(-f[1], -f[2]), np.arctan2(f[0], np.hypot(f[1], f[2]))
    m = b.mag[sel].mean(axis=0)
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    down = -sp * m[0] + sr * cp * m[1] + cr * cp * m[2]
    north = cp * m[0] + sp * sr * m[1] + sp * cr * m[2]
    east = cr * m[1] - sr * m[2]
    assert down > 0 and 60 < np.degrees(np.arctan2(down, np.hypot(north, east))) < 75
    assert 30e-6 < np.linalg.norm(m) < 60e-6
    assert not log.armed_at and log.autopilot is None


def test_xio_csv_columns_are_converted_axis_by_axis():
    p = _data("xio-fusion-sensor-data.csv")
    raw = np.loadtxt(p, delimiter=",", skiprows=1, max_rows=50)
    _, b = read_log(p).pick()
    flip = np.array([1.0, -1.0, -1.0])  # z up -> FRD: 180 deg about x
    np.testing.assert_allclose(b.t[:50], raw[:, 0])
    np.testing.assert_allclose(b.gyro[:50], np.deg2rad(raw[:, 1:4]) * flip, rtol=1e-12)
    np.testing.assert_allclose(b.accel[:50], raw[:, 4:7] * 9.80665 * flip, rtol=1e-12)
    np.testing.assert_allclose(b.mag[:50], raw[:, 7:10] * 1e-6 * flip, rtol=1e-12)


def test_xio_frame_is_right_handed_gyro_turns_the_field():
    """The gyros, integrated through the motion, carry the first rest's field into the
    field measured during the motion (which a mirrored or mixed axis would not)."""
    from aligner.attitude import rotvec_to_dcm

    _, b = read_log(_data("xio-fusion-sensor-data.csv")).pick()
    t = b.t - b.t[0]
    i0, i1 = np.searchsorted(t, [12.0, 60.0])  # the first rest ends; the motion, far from the magnet
    m0 = b.mag[(t > 5) & (t < 12)].mean(axis=0)
    C = np.eye(3)  # C_b(t0)_b(t): body axes at t resolved in those at t0
    pred = np.empty((i1 - i0, 3))
    for k, (w, dt) in enumerate(zip(b.gyro[i0:i1], np.diff(t[i0 - 1:i1]))):
        C = C @ rotvec_to_dcm(w * dt)
        pred[k] = C.T @ m0
    m = b.mag[i0:i1]
    ang = np.degrees(np.arccos(np.clip(np.sum(pred * m, 1) / np.linalg.norm(pred, axis=1) / np.linalg.norm(m, axis=1), -1, 1)))
    turned = np.degrees(np.arccos(np.clip(m @ m0 / np.linalg.norm(m, axis=1) / np.linalg.norm(m0), -1, 1)))
    assert turned.max() > 30.0  # it did turn
    assert np.sqrt(np.mean(ang ** 2)) < 5.0, (np.sqrt(np.mean(ang ** 2)), turned.max())


@pytest.mark.parametrize("name,cut", [("broad-28-stationary-magnet.mat", 0.5), ("broad-28-stationary-magnet.mat", 0.002),
                                      ("xio-fusion-sensor-data.csv", 0.0001)])
def test_truncated_mat_and_csv_are_one_sentence(tmp_path, name, cut):
    src = _data(name).read_bytes()
    p = tmp_path / ("cut" + _data(name).suffix)
    p.write_bytes(src[: max(1, int(len(src) * cut))])
    env = {k: v for k, v in os.environ.items() if not k.startswith("ALIGNER_")}
    r = subprocess.run([sys.executable, "-m", "aligner", "replay", str(p), "--lat", "52.5", "--headless"],
                       capture_output=True, text=True, timeout=60, env=env)
    assert "Traceback" not in r.stderr + r.stdout
    doc = json.loads(r.stdout)
    assert doc["status"] in ("bad_input", "no_data") and r.returncode in (3, 4), (r.returncode, doc["message"])
    assert "\n" not in doc["message"] and doc["message"].count(". ") == 0, doc["message"]


def test_csv_cut_mid_row_keeps_the_rows_before(tmp_path):
    src = _data("xio-fusion-sensor-data.csv").read_text()
    p = tmp_path / "cut.csv"
    cut = src[: src.index(",", len(src) // 2) + 1]  # ends in the middle of a row, after a comma
    p.write_text(cut)
    log = read_log(p)
    _, b = log.pick()
    assert len(b) == cut.count("\n") - 1  # the header and the cut row are not samples
    assert any("cut short" in w for w in log.warnings)


@pytest.mark.parametrize("text,err", [("hello,world\n1,2\n", BadInputError),
                                      ("Time (s),Gyroscope X (deg/s),Gyroscope Y (deg/s),Gyroscope Z (deg/s),"
                                       "Accelerometer X (g),Accelerometer Y (g),Accelerometer Z (g)\n", NoDataError),
                                      ("Time (s),Gyroscope X (deg/s),Gyroscope Y (deg/s),Gyroscope Z (deg/s),"
                                       "Accelerometer X (g),Accelerometer Y (g),Accelerometer Z (g)\n0,1,2,x,4,5,6\n"
                                       "0.01,1,2,3,4,5,6\n", BadInputError)])
def test_bad_csv_is_one_sentence(tmp_path, text, err):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(err) as e:
        read_log(p)
    assert "\n" not in str(e.value) and str(p) in str(e.value)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["broad-28-stationary-magnet.mat", "xio-fusion-sensor-data.csv"])
def test_cli_replays_broad_and_xio_end_to_end(name):
    env = {k: v for k, v in os.environ.items() if not k.startswith("ALIGNER_")}
    r = subprocess.run([sys.executable, "-m", "aligner", "replay", str(_data(name)), "--lat", "52.5", "--lon", "13.4",
                        "--headless"], capture_output=True, text=True, timeout=120, env=env)
    assert "Traceback" not in r.stderr + r.stdout
    doc = json.loads(r.stdout)
    assert doc["input"]["samples"] > 10000 and doc["input"]["message"] in ("BROAD", "XIO_CSV")
    assert doc["status"] not in ("bad_input", "no_data", "failed"), doc["message"]
    assert doc["coarse"] is not None  # levelled: the reader's data went through the alignment
