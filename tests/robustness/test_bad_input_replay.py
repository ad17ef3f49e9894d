"""The bad-input matrix against ``aligner replay``: damaged logs and wrong data give a
documented status, a clear sentence, and keep what is good (issue 7)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from aligner.earth import Site
from aligner.imu import ImuBatch
from aligner.service.replay import ReplayOptions, replay
from sim.scenario import load_scenario, simulate
from sim.tlog import write_tlog

pytestmark = pytest.mark.slow

SC = load_scenario("mems")
SITE = Site(34.35, 58.68, 1100.0)


@pytest.fixture(scope="module")
def rest():
    return simulate(SC, 0, duration_s=60.0).imu


def _replay(tmp_path, batch, message="HIGHRES_IMU", damage=None, site=SITE, sc=SC, coarse_s=10.0):
    p = tmp_path / "x.tlog"
    write_tlog(p, batch, message=message)
    if damage is not None:
        p.write_bytes(bytes(damage(bytearray(p.read_bytes()))))
    return replay(p, site, sc.sensor_model(), ReplayOptions(coarse_s=coarse_s)), p


def _with(b, t=None, gyro=None, accel=None):
    return ImuBatch(b.t if t is None else t, b.gyro if gyro is None else gyro, b.accel if accel is None else accel, b.mag)


def _yaw_ok(doc, truth_deg=45.0, tol=1.5):
    return abs((doc["attitude"]["yaw_deg"] - truth_deg + 180) % 360 - 180) < tol


def test_random_bytes_between_frames_are_skipped_and_counted(tmp_path, rest):
    rng = np.random.default_rng(0)

    def junk(d):
        out = bytearray()
        for i in range(0, len(d), 5000):
            out += d[i:i + 5000] + bytes(rng.integers(0, 256, 37, dtype=np.uint8))
        return out

    doc, _ = _replay(tmp_path, rest, damage=junk)
    assert doc["status"] == "aligned" and doc["input"]["corrupt"] > 0 and _yaw_ok(doc)
    assert doc["input"]["samples"] > 0.95 * len(rest)


def test_crc_failing_frames_are_skipped_and_counted(tmp_path, rest):
    def flip(d):
        for i in range(1000, len(d), 3001):
            d[i] ^= 0x55
        return d

    doc, _ = _replay(tmp_path, rest, damage=flip)
    assert doc["status"] == "aligned" and doc["input"]["corrupt"] > 100 and _yaw_ok(doc)


def test_a_truncated_log_aligns_on_what_is_complete(tmp_path, rest):
    doc, _ = _replay(tmp_path, rest, damage=lambda d: d[:len(d) // 2 + 13])
    assert doc["status"] == "aligned" and abs(doc["input"]["samples"] - len(rest) / 2) < 0.02 * len(rest)


def test_nan_samples_are_dropped_with_a_warning(tmp_path, rest):
    g = rest.gyro.copy()
    g[100:110, 0] = np.nan
    a = rest.accel.copy()
    a[5000, 1] = np.inf
    doc, _ = _replay(tmp_path, _with(rest, gyro=g, accel=a))
    assert doc["status"] == "aligned"
    assert any("11 of 24000 samples had NaN or Inf" in w for w in doc["warnings"])


def test_int16_saturation_is_dropped_with_a_warning(tmp_path, rest):
    a = rest.accel.copy()
    a[2000:2005, 2] = -40 * 9.80665  # beyond the int16 milli-g range
    doc, _ = _replay(tmp_path, _with(rest, accel=a), message="SCALED_IMU")
    assert doc["status"] == "aligned"
    assert any("5 of 24000 samples were at the int16 limit" in w for w in doc["warnings"])


@pytest.mark.parametrize("scale, hint", [(1 / 9.80665, "looks like g units"),
                                         (1 / 9.80665e-3, "looks like milli-g read as m/s^2")])
def test_wrongly_scaled_accelerometers_are_refused_with_the_likely_mistake(tmp_path, rest, scale, hint):
    doc, _ = _replay(tmp_path, _with(rest, accel=rest.accel * scale))
    assert doc["status"] == "bad_input" and hint in doc["message"] and doc["attitude"] is None


def test_a_timestamp_gap_restarts_the_alignment_and_says_so(tmp_path, rest):
    t = rest.t.copy()
    t[3000:] += 10.0
    doc, _ = _replay(tmp_path, _with(rest, t=t))
    assert doc["status"] == "aligned" and _yaw_ok(doc)
    assert any("no IMU data for 10.0 s" in w and "restarted after it" in w for w in doc["warnings"])
    assert not any("motion detected" in w for w in doc["warnings"])  # a gap is not called motion


def test_a_clock_that_goes_back_keeps_the_longest_run(tmp_path, rest):
    t = rest.t.copy()
    t[3000:] -= 20.0
    doc, _ = _replay(tmp_path, _with(rest, t=np.maximum(t, 0.0)))
    assert doc["status"] == "aligned" and any("the clock went back" in w for w in doc["warnings"])


def test_near_the_pole_a_gyrocompass_heading_is_not_printed(tmp_path):
    sc = load_scenario("self-tactical")
    r = simulate(sc, 0, duration_s=90.0)
    doc, _ = _replay(tmp_path, r.imu, site=Site(89.5, 0.0, 0.0), sc=sc, coarse_s=30.0)
    assert doc["status"] == "aligned" and doc["attitude"]["yaw_deg"] is None
    assert doc["attitude"]["heading_source"] == "none" and doc["attitude"]["roll_deg"] is not None


@pytest.mark.parametrize("argv, words", [
    (["--lat", "95"], "--lat must be within [-90, 90], got 95"),
    (["--lat", "47", "--coarse-s", "-3"], "--coarse-s must be within [1, 3600], got -3"),
    (["--lat", "47", "--sensor", "nonesuch"], "nonesuch"),
])
def test_invalid_sites_and_options_are_refused_without_traceback(tmp_path, rest, argv, words):
    p = tmp_path / "x.tlog"
    write_tlog(p, rest[:1000])
    pr = subprocess.run([sys.executable, "-m", "aligner", "replay", str(p), *argv], capture_output=True, text=True)
    assert pr.returncode == 4 and words in pr.stderr and "Traceback" not in pr.stderr


def test_bad_config_file_is_refused_naming_the_key(tmp_path, rest):
    p = tmp_path / "x.tlog"
    write_tlog(p, rest[:1000])
    cfg = tmp_path / "c.toml"
    cfg.write_text("[alignment]\ncoarse_secs = 3\n")
    pr = subprocess.run([sys.executable, "-m", "aligner", "replay", str(p), "--lat", "47", "--config", str(cfg)],
                        capture_output=True, text=True)
    assert pr.returncode == 4 and "coarse_secs" in pr.stderr and "Traceback" not in pr.stderr


def test_headless_json_of_a_damaged_log_is_valid_json(tmp_path, rest):
    p = tmp_path / "x.tlog"
    write_tlog(p, rest)
    d = bytearray(p.read_bytes())
    for i in range(500, len(d), 777):
        d[i] ^= 0xFF
    p.write_bytes(bytes(d))
    pr = subprocess.run([sys.executable, "-m", "aligner", "replay", str(p), "--lat", "34.35", "--lon", "58.68",
                         "--coarse-s", "10", "--headless"], capture_output=True, text=True)
    doc = json.loads(pr.stdout)
    assert doc["schema"] == "aligner.result/1" and "Traceback" not in pr.stderr
    assert pr.returncode == {"aligned": 0, "not_converged": 2, "no_data": 3, "bad_input": 4, "motion": 5}[doc["status"]]
