"""The aligner's own MAVLink component in the live service
(:class:`~aligner.service.live.LiveAligner`; :mod:`drivers.component`, docs/mavlink.md):
its parameters, the operator's restart and stop, MAV_CMD_REQUEST_MESSAGE for what it
publishes, and the system id it speaks under.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np


class ComponentMixin:
    """The aligner's MAVLink component in :class:`~aligner.service.live.LiveAligner`
    (:mod:`drivers.component`, docs/mavlink.md): its parameters, the operator's
    commands, the messages asked for, and the vehicle it speaks for."""

    def _init_component(self):
        """The aligner's MAVLink component (:mod:`drivers.component`): its parameters,
        the intervals of what it publishes, and the state of the vehicle choice and of
        the stream watch."""
        from drivers.component import Component, Param, ParamTable
        from drivers.links import mavlink2 as mv

        from .. import __version__
        from ..options import METHODS

        o = self.opts
        so = o.session
        self._vehicle_sysid: int | None = None  # the vehicle aligned (chosen by its first autopilot heartbeat)
        self._vehicle_v1 = False  # it speaks MAVLink 1: so do we
        self._others: dict = {}  # sysid -> autopilot: other vehicles heard, not aligned
        self._restart_asked = False
        self._rate_t = np.empty(0)  # vehicle times (s) of the chosen stream's latest samples
        self._stream_asks = 0  # requests again since the rate went low
        self._stream_low: dict | None = None  # the structured note of a stream below the rate asked
        self._stream_notes: list = []
        params = ParamTable([
            Param("ALN_METHOD", float(METHODS.index(so.method)), "fine method: 0 proposed, 1 conventional",
                  settable=True, valid=lambda v: v in range(len(METHODS))),
            Param("ALN_FINE_MAX_S", float(so.fine_s or 0.0), "limit on fine alignment, s (0: the sensor profile's)",
                  settable=True, valid=lambda v: v == 0 or 1.0 <= v <= 86400.0),
            Param("ALN_EARLY_STOP", float(bool(so.early_stop)), "stop at convergence: 1 yes, 0 run to the limit",
                  settable=True, valid=lambda v: v in (0.0, 1.0)),
            Param("ALN_COARSE_S", float(so.coarse_s), "coarse alignment, s (read-only)"),
            Param("ALN_IMU_RATE", float(o.imu_rate_hz), "IMU rate asked for, Hz (read-only)"),
            Param("ALN_TGT_SYSID", float(o.sysid or 0), "vehicle system id (0: the first autopilot heard; read-only)"),
            Param("ALN_TGT_COMPID", float(o.target_compid), "vehicle autopilot component (read-only)"),
            Param("ALN_TIMEOUT_S", float(o.timeout_s), "silence before link_lost, s (read-only)"),
            Param("ALN_DAEMON", float(bool(o.daemon)), "align again after motion: 1 yes (read-only)"),
        ], on_set=self._param_set)
        intervals = {mv.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
                     mv.MAVLINK_MSG_ID_ATTITUDE_QUATERNION_COV: 1.0 / o.attitude_rate_hz if o.attitude_rate_hz > 0 else None,
                     mv.MAVLINK_MSG_ID_DEBUG_VECT: 1.0, mv.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: 1.0}
        self.component = Component(self.compid, o.sysid or 1, params, intervals, __version__,
                                   control=self._control, provide=self._provide)

    def _component_message(self, msg) -> bool:
        """The component's hook on the ingest path: answers what is addressed to it (in
        the requester's MAVLink version); True when the message was for it."""
        from drivers.component import is_mavlink1

        replies = self.component.handle(msg)
        if replies is None:
            return False
        v1 = is_mavlink1(msg) and self.opts.key is None
        for m in replies:
            self._send(m, mavlink1=v1)
        return True

    def _param_set(self, name, value):
        """A parameter set from the ground: it applies from the next alignment (the
        running one keeps its settings)."""
        from ..options import METHODS

        so = self.opts.session
        if name == "ALN_METHOD":
            so = replace(so, method=METHODS[int(value)])
        elif name == "ALN_FINE_MAX_S":
            so = replace(so, fine_s=None if value == 0 else float(value))
        elif name == "ALN_EARLY_STOP":
            so = replace(so, early_stop=bool(value))
        self.opts = replace(self.opts, session=so)
        self.on_event({"event": "param", "name": name, "value": value})

    def _control(self, action) -> int:
        """The operator's commands: ``restart`` (IN_PROGRESS; the final answer with the
        result) and ``stop`` (the run ends with the partial result, as the dashboard's q)."""
        from drivers.component import ACCEPTED, IN_PROGRESS

        if action == "restart":
            if self.component.pending is not None:
                # a second restart supersedes the first: its answer is CANCELLED
                from drivers.component import CANCELLED

                pend = self.component.pending
                self._send(self.component.finish(CANCELLED), mavlink1=pend.mavlink1)
            self.restart()
            self._restart_asked = True
            self.on_event({"event": "command", "command": "restart"})
            return IN_PROGRESS
        self.on_event({"event": "command", "command": "stop"})
        self.stop("operator")
        return ACCEPTED

    def _finish_command(self, rec):
        """The final COMMAND_ACK of an operator's restart: ACCEPTED when aligned, else FAILED."""
        from drivers.component import ACCEPTED, FAILED

        pend = self.component.pending
        if pend is not None:
            self._send(self.component.finish(ACCEPTED if rec.status == "aligned" else FAILED), mavlink1=pend.mavlink1)

    def _provide(self, message_id):
        """MAV_CMD_REQUEST_MESSAGE for one of our messages: what to send now ([] when
        there is no estimate yet), None for a message we do not publish."""
        from drivers.links import mavlink2 as mv
        from drivers.publish import attitude_cov, bias_vectors, named_values, result_statustext

        rec = self._live_record()
        if message_id == mv.MAVLINK_MSG_ID_HEARTBEAT:
            return [self._own_heartbeat()]
        if message_id == mv.MAVLINK_MSG_ID_ATTITUDE_QUATERNION_COV:
            m = attitude_cov(rec, self._time_usec())
            return [] if m is None else [m]
        if message_id == mv.MAVLINK_MSG_ID_DEBUG_VECT:
            return bias_vectors(rec, self._time_usec())
        if message_id == mv.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
            return named_values(rec, self.phase, self._progress(), self._boot_ms())
        if message_id == mv.MAVLINK_MSG_ID_STATUSTEXT:
            return result_statustext(self.result, self._next_msg_id()) if self.result else []
        return None

    def _choose_vehicle(self, sysid):
        """Align ``sysid``: we speak as a component of its system from now on."""
        self._vehicle_sysid = sysid
        self.component.sysid = sysid
        if self.link is not None:
            self.link.mav.srcSystem = sysid
