"""The ingest path of the live service (:class:`~aligner.service.live.LiveAligner`):
messages off the link, taken in its reader's callback; HEARTBEAT tells the vehicle and
autopilot, IMU messages go to a :class:`drivers.decode.StreamAssembler` (one stream per
system, component, message and IMU instance), and the best stream is chosen; the
input's statistics go into every result.
"""

from __future__ import annotations

import time

from ..record import as_note




class IngestMixin:
    """The ingest path of :class:`~aligner.service.live.LiveAligner`: messages off the
    link, the vehicle's heartbeat, the IMU streams and their choice, and the input's
    statistics (counts, drops, damage) that go into every result."""

    async def _ingest(self):
        """Messages from the link: taken in the link's reader callback (its ``sink``), so
        a datagram costs one event-loop wake; what was queued before, and the link's end,
        come through its queue. An error in the handling ends this task as it would
        have in the loop (the reader itself must not raise)."""
        link = self.link
        failed: list = []

        def sink(t_arr, msg):
            try:
                self._on_message(t_arr, msg)
            except Exception as exc:  # noqa: BLE001 - re-raised below, in this task
                link.sink = None
                failed.append(exc)
                link.end()

        def frame_sink(*block):
            try:
                self._on_frames(*block)
            except Exception as exc:  # noqa: BLE001 - re-raised below, in this task
                link.sink = link.frame_sink = None
                failed.append(exc)
                link.end()

        link.sink = sink
        link.frame_sink = frame_sink
        try:
            async for t_arr, msg in link.messages():
                self._on_message(t_arr, msg)
        finally:
            if link.sink is sink:
                link.sink = None
            if link.frame_sink is frame_sink:
                link.frame_sink = None
        if failed:
            raise failed[0]

    def _on_message(self, t_arr, msg):
        """One message off the link (the ingest path; no awaiting)."""
        self.observer.message(t_arr, msg)
        self.ingested += 1
        if self._tlog:
            try:
                self._tlog.write(msg.get_msgbuf())
            except (OSError, ValueError):
                pass
        if self._component_message(msg):
            return
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            self._heartbeat(msg)
            return
        if mtype == "COMMAND_ACK":
            if self._heading_ack is not None and self._heading_ack.on_message(msg):
                return
            self._ack(msg)
            return
        if mtype == "PARAM_VALUE":
            if self._params is not None:
                self._params.on_message(msg)
            return
        if not self._from_vehicle(msg.get_srcSystem(), msg.get_srcComponent()):
            return
        try:
            key = self.assembler.add(msg)
        except (ValueError, TypeError, OverflowError):
            self.input_info["corrupt"] += 1
            return
        if key is None:
            return
        if self.key is None or key == self.key:
            self._last_imu_wall = t_arr
            if self._first_imu_wall is None:
                self._first_imu_wall = t_arr
            if key == self.key:
                self.rate.add(t_arr)

    def _on_frames(self, name, sysid, compid, times, rec, frames) -> bool:
        """Consecutive IMU frames of one message and sender (unsigned, CRC checked) as
        one block, :meth:`_on_message` for each of them in one go. A block with samples
        that path would ignore, or of several IMU instances, goes message by message
        (False)."""
        from drivers.decode import StreamKey, decode_records

        t, w, a, m, inst, use = decode_records(name, rec)
        if not use.all() or bool((inst != inst[0]).any()):
            from drivers.fastdecode import decode_imu

            for t_arr, fr in zip(times, frames):
                self._on_message(t_arr, decode_imu(bytearray(fr)))
            return False
        self.ingested += len(times)
        if self._tlog:
            try:
                for fr in frames:
                    self._tlog.write(fr)
            except (OSError, ValueError):
                pass
        self.observer.frames(name, times, rec)
        if not self._from_vehicle(sysid, compid):
            return True
        key = self.assembler.add_block(StreamKey(sysid, compid, name, int(inst[0])), t, w, a, m)
        if self.key is None or key == self.key:
            self._last_imu_wall = times[-1]
            if self._first_imu_wall is None:
                self._first_imu_wall = times[0]
            if key == self.key:
                self.rate.add_many(times)
        return True

    def _heartbeat(self, msg):
        from drivers.component import AUTOPILOT_NAMES, is_autopilot, is_mavlink1

        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if not is_autopilot(msg, self.opts.target_compid):  # a ground station, a peripheral, another aligner
            return
        name = AUTOPILOT_NAMES.get(msg.autopilot, f"autopilot {msg.autopilot}")
        if self._vehicle_sysid is None and (not self.opts.sysid or self.opts.sysid == sysid):
            self._choose_vehicle(sysid)
        if sysid != self._vehicle_sysid:
            self._others[sysid] = name  # heard, not aligned
            return
        v = self.vehicle.setdefault(sysid, {"compid": compid})
        v["autopilot"] = name
        v["armed"] = bool(msg.base_mode & 128)
        self._vehicle_v1 = is_mavlink1(msg) and self.opts.key is None  # (signing needs MAVLink 2)
        if self._last_request_wall is None and self.opts.send:
            self._request(sysid, compid)

    def _from_vehicle(self, sysid, compid, choosing=False) -> bool:
        """Whether an IMU message is to be kept: once a stream is chosen (or when
        ``choosing`` it), only the aligned vehicle's autopilot's; before, any (or the
        system asked for)."""
        if self._vehicle_sysid is not None and (choosing or self.key is not None):
            return sysid == self._vehicle_sysid and compid == self.opts.target_compid
        return not self.opts.sysid or sysid == self.opts.sysid

    def _best_stream(self, message):
        """The stream to align: the vehicle's autopilot's, the preferred message."""
        from drivers.decode import PREFERENCE

        a = self.assembler
        keys = [k for k in a.counts if self._from_vehicle(k.sysid, k.compid, choosing=True)
                and (message is None or k.message == message)]
        return min(keys, key=lambda k: (PREFERENCE.get(k.message, 0), -a.counts[k])) if keys else None

    def _choose(self):
        if self.key is not None or self._first_imu_wall is None:
            return
        if time.monotonic() - self._first_imu_wall < self.opts.choose_after_s:
            return
        msg = self.opts.message if self.opts.message else None
        key = self._best_stream(msg)
        if key is None:
            return
        self.key = key
        self.input_info.update(message=key.message, stream=str(key))
        ap = self.vehicle.get(key.sysid, {}).get("autopilot")
        if ap:
            self.input_info["autopilot"] = ap
            self.warnings.append(f"{ap} already calibrates its IMU: the biases are the residuals on top of the "
                                 "autopilot's own calibration")
        for other in self.assembler.counts:
            if other != key:
                self.assembler.take(other)  # not kept: only the chosen stream is aligned
        self._reboots_seen = self.assembler.reboots.get(key, 0)
        self._new_session()

    def _count(self, batch):
        info = self.input_info
        info["samples"] += len(batch)
        if self._t0_vehicle is None:
            self._t0_vehicle = float(batch.t[0])
        info["duration_s"] = round(float(batch.t[-1]) - self._t0_vehicle, 3)
        if info["duration_s"] > 0:
            info["rate_hz"] = round((info["samples"] - 1) / info["duration_s"], 3)

    def _with_counts(self, rec):
        """The result ``rec`` with the link's counts in its input statistics and the link's
        and the stream's notes."""
        from drivers.decode import screen_note

        self._kernel_read_at = -1.0  # a result: the latest count
        a = self.assembler
        stats = dict(dropped=self._dropped(), corrupt=self._corrupt(), missing=int(a.missing.get(self.key, 0)),
                     repeated=int(a.repeated.get(self.key, 0)))
        rec = rec.with_notes(as_note(w, "link") for w in self._link_notes())
        if self._stream_low is not None:
            stats["stream_low"] = dict(self._stream_low)
        if self._vehicle_sysid is not None:
            stats["vehicle"] = {"sysid": self._vehicle_sysid, "compid": self.opts.target_compid,
                                "others": sorted(self._others)}
        rec = rec.with_input(**stats)
        if self.key is not None:
            nf, ns = a.nonfinite.get(self.key, 0), a.saturated.get(self.key, 0)
            notes = screen_note(str(self.key), nf, ns, a.counts.get(self.key, 0) + nf + ns)
            rec = rec.with_notes(as_note(w, "stream_screen") for w in notes)
        return rec

    def _dropped(self):
        """Overload drops (the queue to the decoder), stream repeats, and datagrams the
        kernel dropped (UDP on Linux)."""
        d = self.link.dropped if self.link is not None else 0
        now = time.monotonic()
        if self.link is not None and now - self._kernel_read_at >= 0.5:  # a /proc read: not at every call
            self._kernel_read_at = now
            k = self.link.kernel_drops()
            if k is not None:
                self.kernel_dropped = k
        return int(d + sum(self.assembler.dropped.values()) + self.kernel_dropped)

    def _corrupt(self):
        return int((self.link.stats.corrupt if self.link is not None else 0) + self.input_info.get("corrupt", 0))
