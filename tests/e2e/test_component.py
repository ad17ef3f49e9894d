"""End to end: the aligner as a MAVLink component (docs/mavlink.md), seen from an
independent pymavlink ground station on a router between the emulated vehicle and the
aligner (real loopback UDP sockets; every wait bounded).

- the right vehicle: a ground station's, a gimbal's and a second vehicle's heartbeats on
  the link first; the aligner aligns the autopilot asked for and speaks under its system id;
- the command protocol: PING, REQUEST_MESSAGE, SET/GET_MESSAGE_INTERVAL, COMMAND_INT, an
  unknown command, MAVLink 1 answers to a MAVLink 1 request;
- parameters: list, read by name and index, set (safe ones), read-only ones echoed;
- operator control: restart (IN_PROGRESS then ACCEPTED with the result) and stop.
"""

import asyncio
import math
import struct
import time

import numpy as np
import pytest
from pymavlink import mavutil  # noqa: F401  (the ground station's own library)
from pymavlink.dialects.v20 import common as mv
from pymavlink.generator import mavcrc

from aligner import __version__
from aligner.service.config import load_convergence
from aligner.service.live import RunOptions, exit_code
from aligner.service.session import SessionOptions
from sim.vehicle import Vehicle, VehicleOptions

from ._gcs import GCS_COMPID, GCS_SYSID, Router
from ._harness import _pair

pytestmark = pytest.mark.slow  # (an emulated vehicle and a live aligner for some tens of seconds each)

ALN = 191
SCENARIO = "two-position"


def _run(during, *, vehicle_sysid=7, flavor="px4", duration_s=None, vehicle_cls=Vehicle, limit_s=90.0,
         session=None, speed=40.0, **run_kw):
    """The vehicle (system ``vehicle_sysid``, its clock ``speed`` times the wall clock) and
    the aligner through a :class:`Router`; ``during(live, vehicle, router)`` runs beside
    them. Returns (doc, live, vehicle, router).

    At 40x (as test_vehicle_aligner's two-position runs over UDP) the ground station's
    exchanges in fine alignment (under 4 wall s, 160 vehicle s) still end before the turn
    at 300 s; the runs that count the stream requests (wall-clock re-asks) stay at 20x."""
    router = Router().start()
    try:
        vopts = VehicleOptions(SCENARIO, seed=1, speed=speed, flavor=flavor, duration_s=duration_s, loop=True,
                               sysid=vehicle_sysid)
        vehicle = vehicle_cls(router.vehicle_url, vopts)
        sc = vehicle.scenario
        ropts = RunOptions(connect=router.aligner_url, session=session or SessionOptions(),
                           imu_rate_hz=min(sc.rate_hz, 100.0), **run_kw)

        async def side(live, veh):
            await during(live, veh, router)

        doc, live, _ = asyncio.run(_pair(router.vehicle_url, router.aligner_url, vehicle, ropts, sc.site.site,
                                         sc.sensor_model(), load_convergence(sc.sensor), limit_s, side))
    finally:
        router.close()
    return doc, live, vehicle, router


def _heartbeat(mtype, autopilot):
    return mv.MAVLink_heartbeat_message(mtype, autopilot, 0, 0, mv.MAV_STATE_ACTIVE, 3)


async def _others_first(router, second_vehicle=None):
    """A ground station's, a gimbal's (and a second vehicle's) heartbeats, then the
    vehicle's frames let through."""
    for _ in range(3):
        router.send(_heartbeat(mv.MAV_TYPE_GCS, mv.MAV_AUTOPILOT_GENERIC))  # 255/190
        router.send(_heartbeat(mv.MAV_TYPE_GIMBAL, mv.MAV_AUTOPILOT_GENERIC), sysid=7, compid=154)
        router.send(_heartbeat(mv.MAV_TYPE_CAMERA, mv.MAV_AUTOPILOT_GENERIC), sysid=7, compid=100)
        if second_vehicle is not None:
            router.send(_heartbeat(mv.MAV_TYPE_QUADROTOR, mv.MAV_AUTOPILOT_ARDUPILOTMEGA), sysid=second_vehicle, compid=1)
        await asyncio.sleep(0.05)
    router.open_gate()


