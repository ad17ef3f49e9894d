"""The stream request of the live service (:class:`~aligner.service.live.LiveAligner`):
SET_MESSAGE_INTERVAL to the vehicle's autopilot, REQUEST_DATA_STREAM when it is refused
or unanswered, and asking again when the stream goes silent, after a reboot, or when it
runs below the rate asked for (another request overrode ours).
"""

from __future__ import annotations

import time

import numpy as np


class StreamRequestMixin:
    """The stream request of :class:`~aligner.service.live.LiveAligner`: whom to ask,
    SET_MESSAGE_INTERVAL and its REQUEST_DATA_STREAM fallback, asking again when the
    stream goes silent or runs below the rate asked for, and the notes about it."""

    STREAM_WINDOW_S = 2.0  # vehicle seconds the stream's rate is measured over
    STREAM_LOW = 0.8  # below this fraction of the rate asked for, the stream is low
    STREAM_ASKS = 3  # requests again before a low stream is warned about

    def _target(self):
        if self.key is not None:
            return self.key.sysid, self.key.compid
        if self.opts.sysid and self.opts.sysid in self.vehicle:
            return self.opts.sysid, self.vehicle[self.opts.sysid]["compid"]
        if self.vehicle:
            sysid = next(iter(self.vehicle))
            return sysid, self.vehicle[sysid]["compid"]
        return (self.opts.sysid or 1), 1

    def _request(self, sysid=None, compid=None):
        """Ask for the stream: SET_MESSAGE_INTERVAL; its COMMAND_ACK decides on the
        REQUEST_DATA_STREAM fallback (and no answer within a second too)."""
        from drivers.request import set_message_interval

        if not self.opts.send:
            return
        if sysid is None:
            sysid, compid = self._target()
        from drivers.decode import IMU_MESSAGES

        msg = self.opts.message if self.opts.message in IMU_MESSAGES else None
        msg = msg or (self.key.message if self.key is not None else "HIGHRES_IMU")
        self._send(set_message_interval(sysid, compid, msg, self.opts.imu_rate_hz))
        self._rate_t = np.empty(0)  # the rate is judged on what comes after this request
        self._last_request_wall = time.monotonic()
        self._pending_ack = (sysid, compid, self._last_request_wall)
        self.requested = f"SET_MESSAGE_INTERVAL {msg} {self.opts.imu_rate_hz:g} Hz"

    def _ack(self, msg):
        from drivers.links import mavlink2 as mv
        from drivers.request import request_data_stream

        if msg.command != mv.MAV_CMD_SET_MESSAGE_INTERVAL or getattr(self, "_pending_ack", None) is None:
            return
        sysid, compid, _ = self._pending_ack
        self._pending_ack = None
        if msg.result == mv.MAV_RESULT_ACCEPTED:
            self.requested += " (accepted)"
        else:
            self._send(request_data_stream(sysid, compid, self.opts.imu_rate_hz))
            self.requested = f"REQUEST_DATA_STREAM RAW_SENSORS {self.opts.imu_rate_hz:g} Hz (interval refused)"

    def _keep_stream(self, batch):
        """The chosen stream's rate by the vehicle's clock over the last
        ``STREAM_WINDOW_S``: below ``STREAM_LOW`` of the rate asked for (another request
        overrode ours), ask again, up to ``STREAM_ASKS`` times; still low: a warning and
        ``input.stream_low``; back up after a request: a warning that says so."""
        o = self.opts
        if not o.send or self._last_request_wall is None or len(batch) == 0:
            return
        t = np.concatenate([self._rate_t, np.asarray(batch.t, float)])
        self._rate_t = t = t[t >= t[-1] - self.STREAM_WINDOW_S]
        span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
        if span < 0.9 * self.STREAM_WINDOW_S:
            return
        rate = (len(t) - 1) / span
        low = rate < self.STREAM_LOW * o.imu_rate_hz
        if not low:
            if self._stream_asks and self._stream_low is None:
                self._stream_notes.append(
                    f"the IMU stream fell below {self.STREAM_LOW * o.imu_rate_hz:g} Hz (another request?) and came back "
                    f"to {rate:.1f} Hz after asking again {self._stream_asks} time(s)")
            self._stream_asks = 0
            return
        if self._stream_low is not None:
            self._stream_low["measured_hz"] = round(min(rate, self._stream_low["measured_hz"]), 3)
            return
        if self._stream_asks < self.STREAM_ASKS:
            self._stream_asks += 1
            self.on_event({"event": "stream_low", "rate_hz": round(rate, 3), "asked_hz": o.imu_rate_hz,
                           "t_vehicle": float(t[-1]), "ask": self._stream_asks})
            self._request()
            return
        self._stream_low = {"asked_hz": o.imu_rate_hz, "measured_hz": round(rate, 3), "since_t": round(float(t[0]), 3),
                            "asks": self._stream_asks}
        self._stream_notes.append(
            f"the IMU stream stayed at {rate:.1f} Hz, below the {o.imu_rate_hz:g} Hz asked for, after asking again "
            f"{self._stream_asks} times (from vehicle time {float(t[0]):.1f} s): another request overrides ours; "
            "the estimate is from the slower stream")
        self.warnings.append(self._stream_notes[-1])

    def _link_notes(self) -> list:
        """Warnings about the link: other vehicles heard, the stream's rate."""
        out = list(self._stream_notes)
        if self._others and self._vehicle_sysid is not None:
            heard = ", ".join(f"system {k} ({v})" for k, v in sorted(self._others.items()))
            out.append(f"other vehicles on the link were heard and not aligned: {heard}; aligned system "
                       f"{self._vehicle_sysid} (--sysid chooses)")
        return out

    def _watch_request(self, now, silent):
        """The watchdog's part (every 0.1 s): ask again when the stream goes silent, and
        fall back to REQUEST_DATA_STREAM when the interval request has no answer."""
        if (self.opts.send and self._last_request_wall is not None and silent > self.opts.rerequest_after_s
                and now - self._last_request_wall > self.opts.rerequest_after_s):
            self._request()  # asked again when the stream goes silent
        if (self._last_request_wall is not None and getattr(self, "_pending_ack", None) is not None
                and now - self._last_request_wall > 1.0):
            from drivers.request import request_data_stream

            sysid, compid, _ = self._pending_ack
            self._pending_ack = None
            self._send(request_data_stream(sysid, compid, self.opts.imu_rate_hz))
            self.requested = f"REQUEST_DATA_STREAM RAW_SENSORS {self.opts.imu_rate_hz:g} Hz (no answer to the interval)"
