"""UDP links: ``udpin:HOST:PORT`` (listen; replies go to the last sender) and
``udpout:HOST:PORT`` (send to a peer).

UDP is read by a thread of its own, in rounds (:meth:`UdpLink._udp_reader`), and its
datagrams are handed to the event loop, and decoded there, in batches (IMU samples at most
``deliver_s`` after the first of a batch arrived, anything else at once, and all on
:meth:`UdpLink.drain`).
An event-loop wake per datagram costs 8-12% of a core at 1 kHz on a small machine before
any message is read (asyncio's datagram transport; a blocking read in a thread: 3%), and
a vehicle streams its IMU in one datagram per sample.
"""

from __future__ import annotations

import asyncio
import os
import socket
import struct
import sys
import threading
import time

import numpy as np

from .fastdecode import BAD as FAST_BAD
from .fastdecode import IDS as IMU_IDS
from .fastdecode import check_imu
from .linkbase import LinkBase
from .tlogscan import DTYPES as _DTYPES
from .tlogscan import IMU_IDS as _IMU_NAMES


def _grow_receive_buffer(transport, size=4 << 20):
    """A bigger kernel receive buffer: a burst (a vehicle at 20x real time, a pause of
    the event loop) then waits in the kernel instead of being lost there, uncounted.
    The kernel caps it at net.core.rmem_max."""
    sock = transport.get_extra_info("socket")
    if sock is not None:
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
        except OSError:
            pass


#: the kernel's receive time of each datagram (Linux: SO_TIMESTAMPNS = 35; Python does not name it)
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)
_TIMESPEC = struct.Struct("@qq")  # struct timespec on 64-bit Linux


def _numeric_family(host: str):
    """AF_INET or AF_INET6 for a numeric address, None for a name."""
    for fam in (socket.AF_INET, socket.AF_INET6):
        try:
            socket.inet_pton(fam, host)
            return fam
        except (OSError, ValueError):
            pass
    return None


def _first_msgid(data: bytes) -> int:
    """The message id of the frame a datagram starts with (-1: not a frame start)."""
    if len(data) >= 10 and data[0] == 0xFD:
        return data[7] | (data[8] << 8) | (data[9] << 16)
    if len(data) >= 6 and data[0] == 0xFE:
        return data[5]
    return -1


class _UdpSocket:
    """The parts of an asyncio datagram transport the rest of the code uses (``sendto``,
    ``get_extra_info("socket")``, ``close``, ``is_closing``), over a socket that the
    link's reader thread reads. Sending goes through a duplicate of it that never waits:
    a datagram the kernel cannot take at once is dropped, as a UDP network would."""

    def __init__(self, sock: socket.socket):
        self._sock = sock
        self._tx = socket.socket(sock.family, sock.type, fileno=os.dup(sock.fileno()))
        self._tx.setblocking(False)
        self._closed = False

    def sendto(self, data, addr=None):
        try:
            if addr is None:
                self._tx.send(data)
            else:
                self._tx.sendto(data, addr)
        except OSError:  # no peer listening (ICMP refused), a full send buffer: the datagram is lost
            pass

    def get_extra_info(self, name, default=None):
        if name == "socket":
            return self._sock
        if name == "sockname":
            return self._sock.getsockname()
        return default

    def is_closing(self) -> bool:
        return self._closed

    def close(self):
        self._closed = True
        self._tx.close()
        self._sock.close()