async def _until_phase(live, phases, timeout=30.0):
    deadline = time.monotonic() + timeout
    while live.phase not in phases and time.monotonic() < deadline and not live._stop.is_set():
        await asyncio.sleep(0.02)
    return live.phase in phases


# ----------------------------------------------------------------------------- the right vehicle


def test_aligns_the_autopilot_under_its_system_id_never_a_gcs_or_a_gimbal():
    async def during(live, vehicle, router):
        await _others_first(router)

    doc, live, vehicle, router = _run(during)
    assert doc["status"] == "aligned", doc["message"]
    assert doc["input"]["vehicle"] == {"sysid": 7, "compid": 1, "others": []}
    # every stream request went to the vehicle's autopilot, from its system's id
    cmds = router.messages("COMMAND_LONG") + router.messages("REQUEST_DATA_STREAM")
    assert cmds and all((m.target_system, m.target_component) == (7, 1) for m in cmds), cmds
    ours = router.messages()
    assert ours and {(m.get_srcSystem(), m.get_srcComponent()) for m in ours} == {(7, ALN)}
    assert all(r["from"] == [7, ALN] for r in vehicle.received.requests)


def test_two_vehicles_on_one_link_the_chosen_one_is_aligned_and_the_other_named():
    async def during(live, vehicle, router):
        await _others_first(router, second_vehicle=3)  # vehicle 3 is heard first

    doc, live, vehicle, router = _run(during, sysid=7)
    assert doc["status"] == "aligned", doc["message"]
    assert doc["input"]["vehicle"] == {"sysid": 7, "compid": 1, "others": [3]}
    assert any("system 3 (ArduPilot)" in w and "aligned system 7" in w for w in doc["warnings"]), doc["warnings"]
    assert {m.target_system for m in router.messages("COMMAND_LONG")} == {7}


# ----------------------------------------------------------------------------- commands


def _protocol_version_frames(raw: bytes) -> list:
    """PROTOCOL_VERSION (id 300) frames in a byte stream, checked against the message's
    definition (minimal.xml) independently of the aligner: length 22, CRC extra from the
    definition's fields by pymavlink's own generator arithmetic."""
    extra = mavcrc.x25crc()
    extra.accumulate_str("PROTOCOL_VERSION ")
    for ftype, name in (("uint16_t", "version"), ("uint16_t", "min_version"), ("uint16_t", "max_version"),
                        ("uint8_t", "spec_version_hash"), ("uint8_t", "library_version_hash")):
        extra.accumulate_str(ftype + " ")
        extra.accumulate_str(name + " ")
        if name.endswith("hash"):
            extra.accumulate([8])
    crc_extra = (extra.crc & 0xFF) ^ (extra.crc >> 8)
    out = []
    i = raw.find(b"\xfd")
    while 0 <= i and i + 12 <= len(raw):
        n = raw[i + 1]
        msgid = raw[i + 7] | raw[i + 8] << 8 | raw[i + 9] << 16
        if msgid == 300 and i + 12 + n <= len(raw):
            crc = mavcrc.x25crc(bytes(raw[i + 1:i + 10 + n]))
            crc.accumulate([crc_extra])
            if struct.unpack("<H", raw[i + 10 + n:i + 12 + n])[0] == crc.crc:
                payload = bytes(raw[i + 10:i + 10 + n]) + bytes(22 - n)  # MAVLink 2 trims trailing zeros
                out.append(struct.unpack("<HHH8s8s", payload))
        i = raw.find(b"\xfd", i + 1)
    return out


