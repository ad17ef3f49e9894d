"""An emulated autopilot: an asyncio MAVLink peer that sends a simulated scenario live.

The IMU samples come from :func:`sim.scenario.simulate` (at the scenario's rate); the
vehicle's own clock runs ``speed`` times faster than the wall clock, and every timestamp it
sends is its *boot clock* (``time_usec`` of HIGHRES_IMU / RAW_IMU, ``time_boot_ms`` of
SCALED_IMU), so the data stay consistent at any speed. The loop wakes every ~10 ms of wall
time and sends everything that fell due meanwhile, in vehicle-time order (at 20x that is
bursts of a few dozen messages), packed several frames to a write (UDP datagrams of at most
:attr:`Vehicle.max_datagram` bytes; a MAVLink parser reads them as a byte stream).

Flavours
--------
``px4``
    HEARTBEAT ``MAV_AUTOPILOT_PX4``; streams ``message`` (default HIGHRES_IMU) at 50 Hz from
    boot. Streams HIGHRES_IMU and SCALED_IMU on request; RAW_IMU is not a PX4 stream.
    REQUEST_DATA_STREAM is ignored (PX4 has no data streams).
``ardupilot``
    HEARTBEAT ``MAV_AUTOPILOT_ARDUPILOTMEGA``; every IMU stream is off until asked.
    RAW_IMU and SCALED_IMU (int16 milli-g, milli-rad/s, milli-gauss, the same scaling, as
    ArduPilot fills them) and HIGHRES_IMU on SET_MESSAGE_INTERVAL; REQUEST_DATA_STREAM for
    ``MAV_DATA_STREAM_RAW_SENSORS`` or ``MAV_DATA_STREAM_ALL`` turns on the int16 message
    (``message`` if it is one, else RAW_IMU) at ``req_message_rate`` Hz (rate 0 or
    ``start_stop`` 0 turns it off).

Both send HEARTBEAT at 1 Hz of vehicle time as ``MAV_TYPE_QUADROTOR``, base_mode 0
(disarmed), ``MAV_STATE_STANDBY``.

Rates and averaging
-------------------
Each IMU message is the *mean* over the interval since the previous message of that
stream (the convention of :mod:`aligner.imu`: sample k is the mean rate / specific force
over the interval ending at its timestamp). A stream at ``r`` Hz emits on the first
scenario sample at or after each multiple of ``1/r`` (so non-integer ratios keep the exact
average rate, with a jitter of one scenario sample), carrying the mean of the scenario
samples since its last message and the timestamp of the last of them; the int16 messages
round that mean to the nearest count (a mean exactly half-way between two counts, as the
mean of a quantized scenario's samples often is, goes up or down at random: always to the
even count would bias the stream by up to a tenth of a count). Asked for more than the
scenario rate, a stream sends every sample.

Commands (answered only when addressed to our system/component, or broadcast 0)
----------------------------------------------------------------------------------
``COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL`` (param1 message id, param2 interval us;
-1 off, 0 the flavour's boot default: 50 Hz for px4's boot stream, off otherwise) is
answered by COMMAND_ACK:

- ``ACCEPTED``: an IMU message the flavour streams (see above), with a valid interval;
- ``UNSUPPORTED``: any other message id (RAW_IMU on px4, SCALED_IMU2/3, the single IMU
  has no second instance, non-IMU messages: this emulator streams only the IMU);
- ``DENIED``: a NaN or negative interval other than -1.

``COMMAND_LONG MAV_CMD_FIXED_MAG_CAL_YAW`` (42006, param1 the true heading, deg), both
flavours, as the autopilots' "fixed yaw" compass calibration: the compass offsets become
the last second's mean field less the Earth field (the WMM at the site) seen at the
vehicle's true roll and pitch and the given heading, and are subtracted from every
compass sample after it; ``ACCEPTED``, or ``FAILED`` without a compass.

Any other COMMAND_LONG gets ``UNSUPPORTED``. REQUEST_DATA_STREAM has no ACK in MAVLink.

The operator (``obey_turn``, ``aligner sim --obey-turn``)
---------------------------------------------------------
The vehicle stands as the scenario says until the aligner asks for a turn; then the
operator of :mod:`sim.operator` turns it about 90 deg and it rests again (the turn
spliced into the data still to be sent). ``report()["turns"]`` lists each instruction
heard and the turn made.

Faults (live link only; drawn from a generator seeded by ``seed``)
------------------------------------------------------------------
Per IMU message: ``drop`` (not sent), ``corrupt`` (one random byte of the frame XORed with
a random non-zero value: the receiver's CRC refuses it, and a damaged length byte can
swallow the next frame too), ``duplicate`` (the very same frame sent twice, same sequence
number). ``pause_at``/``pause_s``: a link outage of ``pause_s`` vehicle seconds: nothing is
sent (not even HEARTBEAT, COMMAND_ACK) and commands received meanwhile are recorded but
not acted upon; the motion and the clock go on. ``reboot_at``: the boot clock restarts at
0 (samples after ``reboot_at`` carry ``t - reboot_at``: the timestamps jump back), the
MAVLink sequence restarts, and the streams return to the flavour's boot defaults (px4
streams again at 50 Hz; ardupilot goes quiet until asked again, as a real reboot forgets
SET_MESSAGE_INTERVAL); the motion and the 1 Hz heartbeat go on without a gap (combine
with a pause for the silence of a real reboot).

``python -m sim.vehicle --connect udpout:127.0.0.1:14550 --scenario paper --speed 10``
(``aligner sim`` calls :func:`sim.vehicle_cli.main`, the command line).
"""

