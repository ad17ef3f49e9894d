"""What goes back to the vehicle, encoded and decoded with pymavlink."""

import math
from dataclasses import replace

import numpy as np
import pytest

from aligner.attitude import dcm_to_euler, dcm_to_quat, quat_to_dcm
from aligner.configfiles import load_sensor_profile
from aligner.earth import Site
from aligner.observability import attitude_correlation
from aligner.service.replay import replay_record
from aligner.service.result import result_document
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
def rec(tmp_path_factory):
    sc = load_scenario("self-tactical")
    r = simulate(sc, 0, duration_s=200.0)
    p = tmp_path_factory.mktemp("pub") / "st.tlog"
    write_tlog(p, r.imu)
    s = r.truth.site.as_dict()
    return replay_record(p, Site(s["lat_deg"], s["lon_deg"], s["alt_m"]), load_sensor_profile("tactical"))


@pytest.mark.slow
def test_result_messages_match_the_result(rec):
    doc = result_document(rec)
    assert doc["status"] == "aligned"
    got = {m.get_type(): m for m in _roundtrip(publish.result_messages(rec, 123_000_000))}
    att = got["ATTITUDE_QUATERNION_COV"]
    r, p, y = np.rad2deg(dcm_to_euler(quat_to_dcm(att.q)))
    assert r == pytest.approx(doc["attitude"]["roll_deg"], abs=1e-4)
    assert p == pytest.approx(doc["attitude"]["pitch_deg"], abs=1e-4)
    assert y % 360 == pytest.approx(doc["attitude"]["yaw_deg"], abs=1e-3)
    for i in range(3):  # (the printed sigma to its sixth decimal: the message's is the estimate's own)
        assert math.sqrt(att.covariance[4 * i]) == pytest.approx(math.radians(doc["attitude"]["sigma_deg"][i]),
                                                                 abs=math.radians(1e-6))
    # the full covariance: the printed sigmas with the filter's correlations, symmetric and
    # positive semidefinite (MAVLink's NaN means "unknown" only in the first element)
    # (the estimate's sigmas and correlations; the printed ones to their decimals)
    cov = np.array(att.covariance, float).reshape(3, 3)
    s = np.asarray(rec.estimate.euler_sigma, float)
    rho = attitude_correlation(rec.estimate)
    assert np.all(np.isfinite(cov)) and np.allclose(cov, cov.T, rtol=1e-5)
    assert np.allclose(cov, rho * np.outer(s, s), rtol=1e-6, atol=0)
    assert np.allclose(rho, np.array(doc["attitude"]["correlation"], float), rtol=0, atol=5e-5)
    assert np.all(np.abs(rho[~np.eye(3, dtype=bool)]) < 1) and np.any(rho[~np.eye(3, dtype=bool)] != 0)
    assert np.linalg.eigvalsh(rho).min() > -1e-4
    dv = {m.name: m for m in _roundtrip(publish.bias_vectors(rec, 1))}
    assert set(dv) == {"ACCBIAS", "GYRBIAS", "ACCSIG", "GYRSIG"}
    # unobservable biases go out as NaN, never as numbers
    assert math.isnan(dv["ACCBIAS"].x) and math.isnan(dv["GYRBIAS"].y)
    assert dv["ACCBIAS"].z == pytest.approx(doc["accel_bias"]["value_ug"][2] * 9.80665e-6, rel=1e-5)
    mask = int(next(m for m in _roundtrip(publish.named_values(rec, "result", 1.0, 5)) if m.name == "ALN_OBS").value)
    assert mask == sum(1 << i for i, b in enumerate(doc["accel_bias"]["observable"] + doc["gyro_bias"]["observable"]) if b)
    assert not any(t in publish.FORBIDDEN for t in got)