def test_commands_pings_intervals_and_parameters_from_a_ground_station():
    seen = {}

    async def during(live, vehicle, router):
        await _others_first(router)
        assert await _until_phase(live, ("fine",))  # (an attitude to ask for)
        # PING: answered to the requester with its time and sequence
        t0 = time.monotonic()
        router.send(mv.MAVLink_ping_message(123456789, 42, 0, 0))
        seen["ping"] = await router.wait_for(lambda m: m.get_type() == "PING" and m.seq == 42, since=t0)
        # MAVLink 1 in, MAVLink 1 out
        n0 = len(router.raw)
        router.send(mv.MAVLink_ping_message(5, 43, 0, 0), mavlink1=True)
        await router.wait_for(lambda m: m.get_type() == "PING" and m.seq == 43, since=t0)
        seen["ping_v1_magic"] = router.raw[n0:].count(b"\xfe")  # (the raw tail holds the v1 answer)
        seen["ping_v1"] = [m for m in router.messages("PING") if m.seq == 43]
        for name, mid in (("hb", 0), ("av", mv.MAVLINK_MSG_ID_AUTOPILOT_VERSION), ("pv", 300),
                          ("att", mv.MAVLINK_MSG_ID_ATTITUDE_QUATERNION_COV), ("bogus", 9999)):
            t1 = time.monotonic()
            seen[f"ack_{name}"] = await router.command(mv.MAV_CMD_REQUEST_MESSAGE, mid, target=(7, ALN))
            seen[f"t_{name}"] = t1
        seen["av_msg"] = router.messages("AUTOPILOT_VERSION")
        seen["unknown"] = await router.command(mv.MAV_CMD_DO_SET_MODE, 1, target=(7, ALN))
        seen["unknown_int"] = await router.command(mv.MAV_CMD_DO_SET_MODE, 1, target=(0, ALN), kind="int")
        seen["to_autopilot"] = await router.command(mv.MAV_CMD_DO_SET_MODE, 1, target=(7, 1), timeout=0.5)
        # the attitude off, then asked for its interval
        seen["off"] = await router.command(mv.MAV_CMD_SET_MESSAGE_INTERVAL, mv.MAVLINK_MSG_ID_ATTITUDE_QUATERNION_COV, -1,
                                           target=(7, ALN))
        t_off = time.monotonic()
        t2 = time.monotonic()
        await router.command(mv.MAV_CMD_GET_MESSAGE_INTERVAL, mv.MAVLINK_MSG_ID_ATTITUDE_QUATERNION_COV, target=(7, ALN))
        seen["interval"] = await router.wait_for(lambda m: m.get_type() == "MESSAGE_INTERVAL", since=t2)
        seen["imu_interval"] = await router.command(mv.MAV_CMD_SET_MESSAGE_INTERVAL, mv.MAVLINK_MSG_ID_HIGHRES_IMU, 1e4,
                                                    target=(7, ALN))
        await asyncio.sleep(1.5)  # several of its former 0.5 s periods
        seen["att_after_off"] = [m for m in router.messages("ATTITUDE_QUATERNION_COV", since=t_off + 0.1)]
        seen["phase_after_off"] = live.phase
        # parameters
        t3 = time.monotonic()
        router.send(mv.MAVLink_param_request_list_message(7, ALN))
        await router.wait_for(lambda m: False, timeout=0.5)
        seen["list"] = router.messages("PARAM_VALUE", since=t3)
        t4 = time.monotonic()
        router.send(mv.MAVLink_param_request_read_message(7, ALN, b"ALN_IMU_RATE", -1))
        router.send(mv.MAVLink_param_request_read_message(7, ALN, b"", 0))
        router.send(mv.MAVLink_param_set_message(7, ALN, b"ALN_EARLY_STOP", 0.0, mv.MAV_PARAM_TYPE_REAL32))
        router.send(mv.MAVLink_param_set_message(7, ALN, b"ALN_IMU_RATE", 4.0, mv.MAV_PARAM_TYPE_REAL32))
        router.send(mv.MAVLink_param_set_message(7, ALN, b"ALN_METHOD", 7.0, mv.MAV_PARAM_TYPE_REAL32))
        router.send(mv.MAVLink_param_set_message(7, 1, b"ALN_METHOD", 1.0, mv.MAV_PARAM_TYPE_REAL32))  # the autopilot's
        await router.wait_for(lambda m: False, timeout=0.5)
        seen["answers"] = router.messages("PARAM_VALUE", since=t4)
        seen["session_opts"] = live.opts.session

    doc, live, vehicle, router = _run(during)
    assert doc["status"] == "aligned", doc["message"]

    p = seen["ping"]
    assert p is not None and (p.time_usec, p.target_system, p.target_component) == (123456789, GCS_SYSID, GCS_COMPID)
    assert p.get_srcSystem() == 7 and p.get_srcComponent() == ALN
    assert seen["ping_v1"] and seen["ping_v1_magic"] >= 1
    for name in ("hb", "av", "pv", "att"):
        ack = seen[f"ack_{name}"]
        assert ack is not None and ack.result == mv.MAV_RESULT_ACCEPTED, (name, ack)
    assert seen["ack_bogus"].result == mv.MAV_RESULT_UNSUPPORTED
    av = seen["av_msg"]
    assert av, "no AUTOPILOT_VERSION"
    ver = av[0].flight_sw_version
    assert ".".join(str((ver >> s) & 0xFF) for s in (24, 16, 8)) == __version__
    assert av[0].capabilities & mv.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    pv = _protocol_version_frames(bytes(router.raw))
    assert pv and pv[0][:3] == (200, 100, 200), pv
    assert seen["unknown"].result == mv.MAV_RESULT_UNSUPPORTED
    assert seen["unknown_int"].result == mv.MAV_RESULT_UNSUPPORTED
    assert seen["to_autopilot"] is None  # a command for the autopilot is not ours to answer
    assert seen["off"].result == mv.MAV_RESULT_ACCEPTED
    assert seen["interval"].message_id == mv.MAVLINK_MSG_ID_ATTITUDE_QUATERNION_COV and seen["interval"].interval_us == -1
    assert seen["imu_interval"].result == mv.MAV_RESULT_UNSUPPORTED  # not a message we publish
    if seen["phase_after_off"] == "fine":  # (the result's own attitude goes out regardless)
        assert seen["att_after_off"] == []

    names = [m.param_id for m in seen["list"]]
    assert len(names) == len(set(names)) == seen["list"][0].param_count >= 8
    assert sorted(m.param_index for m in seen["list"]) == list(range(len(names)))
    assert all(n.startswith("ALN_") and len(n) <= 16 for n in names), names
    assert {"ALN_METHOD", "ALN_FINE_MAX_S", "ALN_EARLY_STOP"} <= set(names)
    ans = {(m.param_id, m.param_index): m.param_value for m in seen["answers"]}
    assert ans[("ALN_IMU_RATE", names.index("ALN_IMU_RATE"))] == pytest.approx(100.0)  # read, then a refused set
    assert [m.param_value for m in seen["answers"] if m.param_id == "ALN_IMU_RATE"] == [100.0, 100.0]
    assert (names[0], 0) in ans
    assert [m.param_value for m in seen["answers"] if m.param_id == "ALN_EARLY_STOP"] == [0.0]
    # read by index 0, then the refused set (7 is no method); the set addressed to the autopilot is not ours
    assert [m.param_value for m in seen["answers"] if m.param_id == "ALN_METHOD"] == [0.0, 0.0]
    so = seen["session_opts"]
    assert so.early_stop is False and so.method == "proposed"