from __future__ import annotations

import asyncio
import math
import os
import sys
import time
from collections import Counter

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402

from aligner import units as u  # noqa: E402
from aligner.errors import ConfigError  # noqa: E402
from drivers.links import Link, MavLink, parse_url  # noqa: E402
from drivers.links import mavlink2 as mv  # noqa: E402
from aligner.record import STATUS_EXIT  # noqa: E402
from drivers.request import MESSAGE_IDS  # noqa: E402

from .autopilot import (GYRO_OFFSET_PARAMS, HEARTBEAT_HZ, INT16_MESSAGES, PARAMS, PX4_BOOT_RATE_HZ,  # noqa: E402
                        SUPPORTED, VehicleOptions, heartbeat_message, imu_message)
from .operator import Operator  # noqa: E402
from .received import Received, message_fields  # noqa: E402
from .scenario import load_scenario, simulate  # noqa: E402
from .tlog import TLOG_STAMP, write_tlog  # noqa: E402

_ID_TO_NAME = {v: k for k, v in MESSAGE_IDS.items()}
_RESULT_NAMES = {e: v.name.replace("MAV_RESULT_", "") for e, v in mv.enums["MAV_RESULT"].items()}
_EPS = 1e-9  # s, tolerance of the emission schedule
EXIT_OK, EXIT_BAD_INPUT, EXIT_INTERRUPTED = STATUS_EXIT["aligned"], STATUS_EXIT["bad_input"], STATUS_EXIT["interrupted"]


# --------------------------------------------------------------------------- the vehicle


class _Stream:
    __slots__ = ("name", "rate_hz", "interval", "start", "next_due")

    def __init__(self, name, rate_hz, start, base_t):
        self.name = name
        self.start = start  # first scenario sample not yet in a message
        self.set_rate(rate_hz, base_t)

    def set_rate(self, rate_hz, base_t):
        self.rate_hz = rate_hz
        self.interval = 1.0 / rate_hz
        self.next_due = base_t + self.interval


