"""Replay of simulated telemetry logs reproduces the core's accuracy."""

import numpy as np
import pytest

from aligner.earth import Site
from aligner.service.replay import ReplayOptions, replay
from sim.scenario import load_scenario, simulate
from sim.tlog import write_tlog

pytestmark = pytest.mark.slow


def _replay(tmp_path, name, message, seed=0, **opts):
    sc = load_scenario(name)
    r = simulate(sc, seed)
    path = tmp_path / f"{name}.tlog"
    write_tlog(path, r.imu, message=message)
    s = r.truth.site.as_dict()
    site = Site(s["lat_deg"], s["lon_deg"], s["alt_m"])
    doc = replay(path, site, sc.sensor_model(), ReplayOptions(**opts))
    return doc, r


def _euler_err(doc, r):
    e = np.deg2rad([doc["attitude"]["roll_deg"], doc["attitude"]["pitch_deg"], doc["attitude"]["yaw_deg"]]) - r.truth.euler_rad[-1]
    e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi
    return e


@pytest.mark.parametrize("method", ["conventional", "proposed"])
def test_two_position_tlog(tmp_path, method):
    doc, r = _replay(tmp_path, "two-position", "HIGHRES_IMU", method=method)
    assert doc["status"] == "aligned", doc["message"]
    e = _euler_err(doc, r)
    sig = np.deg2rad(doc["attitude"]["sigma_deg"])
    assert sig[2] < np.deg2rad(0.5) and abs(e[2]) < 3 * sig[2]
    assert all(doc["accel_bias"]["observable"]) and doc["input"]["message"] == "HIGHRES_IMU"


def test_self_tactical_tlog_reports_the_unobservable_biases_as_null(tmp_path):
    doc, r = _replay(tmp_path, "self-tactical", "HIGHRES_IMU")
    assert doc["status"] == "aligned"
    assert doc["accel_bias"]["value_ug"][:2] == [None, None] and doc["gyro_bias"]["value_dph"][:2] == [None, None]
    assert abs(np.rad2deg(_euler_err(doc, r)[2])) == pytest.approx(10.5, abs=1.1)


def test_paper_tlog_with_reference_attitude(tmp_path):
    sc = load_scenario("paper")
    rpy = tuple(np.rad2deg(simulate(sc, 0).truth.euler_rad[0]))
    doc, r = _replay(tmp_path, "paper", "HIGHRES_IMU", aiding="reference", reference_rpy_deg=rpy)
    assert doc["status"] == "aligned" and doc["attitude"]["heading_source"] == "reference"
    ba = np.array(doc["accel_bias"]["value_ug"]) - r.truth.accel_bias[-1] / 9.80665e-6
    assert np.all(np.abs(ba) < 3.5 * np.array(doc["accel_bias"]["sigma_ug"]))


def test_mems_scaled_tlog_int16(tmp_path):
    doc, r = _replay(tmp_path, "mems-scaled", "SCALED_IMU")
    assert doc["status"] == "aligned" and doc["input"]["message"] == "SCALED_IMU"
    assert doc["attitude"]["heading_source"] == "magnetometer"
    assert abs(np.rad2deg(_euler_err(doc, r)[2])) < 1.5  # WMM declination, calibrated compass
    bg = np.array(doc["gyro_bias"]["value_dph"]) - r.truth.gyro_bias[-1] / 4.84813681109536e-06
    assert np.all(np.abs(bg) < 3.5 * np.array(doc["gyro_bias"]["sigma_dph"]))


def test_speed_paces_the_replay_by_the_log_clock(tmp_path):
    import time

    sc = load_scenario("mems")
    r = simulate(sc, 0, duration_s=14.0)
    path = tmp_path / "m.tlog"
    write_tlog(path, r.imu)
    s = r.truth.site.as_dict()
    site = Site(s["lat_deg"], s["lon_deg"], s["alt_m"])
    t0 = time.monotonic()
    doc = replay(path, site, sc.sensor_model(), ReplayOptions(speed=7.0, coarse_s=10.0))
    wall = time.monotonic() - t0
    assert doc["status"] == "aligned"
    assert wall >= 13.0 / 7.0 * 0.9  # at 7x real time, 14 s of log takes about 2 s