# ----------------------------------------------------------------------------- operator control


def _acks(router, cmd):
    return [m for m in router.messages("COMMAND_ACK") if m.command == cmd and m.target_system == GCS_SYSID]


def test_restart_from_the_ground_station_in_progress_then_accepted_with_the_result():
    seen = {}

    async def during(live, vehicle, router):
        await _others_first(router)
        assert await _until_phase(live, ("fine",))
        seen["t_vehicle"] = vehicle.time_s
        phases = seen["phases"] = []
        set_phase = live._set_phase
        live._set_phase = lambda ph: (phases.append(ph), set_phase(ph))  # every phase the restart goes through
        seen["ack"] = await router.command(mv.MAV_CMD_PREFLIGHT_CALIBRATION, 1, target=(7, ALN))
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and "waiting_for_rest" not in phases and not live._stop.is_set():
            await asyncio.sleep(0.01)

    # at 40x a batch spans several estimator steps, so the restart comes between two of
    # them (the next step must not feed the alignment the restart left behind)
    doc, live, vehicle, router = _run(during)
    assert seen["ack"] is not None and seen["ack"].result == mv.MAV_RESULT_IN_PROGRESS
    acks = _acks(router, mv.MAV_CMD_PREFLIGHT_CALIBRATION)
    results = [a.result for a in acks]
    assert results[0] == mv.MAV_RESULT_IN_PROGRESS and results[-1] == mv.MAV_RESULT_ACCEPTED, results
    assert set(results[:-1]) == {mv.MAV_RESULT_IN_PROGRESS}
    progress = [a.progress for a in acks[:-1]]
    assert progress == sorted(progress) or len(set(progress)) > 1  # it moves (a new alignment from 0)
    assert acks[-1].progress == 100
    assert doc["status"] == "aligned"
    assert "alignment restarted by the operator" in doc["warnings"]
    assert "waiting_for_rest" in seen["phases"], seen["phases"]  # a new alignment, from the rest detector on
    # the result is from data after the restart: its samples start after it
    assert doc["input"]["aligned_s"] < vehicle.time_s - seen["t_vehicle"] + 1.0


