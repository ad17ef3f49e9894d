"""--write-heading end to end: the aligned gyrocompass heading goes to the emulated
autopilot's fixed-yaw compass calibration, and its compass then reads the true heading."""

import math
from pathlib import Path

import numpy as np
import pytest

from aligner.attitude import euler_to_dcm
from aligner.service.session import SessionOptions
from drivers.heading import HeadingError, heading_plan

from ._harness import run_pair

ROOT = Path(__file__).resolve().parents[2]


def _compass_heading_deg(vehicle, offset, i0, i1):
    """The true heading the vehicle's compass gives over samples i0..i1 (its mean field
    less ``offset``, tilt-compensated at the true roll and pitch, plus the declination)."""
    m = (vehicle._cm[i1] - vehicle._cm[i0]) / (vehicle._cn[i1] - vehicle._cn[i0]) - offset
    tr = vehicle.sim.truth
    roll, pitch = tr.euler_rad[i1 - 1][:2]
    h = euler_to_dcm(roll, pitch, 0.0) @ m
    return math.degrees(math.atan2(-h[1], h[0]) + tr.declination_rad)


def _wrap(x):
    return (x + 180.0) % 360.0 - 180.0


@pytest.mark.slow
@pytest.mark.parametrize("flavor", ["ardupilot", "px4"])
def test_the_gyrocompass_heading_calibrates_the_autopilots_compass(tmp_path, flavor):
    # two-position (a tactical IMU, gyrocompass heading after its turn) whose vehicle has
    # a compass with an uncalibrated hard iron; the aligner leaves the compass out
    # (--aiding zupt): the point is to calibrate it
    sc = tmp_path / "two-position-compass.toml"
    sc.write_text((ROOT / "config" / "scenarios" / "two-position.toml").read_text().replace(
        'name = "two-position"', 'name = "two-position-compass"')
        + "\n[mag]\nhard_iron_mgauss = [40.0, 150.0, 20.0]\nnoise_mgauss = 1.0\n")
    out = run_pair(str(sc), transport="udp", flavor=flavor, speed=40.0, duration_s=420.0,
                   session=SessionOptions(coarse_s=30.0), limit_s=60.0, write_heading=True, aiding="zupt")
    doc, v = out.doc, out.vehicle
    assert doc["status"] == "aligned" and doc["attitude"]["heading_source"] == "gyrocompass", doc["message"]
    rep = doc["heading_write"]
    assert rep["result"] == "ACCEPTED" and not rep.get("error") and rep["dry_run"] is False, rep
    assert rep["yaw_deg"] == doc["attitude"]["yaw_deg"] and rep["command"] == 42006
    assert v.mag_cal is not None and v.mag_cal["yaw_deg"] == pytest.approx(rep["yaw_deg"], abs=1e-4)
    sig = doc["attitude"]["sigma_deg"][2]
    i1 = len(v._tl) - 1
    i0 = i1 - 400  # the last 4 s of the rest
    true_yaw = math.degrees(v.sim.truth.euler_rad[i1 - 1][2])
    before = _wrap(_compass_heading_deg(v, np.zeros(3), i0, i1) - true_yaw)
    after = _wrap(_compass_heading_deg(v, v.mag_offset, i0, i1) - true_yaw)
    assert abs(before) > 3.0, before  # the hard iron turned the compass
    assert abs(after) <= 3.0 * sig + 0.1, (after, sig)  # now within the aligner's heading sigma


def _doc(**att):
    a = {"roll_deg": 1.0, "pitch_deg": -1.0, "yaw_deg": 45.0, "sigma_deg": [0.01, 0.01, 0.2],
         "heading_source": "gyrocompass"}
    a.update(att)
    return {"status": "aligned", "attitude": a, "site": {"lat_deg": 34.0, "lon_deg": 58.0}}


@pytest.mark.parametrize("doc, moving, why", [
    (_doc(heading_source="magnetometer"), False, "not the gyrocompass or a reference"),
    (_doc(heading_source="gyrocompass+magnetometer"), False, "not the gyrocompass or a reference"),
    (_doc(sigma_deg=[0.01, 0.01, 1.5]), False, "above the 1 deg"),
    (_doc(yaw_deg=None, heading_source="none"), False, "no heading"),
    (dict(_doc(), status="not_converged"), False, "not aligned"),
    (_doc(), True, "moving"),
])
def test_what_is_never_handed_on(doc, moving, why):
    with pytest.raises(HeadingError, match=why):
        heading_plan(doc, 1.0, moving)
    assert heading_plan(_doc(), 1.0, False) == {"yaw_deg": 45.0, "sigma_deg": 0.2, "lat_deg": 34.0, "lon_deg": 58.0}


def test_a_dry_run_sends_nothing_and_an_unanswered_command_is_said():
    import asyncio

    from drivers.heading import MAV_CMD_FIXED_MAG_CAL_YAW, AckWaiter, write_heading

    sent = []
    waiter = AckWaiter(MAV_CMD_FIXED_MAG_CAL_YAW, source=(1, 1))
    rep = asyncio.run(write_heading(sent.append, waiter, (1, 1), _doc(), dry_run=True))
    assert sent == [] and rep["dry_run"] is True and rep["result"] is None and rep["yaw_deg"] == 45.0

    async def unanswered():
        w = AckWaiter(MAV_CMD_FIXED_MAG_CAL_YAW, source=(1, 1))
        orig = w.send_and_wait
        w.send_and_wait = lambda send, make: orig(send, make, timeout_s=0.05, retries=1)
        return await write_heading(sent.append, w, (1, 1), _doc())

    rep = asyncio.run(unanswered())
    assert len(sent) == 2 and sent[0].command == MAV_CMD_FIXED_MAG_CAL_YAW and sent[0].param1 == 45.0
    assert "no COMMAND_ACK" in rep["error"] and rep["result"] is None