class UdpLink(LinkBase):
    """A UDP link (``udpin``, ``udpout``); the parameters are :class:`LinkBase`'s.

    deliver_s : the longest an IMU datagram waits in the reader thread before it is
        handed to the event loop and decoded there (one wake per batch; :meth:`drain`
        hands over at once); any other message (a heartbeat, an ack) goes at once
    read_batch_s : how long the reader thread lets datagrams gather after the first
        one before it reads them all (0: one wake per datagram)
    """

    DATAGRAMS = True
    #: s between the reader thread's checks for the link's end when nothing arrives
    IDLE_S = 0.05
    #: datagrams read per round at most (a full round means the reader is behind: no pause)
    READ_MAX = 512

    def __init__(self, url, *args, **kwargs):
        super().__init__(url, *args, **kwargs)
        self._transport = None
        self._peer = None
        self._pending: list = []  # the reader thread's datagrams, not yet handed over (under _lock)
        self._handover_due = False  # a hand-over is scheduled in the loop
        self._reader: threading.Thread | None = None
        self._read_lock = threading.Lock()  # one reader of the UDP socket at a time (thread or drain)
        self._first_due = None  # when the oldest pending datagram is due for hand-over
        # one receive buffer for the link's life: a datagram is read into it and only its
        # own bytes are copied out (a 64 KiB buffer per read churns malloc)
        self._view = memoryview(bytearray(65536))
        self._stamp = False
        self._anc = 0

    @property
    def is_open(self) -> bool:
        return self._transport is not None

    @property
    def can_send(self) -> bool:
        return self._peer is not None if self.endpoint.kind == "udpin" else True

    def _handover(self) -> None:
        if self._pending:
            self.drain()

    def drain(self, kernel: bool = False) -> int:
        """Decode and hand over now what the UDP reader thread has read (in the event
        loop); returns how many messages. A consumer about to use what has arrived calls
        it instead of waiting up to ``deliver_s``; with ``kernel``, what has arrived in
        the kernel since the thread's last round is read here and handed over too (a
        consumer that drains at a steady rate then does not wait for the thread's
        rounds, which can be long)."""
        if kernel and self._reader is not None and self._transport is not None:
            try:
                self._read_round(self._transport.get_extra_info("socket"))
            except OSError:
                pass
        with self._lock:
            raw, self._pending = self._pending, []
            self._handover_due = False
            self._first_due = None
        if not raw:
            return 0
        if self.endpoint.kind == "udpin":
            self._peer = raw[-1][2]  # replies go to the last sender
        fs = self.frame_sink if self._fast else None
        if fs is None:
            items = []
            for t, data, _ in raw:
                items += self._stamped(t, data)
            if items:
                self.deliver(items)
            return len(items)
        return self._drain_frames(raw, fs)

    def _drain_frames(self, raw, fs) -> int:
        """:meth:`drain` with a ``frame_sink``: runs of datagrams that are each one
        unsigned IMU frame with a good CRC, of one message and sender, go to the sink as
        one block of payloads (no message object per sample); any other datagram goes
        through the framer and pymavlink as before, in its place in the order."""
        st = self.stats
        n = 0
        items: list = []  # decoded messages not yet delivered
        run = None  # (msgid, sysid, compid) of the current run
        r_t: list = []
        r_p: list = []
        r_f: list = []

        def flush():
            nonlocal n
            if items:
                self.deliver(items)
                n += len(items)
                items.clear()
            if r_t:
                st.messages += len(r_t)
                st.last_rx = r_t[-1]
                self._framer._bad_run = False  # (a good frame ends a damaged stretch)
                fs(_IMU_NAMES[run[0]], run[1], run[2], list(r_t), np.frombuffer(b"".join(r_p), dtype=_DTYPES[run[0]]),
                   list(r_f))
                n += len(r_t)
                r_t.clear()
                r_p.clear()
                r_f.clear()

        for t, data, _ in raw:
            r = check_imu(data)
            if r is None or r is FAST_BAD:  # the general path (it counts damage and refusals)
                if r_t:
                    flush()
                msgs = self._stamped(t, data)
                if msgs:
                    items += msgs
                continue
            mid, hl, payload, _ = r
            key = (mid, data[5], data[6]) if hl == 10 else (mid, data[3], data[4])
            if items or (r_t and run != key):
                flush()
            run = key
            st.bytes_in += len(data)
            r_p.append(payload)
            r_t.append(t)
            r_f.append(data)
        flush()
        return n

    def backlog(self) -> int:
        """Messages that have arrived and are not yet consumed (queued, or read by the
        reader thread and not yet handed over: counted by datagram)."""
        return self._queue.qsize() + len(self._pending)

    def _fileno(self):
        sock = self._transport.get_extra_info("socket") if self._transport is not None else None
        return sock.fileno() if sock is not None else None

    def _udp_reader(self, sock: socket.socket, loop):
        """The UDP reader thread: it reads and stamps datagrams, the event loop decodes
        them when they are handed over (so every message object is made, used and freed
        in one thread). After a round that read something the thread pauses for
        ``read_batch_s``, then reads whatever has gathered; when nothing has, it waits
        (``poll``, reading nothing) for the next datagram. On a small machine a thread's
        wake costs more than decoding a message (the code and data come back cold): the
        link alone at 1 kHz, decoding in this thread, took 12% of a core with one wake
        per datagram and 5.5% with 5 ms rounds (4.6% decoding in the loop); the thread's
        own share was 1.8% with 10 ms rounds and 1.0% with 50 ms rounds. A consumer that
        calls :meth:`drain` at a steady rate (the live aligner) reads what has gathered
        in the kernel itself, so the thread's rounds can be long without delaying it.
        Each datagram keeps its arrival time from the kernel (``SO_TIMESTAMPNS``, where
        there is one), so the rounds do not hide in the arrival stamps. The event loop is
        woken once per hand-over: at most ``deliver_s`` after the first datagram of a
        batch arrived, at once for a datagram that does not start with an IMU message (a
        request answered late would slow a vehicle's start)."""
        import select

        sock.settimeout(0.0)  # every read takes what is there; the waiting is poll's
        poller = select.poll()
        poller.register(sock.fileno(), select.POLLIN)
        due = 0.0
        n = 0
        while not self._closing:
            # a round: what has gathered (read without waiting); when nothing has, wait
            # for the next datagram. In a steady stream the thread then wakes once per
            # read_batch_s (its pause below), not once per datagram.
            if n and n < self.READ_MAX and self.read_batch_s > 0:
                time.sleep(self.read_batch_s)
            try:
                n, urgent = self._read_round(sock)
            except OSError:  # closed under us
                return
            if n:
                with self._lock:
                    if urgent:
                        due = time.monotonic()
                    elif self._first_due is not None:
                        due = self._first_due
            else:
                timeout = self.IDLE_S
                if self._pending and not self._handover_due:
                    timeout = min(timeout, max(1e-4, due - time.monotonic()))
                try:
                    poller.poll(max(1, int(timeout * 1e3 + 0.5)))
                except (OSError, ValueError):  # (closed under us: the next read ends the thread)
                    if self._closing or sock.fileno() < 0:
                        return
                    time.sleep(1e-3)  # (an error that repeats must not spin)
                if loop.is_closed():
                    return
            now = time.monotonic()
            if self._pending and not self._handover_due and now >= due:
                self._handover_due = True
                try:
                    loop.call_soon_threadsafe(self.drain)
                except RuntimeError:  # the event loop is closed
                    return

    def _read_round(self, sock) -> tuple[int, bool]:
        """Read what has gathered on the UDP socket, without waiting (at most READ_MAX
        datagrams), stamp it and queue it for the hand-over: ``(datagrams, urgent)``,
        urgent when one does not start with an IMU message. From the reader thread, or
        from :meth:`drain` in the event loop: one at a time (``_read_lock``), so the
        datagrams are queued in the order they were read. OSError when the socket is
        closed (an ICMP error on a connected socket only ends the round)."""
        got: list = []
        with self._read_lock:
            view, anc = self._view, self._anc
            try:
                while len(got) < self.READ_MAX:
                    n, ancdata, _, addr = sock.recvmsg_into([view], anc)
                    got.append((bytes(view[:n]), ancdata, addr))
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                if self._closing or sock.fileno() < 0:
                    raise
            if not got:
                return 0, False
            now = time.monotonic()
            off = now - time.time() if self._stamp else 0.0
            rows = []
            urgent = False
            for data, ancdata, addr in got:
                t = now
                for level, kind, cdata in ancdata:
                    if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(cdata) >= _TIMESPEC.size:
                        sec, nsec = _TIMESPEC.unpack_from(cdata)
                        t = min(now, sec + nsec * 1e-9 + off)
                rows.append((t, data, addr))
                # a heartbeat, an ack, a parameter: handed over at once (IMU samples wait)
                if not urgent and _first_msgid(data) not in IMU_IDS:
                    urgent = True
            with self._lock:
                if not self._pending:
                    self._first_due = rows[0][0] + self.deliver_s
                room = self.queue_size - len(self._pending)
                if room < len(rows):
                    self.dropped += len(rows) - max(room, 0)
                    self.reader_dropped += len(rows) - max(room, 0)
                    rows = rows[:max(room, 0)]
                self._pending.extend(rows)
        return len(got), urgent

    def kernel_drops(self) -> int | None:
        """Datagrams the kernel dropped for our UDP socket (receive buffer full), from
        /proc/net/udp on Linux; None where that is not available."""
        if self._transport is None:
            return None
        sock = self._transport.get_extra_info("socket")
        try:
            inode = str(os.fstat(sock.fileno()).st_ino)
            for table in ("/proc/net/udp", "/proc/net/udp6"):
                with open(table) as fh:
                    for line in fh.readlines()[1:]:
                        f = line.split()
                        if len(f) > 12 and f[9] == inode:
                            return int(f[12])
        except (OSError, ValueError, AttributeError):
            return None
        return None

    def send_bytes(self, buf: bytes) -> None:
        if self._transport is not None and (self._peer is not None or self.endpoint.kind == "udpout"):
            self._transport.sendto(buf, self._peer if self.endpoint.kind == "udpin" else None)

    async def _open(self, loop):
        e = self.endpoint
        fam = _numeric_family(e.host)
        if fam is not None:  # bound at once, as asyncio does for a numeric address (no resolver round trip)
            sock, addr = socket.socket(fam, socket.SOCK_DGRAM), (e.host, e.port)
        else:
            infos = await loop.getaddrinfo(e.host, e.port, type=socket.SOCK_DGRAM)
            if not infos:
                raise OSError(f"no address for {e.host}")
            fam, typ, proto, _, addr = infos[0]
            sock = socket.socket(fam, typ, proto)
        try:
            if e.kind == "udpin":
                sock.bind(addr)
            else:
                sock.connect(addr)
        except OSError:
            sock.close()
            raise
        self._transport = _UdpSocket(sock)
        _grow_receive_buffer(self._transport)
        if _SO_TIMESTAMPNS is not None:
            try:
                sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self._stamp, self._anc = True, socket.CMSG_SPACE(_TIMESPEC.size)
            except OSError:
                pass
        self._reader = threading.Thread(target=self._udp_reader, args=(sock, loop), name=f"mavlink-{e}", daemon=True)
        self._reader.start()

    async def _shut(self) -> None:
        if self._reader is not None:
            t_end = time.monotonic() + 2 * self.IDLE_S + 1.0
            while self._reader.is_alive() and time.monotonic() < t_end:
                await asyncio.sleep(0.005)
            self.drain(kernel=True)  # what arrived before the end (read or still in the kernel)
        if self._transport is not None:
            self._transport.close()
