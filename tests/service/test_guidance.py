"""The guided turn (aligner.service.guidance) on simulated data through the Session: the
instruction comes from what the rest showed, the turn and the new rest are followed, and
the result says whether the turn was enough."""

from dataclasses import replace

import numpy as np
import pytest

from aligner.observability import Estimate
from aligner.service.config import load_convergence
from aligner.service.convergence import Convergence
from aligner.service.dashboard import render
from aligner.service.guidance import TURN_ACTION, unresolved
from aligner.service.result import result_document
from aligner.service.session import Session, SessionOptions, aiding_for
from aligner.service.status import Status
from drivers.publish import TURN_TEXT, guidance_statustext
from sim.motion import YawTurn
from sim.scenario import load_scenario, simulate

from .test_dashboard import screen


def _run(name, turn_at=None, angle=90.0, etas=None, **opts):
    """Feed the scenario in 1 s batches; returns (result, [(t, guidance) at each change]);
    ``etas`` (a list): each batch's (guidance state, session ETA, progress) appended."""
    sc = load_scenario(name)
    if turn_at is not None:
        sc = replace(sc, motion=tuple(sc.motion) + (YawTurn(turn_at, angle, 10.0, 0.5),))
    imu = simulate(sc, 0).imu
    s = Session(sc.site.site, sc.sensor_model(), aiding_for(sc.site.site, imu), SessionOptions(**opts),
                load_convergence(sc.sensor))
    seen, last = [], "start"
    step = int(sc.rate_hz)
    for i in range(0, len(imu), step):
        r = s.feed(imu[i:i + step])
        g = s.running.guidance if s.running is not None else None
        if etas is not None and s.phase == "fine":
            etas.append((g and g["state"], s.eta_s, s.progress))
        key = g and (g["state"], g["instructions"])
        if key != last:
            last = key
            seen.append((s.t_last, g))
        if r is not None:
            break
    return result_document(r or s.finish()), seen


def test_the_instruction_the_turn_the_rest_and_enough():
    doc, seen = _run("self-tactical", turn_at=100.0)
    states = [g["state"] if g else None for _, g in seen]
    assert states == [None, "turn", "turning", "resting", "enough"], states
    t_told, told = seen[1]
    # told once the profile's min_fine_s (60 s) of fine alignment after the 30 s coarse
    # window showed a gyrocompass heading at its one-orientation floor, before the turn
    assert 90.0 <= t_told < 100.0 and told["action"] == TURN_ACTION
    assert told["resolves"] == ["heading", "level"] and told["heading_sigma_before_deg"] > 10.0
    assert seen[2][1]["t_turn_start_s"] == pytest.approx(100.0, abs=0.6)
    assert seen[3][1]["turned_deg"] == pytest.approx(90.0, abs=2.0)
    g = doc["guidance"]
    assert doc["status"] == "aligned" and g["state"] == "enough" and g["action"] is None
    assert g["heading_sigma_after_deg"] <= 0.5 < g["heading_sigma_before_deg"]
    assert g["level_sigma_after_deg"] < g["level_sigma_before_deg"]
    assert g["t_turn_end_s"] < g["t_enough_s"] and "the turn was enough" in g["message"]


def test_no_instruction_when_the_data_already_hold_two_orientations():
    # the turn comes before min_fine_s: by then the heading is determined, nothing to ask
    doc, seen = _run("self-tactical", turn_at=45.0, fine_s=120.0)
    assert all(g is None for _, g in seen), seen
    assert doc["guidance"] is None and doc["observability"]["attitude"] == [True, True, True]


def test_without_a_turn_the_result_advises_one():
    doc, seen = _run("self-tactical", fine_s=100.0)
    assert [g["state"] for _, g in seen if g] == ["turn"]
    g = doc["guidance"]
    assert g["state"] == "advised" and g["action"] == TURN_ACTION and "heading" in g["resolves"]
    assert g["heading_sigma_after_deg"] is None and "then align again" in g["message"]


def test_a_compass_heading_is_not_turned_for_but_the_mems_level_is():
    # industrial MEMS with a compass: the session stops after min_fine_s (the level at its
    # prior's floor has settled); the result advises a turn for the level only
    doc, _ = _run("mems")
    g = doc["guidance"]
    assert doc["attitude"]["heading_source"] == "magnetometer"
    assert g["state"] == "advised" and g["resolves"] == ["level"] and g["level_sigma_before_deg"] > 1.0


