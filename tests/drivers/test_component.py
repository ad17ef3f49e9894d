"""drivers.component without a link: which heartbeats are autopilots, the parameter table,
the command answers (messages packed and parsed back by pymavlink)."""

import pytest
from pymavlink.dialects.v20 import common as mv

from drivers.component import Component, Param, ParamTable, flight_sw_version, is_autopilot


def _parsed(msg, sysid=1, compid=1, v1=False):
    """msg as a peer would receive it: packed, then parsed by a separate pymavlink instance."""
    buf = msg.pack(mv.MAVLink(None, srcSystem=sysid, srcComponent=compid), force_mavlink1=v1)
    return mv.MAVLink(None).parse_buffer(buf)[0]


@pytest.mark.parametrize("mtype,autopilot,compid,ok", [
    (mv.MAV_TYPE_QUADROTOR, mv.MAV_AUTOPILOT_PX4, 1, True),
    (mv.MAV_TYPE_FIXED_WING, mv.MAV_AUTOPILOT_ARDUPILOTMEGA, 1, True),
    (mv.MAV_TYPE_GCS, mv.MAV_AUTOPILOT_GENERIC, 1, False),
    (mv.MAV_TYPE_GIMBAL, mv.MAV_AUTOPILOT_GENERIC, 154, False),
    (mv.MAV_TYPE_GIMBAL, mv.MAV_AUTOPILOT_ARDUPILOTMEGA, 1, False),
    (mv.MAV_TYPE_CAMERA, mv.MAV_AUTOPILOT_GENERIC, 100, False),
    (mv.MAV_TYPE_ONBOARD_CONTROLLER, mv.MAV_AUTOPILOT_INVALID, 191, False),
    (mv.MAV_TYPE_QUADROTOR, mv.MAV_AUTOPILOT_INVALID, 1, False),
    (mv.MAV_TYPE_ADSB, mv.MAV_AUTOPILOT_GENERIC, 1, False),
    (mv.MAV_TYPE_QUADROTOR, mv.MAV_AUTOPILOT_PX4, 2, False),  # not the autopilot component
])
def test_is_autopilot(mtype, autopilot, compid, ok):
    hb = _parsed(mv.MAVLink_heartbeat_message(mtype, autopilot, 0, 0, 3, 3), 7, compid)
    assert is_autopilot(hb) is ok


def test_names_longer_than_16_are_refused():
    with pytest.raises(ValueError, match="longer than 16"):
        ParamTable([Param("ALN_" + "X" * 13, 0.0, "x")])


def test_flight_sw_version():
    assert flight_sw_version("0.1.0") == 0x000100FF
    assert flight_sw_version("2.13.7rc1") == (2 << 24) | (13 << 16) | (7 << 8) | 255


def _component():
    calls = []
    table = ParamTable([Param("ALN_A", 1.0, "a", settable=True, valid=lambda v: v in (0.0, 1.0)),
                        Param("ALN_B", 5.0, "b")], on_set=lambda n, v: calls.append((n, v)))
    comp = Component(191, 7, table, {0: 1.0, 61: 0.5}, "1.2.3",
                     control=lambda a: calls.append(a) or (mv.MAV_RESULT_IN_PROGRESS if a == "restart" else 0))
    return comp, calls