class Vehicle:
    """The emulated autopilot on one link.

    ``Vehicle(url, options)``; ``await v.run()`` until the scenario ends (then, with
    ``options.loop``, heartbeats until :meth:`stop`) or :meth:`stop`. ``tlog``: also write
    every frame sent (wall-clock stamps) to this telemetry log.

    Raises ConfigError at construction for a malformed URL, an unknown scenario or a fault
    time after the scenario's end; :meth:`run` raises LinkError if the link cannot open.
    """

    tick_s = 0.01  # wall seconds between wake-ups
    #: bytes: the frames due at one wake-up go out together, in writes (UDP datagrams) of at
    #: most this size (one frame each when 0); a burst at 20x is then a few datagrams, not
    #: hundreds that overflow a receiver's socket buffer after a scheduling hiccup
    max_datagram = 1400

    def __init__(self, url: str, options: VehicleOptions, *, tlog=None):
        self.url = url
        self.endpoint = parse_url(url)
        self.options = o = options
        self.sim = simulate(load_scenario(o.scenario), o.seed, duration_s=o.duration_s)
        sc = self.sim.scenario
        self.scenario = sc
        self.rate_hz = float(sc.rate_hz)
        self.duration_s = float(sc.duration_s)
        if not o.loop:
            for name in ("pause_at", "reboot_at"):
                v = getattr(o, name)
                if v is not None and v >= self.duration_s:
                    raise ConfigError(f"{name} = {v:g} s is not before the end of the scenario ({self.duration_s:g} s)")
        self.use(self.sim)
        self.operator = Operator(self)
        self.turns = self.operator.turns  # obey_turn: each instruction heard and the turn made of it
        self.params = dict(PARAMS[o.flavor])
        self.mag_offset = np.zeros(3)  # tesla, set by MAV_CMD_FIXED_MAG_CAL_YAW, subtracted from the compass
        self.mag_cal: dict | None = None  # the last fixed-yaw calibration (vehicle time, heading, offsets)
        self.param_writes: list = []  # (vehicle time, name, value)
        self._rng = np.random.default_rng([int(o.seed), 0xFA17])
        self._tie_rng = np.random.default_rng([int(o.seed), 0x71E5])  # int16 rounding ties (not the faults' draws)
        self.received = Received()
        self._sent: Counter = Counter()
        self._faults = {"dropped": 0, "duplicated": 0, "corrupted": 0, "paused_s": 0.0, "reboots": 0, "silenced": 0}
        self._streams: dict[str, _Stream] = {}
        self._i = 0  # next scenario sample
        self._next_hb = 0.0
        self._boot_offset = 0.0
        self._rebooted = False
        self._stop = False
        self._t0: float | None = None
        self._frozen: float | None = None
        self.ended = False  # the scenario's last sample has gone out
        self.interrupted = False
        self.link: Link | None = None
        self._tlog_path = tlog
        self._out: list[bytes] = []
        self._out_len = 0
        self._tlog = None
        self._boot_streams()

    def use(self, sim) -> None:
        """Send ``sim``'s samples from now on (the running sums the messages are means of);
        the samples already sent are :attr:`next_sample` of them."""
        imu = sim.imu
        self.sim = sim
        self._t = imu.t
        self._tl = imu.t.tolist()
        z = np.zeros((1, 3))
        self._cg = np.concatenate([z, np.cumsum(imu.gyro, axis=0)])
        self._ca = np.concatenate([z, np.cumsum(imu.accel, axis=0)])
        if imu.mag is not None:
            ok = np.all(np.isfinite(imu.mag), axis=1)
            self._cm = np.concatenate([z, np.cumsum(np.where(ok[:, None], imu.mag, 0.0), axis=0)])
            self._cn = np.concatenate([[0], np.cumsum(ok)])
        else:
            self._cm = self._cn = None

    # ----------------------------------------------------------------- state
    @property
    def time_s(self) -> float:
        """Vehicle time (s) since the start of :meth:`run` (monotonic; a reboot restarts the
        boot clock, not this)."""
        if self._frozen is not None:
            return self._frozen
        if self._t0 is None:
            return 0.0
        return (time.monotonic() - self._t0) * self.options.speed

    @property
    def next_sample(self) -> int:
        """The index of the first scenario sample not yet sent."""
        return self._i

    @property
    def boot_time_s(self) -> float:
        """The vehicle's boot clock (s): :attr:`time_s` minus the time of the last reboot."""
        return self.time_s - self._boot_offset

    @property
    def sent(self) -> dict:
        """Frames put on the link by message type (a duplicate counts twice; dropped and
        silenced messages and those before a udpin/tcpin peer is known do not count)."""
        return dict(self._sent)

    @property
    def faults(self) -> dict:
        """``dropped``, ``duplicated``, ``corrupted`` IMU messages, ``paused_s`` (vehicle s of
        silence so far), ``reboots``, and ``silenced`` (messages not sent during the pause)."""
        return dict(self._faults)

    @property
    def streams(self) -> dict:
        """Active IMU streams: message -> rate Hz."""
        return {n: s.rate_hz for n, s in self._streams.items()}

    def stop(self) -> None:
        """End :meth:`run` at its next wake-up (safe from a signal handler)."""
        if not self.ended:
            self.interrupted = True
        self._stop = True

    def _silent(self, t: float) -> bool:
        o = self.options
        return o.pause_at is not None and o.pause_at <= t < o.pause_at + o.pause_s

    def _boot_streams(self):
        self._streams = {}
        if self.options.flavor == "px4":
            base = self._tl[self._i - 1] if self._i > 0 else 0.0
            rate = min(PX4_BOOT_RATE_HZ, self.rate_hz)
            self._streams[self.options.resolved_message] = _Stream(self.options.resolved_message, rate, self._i, base)

    # ----------------------------------------------------------------- output
    def _can_send(self) -> bool:
        return self.link is not None and self.link.can_send

    def _put(self, name: str, buf: bytes) -> None:
        if self._out and self._out_len + len(buf) > self.max_datagram:
            self._flush()
        self._out.append(buf)
        self._out_len += len(buf)
        self._sent[name] += 1
        if self._tlog is not None:
            self._tlog.write(TLOG_STAMP.pack(int(time.time() * 1e6)) + buf)

    def _flush(self) -> None:
        """Send the frames queued by :meth:`_put`, several to a datagram."""
        if self._out:
            self.link.send_bytes(b"".join(self._out))
            self._out.clear()
            self._out_len = 0

    def _pack(self, msg) -> bytes:
        mav = self.link.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256  # pymavlink's pack() does not advance it (MAVLink.send() does)
        return buf

    def _send(self, msg) -> None:
        if not self._can_send():
            return
        self._put(msg.get_type(), self._pack(msg))

    def _heartbeat(self):
        self._send(heartbeat_message(self.options.flavor))

    def _send_imu(self, msg) -> None:
        o = self.options
        r = self._rng.random(5)
        if r[0] < o.drop:
            self._faults["dropped"] += 1
            return
        if not self._can_send():
            return
        buf = self._pack(msg)
        first = buf
        if r[1] < o.corrupt:
            b = bytearray(buf)
            j = int(r[3] * len(b)) % len(b)
            b[j] ^= 1 + int(r[4] * 255) % 255
            first = bytes(b)
            self._faults["corrupted"] += 1
        self._put(msg.get_type(), first)
        if r[2] < o.duplicate:
            self._put(msg.get_type(), buf)
            self._faults["duplicated"] += 1

    def _emit(self, s: _Stream, a: int, b: int) -> None:
        """Message of stream ``s`` with the mean of scenario samples a..b (inclusive)."""
        k = b - a + 1
        g = (self._cg[b + 1] - self._cg[a]) / k
        acc = (self._ca[b + 1] - self._ca[a]) / k
        mag = None
        if self._cm is not None:
            n = self._cn[b + 1] - self._cn[a]
            if n > 0:
                mag = (self._cm[b + 1] - self._cm[a]) / n
        t = self._tl[b]
        if self._silent(t):
            self._faults["silenced"] += 1
            return
        g = g - self._gyro_offset()
        if mag is not None:
            mag = mag - self.mag_offset
        if s.name in INT16_MESSAGES:
            g, acc = self._round_ties(g, u.MRAD_S), self._round_ties(acc, u.MG)
            mag = None if mag is None else self._round_ties(mag, u.MGAUSS_T)
        self._send_imu(imu_message(s.name, t - self._boot_offset, g, acc, mag))

    def _fixed_mag_cal_yaw(self, msg, req, tau):
        """MAV_CMD_FIXED_MAG_CAL_YAW (module docstring)."""
        if self._cm is None:
            return mv.MAV_RESULT_FAILED
        from aligner.attitude import euler_to_dcm

        i = max(1, min(self._i, len(self._tl)))  # samples sent so far
        a = max(0, i - int(round(self.rate_hz)))
        n = self._cn[i] - self._cn[a]
        if n <= 0 or not math.isfinite(msg.param1):
            return mv.MAV_RESULT_FAILED
        raw = (self._cm[i] - self._cm[a]) / n
        tr = self.sim.truth
        roll, pitch = tr.euler_rad[i - 1][:2]
        expected = euler_to_dcm(roll, pitch, math.radians(msg.param1)).T @ tr.mag_field_n
        self.mag_offset = raw - expected
        self.mag_cal = {"t": tau, "yaw_deg": float(msg.param1), "offset_mgauss": (self.mag_offset / u.MGAUSS_T).tolist()}
        req.update(yaw_deg=float(msg.param1))
        return mv.MAV_RESULT_ACCEPTED

    def _gyro_offset(self):
        return np.array([self.params[n] for n in GYRO_OFFSET_PARAMS[self.options.flavor]])

    def _param_value(self, name):
        names = list(self.params)
        return mv.MAVLink_param_value_message(name.encode(), float(self.params[name]), mv.MAV_PARAM_TYPE_REAL32,
                                              len(names), names.index(name))

    def _on_param(self, msg, name):
        """PARAM_REQUEST_READ answers with PARAM_VALUE; PARAM_SET sets and echoes it."""
        pid = msg.param_id.decode(errors="replace") if isinstance(msg.param_id, bytes) else msg.param_id
        pid = pid.rstrip("\x00")
        if name == "PARAM_REQUEST_READ" and pid == "" and 0 <= msg.param_index < len(self.params):
            pid = list(self.params)[msg.param_index]
        if pid not in self.params:
            return  # an autopilot stays silent about a parameter it does not have
        if name == "PARAM_SET":
            self.params[pid] = float(msg.param_value)
            self.param_writes.append((self.time_s, pid, float(msg.param_value)))
        self._send(self._param_value(pid))

    def _round_ties(self, x, lsb):
        """``x`` on the ``lsb`` grid, nearest count; a tie (a mean of quantized samples half-way
        between two counts) up or down at random, so the stream is not biased."""
        c = np.asarray(x, float) / lsb
        f = np.floor(c)
        n = np.rint(c)
        tie = np.abs(c - f - 0.5) < 1e-6
        if tie.any():
            n[tie] = f[tie] + (self._tie_rng.random(int(tie.sum())) < 0.5)
        return n * lsb

    def _heartbeats_until(self, t: float) -> None:
        while self._next_hb <= t + _EPS:
            if not self._silent(self._next_hb):
                self._heartbeat()
            self._next_hb += 1.0 / HEARTBEAT_HZ

    def _reboot(self, at: float) -> None:
        self._rebooted = True
        self._faults["reboots"] += 1
        self._boot_offset = at
        if self.link is not None:
            self.link.mav.seq = 0
        self._boot_streams()
        for s in self._streams.values():  # the boot stream's first message covers (reboot, reboot + 1/r]
            s.next_due = at + s.interval

    def _advance(self, tau: float) -> None:
        o = self.options
        tl, n = self._tl, len(self._tl)
        while self._i < n and tl[self._i] <= tau:
            i = self._i
            ti = tl[i]
            if o.reboot_at is not None and not self._rebooted and ti > o.reboot_at:
                self._reboot(o.reboot_at)
            self._heartbeats_until(ti)
            for s in list(self._streams.values()):
                if ti >= s.next_due - _EPS:
                    self._emit(s, s.start, i)
                    s.start = i + 1
                    s.next_due += s.interval
                    if s.next_due <= ti + _EPS:
                        s.next_due = ti + s.interval
            self._i += 1
        if o.reboot_at is not None and not self._rebooted and tau > o.reboot_at:  # in the loop phase
            self._reboot(o.reboot_at)
        self._heartbeats_until(tau)
        if o.pause_at is not None:
            self._faults["paused_s"] = float(min(max(tau - o.pause_at, 0.0), o.pause_s))
        self._flush()
        if self._i >= n:
            self.ended = True

    # ----------------------------------------------------------------- input
    def _for_us(self, msg) -> bool:
        return (msg.target_system in (0, self.options.sysid)) and (msg.target_component in (0, self.options.compid))

    def _ack(self, msg, result: int) -> None:
        if not self._silent(self.time_s):
            self._send(mv.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                      msg.get_srcComponent()))
            self._flush()

    def _set_stream(self, name: str, rate_hz: float | None) -> float | None:
        """Turn a stream on at ``rate_hz`` (capped at the scenario rate) or off (None)."""
        if rate_hz is None or rate_hz <= 0:
            self._streams.pop(name, None)
            return None
        rate_hz = min(float(rate_hz), self.rate_hz)
        base = self._tl[self._i - 1] if self._i > 0 else 0.0
        s = self._streams.get(name)
        if s is None:
            self._streams[name] = _Stream(name, rate_hz, self._i, base)
        else:
            s.set_rate(rate_hz, self._tl[s.start - 1] if s.start > 0 else 0.0)
            if s.next_due <= base:
                s.next_due = base + s.interval
        return rate_hz

    def _set_message_interval(self, msg, req: dict) -> int:
        o = self.options
        p1, p2 = msg.param1, msg.param2
        mid = int(round(p1)) if math.isfinite(p1) else None
        name = _ID_TO_NAME.get(mid)
        req.update(message=name or mid, interval_us=p2 if math.isfinite(p2) else None)
        if name is None or name not in SUPPORTED[o.flavor]:
            return mv.MAV_RESULT_UNSUPPORTED
        if not math.isfinite(p2) or (p2 < 0 and p2 != -1):
            return mv.MAV_RESULT_DENIED
        if p2 == -1:
            rate = None
        elif p2 == 0:
            rate = PX4_BOOT_RATE_HZ if (o.flavor == "px4" and name == o.resolved_message) else None
        else:
            rate = 1e6 / p2
        req["rate_hz"] = self._set_stream(name, rate)
        return mv.MAV_RESULT_ACCEPTED

    def _on_message(self, msg) -> None:
        tau = self.time_s
        name = msg.get_type()
        self.received.append((tau, name, message_fields(msg)))
        if name == "STATUSTEXT" and self.options.obey_turn:
            self.operator.heard(self.received[-1][2])
            return
        if name in ("PARAM_REQUEST_READ", "PARAM_SET") and self._for_us(msg) and not self._silent(tau):
            self._on_param(msg, name)
            return
        if name not in ("COMMAND_LONG", "REQUEST_DATA_STREAM") or not self._for_us(msg):
            return
        req = {"t": tau, "kind": name, "from": [msg.get_srcSystem(), msg.get_srcComponent()]}
        self.received.requests.append(req)
        if self._silent(tau):
            req["result"] = "IGNORED (paused)"
            return
        if name == "REQUEST_DATA_STREAM":
            req.update(stream_id=msg.req_stream_id, rate_hz=msg.req_message_rate, start=msg.start_stop)
            if self.options.flavor != "ardupilot":
                req["result"] = "IGNORED (px4 has no data streams)"
            elif msg.req_stream_id not in (mv.MAV_DATA_STREAM_ALL, mv.MAV_DATA_STREAM_RAW_SENSORS):
                req["result"] = "IGNORED (not an IMU stream)"
            else:
                on = bool(msg.start_stop) and msg.req_message_rate > 0
                m = self.options.data_stream_message
                req["message"] = m
                req["rate_hz"] = self._set_stream(m, msg.req_message_rate if on else None)
                req["result"] = "STARTED" if on else "STOPPED"
            return
        req["command"] = msg.command
        if msg.command == mv.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_message_interval(msg, req)
        elif msg.command == mv.MAV_CMD_FIXED_MAG_CAL_YAW:
            result = self._fixed_mag_cal_yaw(msg, req, tau)
        else:
            result = mv.MAV_RESULT_UNSUPPORTED
        req["result"] = _RESULT_NAMES.get(result, str(result))
        self._ack(msg, result)

    async def _receive(self) -> None:
        async for _, msg in self.link.messages():
            try:
                self._on_message(msg)
            except Exception as exc:  # a malformed request must not kill the vehicle
                self.received.requests.append({"t": self.time_s, "kind": msg.get_type(), "result": f"ERROR {exc}"})

    # ----------------------------------------------------------------- run
    async def run(self) -> dict:
        """Run the vehicle; returns :meth:`report`. Raises LinkError if the link fails to open."""
        if self._t0 is not None:
            raise RuntimeError("a Vehicle runs once")
        o = self.options
        self.link = MavLink(self.url, source_system=o.sysid, source_component=o.compid, key=o.key)
        await self.link.open()
        if self._tlog_path is not None:
            try:
                self._tlog = open(self._tlog_path, "wb")
            except OSError as exc:
                await self.link.close()
                raise ConfigError(f"cannot write {self._tlog_path}: {exc.strerror}") from None
        self._t0 = time.monotonic()
        rx = asyncio.create_task(self._receive())
        try:
            wake = self._t0
            while not self._stop:
                self._advance(self.time_s)
                if self.ended and not o.loop:
                    break
                wake += self.tick_s
                delay = wake - time.monotonic()
                if delay < 0:  # behind: catch up from now (the clock is the wall clock anyway)
                    wake, delay = time.monotonic(), 0.0
                await asyncio.sleep(delay)
        finally:
            self._frozen = self.time_s
            await asyncio.sleep(0)  # let the receiver take what already arrived
            rx.cancel()
            try:
                await rx
            except (asyncio.CancelledError, Exception):
                pass
            await self.operator.stop()
            await self.link.close()
            if self._tlog is not None:
                self._tlog.close()
        return self.report()

    def report(self) -> dict:
        o = self.options
        return {
            "scenario": self.scenario.name,
            "flavor": o.flavor,
            "speed": o.speed,
            "time_s": self.time_s,
            "ended": self.ended,
            "interrupted": self.interrupted,
            "streams": self.streams,
            "sent": self.sent,
            "faults": self.faults,
            "received": len(self.received),
            "turns": [dict(t) for t in self.turns],
        }


