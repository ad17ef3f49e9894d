"""The aligner as a MAVLink component: the command, ping, parameter and message-interval
protocols, and which heartbeat is an autopilot's.

Pure message handling: :meth:`Component.handle` takes a received pymavlink message and
returns the answers to send (``None`` when the message is not for this component), so it
is tested without a link or an event loop; the live service sends the answers and acts on
the operator's commands through the ``control`` callback. docs/mavlink.md lists the
commands and parameters.

Addressing: a command or a parameter request is for us when its ``target_component`` is
our component id and its ``target_system`` is our system id (the vehicle's, once chosen)
or 0, and also when it is broadcast: ``target_component`` 0 with ``target_system`` ours or
0 (MAVLink routing: a component processes the messages addressed to it and the broadcast
ones). A broadcast command we carry out is acknowledged as an addressed one; one we do not
support gets no answer (an UNSUPPORTED from us would reach a ground station waiting for
the component that does support it, e.g. the autopilot's MAV_CMD_GET_HOME_POSITION). A
broadcast PARAM_REQUEST_LIST is answered with all our parameters (the parameter protocol:
every component answers one addressed to MAV_COMP_ID_ALL, which is what QGroundControl
sends); a broadcast read or set of a name we do not have is another component's. A PING
with target 0/0 is a ping request and is answered by everyone (the ping protocol).
docs/mavlink.md has the references.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Callable

from .links import mavlink2 as mv

# ----------------------------------------------------------------------------- vehicles

#: heartbeat types that are never the vehicle to align (ground stations and peripherals)
NOT_A_VEHICLE = frozenset({
    mv.MAV_TYPE_GCS, mv.MAV_TYPE_ONBOARD_CONTROLLER, mv.MAV_TYPE_GIMBAL, mv.MAV_TYPE_ADSB, mv.MAV_TYPE_CAMERA,
    mv.MAV_TYPE_CHARGING_STATION, mv.MAV_TYPE_FLARM, mv.MAV_TYPE_SERVO, mv.MAV_TYPE_ODID, mv.MAV_TYPE_BATTERY,
    mv.MAV_TYPE_PARACHUTE, mv.MAV_TYPE_LOG, mv.MAV_TYPE_OSD, mv.MAV_TYPE_IMU, mv.MAV_TYPE_GPS, mv.MAV_TYPE_WINCH,
    mv.MAV_TYPE_ILLUMINATOR, mv.MAV_TYPE_GRIPPER, mv.MAV_TYPE_ANTENNA_TRACKER,
})
AUTOPILOT_COMPONENT = mv.MAV_COMP_ID_AUTOPILOT1  # 1
#: the autopilots by HEARTBEAT.autopilot, as the results name them (live and from a log)
AUTOPILOT_NAMES = {mv.MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot", mv.MAV_AUTOPILOT_PX4: "PX4"}


def is_autopilot(msg, compid: int = AUTOPILOT_COMPONENT) -> bool:
    """Whether a HEARTBEAT is an autopilot's: from component ``compid``, autopilot not
    ``MAV_AUTOPILOT_INVALID`` and a type that is a vehicle (not a ground station, an
    onboard controller, a gimbal, a camera, an ADS-B receiver or another peripheral)."""
    return (msg.get_srcComponent() == compid and msg.autopilot != mv.MAV_AUTOPILOT_INVALID
            and msg.type not in NOT_A_VEHICLE)


def is_mavlink1(msg) -> bool:
    """Whether a received message came as a MAVLink 1 frame (magic 0xFE)."""
    buf = msg.get_msgbuf()
    return bool(buf) and buf[0] == 0xFE


# ----------------------------------------------------------------------------- messages


class MAVLink_protocol_version_message(mv.MAVLink_message):
    """PROTOCOL_VERSION (id 300, minimal.xml). pymavlink leaves it out of its dialects
    (it is marked work in progress); the layout and CRC extra are the definition's:
    ``uint16 version, min_version, max_version; uint8[8] spec_version_hash,
    library_version_hash``, CRC extra 217."""

    id = 300
    msgname = "PROTOCOL_VERSION"
    fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
    ordered_fieldnames = fieldnames
    crc_extra = 217
    unpacker = struct.Struct("<HHH8s8s")

    def __init__(self, version=200, min_version=100, max_version=200, spec_version_hash=bytes(8),
                 library_version_hash=bytes(8)):
        mv.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field, self._instance_offset = None, -1
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash, self.library_version_hash = bytes(spec_version_hash), bytes(library_version_hash)

    def pack(self, mav, force_mavlink1=False):
        return self._pack(mav, self.crc_extra, self.unpacker.pack(self.version, self.min_version, self.max_version,
                                                                  self.spec_version_hash, self.library_version_hash),
                          force_mavlink1=False)  # id 300 exists in MAVLink 2 only


def flight_sw_version(version: str) -> int:
    """``"major.minor.patch"`` as AUTOPILOT_VERSION's ``flight_sw_version``: one byte
    each, then the release type (255: official release), as PX4 and ArduPilot encode it."""
    import re

    parts = []
    for p in str(version).split(".")[:3]:
        digits = re.match(r"\d*", p).group()  # the leading number ("7rc1": 7)
        parts.append(min(int(digits or 0), 255))
    parts += [0] * (3 - len(parts))
    return (parts[0] << 24) | (parts[1] << 16) | (parts[2] << 8) | 255


# ----------------------------------------------------------------------------- parameters


@dataclass
class Param:
    """One MAVLink parameter (sent as ``MAV_PARAM_TYPE_REAL32``).

    name : at most 16 characters
    value : its current value
    doc : one line for docs/mavlink.md
    settable : PARAM_SET changes it (else the current value is echoed unchanged)
    valid : for a settable one, whether a value may be set
    """

    name: str
    value: float
    doc: str
    settable: bool = False
    valid: Callable[[float], bool] | None = None


class ParamTable:
    """The component's parameters in a fixed order (their index); ``on_set(name, value)``
    is called after a settable one changed."""

    def __init__(self, params, on_set=None):
        self.params = list(params)
        for p in self.params:
            if len(p.name) > 16:
                raise ValueError(f"parameter name {p.name!r} is longer than 16 characters")
        self._by_name = {p.name: p for p in self.params}
        self.on_set = on_set or (lambda name, value: None)

    def __getitem__(self, name) -> float:
        return self._by_name[name].value

    def names(self) -> list[str]:
        return [p.name for p in self.params]

    def value_message(self, name):
        p = self._by_name[name]
        return mv.MAVLink_param_value_message(p.name.encode(), float(p.value), mv.MAV_PARAM_TYPE_REAL32,
                                              len(self.params), self.params.index(p))

    def all_messages(self) -> list:
        return [self.value_message(p.name) for p in self.params]

    def read(self, param_id: str, index: int):
        """PARAM_REQUEST_READ: by name, or by index when the name is empty (index -1:
        by name only); None for a parameter we do not have (an autopilot stays silent)."""
        if param_id:
            return self.value_message(param_id) if param_id in self._by_name else None
        if 0 <= index < len(self.params):
            return self.value_message(self.params[index].name)
        return None

    def set(self, param_id: str, value: float):
        """PARAM_SET: the PARAM_VALUE to answer with (the new value, or the unchanged one
        when the parameter is read-only or the value invalid); None when unknown."""
        p = self._by_name.get(param_id)
        if p is None:
            return None
        v = float(value)
        if p.settable and math.isfinite(v) and (p.valid is None or p.valid(v)) and v != p.value:
            p.value = v
            self.on_set(p.name, v)
        return self.value_message(p.name)


def _param_id(msg) -> str:
    pid = msg.param_id
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", errors="replace")
    return pid.split("\x00", 1)[0]


# ----------------------------------------------------------------------------- the component

#: MAV_CMD_PREFLIGHT_CALIBRATION param1 (gyro) = 1: (re)start the alignment; every
#: parameter 0: stop it
CMD_CALIBRATION = mv.MAV_CMD_PREFLIGHT_CALIBRATION
ACCEPTED, IN_PROGRESS = mv.MAV_RESULT_ACCEPTED, mv.MAV_RESULT_IN_PROGRESS
UNSUPPORTED, DENIED, TEMPORARILY_REJECTED = mv.MAV_RESULT_UNSUPPORTED, mv.MAV_RESULT_DENIED, mv.MAV_RESULT_TEMPORARILY_REJECTED
FAILED = mv.MAV_RESULT_FAILED
CANCELLED = 6  # MAV_RESULT_CANCELLED (common.xml; pymavlink leaves it out as work in progress)
MIN_INTERVAL_S, MAX_INTERVAL_S = 0.01, 3600.0  # what SET_MESSAGE_INTERVAL accepts for our messages


@dataclass
class Pending:
    """A long-running command being answered IN_PROGRESS until its final COMMAND_ACK."""

    command: int
    sysid: int
    compid: int
    mavlink1: bool


class Component:
    """The aligner's component: answers to what is addressed to it.

    Parameters
    ----------
    compid : our component id
    sysid : our system id (set to the vehicle's when it is chosen)
    params : :class:`ParamTable`
    intervals : message id -> default interval in s of what we publish (None: off);
        SET_MESSAGE_INTERVAL changes :attr:`intervals` (HEARTBEAT stays at 1 Hz)
    version : our version string (AUTOPILOT_VERSION ``flight_sw_version``)
    control : ``control(action)`` with ``"restart"`` or ``"stop"``; returns a
        MAV_RESULT: IN_PROGRESS for a restart under way (its final answer through
        :meth:`finish`), ACCEPTED for a stop done, or a refusal
    provide : ``provide(message_id)`` -> list of our messages of that id to send now
        (MAV_CMD_REQUEST_MESSAGE), [] when there is nothing yet, None when we do not
        publish it
    """

    def __init__(self, compid: int, sysid: int, params: ParamTable, intervals: dict, version: str,
                 control=None, provide=None):
        self.compid, self.sysid = int(compid), int(sysid)
        self.params = params
        self.defaults = dict(intervals)
        self.intervals = dict(intervals)
        self.version = version
        self.control = control or (lambda action: UNSUPPORTED)
        self.provide = provide or (lambda message_id: None)
        self.pending: Pending | None = None
        self.handled = 0  # messages answered

    # ------------------------------------------------------------------ addressing
    def _for_us(self, msg) -> bool:
        return msg.target_component == self.compid and msg.target_system in (0, self.sysid)

    def _broadcast_to_us(self, msg) -> bool:
        """Addressed to every component of our system (or of every system)."""
        return msg.target_component == mv.MAV_COMP_ID_ALL and msg.target_system in (0, self.sysid)

    def interval(self, message_id: int) -> float | None:
        """Seconds between our messages of ``message_id`` (None: off)."""
        return self.intervals.get(message_id)

    # ------------------------------------------------------------------ entry
    def handle(self, msg) -> list | None:
        """The answers to a received message, or None when it is not for this component."""
        t = msg.get_type()
        if t == "PING":
            if msg.target_system == 0 and msg.target_component == 0:  # a request (answers carry a target)
                self.handled += 1
                return [mv.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent())]
            return None
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            if self._for_us(msg):
                self.handled += 1
                return self._command(msg)
            if not self._broadcast_to_us(msg):
                return None
            out = self._command(msg)
            if out and out[0].get_type() == "COMMAND_ACK" and out[0].result == UNSUPPORTED:
                return []  # not ours to do: silent, the component that does it answers
            self.handled += 1
            return out
        if t in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            ours = self._for_us(msg)
            if not ours and not self._broadcast_to_us(msg):
                return None
            if t == "PARAM_REQUEST_LIST":
                out = self.params.all_messages()
            else:
                m = (self.params.read(_param_id(msg), int(msg.param_index)) if t == "PARAM_REQUEST_READ"
                     else self.params.set(_param_id(msg), msg.param_value))
                out = [] if m is None else [m]
            if ours or out:  # a broadcast read or set of a name we do not have: another component's
                self.handled += 1
            return out
        return None

    def ack(self, msg, result: int, progress: int = 0):
        return mv.MAVLink_command_ack_message(msg.command, result, progress, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def _command(self, msg) -> list:
        c = msg.command
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if c == mv.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(msg, p[0])
        if c == mv.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            return [self.ack(msg, ACCEPTED), MAVLink_protocol_version_message()]
        if c == mv.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return [self.ack(msg, ACCEPTED), self.autopilot_version()]
        if c == mv.MAV_CMD_SET_MESSAGE_INTERVAL:
            return [self.ack(msg, self._set_interval(p[0], p[1]))]
        if c == mv.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            if mid not in self.intervals:
                return [self.ack(msg, UNSUPPORTED)]
            iv = self.intervals[mid]
            return [self.ack(msg, ACCEPTED), mv.MAVLink_message_interval_message(mid, -1 if iv is None else int(round(iv * 1e6)))]
        if c == CMD_CALIBRATION:
            return self._calibration(msg, p + [getattr(msg, "param5", 0), getattr(msg, "param6", 0), getattr(msg, "param7", 0)])
        return [self.ack(msg, UNSUPPORTED)]

    # ------------------------------------------------------------------ commands
    def autopilot_version(self):
        caps = (mv.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mv.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mv.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
        return mv.MAVLink_autopilot_version_message(caps, flight_sw_version(self.version), 0, 0, 0, [0] * 8, [0] * 8,
                                                    [0] * 8, 0, 0, 0)

    def _request_message(self, msg, p1) -> list:
        mid = int(p1) if math.isfinite(p1) and p1 >= 0 else -1
        if mid == mv.MAVLINK_MSG_ID_HEARTBEAT:
            out = self.provide(mid)
            return [self.ack(msg, ACCEPTED)] + list(out or [])
        if mid == MAVLink_protocol_version_message.id:
            return [self.ack(msg, ACCEPTED), MAVLink_protocol_version_message()]
        if mid == mv.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return [self.ack(msg, ACCEPTED), self.autopilot_version()]
        out = self.provide(mid)
        if out is None:
            return [self.ack(msg, UNSUPPORTED)]
        if not out:  # one of ours, nothing to say yet (no estimate)
            return [self.ack(msg, TEMPORARILY_REJECTED)]
        return [self.ack(msg, ACCEPTED)] + list(out)

    def _set_interval(self, p1, p2) -> int:
        mid = int(p1) if math.isfinite(p1) else -1
        if mid not in self.intervals:
            return UNSUPPORTED  # not a message we publish
        if not math.isfinite(p2):
            return DENIED
        if mid == mv.MAVLINK_MSG_ID_HEARTBEAT:  # 1 Hz by the heartbeat protocol
            return ACCEPTED if p2 in (0, 1e6) else DENIED
        if p2 == -1:
            self.intervals[mid] = None
        elif p2 == 0:
            self.intervals[mid] = self.defaults[mid]
        elif p2 > 0 and MIN_INTERVAL_S <= p2 / 1e6 <= MAX_INTERVAL_S:
            self.intervals[mid] = p2 / 1e6
        else:
            return DENIED
        return ACCEPTED

    def _calibration(self, msg, p) -> list:
        finite = [float(x) if x is not None and math.isfinite(x) else 0.0 for x in p]
        gyro_only = finite[0] == 1 and not any(finite[1:])
        if gyro_only:
            result = self.control("restart")
            if result == IN_PROGRESS:
                self.pending = Pending(msg.command, msg.get_srcSystem(), msg.get_srcComponent(), is_mavlink1(msg))
                return [self.ack(msg, IN_PROGRESS, 0)]
            return [self.ack(msg, result)]
        if not any(finite):
            result = self.control("stop")
            out = []
            if self.pending is not None and result == ACCEPTED:
                out.append(self.finish(CANCELLED))
            return out + [self.ack(msg, result)]
        return [self.ack(msg, UNSUPPORTED)]  # the other calibrations are the autopilot's

    def progress(self, percent: float):
        """An IN_PROGRESS COMMAND_ACK for the pending command (None when none is)."""
        q = self.pending
        if q is None:
            return None
        pct = int(min(max(percent, 0.0), 100.0))
        return mv.MAVLink_command_ack_message(q.command, IN_PROGRESS, pct, 0, q.sysid, q.compid)

    def finish(self, result: int):
        """The final COMMAND_ACK of the pending command (None when none is)."""
        q, self.pending = self.pending, None
        if q is None:
            return None
        return mv.MAVLink_command_ack_message(q.command, result, 100 if result == ACCEPTED else 0, 0, q.sysid, q.compid)
