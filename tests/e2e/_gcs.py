"""An independent ground station and a router between the emulated vehicle and the aligner,
over real loopback UDP sockets (as mavlink-router joins a vehicle, a companion computer and
a ground station).

vehicle --udpout--> [router A] --from S--> aligner (udpin)
aligner --reply--> [router S] --> vehicle (A's last sender), and a copy to the ground station
ground station frames --from S--> aligner

The ground station is plain pymavlink: its own parser (MAVLink 2 common dialect), its own
system id 255 / component 190, and a raw copy of every frame the aligner sent (for the
messages pymavlink has no definition of). Vehicle frames go through only after
:meth:`Router.open_gate`, so a test can put other heartbeats on the link first.
"""

from __future__ import annotations

import os
import select
import socket
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mv  # noqa: E402

GCS_SYSID, GCS_COMPID = 255, 190


def _bound():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Router:
    """The relay thread and the ground station on it. ``vehicle_url`` / ``aligner_url``
    are the two ends' link URLs."""

    def __init__(self):
        self.a = _bound()  # the vehicle's side
        self.s = _bound()  # the aligner's side
        self.aligner_port = _free_port()
        self.vehicle_url = f"udpout:127.0.0.1:{self.a.getsockname()[1]}"
        self.aligner_url = f"udpin:127.0.0.1:{self.aligner_port}"
        self._vehicle_addr = None
        self._gate = threading.Event()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.rx = mv.MAVLink(None)  # the ground station's parser of what the aligner sends
        self.rx.robust_parsing = True
        self.tx = mv.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self.got: list = []  # (wall time, message) from the aligner
        self.raw = bytearray()  # every byte the aligner sent
        self._thread = threading.Thread(target=self._relay, name="router", daemon=True)

    def start(self):
        self._thread.start()
        return self

    def open_gate(self):
        self._gate.set()

    def close(self):
        self._stop.set()
        self._thread.join(2.0)
        self.a.close()
        self.s.close()

    def _relay(self):
        dest = ("127.0.0.1", self.aligner_port)
        while not self._stop.is_set():
            try:
                r, _, _ = select.select([self.a, self.s], [], [], 0.02)
            except (OSError, ValueError):
                return
            if self.a in r:
                while True:
                    try:
                        data, addr = self.a.recvfrom(65536)
                    except (BlockingIOError, OSError):
                        break
                    self._vehicle_addr = addr
                    if self._gate.is_set():
                        self._sendto(self.s, data, dest)
            if self.s in r:
                while True:
                    try:
                        data, _ = self.s.recvfrom(65536)
                    except (BlockingIOError, OSError):
                        break
                    if self._vehicle_addr is not None:
                        self._sendto(self.a, data, self._vehicle_addr)
                    msgs = self.rx.parse_buffer(data) or []
                    now = time.monotonic()
                    with self._lock:
                        self.raw += data
                        self.got += [(now, m) for m in msgs if m.get_type() != "BAD_DATA"]

    @staticmethod
    def _sendto(sock, data, addr):
        try:
            sock.sendto(data, addr)
        except OSError:
            pass

    # ------------------------------------------------------------------ ground station
    def send(self, msg, mavlink1=False, sysid=None, compid=None):
        """Send from the ground station (or as another system: a gimbal, a second vehicle)."""
        mav = self.tx if sysid is None else mv.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        buf = msg.pack(mav, force_mavlink1=mavlink1)
        mav.seq = (mav.seq + 1) % 256
        self._sendto(self.s, buf, ("127.0.0.1", self.aligner_port))

    def messages(self, name=None, since=0.0):
        with self._lock:
            return [m for t, m in self.got if t >= since and (name is None or m.get_type() == name)]

    async def wait_for(self, pred, timeout=5.0, since=0.0):
        """The first message from the aligner (after ``since``) with ``pred(m)``; None when
        none came within ``timeout`` wall seconds (a bounded wait)."""
        import asyncio

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for m in self.messages(since=since):
                if pred(m):
                    return m
            await asyncio.sleep(0.01)
        return None

    async def command(self, cmd, *params, target=(1, 191), kind="long", timeout=5.0, mavlink1=False):
        """Send a COMMAND_LONG (or COMMAND_INT) to the aligner; its first COMMAND_ACK for
        that command (None: no answer within ``timeout``)."""
        p = list(params) + [0.0] * (7 - len(params))
        t0 = time.monotonic()
        if kind == "long":
            msg = mv.MAVLink_command_long_message(target[0], target[1], cmd, 0, *p)
        else:
            msg = mv.MAVLink_command_int_message(target[0], target[1], 0, cmd, 0, 0, *p[:4], int(p[4]), int(p[5]), p[6])
        self.send(msg, mavlink1=mavlink1)
        return await self.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd
                                   and m.target_system == GCS_SYSID, timeout, since=t0)
