"""The guided turn end to end: a tactical IMU in one orientation, an emulated vehicle that
turns when told (``obey_turn``), the live aligner over real loopback sockets (UDP with the
px4 flavour, TCP with ardupilot's) and real pymavlink frames. The aligner asks for the turn
once the rest has shown that one orientation cannot give the heading; the vehicle hears
the STATUSTEXT and turns; the aligner follows the turn and the new rest and says the turn
was enough, with the heading sigma before and after."""

import math

import numpy as np
import pytest

from drivers.publish import TURN_TEXT

from ._harness import run_pair


@pytest.mark.slow
@pytest.mark.parametrize("transport, flavor", [("udp", "px4"), ("tcp", "ardupilot")])
def test_the_vehicle_turns_when_told_and_the_turn_is_reported_enough(transport, flavor):
    out = run_pair("self-tactical", transport=transport, flavor=flavor, speed=20.0, limit_s=90.0,
                   vehicle_kw={"obey_turn": True})
    doc, v, events = out.doc, out.vehicle, out.events
    turns = [t for t in v.turns if not t.get("refused")]
    assert len(turns) == 1, v.turns
    turn = turns[0]
    assert turn["prefix_identical"] and turn["prefix_samples"] >= turn["sent_before"], turn

    # the instruction went out as STATUSTEXT, and the vehicle turned only after hearing it
    told = [s for s in out.summary["statustext"] if s["text"].startswith(TURN_TEXT)]
    assert told, [s["text"] for s in out.summary["statustext"]]
    assert told[0]["severity"] == 4 and "about 90 deg and leave it still" in told[0]["text"]
    assert told[0]["t"] <= turn["heard_s"] < turn["start_s"]
    moved = v.sim.truth.motion_intervals
    assert len(moved) == 1 and moved[0][0] == pytest.approx(turn["start_s"]), moved
    i0 = int(np.searchsorted(v.sim.truth.t, turn["heard_s"]))
    yaw = np.rad2deg(v.sim.truth.euler_rad[:, 2])
    assert np.all(yaw[:i0] == yaw[0]), "the vehicle turned before it was told"
    assert yaw[-1] - yaw[0] == pytest.approx(90.0, abs=1e-6)

    # the guidance events: the instruction (from the data, after the profile's min_fine_s
    # of fine alignment at rest), the turn, the new rest, enough
    g = [e["guidance"] for e in events if e.get("event") == "guidance"]
    states = [x["state"] for x in g]
    assert states == ["turn", "turning", "resting", "enough"], states
    first = g[0]
    assert first["action"] == "turn the vehicle about 90 deg and leave it still"
    assert "heading" in first["resolves"] and first["t_instructed_s"] >= 30.0 + 60.0 - 1.0
    assert first["t_instructed_s"] < turn["heard_s"]
    assert g[1]["t_turn_start_s"] >= first["t_instructed_s"]
    assert g[2]["turned_deg"] == pytest.approx(90.0, abs=5.0)

    # the result: aligned after the turn, the guidance block with the sigmas before and after
    assert doc["status"] == "aligned", doc["message"]
    gd = doc["guidance"]
    assert gd["state"] == "enough" and gd["action"] is None
    before, after = gd["heading_sigma_before_deg"], gd["heading_sigma_after_deg"]
    assert before > 5.0 and after <= gd["target_deg"]["heading"] < before, gd
    assert doc["attitude"]["sigma_deg"][2] <= after + 1e-9
    err = (doc["attitude"]["yaw_deg"] - math.degrees(v.sim.truth.euler_rad[-1, 2]) + 180.0) % 360.0 - 180.0
    assert abs(err) <= 3.0 * doc["attitude"]["sigma_deg"][2] + 0.05, (err, doc["attitude"]["sigma_deg"])
    texts = [s["text"] for s in out.summary["statustext"]]
    assert any(t.startswith("ALN the turn was enough: heading sigma") for t in texts), texts