def test_waiting_for_the_turn_a_mems_level_is_resolved_by_it():
    # the same MEMS alignment told to wait: it does not stop at its level floor after
    # min_fine_s but asks for the turn, follows it, and ends after the new rest with the
    # level the two orientations give
    etas = []
    doc, seen = _run("mems", turn_at=70.0, wait_for_turn=True, etas=etas)
    states = [g["state"] if g else None for _, g in seen]
    # while the turn is awaited there is no ETA (the operator decides), and the progress
    # runs toward the fine limit rather than standing at 100 %
    waiting = [(e, p) for st, e, p in etas if st in ("turn", "turning", "resting")]
    assert waiting and all(e is None and p < 0.9 for e, p in waiting), waiting
    # (resting and enough may come at one check: the level is met as the turn ends)
    assert [x for x in states if x != "resting"] == [None, "turn", "turning", "enough"], states
    g = doc["guidance"]
    assert g["resolves"] == ["level"] and g["level_sigma_before_deg"] > 1.0
    assert doc["status"] == "aligned" and max(doc["attitude"]["sigma_deg"][:2]) <= 0.2, doc["attitude"]["sigma_deg"]
    assert doc["input"]["fine_s"] > 70.0 - 30.0  # it ran past the turn


def test_waiting_for_a_turn_that_never_comes_ends_at_the_fine_limit_with_the_advice():
    doc, seen = _run("mems", wait_for_turn=True, fine_s=60.0)
    assert [g["state"] for _, g in seen if g] == ["turn"]
    assert doc["guidance"]["state"] == "advised" and doc["input"]["fine_s"] >= 59.0


def _est(source="gyrocompass", sig=(0.03, 0.03, 13.7), seen=(False, False, False)):
    """A core estimate (SI) with these sigmas (deg) and this observability."""
    return Estimate(phase="fine", C_b_n=np.eye(3), euler=(0.0, 0.0, np.deg2rad(34.4)),
                    euler_sigma=np.deg2rad(sig), attitude_observable=seen, heading_source=source)


def test_unresolved_takes_only_what_a_turn_resolves():
    c = Convergence(level_sigma_deg=0.01, heading_sigma_deg=0.5)
    assert unresolved(_est(), c) == pytest.approx({"heading": 13.7, "level": 0.03}, rel=1e-12)
    assert unresolved(_est(source="reference"), c) == pytest.approx({"level": 0.03}, rel=1e-12)
    assert unresolved(_est(seen=(True, True, True)), c) == {}
    assert unresolved(_est(sig=(0.005, 0.005, 0.3)), c) == {}  # below the targets: nothing to gain
    assert unresolved(None, c) == {}
    assert unresolved(Estimate(phase="coarse"), c) == {}


def test_the_instruction_on_the_dashboard_and_in_statustext():
    doc, seen = _run("self-tactical", fine_s=65.0)
    told = doc["guidance"]
    running = dict(told, state="turn", message=f"{TURN_ACTION} (heading sigma 13.7 deg)")
    text = screen(render(Status(phase="fine", doc=dict(doc, guidance=running))))
    (line,) = [ln for ln in text.splitlines() if ln.startswith("guide")]
    assert "TURN THE VEHICLE ABOUT 90 DEG AND LEAVE IT STILL" in line and "heading sigma 13.7" in line
    (m, *more) = guidance_statustext(running, 7)
    assert m.text.startswith(TURN_TEXT) and m.severity == 4  # MAV_SEVERITY_WARNING: shown and spoken
    done = dict(told, state="enough", message="the turn was enough: heading sigma 13.7 -> 0.4 deg")
    assert guidance_statustext(done)[0].severity == 5
    text = screen(render(Status(phase="result", doc=dict(doc, guidance=done))))
    assert any(ln.startswith("guide the turn was enough: heading sigma 13.7 -> 0.4") for ln in text.splitlines())


def test_the_monitor_reads_the_guidance_back_from_statustext():
    from aligner.service.monitor import RemoteAligner

    ra = RemoteAligner(1, 191)
    told = {"state": "turn", "message": f"{TURN_ACTION} (heading sigma 13.7 deg, level sigma 0.0287 deg)"}
    for m in guidance_statustext(told, 3):
        ra.add(m)
    g = ra.doc()["guidance"]
    assert g == {"state": "turn", "action": TURN_ACTION, "message": told["message"], "resolves": ["heading", "level"],
                 "heading_sigma_before_deg": 13.7, "heading_sigma_after_deg": None,
                 "level_sigma_before_deg": 0.0287, "level_sigma_after_deg": None}
    for state, text in (("turning", "turning (4 deg so far)"),
                        ("enough", "the turn was enough: heading sigma 13.7 -> 0.407 deg")):
        for m in guidance_statustext({"state": state, "message": text}, 4):
            ra.add(m)
        assert ra.doc()["guidance"]["state"] == state
    assert ra.status("udpin:x").warnings == [] and ra.final_status is None
    text = screen(render(ra.status("udpin:x")))
    assert any(ln.startswith("guide the turn was enough") for ln in text.splitlines()), text


def _over_the_link(msgs):
    """STATUSTEXTs as a ground station receives them: packed by the aligner's side, parsed
    by a separate pymavlink instance."""
    from pymavlink.dialects.v20 import common as mv

    tx, rx = mv.MAVLink(None, srcSystem=1, srcComponent=191), mv.MAVLink(None)
    return [m for b in (m.pack(tx) for m in msgs) for m in rx.parse_buffer(b)]