def test_stop_from_the_ground_station_ends_with_the_partial_result():
    seen = {}

    async def during(live, vehicle, router):
        await _others_first(router)
        assert await _until_phase(live, ("fine",))
        seen["ack"] = await router.command(mv.MAV_CMD_PREFLIGHT_CALIBRATION, 0, target=(7, ALN))

    doc, live, vehicle, router = _run(during)
    assert seen["ack"] is not None and seen["ack"].result == mv.MAV_RESULT_ACCEPTED
    assert doc.get("interrupted") == "operator" and doc["status"] == "interrupted"
    assert doc["message"].startswith("interrupted by operator")
    assert exit_code(doc, live) == 130
    assert doc["attitude"] is not None and doc["attitude"]["roll_deg"] is not None  # the estimate so far
    texts = [m.text for m in router.messages("STATUSTEXT")]
    assert any("stopped by operator" in t for t in texts), texts


def test_other_calibrations_are_the_autopilots_unsupported():
    seen = {}

    async def during(live, vehicle, router):
        await _others_first(router)
        assert await _until_phase(live, ("coarse", "fine"))
        seen["accel"] = await router.command(mv.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 1, target=(7, ALN))

    doc, live, vehicle, router = _run(during)
    assert seen["accel"].result == mv.MAV_RESULT_UNSUPPORTED
    assert doc["status"] == "aligned" and not any("restarted" in w for w in doc["warnings"])


