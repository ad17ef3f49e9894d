"""What goes back to the vehicle, encoded and decoded with pymavlink."""

import math

import numpy as np
import pytest

from aligner.attitude import quat_to_dcm, dcm_to_euler
from aligner.earth import Site
from aligner.service.config import load_sensor_profile
from aligner.service.replay import replay
from drivers import publish
from drivers.links import mavlink2 as mv
from sim.scenario import load_scenario, simulate
from sim.tlog import write_tlog


def _roundtrip(msgs):
    tx = mv.MAVLink(None, 1, publish.MAV_COMP_ID_ONBOARD_COMPUTER)
    rx = mv.MAVLink(None)
    buf = b"".join(m.pack(tx) for m in msgs)
    return rx.parse_buffer(buf)


@pytest.fixture(scope="module")
def doc(tmp_path_factory):
    sc = load_scenario("self-tactical")
    r = simulate(sc, 0, duration_s=200.0)
    p = tmp_path_factory.mktemp("pub") / "st.tlog"
    write_tlog(p, r.imu)
    s = r.truth.site.as_dict()
    return replay(p, Site(s["lat_deg"], s["lon_deg"], s["alt_m"]), load_sensor_profile("tactical"))


@pytest.mark.slow
def test_result_messages_match_the_result(doc):
    assert doc["status"] == "aligned"
    got = {m.get_type(): m for m in _roundtrip(publish.result_messages(doc, 123_000_000))}
    att = got["ATTITUDE_QUATERNION_COV"]
    r, p, y = np.rad2deg(dcm_to_euler(quat_to_dcm(att.q)))
    assert r == pytest.approx(doc["attitude"]["roll_deg"], abs=1e-4)
    assert p == pytest.approx(doc["attitude"]["pitch_deg"], abs=1e-4)
    assert y % 360 == pytest.approx(doc["attitude"]["yaw_deg"], abs=1e-3)
    for i in range(3):
        assert att.covariance[4 * i] == pytest.approx(math.radians(doc["attitude"]["sigma_deg"][i]) ** 2, rel=1e-5)
    # the full covariance: the printed sigmas with the filter's correlations, symmetric and
    # positive semidefinite (MAVLink's NaN means "unknown" only in the first element)
    cov = np.array(att.covariance, float).reshape(3, 3)
    s = np.radians(doc["attitude"]["sigma_deg"])
    rho = np.array(doc["attitude"]["correlation"], float)
    assert np.all(np.isfinite(cov)) and np.allclose(cov, cov.T, rtol=1e-5)
    assert np.allclose(cov, rho * np.outer(s, s), rtol=1e-4, atol=0)
    assert np.all(np.abs(rho[~np.eye(3, dtype=bool)]) < 1) and np.any(rho[~np.eye(3, dtype=bool)] != 0)
    assert np.linalg.eigvalsh(rho).min() > -1e-4
    dv = {m.name: m for m in _roundtrip(publish.bias_vectors(doc, 1))}
    assert set(dv) == {"ACCBIAS", "GYRBIAS", "ACCSIG", "GYRSIG"}
    # unobservable biases go out as NaN, never as numbers
    assert math.isnan(dv["ACCBIAS"].x) and math.isnan(dv["GYRBIAS"].y)
    assert dv["ACCBIAS"].z == pytest.approx(doc["accel_bias"]["value_ug"][2] * 9.80665e-6, rel=1e-5)
    mask = int(next(m for m in _roundtrip(publish.named_values(doc, "result", 1.0, 5)) if m.name == "ALN_OBS").value)
    assert mask == sum(1 << i for i, b in enumerate(doc["accel_bias"]["observable"] + doc["gyro_bias"]["observable"]) if b)
    assert not any(t in publish.FORBIDDEN for t in got)


def test_heartbeat_as_onboard_controller():
    hb = _roundtrip([publish.heartbeat(True), publish.heartbeat(False)])
    assert hb[0].type == mv.MAV_TYPE_ONBOARD_CONTROLLER and hb[0].autopilot == mv.MAV_AUTOPILOT_INVALID
    assert hb[0].system_status == mv.MAV_STATE_CALIBRATING and hb[1].system_status == mv.MAV_STATE_STANDBY
    assert hb[0].get_srcComponent() == 191
    with pytest.raises(ValueError, match="255"):
        publish.check_component(255)


def test_statustext_chunks_join_back():
    text = "ALN aligned: roll 2.000, pitch -1.500 deg, heading 45.00 deg (gyrocompass) " * 2
    msgs = _roundtrip(publish.statustext(text, mv.MAV_SEVERITY_NOTICE, 7))
    assert all(len(m.text) <= 50 for m in msgs) and len(msgs) == math.ceil(len(" ".join(text.split())) / 50)
    assert len({m.id for m in msgs}) == 1 and [m.chunk_seq for m in msgs] == list(range(len(msgs)))
    assert "".join(m.text for m in msgs) == " ".join(text.split())
    assert _roundtrip(publish.statustext("short", mv.MAV_SEVERITY_INFO))[0].id == 0


def test_no_heading_goes_out_as_nan(doc):
    d = dict(doc)
    d["attitude"] = dict(doc["attitude"], yaw_deg=None)
    d["attitude"]["correlation"] = [[1.0, 0.1, None], [0.1, 1.0, None], [None, None, None]]
    att = _roundtrip([publish.attitude_cov(d, 1)])[0]
    cov = np.array(att.covariance, float).reshape(3, 3)
    assert np.all(np.isnan(cov[2])) and np.all(np.isnan(cov[:, 2]))  # the yaw's row and column
    assert np.all(np.isfinite(cov[:2, :2])) and cov[0, 1] == pytest.approx(
        0.1 * math.radians(d["attitude"]["sigma_deg"][0]) * math.radians(d["attitude"]["sigma_deg"][1]), rel=1e-5)
    r, p, y = np.rad2deg(dcm_to_euler(quat_to_dcm(att.q)))
    assert y == pytest.approx(0.0, abs=1e-6)  # the level attitude, yaw 0 by convention
    d["attitude"] = dict(d["attitude"], sigma_deg=[None, None, None])
    att = _roundtrip([publish.attitude_cov(d, 1)])[0]
    assert math.isnan(att.covariance[0]) and all(c == 0.0 for c in att.covariance[1:])
    assert not any(m.name == "HDG_SIG" for m in _roundtrip(publish.named_values(d, "fine", 0.5, 1)))
