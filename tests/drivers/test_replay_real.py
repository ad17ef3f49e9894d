"""Replay of the real recordings in ../shared/data (read from there, never copied)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from aligner.earth import Site
from aligner.service.config import load_sensor_profile
from aligner.service.replay import ReplayOptions, replay
from drivers.logs import read_log
from sim.shared_data import shared_data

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
