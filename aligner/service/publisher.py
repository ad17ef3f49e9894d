"""What the live service (:class:`~aligner.service.live.LiveAligner`) publishes: HEARTBEAT
at 1 Hz, ATTITUDE_QUATERNION_COV at ``attitude_rate_hz``, the DEBUG_VECT biases and
NAMED_VALUE_FLOATs every second (or at the intervals a ground station set), STATUSTEXT
on each phase change, with the result and for the guided turn (each change of its state,
and the instruction again every :data:`GUIDANCE_REPEAT_S` while it stands); and the
dashboard's :class:`Status`.
"""

from __future__ import annotations

import asyncio
import struct
import time

from drivers.publish import HEADING_SOURCES, PHASES

from .result import result_document
from .status import LinkView, Status

#: wall seconds between repeats of a standing turn instruction (a ground station that
#: joined late, a lost datagram)
GUIDANCE_REPEAT_S = 10.0


class PublisherMixin:
    """What :class:`~aligner.service.live.LiveAligner` sends and shows: every message
    out (the FORBIDDEN check, MAVLink 1 to a MAVLink 1 peer, the tlog), the phase
    changes, the 1 Hz status and the messages at their intervals, the result's
    messages, and the :class:`Status` the dashboard draws."""

    def _send(self, msg, mavlink1: bool | None = None):
        """Send one message: MAVLink 1 to a MAVLink 1 vehicle (``mavlink1`` None) or when
        answering a MAVLink 1 request (``mavlink1`` True); ids above 255 always MAVLink 2."""
        if not self.opts.send or self.link is None:
            return
        if self.opts.only_send is not None and msg.get_type() not in self.opts.only_send:
            return
        from drivers.publish import FORBIDDEN

        if msg.get_type() in FORBIDDEN:  # never: autopilots fuse these as navigation input
            raise AssertionError(f"refusing to send {msg.get_type()}")
        v1 = self._vehicle_v1 if mavlink1 is None else mavlink1
        try:
            buf = msg.pack(self.link.mav, force_mavlink1=bool(v1 and msg.id < 256))
            self.link.mav.seq = (self.link.mav.seq + 1) % 256
            self.link.send_bytes(buf)
        except (OSError, struct.error):
            return
        if self._tlog:
            self._tlog.write(buf)

    def _next_msg_id(self):
        self._msg_seq += 1
        return self._msg_seq

    def _time_usec(self):
        s = self.session
        t = s.t_last if s is not None and s.t_last is not None else time.monotonic() - self._start_wall
        return int(max(t, 0.0) * 1e6)

    def _boot_ms(self) -> int:
        """Our own clock for ``time_boot_ms``: milliseconds since the run started (monotonic)."""
        return int((time.monotonic() - self._start_wall) * 1000)

    def _set_phase(self, phase):
        if phase == self.phase:
            return
        self.phase = phase
        from drivers.publish import statustext

        t = self.session.t_last if self.session is not None else None
        self.on_event({"event": "phase", "phase": phase, "t_vehicle": None if t is None else round(t, 3), "wall_s": round(time.monotonic() - self._start_wall, 3)})
        if phase not in ("result",):
            text = {"waiting_for_imu": "ALN waiting for IMU data", "waiting_for_rest": "ALN waiting for rest",
                    "coarse": "ALN coarse alignment", "fine": "ALN fine alignment",
                    "monitoring": "ALN monitoring"}.get(phase, f"ALN {phase}")
            for m in statustext(text, 6, self._next_msg_id()):  # MAV_SEVERITY_INFO
                self._send(m)
        # the phase value itself goes out now, not at the next 1 Hz status: a phase shorter
        # than a second (a fast convergence, a replayed backlog) is still seen by a monitor
        # (with a heartbeat first: its system state follows the phase, and a monitor that
        # has not heard one yet does not know this component is an aligner)
        from drivers.publish import phase_value

        self._send(self._own_heartbeat())
        if phase in PHASES:
            self._send(phase_value(phase, self._boot_ms()))

    def _publish_guidance(self):
        """The guided turn (aligner.service.guidance): each change of its state as a
        ``guidance`` event and a STATUSTEXT "ALN <what to do or what happened>"; the
        instruction at MAV_SEVERITY_WARNING (a ground station shows and speaks it), the
        rest at NOTICE; a standing instruction again every GUIDANCE_REPEAT_S."""
        from drivers.publish import guidance_statustext

        s = self.session
        if s is None:
            return
        rec = s.result if s.done else s.running
        g = rec.guidance if rec is not None else None
        key = None if g is None else (id(s), g["state"], g["instructions"])
        now = time.monotonic()
        if key != self.__dict__.get("_guide_key"):
            self._guide_key = key
            if g is None:
                return
            self.on_event({"event": "guidance", "t_vehicle": None if s.t_last is None else round(s.t_last, 3),
                           "guidance": g})
        elif g is None or g["state"] != "turn" or now - self._guide_sent < GUIDANCE_REPEAT_S:
            return
        self._guide_sent = now
        for m in guidance_statustext(g, self._next_msg_id()):
            self._send(m)

    def _own_heartbeat(self):
        from drivers.publish import heartbeat

        return heartbeat(self.phase not in ("result", "monitoring"))  # CALIBRATING while aligning

    def _publish_result(self, rec):
        from drivers.publish import result_messages

        # the heading source and ETA before the result's STATUSTEXT: a monitor may stop at
        # that text, and the 1 Hz status may still carry an earlier phase's source
        self._send_extras(rec)
        for m in result_messages(rec, self._time_usec(), self._next_msg_id(), self._boot_ms()):
            self._send(m)
        self._published = rec
        if self.opts.daemon:
            self.on_event({"event": "result", "result": result_document(rec), "final": False})

    def _live_record(self):
        """The record to publish and show: the running estimate's while aligning, else the
        latest result (None before either)."""
        if self.session is not None and not self.session.done and self.session.running is not None:
            return self.session.running
        return self.result

    def _document(self, rec):
        """``rec``'s ``aligner.result/1`` document, made once per record (the dashboard and
        the status lines ask for it many times a second)."""
        if rec is None:
            return None
        cached = self.__dict__.get("_document_of")
        if cached is None or cached[0] is not rec:
            cached = self._document_of = (rec, result_document(rec))
        return cached[1]

    async def _publish_loop(self):
        from drivers.links import mavlink2 as mv
        from drivers.publish import attitude_cov, bias_vectors, named_values

        comp = self.component
        att, dbg, nvf = (mv.MAVLINK_MSG_ID_ATTITUDE_QUATERNION_COV, mv.MAVLINK_MSG_ID_DEBUG_VECT,
                         mv.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT)
        next_att = next_1hz = next_ui = next_dbg = next_nvf = time.monotonic()
        while True:
            now = time.monotonic()
            rec = self._live_record()
            if now >= next_1hz:
                next_1hz = now + 1.0
                self._send(self._own_heartbeat())
                if comp.pending is not None:  # a restart under way: IN_PROGRESS with its progress
                    v1 = comp.pending.mavlink1
                    self._send(comp.progress(100.0 * self._progress()), mavlink1=v1)
                self.on_event({"event": "status", **self._status_line()})
            # each message at its interval (MAV_CMD_SET_MESSAGE_INTERVAL; None: off)
            iv = comp.interval(dbg)
            if iv is not None and now >= next_dbg:
                next_dbg = now + iv
                for m in bias_vectors(rec, self._time_usec()):
                    self._send(m)
            iv = comp.interval(nvf)
            if iv is not None and now >= next_nvf:
                next_nvf = now + iv
                for m in named_values(rec, self.phase, self._progress(), self._boot_ms()):
                    self._send(m)
                self._send_extras(rec)
                self._send_warnings(rec)
            iv = comp.interval(att)
            if iv is not None and now >= next_att and rec is not None:
                next_att = now + iv
                m = attitude_cov(rec, self._time_usec())
                if m is not None:
                    self._send(m)
            if now >= next_ui:
                next_ui = now + 0.1
                self.on_status(self.status())
            # a wake when something is due, not a poll (each wake of the loop costs CPU)
            dues = [next_1hz, next_ui] + [d for d, k in ((next_att, att), (next_dbg, dbg), (next_nvf, nvf))
                                          if comp.interval(k) is not None and d > now]
            await asyncio.sleep(min(0.1, max(0.005, min(dues) - time.monotonic())))

    def _send_extras(self, rec):
        """NAMED_VALUE_FLOATs the monitor needs beyond drivers.publish: heading source, ETA."""
        from drivers.links import mavlink2 as mv

        tb = self._boot_ms()
        est = rec.attitude if rec is not None else None
        hs = HEADING_SOURCES.index(est.heading_source) if est is not None else 0
        self._send(mv.MAVLink_named_value_float_message(tb, b"ALN_HSRC", float(hs)))
        eta = self.session.eta_s if self.session is not None and not self.session.done else None
        self._send(mv.MAVLink_named_value_float_message(tb, b"ALN_ETA", float("nan") if eta is None else float(eta)))
        weta, imu = self._wall_eta(eta), self.input_info.get("rate_hz")
        self._send(mv.MAVLink_named_value_float_message(tb, b"ALN_ETAW", float("nan") if weta is None else weta))
        self._send(mv.MAVLink_named_value_float_message(tb, b"ALN_IMUHZ", float("nan") if not imu else float(imu)))

    def _wall_eta(self, eta_s):
        """``eta_s`` (vehicle s) in wall seconds, at the vehicle's pace so far: its clock's
        seconds per wall second of arrival (a SITL at 10x: a tenth)."""
        vs, t0, t1 = self.input_info.get("duration_s"), self._first_imu_wall, self._last_imu_wall
        if eta_s is None or not vs or t0 is None or t1 is None or t1 - t0 < 1.0:
            return None
        return float(eta_s) * (t1 - t0) / vs

    def _send_warnings(self, rec):
        """Each warning once as a STATUSTEXT "ALN ! ..." (MAV_SEVERITY_WARNING): a monitor
        shows them as the aligner's."""
        from drivers.publish import statustext

        sent = self.__dict__.setdefault("_warned", set())
        for w in list(self.warnings) + (rec.warnings if rec is not None else []):
            if w not in sent:
                sent.add(w)
                for m in statustext(f"ALN ! {w}", 4, self._next_msg_id()):
                    self._send(m)

    def _progress(self):
        if self.phase in ("result", "monitoring"):
            return 1.0
        return self.session.progress if self.session is not None else 0.0

    def _status_line(self):
        s = self.session
        rec = self._live_record()
        a = (self._document(rec) or {}).get("attitude") or {}
        return {
            "phase": self.phase,
            "progress": round(self._progress(), 3),
            "eta_s": None if s is None or s.eta_s is None or s.done else round(s.eta_s, 1),
            "t_vehicle": None if s is None or s.t_last is None else round(s.t_last, 3),
            "rate_hz": round(self.rate.rate_hz, 1),
            "samples": self.input_info["samples"],
            "dropped": self._dropped(),
            "corrupt": self._corrupt(),
            "moving": bool(s.moving) if s is not None else False,
            "attitude": {k: a.get(k) for k in ("roll_deg", "pitch_deg", "yaw_deg", "sigma_deg", "heading_source")} if a else None,
            "results": len(self.results),
            "guidance": ((rec.guidance if rec is not None else None) or {}).get("state"),
        }

    def status(self) -> Status:
        """What the dashboard shows."""
        s = self.session
        sysid = self.key.sysid if self.key is not None else (next(iter(self.vehicle)) if self.vehicle else None)
        v = self.vehicle.get(sysid, {}) if sysid is not None else {}
        since = None if self._last_imu_wall is None else time.monotonic() - self._last_imu_wall
        link = LinkView(endpoint=self.opts.connect, sysid=sysid, compid=v.get("compid"), autopilot=v.get("autopilot"),
                        message=self.key.message if self.key is not None else None, rate_hz=self.rate.rate_hz,
                        imu_rate_hz=self.input_info.get("rate_hz"),
                        dropped=self._dropped(), corrupt=self._corrupt(), since_last_s=since, requested=self.requested)
        rest = 0.0
        if s is not None and s.aligner.detector is not None:
            d = s.aligner.detector
            if not d.moving:
                t0 = d.events[-1].t_end if d.events and d.events[-1].t_end is not None else s.aligner.t_first
                rest = (s.t_last - t0) if (t0 is not None and s.t_last is not None) else 0.0
        warnings = list(self.warnings)
        rec = self._live_record()
        if rec is not None:
            warnings += [w for w in rec.warnings if w not in warnings]
        eta = None if s is None or s.done else s.eta_s
        return Status(phase=self.phase, progress=self._progress(), eta_s=eta, eta_wall_s=self._wall_eta(eta),
                      t_vehicle=None if s is None else s.t_last,
                      moving=bool(s.moving) if s is not None else False, rest_s=max(rest, 0.0),
                      method=self.opts.session.method, doc=self._document(rec),
                      heading_sigma_hist=list(self.hist_heading), level_sigma_hist=list(self.hist_level),
                      warnings=warnings, link=link, alignments=len(self.results),
                      final_status=self.result.status.value if self.result is not None else None)