def test_the_monitor_shows_the_sigmas_and_the_angle_the_messages_carry_and_no_more():
    """Each guidance state the aligner went through, sent as it publishes it (STATUSTEXT),
    gives the monitor the block's published part: resolves, the sigmas before and after
    (to the message's 3 significant digits) and the turn's angle; not the vehicle times,
    the instruction count or the targets, which are not published."""
    from aligner.service.guidance import PUBLISHED
    from aligner.service.monitor import RemoteAligner

    doc, seen = _run("self-tactical", turn_at=100.0)
    ra = RemoteAligner(1, 191)
    blocks = [g for _, g in seen if g is not None]
    assert [g["state"] for g in blocks] == ["turn", "turning", "resting", "enough"]
    for k, g in enumerate(blocks):
        for m in _over_the_link(guidance_statustext(g, k)):
            ra.add(m)
        got = ra.doc()["guidance"]
        assert set(got) <= {"state", "action", "message", *PUBLISHED}, set(got)
        assert (got["state"], got["action"], got["message"]) == (g["state"], g["action"], g["message"])
        assert got["resolves"] == g["resolves"] == ["heading", "level"]
        for key in PUBLISHED[2:]:
            if g[key] is None:
                assert got.get(key) is None, (g["state"], key)
            else:
                assert got[key] == pytest.approx(g[key], rel=5e-3), (g["state"], key, got)
        if g["state"] in ("turning", "resting"):
            assert got["turned_deg"] == pytest.approx(g["turned_deg"], abs=0.5)
    assert got["heading_sigma_before_deg"] > 10.0 and got["heading_sigma_after_deg"] < 1.0
    assert got["turned_deg"] == pytest.approx(90.0, abs=2.0)  # from the resting message, kept
    # and the dashboard's guide line reads as the live one
    text = screen(render(ra.status("udpin:x")))
    assert any(ln.startswith("guide the turn was enough: heading sigma") for ln in text.splitlines()), text


def test_a_message_read_alone_gives_only_what_it_says():
    from aligner.service.guidance import from_message

    g = from_message("turning (4 deg so far)")
    assert g == {"state": "turning", "action": None, "message": "turning (4 deg so far)", "turned_deg": 4.0}
    g = from_message("the turn was enough: level sigma 0.0287 -> 2.51e-05 deg")
    assert g["resolves"] == ["level"] and g["level_sigma_after_deg"] == pytest.approx(2.51e-05)
    assert "heading_sigma_before_deg" not in g and "turned_deg" not in g
    # a new instruction starts afresh: nothing kept from the turn before it
    prev = from_message("at rest after the 12 deg turn: keep it still (heading sigma 13.7 -> 9 deg)")
    g = from_message(f"{TURN_ACTION} (heading sigma 9 deg)", prev)
    assert g["heading_sigma_before_deg"] == 9.0 and g["heading_sigma_after_deg"] is None and "turned_deg" not in g
    assert from_message("aligned: roll 1 deg") is None


def test_a_push_is_not_enough_and_the_instruction_comes_again():
    from sim.motion import Push

    sc = load_scenario("self-tactical")
    sc = replace(sc, motion=(Push(100.0, 2.0, 2.0),))  # 2 deg in 2 s: seen as a turn, too small to help
    imu = simulate(sc, 0).imu
    s = Session(sc.site.site, sc.sensor_model(), aiding_for(sc.site.site, imu), SessionOptions(fine_s=200.0),
                load_convergence(sc.sensor))
    seen, last = [], None
    for i in range(0, len(imu), 100):
        r = s.feed(imu[i:i + 100])
        g = s.running.guidance if s.running is not None else None
        if g and (g["state"], g["instructions"]) != last:
            last = (g["state"], g["instructions"])
            seen.append(dict(g))
        if r is not None:
            break
    doc = result_document(r or s.finish())
    assert [(g["state"], g["instructions"]) for g in seen] == [("turn", 1), ("turning", 1), ("resting", 1), ("turn", 2)]
    again = seen[-1]
    assert again["turned_deg"] is None and again["t_instructed_s"] >= seen[2]["t_turn_end_s"] + 60.0 - 1.0
    assert "heading" in again["resolves"] and again["heading_sigma_before_deg"] > 0.5
    assert doc["guidance"]["state"] == "advised" and doc["guidance"]["instructions"] == 2


def test_the_plain_line_of_a_guidance_event():
    from aligner.service.live import _plain_line

    ev = {"event": "guidance", "t_vehicle": 90.6, "guidance": {"state": "turn", "message": f"{TURN_ACTION} (...)"}}
    assert _plain_line(ev) == f"guidance: {TURN_ACTION} (...)"