def test_broadcast_commands_from_a_ground_station_done_and_acked_the_unsupported_silent():
    """Commands to every component (target component 0, system 0 or the vehicle's): the
    aligner answers what it does (REQUEST_MESSAGE, a gyro calibration's restart) and stays
    silent on what it does not (MAVProxy's periodic MAV_CMD_GET_HOME_POSITION)."""
    seen = {}

    async def during(live, vehicle, router):
        await _others_first(router)
        assert await _until_phase(live, ("fine",))
        for tgt in ((0, 0), (7, 0)):
            seen[f"home_{tgt}"] = await router.command(mv.MAV_CMD_GET_HOME_POSITION, target=tgt, timeout=0.7)
            seen[f"home_msg_{tgt}"] = await router.command(mv.MAV_CMD_REQUEST_MESSAGE, mv.MAVLINK_MSG_ID_HOME_POSITION,
                                                           target=tgt, timeout=0.7)
            seen[f"mode_int_{tgt}"] = await router.command(mv.MAV_CMD_DO_SET_MODE, 1, target=tgt, kind="int", timeout=0.7)
            seen[f"av_{tgt}"] = await router.command(mv.MAV_CMD_REQUEST_MESSAGE, mv.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                                     target=tgt)
        seen["av_msg"] = router.messages("AUTOPILOT_VERSION")
        seen["other_system"] = await router.command(mv.MAV_CMD_REQUEST_MESSAGE, mv.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                                    target=(3, 0), timeout=0.7)
        seen["restart"] = await router.command(mv.MAV_CMD_PREFLIGHT_CALIBRATION, 1, target=(0, 0))

    doc, live, vehicle, router = _run(during)
    for tgt in ((0, 0), (7, 0)):
        assert seen[f"home_{tgt}"] is None and seen[f"home_msg_{tgt}"] is None and seen[f"mode_int_{tgt}"] is None, tgt
        ack = seen[f"av_{tgt}"]
        assert ack is not None and ack.result == mv.MAV_RESULT_ACCEPTED, (tgt, ack)
        assert (ack.get_srcSystem(), ack.get_srcComponent()) == (7, ALN)
    assert len(seen["av_msg"]) == 2
    assert seen["other_system"] is None
    assert seen["restart"] is not None and seen["restart"].result == mv.MAV_RESULT_IN_PROGRESS
    results = [a.result for a in _acks(router, mv.MAV_CMD_PREFLIGHT_CALIBRATION)]
    assert results[-1] == mv.MAV_RESULT_ACCEPTED, results
    assert doc["status"] == "aligned" and "alignment restarted by the operator" in doc["warnings"]
    # nothing unsupported answered: every ACK the aligner sent was for a command it does
    assert {a.command for a in router.messages("COMMAND_ACK") if a.target_system == GCS_SYSID} == {
        mv.MAV_CMD_REQUEST_MESSAGE, mv.MAV_CMD_PREFLIGHT_CALIBRATION}


# ----------------------------------------------------------------------------- the stream kept


class _Overridden(Vehicle):
    """A vehicle whose IMU stream someone else sets to 4 Hz at ``CUT_S`` of vehicle time:
    once (``persistent`` False: the aligner's next request wins), or again at every tick
    (a ground station that keeps re-sending its request)."""

    CUT_S = 45.0
    persistent = False

    def _advance(self, tau):
        if tau >= self.CUT_S and (self.persistent or not getattr(self, "_cut", False)):
            name = self.options.resolved_message
            s = self._streams.get(name)
            if s is None or abs(1.0 / s.interval - 4.0) > 1e-9:
                self._set_stream(name, 4.0)
            self._cut = True
        super()._advance(tau)


class _Persistent(_Overridden):
    persistent = True


def test_a_stream_cut_short_is_asked_for_again_and_said():
    async def during(live, vehicle, router):
        router.open_gate()

    doc, live, vehicle, router = _run(during, vehicle_cls=_Overridden, speed=20.0,
                                      session=SessionOptions(early_stop=False, fine_s=60.0))
    reqs = [r for r in vehicle.received.requests if r.get("command") == mv.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert any(r["t"] > _Overridden.CUT_S for r in reqs), reqs  # asked again after the cut
    assert doc["status"] == "aligned"
    assert any("came back" in w for w in doc["warnings"]), doc["warnings"]
    assert "stream_low" not in doc["input"]


def test_a_stream_that_stays_low_is_warned_about_never_aligned_silently():
    async def during(live, vehicle, router):
        router.open_gate()

    doc, live, vehicle, router = _run(during, vehicle_cls=_Persistent, speed=20.0,
                                      session=SessionOptions(early_stop=False, fine_s=60.0))
    low = doc["input"].get("stream_low")
    assert low is not None, doc["warnings"]
    assert low["asked_hz"] == 100.0 and low["measured_hz"] < 10.0 and low["asks"] == 3
    assert low["since_t"] >= _Persistent.CUT_S - 3.0
    assert any("stayed at" in w and "below the 100 Hz" in w for w in doc["warnings"]), doc["warnings"]
    reqs = [r for r in vehicle.received.requests if r.get("command") == mv.MAV_CMD_SET_MESSAGE_INTERVAL
            and r["t"] > _Persistent.CUT_S]
    assert len(reqs) >= 3
    assert math.isfinite(doc["input"]["rate_hz"]) and np.isfinite(doc["input"]["rate_hz"])