def test_commands_and_parameters():
    comp, calls = _component()
    cmd = lambda c, *p, tgt=(7, 191): _parsed(mv.MAVLink_command_long_message(*tgt, c, 0, *(list(p) + [0] * (7 - len(p)))),
                                              255, 190)
    assert comp.handle(cmd(mv.MAV_CMD_DO_SET_MODE, 1, tgt=(7, 1))) is None  # not ours
    [ack] = comp.handle(cmd(mv.MAV_CMD_DO_SET_MODE, 1))
    assert (ack.result, ack.target_system, ack.target_component) == (mv.MAV_RESULT_UNSUPPORTED, 255, 190)
    [ack] = comp.handle(cmd(mv.MAV_CMD_SET_MESSAGE_INTERVAL, 61, 1e5))
    assert ack.result == mv.MAV_RESULT_ACCEPTED and comp.interval(61) == pytest.approx(0.1)
    [ack] = comp.handle(cmd(mv.MAV_CMD_SET_MESSAGE_INTERVAL, 61, 0))
    assert comp.interval(61) == 0.5
    [ack] = comp.handle(cmd(mv.MAV_CMD_SET_MESSAGE_INTERVAL, 61, 1))  # 1 us: too fast
    assert ack.result == mv.MAV_RESULT_DENIED and comp.interval(61) == 0.5
    [ack] = comp.handle(cmd(mv.MAV_CMD_PREFLIGHT_CALIBRATION, 1))
    assert ack.result == mv.MAV_RESULT_IN_PROGRESS and comp.pending is not None and calls == ["restart"]
    done = comp.finish(mv.MAV_RESULT_ACCEPTED)
    assert (done.result, done.progress, done.target_system) == (mv.MAV_RESULT_ACCEPTED, 100, 255) and comp.pending is None
    [ack] = comp.handle(cmd(mv.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 1))  # accel: the autopilot's
    assert ack.result == mv.MAV_RESULT_UNSUPPORTED
    av = comp.handle(cmd(mv.MAV_CMD_REQUEST_MESSAGE, mv.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    assert av[0].result == 0 and _parsed(av[1]).flight_sw_version == flight_sw_version("1.2.3")
    # parameters
    lst = comp.handle(_parsed(mv.MAVLink_param_request_list_message(7, 191)))
    assert [(m.param_id, m.param_index, m.param_count) for m in map(_parsed, lst)] == [("ALN_A", 0, 2), ("ALN_B", 1, 2)]
    [m] = comp.handle(_parsed(mv.MAVLink_param_set_message(7, 191, b"ALN_A", 0.0, mv.MAV_PARAM_TYPE_REAL32)))
    assert m.param_value == 0.0 and calls[-1] == ("ALN_A", 0.0)
    [m] = comp.handle(_parsed(mv.MAVLink_param_set_message(7, 191, b"ALN_A", 0.5, mv.MAV_PARAM_TYPE_REAL32)))
    assert m.param_value == 0.0  # invalid: unchanged
    [m] = comp.handle(_parsed(mv.MAVLink_param_set_message(7, 191, b"ALN_B", 9.0, mv.MAV_PARAM_TYPE_REAL32)))
    assert m.param_value == 5.0  # read-only: unchanged
    assert comp.handle(_parsed(mv.MAVLink_param_request_read_message(7, 191, b"NOPE", -1))) == []
    # a MAVLink 1 ping request: answered (in MAVLink 1 by the live service)
    [p] = comp.handle(_parsed(mv.MAVLink_ping_message(9, 3, 0, 0), 255, 190, v1=True))
    assert (p.time_usec, p.seq, p.target_system, p.target_component) == (9, 3, 255, 190)


def test_broadcast_commands_done_and_acked_the_unsupported_ones_silent():
    """Target component 0 (MAV_COMP_ID_ALL), system ours or 0: a command we carry out is
    done and acknowledged; one we do not support gets no answer (the component that does
    support it answers); a broadcast to another system is not ours."""
    comp, calls = _component()
    cmd = lambda c, *p, tgt: _parsed(mv.MAVLink_command_long_message(*tgt, c, 0, *(list(p) + [0] * (7 - len(p)))),
                                     255, 190)
    cmd_int = lambda c, *p, tgt: _parsed(mv.MAVLink_command_int_message(*tgt, 0, c, 0, 0, *(list(p) + [0] * (4 - len(p))),
                                                                        0, 0, 0.0), 255, 190)
    for tgt in ((0, 0), (7, 0)):
        # MAVProxy's periodic MAV_CMD_GET_HOME_POSITION: the autopilot's, not ours
        assert not comp.handle(cmd(mv.MAV_CMD_GET_HOME_POSITION, tgt=tgt))
        assert not comp.handle(cmd_int(mv.MAV_CMD_DO_SET_MODE, 1, tgt=tgt))
        assert not comp.handle(cmd(mv.MAV_CMD_REQUEST_MESSAGE, mv.MAVLINK_MSG_ID_HOME_POSITION, tgt=tgt))
        assert not comp.handle(cmd(mv.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 1, tgt=tgt))  # accel
        assert not comp.handle(cmd(mv.MAV_CMD_SET_MESSAGE_INTERVAL, mv.MAVLINK_MSG_ID_HIGHRES_IMU, 1e4, tgt=tgt))
        ack, av = comp.handle(cmd(mv.MAV_CMD_REQUEST_MESSAGE, mv.MAVLINK_MSG_ID_AUTOPILOT_VERSION, tgt=tgt))
        assert (ack.result, ack.target_system, ack.target_component) == (mv.MAV_RESULT_ACCEPTED, 255, 190)
        assert _parsed(av).flight_sw_version == flight_sw_version("1.2.3")
        [ack] = comp.handle(cmd(mv.MAV_CMD_SET_MESSAGE_INTERVAL, 61, 2e5, tgt=tgt))
        assert ack.result == mv.MAV_RESULT_ACCEPTED and comp.interval(61) == pytest.approx(0.2)
    assert calls == []  # nothing unsupported was acted on
    [ack] = comp.handle(cmd_int(mv.MAV_CMD_PREFLIGHT_CALIBRATION, 1, tgt=(0, 0)))
    assert ack.result == mv.MAV_RESULT_IN_PROGRESS and calls == ["restart"] and comp.pending is not None
    assert comp.pending.sysid == 255 and comp.pending.compid == 190
    # a broadcast to the components of another system is not for us
    assert comp.handle(cmd(mv.MAV_CMD_REQUEST_MESSAGE, mv.MAVLINK_MSG_ID_AUTOPILOT_VERSION, tgt=(3, 0))) is None
    assert comp.handle(cmd(mv.MAV_CMD_GET_HOME_POSITION, tgt=(3, 0))) is None


def test_broadcast_parameter_requests_answered_for_the_names_we_have():
    """The parameter protocol: every component answers a request addressed to
    MAV_COMP_ID_ALL (QGroundControl's PARAM_REQUEST_LIST); a broadcast read or set of a
    name we do not have is another component's, and gets nothing from us."""
    comp, calls = _component()
    for ts in (0, 7):
        lst = comp.handle(_parsed(mv.MAVLink_param_request_list_message(ts, 0), 255, 190))
        assert [(m.param_id, m.param_index, m.param_count) for m in map(_parsed, lst)] == [("ALN_A", 0, 2), ("ALN_B", 1, 2)]
        [m] = comp.handle(_parsed(mv.MAVLink_param_request_read_message(ts, 0, b"ALN_B", -1), 255, 190))
        assert (_parsed(m).param_id, m.param_value) == ("ALN_B", 5.0)
        assert comp.handle(_parsed(mv.MAVLink_param_request_read_message(ts, 0, b"SYSID_THISMAV", -1), 255, 190)) == []
        assert comp.handle(_parsed(mv.MAVLink_param_set_message(ts, 0, b"ATC_RAT_RLL_P", 0.1,
                                                                mv.MAV_PARAM_TYPE_REAL32), 255, 190)) == []
    assert calls == []
    [m] = comp.handle(_parsed(mv.MAVLink_param_set_message(0, 0, b"ALN_A", 0.0, mv.MAV_PARAM_TYPE_REAL32), 255, 190))
    assert m.param_value == 0.0 and calls == [("ALN_A", 0.0)]
    # another system's components: not ours
    assert comp.handle(_parsed(mv.MAVLink_param_request_list_message(3, 0), 255, 190)) is None