# --------------------------------------------------------------------------- offline log


def write_log(options: VehicleOptions, out_path, *, t0_unix: float = 1.7e9) -> dict:
    """Write the scenario as a telemetry log, as fast as possible: every scenario sample
    in ``options.resolved_message`` (px4 HIGHRES_IMU, ardupilot RAW_IMU by default), with a
    1 Hz HEARTBEAT of the flavour's autopilot. Faults and speed do not apply (they are the
    live link's). Returns :func:`sim.tlog.write_tlog`'s counts plus what was written."""
    o = options
    sim = simulate(load_scenario(o.scenario), o.seed, duration_s=o.duration_s)
    msg = o.resolved_message
    # ardupilot: write_tlog's own heartbeat (base_mode CUSTOM_MODE_ENABLED); px4: the live one
    heartbeat = None if o.flavor == "ardupilot" else heartbeat_message(o.flavor)
    stats = write_tlog(out_path, sim.imu, msg, o.sysid, o.compid, t0_unix, heartbeat=heartbeat)
    return dict(stats, message=msg, flavor=o.flavor, rate_hz=float(sim.scenario.rate_hz),
                duration_s=float(sim.scenario.duration_s), path=str(out_path))


if __name__ == "__main__":  # python -m sim.vehicle (the bench's subprocesses): the command line
    from .vehicle_cli import main

    sys.exit(main())
