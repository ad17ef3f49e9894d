"""A small MAVLink vehicle for the live-service tests: real UDP on loopback, real
pymavlink frames. It heartbeats as a PX4 autopilot, waits for a stream request
(SET_MESSAGE_INTERVAL, acknowledged), then streams HIGHRES_IMU from a simulated batch
at ``speed`` times real time, stamped with its own clock, and records what it gets."""

from __future__ import annotations

import asyncio
import os
import socket
import time

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mv  # noqa: E402


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Peer(asyncio.DatagramProtocol):
    def __init__(self, batch, port, speed=20.0, sysid=1, compid=1, wait_request=True, stop_after_s=None,
                 hold_at_s=None, release=None):
        self.batch, self.port, self.speed = batch, port, speed
        # hold_at_s (vehicle s from the start) and release (an asyncio.Event): the stream
        # pauses there until the event is set (at most 30 wall s), then goes on from there
        self.hold_at_s, self.release = hold_at_s, release
        self.mav = mv.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.rx = mv.MAVLink(None)
        self.rx.robust_parsing = True
        self.received: list = []
        self.requests: list = []
        self.streaming = not wait_request
        self.stop_after_s = stop_after_s
        self.sent = 0
        self.transport = None

    def connection_made(self, transport):
        self.transport = transport

    def datagram_received(self, data, addr):
        for m in self.rx.parse_buffer(data) or []:
            if m.get_type() == "BAD_DATA":
                continue
            self.received.append(m)
            if m.get_type() == "COMMAND_LONG" and m.command == mv.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.requests.append((int(m.param1), m.param2))
                self.send(mv.MAVLink_command_ack_message(m.command, mv.MAV_RESULT_ACCEPTED))
                self.streaming = True

    def send(self, msg):
        self.transport.sendto(msg.pack(self.mav), ("127.0.0.1", self.port))

    def heartbeat(self):
        self.send(mv.MAVLink_heartbeat_message(mv.MAV_TYPE_QUADROTOR, mv.MAV_AUTOPILOT_PX4, 0, 0, mv.MAV_STATE_STANDBY, 3))

    def of(self, name):
        return [m for m in self.received if m.get_type() == name]

    async def run(self):
        """Stream the batch (bounded: ends with the batch, or at ``stop_after_s`` of vehicle time)."""
        loop = asyncio.get_running_loop()
        await loop.create_datagram_endpoint(lambda: self, local_addr=("127.0.0.1", 0))
        b = self.batch
        mag = b.mag if b.mag is not None else np.full((len(b), 3), np.nan)
        rows = list(zip((b.t * 1e6).astype("int64").tolist(), b.accel.tolist(), b.gyro.tolist(),
                        (mag * 1e4).tolist()))  # tesla -> gauss
        k = 0
        t_vehicle = 0.0
        next_hb = 0.0
        wall0 = None
        t_start = float(b.t[0])
        while k < len(rows):
            if t_vehicle >= next_hb:
                self.heartbeat()
                next_hb += 1.0
            if not self.streaming:
                await asyncio.sleep(0.05)
                t_vehicle += 0.05
                continue
            if wall0 is None:
                wall0 = time.monotonic()
            t_vehicle = t_start + (time.monotonic() - wall0) * self.speed
            if self.stop_after_s is not None and t_vehicle - t_start > self.stop_after_s:
                break
            if self.hold_at_s is not None and t_vehicle - t_start >= self.hold_at_s:
                t_vehicle = t_start + self.hold_at_s
                self.hold_at_s = None
                try:
                    await asyncio.wait_for(self.release.wait(), 30.0)
                except asyncio.TimeoutError:
                    pass
                wall0 = time.monotonic() - (t_vehicle - t_start) / self.speed  # on from where it stopped
            while k < len(rows) and rows[k][0] * 1e-6 <= t_vehicle:
                tu, a, g, m = rows[k]
                flags = 0x3F if m[0] != m[0] else 0x1FF
                m = [0.0, 0.0, 0.0] if m[0] != m[0] else m
                self.send(mv.MAVLink_highres_imu_message(tu, a[0], a[1], a[2], g[0], g[1], g[2], m[0], m[1], m[2],
                                                         0, 0, 0, 0, flags, 0))
                self.sent += 1
                k += 1
            await asyncio.sleep(0.01)
        self.transport.close()


class Relay:
    """A loopback UDP relay: the vehicle talks to ``port_in``; everything is passed to
    the aligner at ``aligner_port``, and what the aligner sends back goes to the vehicle
    and, copied, to ``monitor_port`` (as mavlink-router would with an extra output)."""

    def __init__(self, port_in, aligner_port, monitor_port):
        self.port_in, self.aligner_port, self.monitor_port = port_in, aligner_port, monitor_port
        self.vehicle_addr = None
        self.front = self.back = None

    async def start(self):
        loop = asyncio.get_running_loop()
        relay = self

        class Front(asyncio.DatagramProtocol):
            def datagram_received(self, data, addr):
                relay.vehicle_addr = addr
                relay.back.sendto(data, ("127.0.0.1", relay.aligner_port))

        class Back(asyncio.DatagramProtocol):
            def datagram_received(self, data, addr):
                if relay.vehicle_addr is not None:
                    relay.front.sendto(data, relay.vehicle_addr)
                relay.back.sendto(data, ("127.0.0.1", relay.monitor_port))

        self.front, _ = await loop.create_datagram_endpoint(Front, local_addr=("127.0.0.1", self.port_in))
        self.back, _ = await loop.create_datagram_endpoint(Back, local_addr=("127.0.0.1", 0))
        # the vehicle sends what fell due in a burst after a pause of the (shared) event
        # loop; with the kernel's default buffer a busy machine lost part of it here, in
        # the relay (hundreds of samples: a gap that restarted the alignment)
        for tr in (self.front, self.back):
            tr.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)

    def close(self):
        self.front.close()
        self.back.close()