def test_the_published_values_are_the_estimates_own(rec):
    """The quaternion is the estimate's C_b_n itself (not its printed degrees turned back
    into a rotation), the sigmas and biases its SI values, to the precision of the
    message's float32 fields."""
    est = rec.attitude
    (att,) = _roundtrip([publish.attitude_cov(rec, 1)])
    q = np.array(att.q, float)
    assert np.allclose(q, dcm_to_quat(est.C_b_n), rtol=0, atol=1e-7)  # float32: 6e-8 per unit component
    assert np.abs(quat_to_dcm(q) - est.C_b_n).max() < 3e-7
    # computed in float64 before the float32 encoding, the message holds C_b_n's quaternion
    q64 = np.array(publish.attitude_cov(rec, 1).q, float)
    assert np.array_equal(q64, dcm_to_quat(est.C_b_n))
    cov = np.array(publish.attitude_cov(rec, 1).covariance, float).reshape(3, 3)
    assert np.allclose(np.sqrt(np.diag(cov)), np.asarray(est.euler_sigma, float), rtol=1e-15, atol=0)
    dv = {m.name: m for m in publish.bias_vectors(rec, 1)}
    assert [dv["GYRSIG"].x, dv["GYRSIG"].y, dv["GYRSIG"].z] == [a.sigma for a in est.gyro_bias]
    assert dv["ACCBIAS"].z == est.accel_bias[2].value
    (hdg,) = [m for m in publish.named_values(rec, "result", 1.0, 1) if m.name == "HDG_SIG"]
    assert hdg.value == est.euler_sigma[2]


def test_a_withheld_or_missing_attitude_is_not_published(rec):
    for r in (replace(rec, withheld=True), replace(rec, estimate=None), None):
        assert publish.attitude_cov(r, 1) is None and publish.bias_vectors(r, 1) == []
        assert publish.observability_mask(r) == 0
        assert [m.name for m in publish.named_values(r, "fine", 0.5, 1)] == ["ALN_PHASE", "ALN_PROG", "ALN_OBS"]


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


def test_no_heading_goes_out_as_nan(rec):
    est = rec.estimate
    r = replace(rec, estimate=replace(est, euler=(est.euler[0], est.euler[1], None)))
    rho = attitude_correlation(r.estimate)
    assert np.all(np.isnan(rho[2])) and np.all(np.isnan(rho[:, 2])) and np.isfinite(rho[0, 1])
    att = _roundtrip([publish.attitude_cov(r, 1)])[0]
    cov = np.array(att.covariance, float).reshape(3, 3)
    assert np.all(np.isnan(cov[2])) and np.all(np.isnan(cov[:, 2]))  # the yaw's row and column
    sig = est.euler_sigma
    assert np.all(np.isfinite(cov[:2, :2])) and cov[0, 1] == pytest.approx(rho[0, 1] * sig[0] * sig[1], rel=1e-5)
    _, _, y = np.rad2deg(dcm_to_euler(quat_to_dcm(att.q)))
    assert y == pytest.approx(0.0, abs=1e-6)  # the level attitude, yaw 0 by convention
    assert not any(m.name == "HDG_SIG" for m in _roundtrip(publish.named_values(r, "fine", 0.5, 1)))
    r = replace(r, estimate=replace(r.estimate, euler_sigma=np.full(3, np.nan)))
    att = _roundtrip([publish.attitude_cov(r, 1)])[0]
    assert math.isnan(att.covariance[0]) and all(c == 0.0 for c in att.covariance[1:])




def test_a_small_sigma_keeps_its_digits_in_the_document(rec):
    # a reference-aided attitude's sigma is 1e-5 deg, a navigation gyro's bias sigma far
    # below 1e-6 deg/h: the document keeps six significant digits of each, never a 0
    from aligner import units as u
    from aligner.observability import AxisReport

    est = rec.estimate
    tiny = replace(est, euler_sigma=np.deg2rad([1.44321e-5, 3.2e-8, 13.7123456789]),
                   gyro_bias=tuple(AxisReport(a.value, 4.4e-8 * u.DPH, a.observable) for a in est.gyro_bias))
    doc = result_document(replace(rec, estimate=tiny))
    assert doc["attitude"]["sigma_deg"] == pytest.approx([1.44321e-5, 3.2e-8, 13.712346], rel=1e-6)
    assert doc["gyro_bias"]["sigma_dph"] == pytest.approx([4.4e-8] * 3, rel=1e-6)
