"""Async MAVLink links in pymavlink's ``mavutil`` connection-string style.

``udpin:HOST:PORT`` (listen; replies go to the last sender), ``udpout:HOST:PORT`` (send
to a peer), ``tcp:HOST:PORT`` (client, reconnects with backoff), ``tcpin:HOST:PORT``
(server, one peer at a time), and serial as ``DEVICE[,BAUD]`` (pyserial, read through the
event loop's file-descriptor watcher, reopened with backoff when the device goes away).

Bytes go through :class:`drivers.framer.Framer` (which, unlike pymavlink's own parser,
loses no good frame to a false header in line noise) into pymavlink's ``decode``; every
message is stamped with a monotonic arrival time. Nothing blocks the event loop.

UDP is read by a thread of its own, in rounds (:meth:`MavLink._udp_reader`), and its
datagrams are handed to the event loop, and decoded there, in batches (IMU samples at most
``deliver_s`` after the first of a batch arrived, anything else at once, and all on
:meth:`MavLink.drain`).
An event-loop wake per datagram costs 8-12% of a core at 1 kHz on a small machine before
any message is read (asyncio's datagram transport; a blocking read in a thread: 3%), and
a vehicle streams its IMU in one datagram per sample. MAVLink 2 signing:
a 32-byte secret (or a passphrase, hashed with SHA-256) signs outgoing messages, and
wrongly signed, replayed and (unless allowed) unsigned input is refused and counted.
"""

from __future__ import annotations

import asyncio
import errno
import hashlib
import os
import socket
import struct
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from aligner.errors import ConfigError, LinkError  # noqa: E402

from .fastdecode import BAD as FAST_BAD  # noqa: E402
from .fastdecode import IDS as IMU_IDS  # noqa: E402
from .fastdecode import decode_imu  # noqa: E402
from .framer import BAD, OK, REFUSED, Framer  # noqa: E402
from .fastdecode import check_imu  # noqa: E402
from .tlogscan import DTYPES as _DTYPES  # noqa: E402
from .tlogscan import IMU_IDS as _IMU_NAMES  # noqa: E402


@dataclass(frozen=True)
class Endpoint:
    kind: str  # udpin | udpout | tcp | tcpin | serial
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 115200

    def __str__(self) -> str:
        return f"{self.device},{self.baud}" if self.kind == "serial" else f"{self.kind}:{self.host}:{self.port}"


def parse_url(url: str) -> Endpoint:
    """Parse a connection string; a malformed one is a :class:`ConfigError` naming it."""
    if not isinstance(url, str) or not url.strip():
        raise ConfigError("connection string is empty (e.g. udpin:0.0.0.0:14550, tcp:127.0.0.1:5760, /dev/ttyACM0,115200)")
    u = url.strip()
    for kind in ("udpin", "udpout", "tcpin", "tcp", "udp"):
        if u.startswith(kind + ":"):
            rest = u[len(kind) + 1:]
            host, _, port = rest.rpartition(":")
            if not host or not port.isdigit() or not 0 < int(port) < 65536:
                raise ConfigError(f"connection string {url!r}: expected {kind}:HOST:PORT with a port in 1-65535")
            return Endpoint("udpin" if kind == "udp" else kind, host, int(port))
    dev, _, baud = u.partition(",")
    if dev.startswith("/") or dev.upper().startswith("COM"):
        if baud and (not baud.isdigit() or int(baud) <= 0):
            raise ConfigError(f"connection string {url!r}: the baud rate must be a positive integer")
        return Endpoint("serial", device=dev, baud=int(baud) if baud else 115200)
    raise ConfigError(f"connection string {url!r} not understood: use udpin:, udpout:, tcp:, tcpin: or DEVICE[,BAUD]")


def describe_link_error(endpoint: Endpoint, exc: OSError) -> str:
    """One sentence for an error opening a link: what it is and what to do."""
    code = getattr(exc, "errno", None)
    if endpoint.kind == "serial":
        dev = endpoint.device
        if code == errno.ENOENT:
            return f"no such device {dev}: check the cable and the name (ls /dev/ttyACM* /dev/ttyUSB* /dev/serial/by-id)"
        if code in (errno.EACCES, errno.EPERM):
            try:
                import grp

                group = grp.getgrgid(os.stat(dev).st_gid).gr_name
            except (OSError, KeyError, ImportError):
                group = "dialout"
            return (f"permission denied on {dev}: join its group {group} (sudo usermod -aG {group} $USER, "
                    "then log in again)")
        if code == errno.EBUSY:
            return f"{dev} is busy: another program (a ground station, ModemManager) has it open"
    if code == errno.ECONNREFUSED:
        return (f"connection refused by {endpoint.host}:{endpoint.port}: nothing listens there (is the autopilot or "
                "SITL running, on that port?)")
    what = exc.strerror or str(exc) or type(exc).__name__
    return f"cannot open {endpoint}: {what}"


def load_key(path) -> bytes:
    """The MAVLink 2 signing secret from a file, as MAVProxy's ``signing setup`` makes it
    (docs/live-io.md, the signing paragraph): a file of exactly 32 bytes that are not all printable
    text is the raw key; ``hex:`` and 64 hex digits is the key in hex; any other text is a
    passphrase (whitespace at its ends dropped), whose SHA-256 is the key. The file must
    not be readable by other users."""
    try:
        st = os.stat(path)
        data = open(path, "rb").read()
    except OSError as exc:
        raise ConfigError(f"signing key {path}: {exc.strerror}") from None
    if st.st_mode & 0o077:
        raise ConfigError(f"signing key {path} is readable by other users: run chmod 600 {path}")
    if len(data) == 32 and not all(0x20 <= b < 0x7F for b in data):
        return data  # a raw key, used as it is (its bytes may be whitespace too)
    try:
        text = data.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise ConfigError(f"signing key {path} is neither a 32-byte raw key nor text (a passphrase or hex:...): "
                          f"it has {len(data)} bytes") from None
    if not text:
        raise ConfigError(f"signing key {path} is empty")
    if text.lower().startswith("hex:"):
        try:
            key = bytes.fromhex(text[4:].strip())
        except ValueError:
            key = b""
        if len(key) != 32:
            raise ConfigError(f"signing key {path}: 'hex:' must be followed by 64 hex digits (32 bytes)")
        return key
    return hashlib.sha256(text.encode("utf-8")).digest()


def _grow_receive_buffer(transport, size=4 << 20):
    """A bigger kernel receive buffer: a burst (a vehicle at 20x real time, a pause of
    the event loop) then waits in the kernel instead of being lost there, uncounted.
    The kernel caps it at net.core.rmem_max."""
    import socket

    sock = transport.get_extra_info("socket")
    if sock is not None:
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
        except OSError:
            pass


@dataclass
class LinkStats:
    bytes_in: int = 0
    messages: int = 0
    corrupt: int = 0
    signing_refused: int = 0  # unsigned, wrongly signed or replayed (old timestamp) in signed-only mode
    reconnects: int = 0
    last_rx: float | None = None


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


class MavLink:
    """One MAVLink link. ``await link.open()``; ``async for t, msg in link.messages()``;
    ``link.send(msg)``; ``await link.close()``.

    Parameters
    ----------
    url : connection string (see module docstring)
    source_system, source_component : our ids for outgoing messages
    key : 32-byte signing secret or None. With a key, a signed frame must carry a good
        signature with a timestamp not older than the sender's last (a wrong key or a
        replay is refused and counted in ``stats.signing_refused``), and a frame with no
        signature is refused too unless ``allow_unsigned``
    signed_only : refuse unsigned input (needs ``key``; the default with a key)
    allow_unsigned : with ``key``, accept frames that carry no signature at all (never a
        wrongly signed or replayed one)
    queue_size : messages held for the consumer; beyond, the newest are dropped and counted
    deliver_s : UDP: the longest an IMU datagram waits in the reader thread before it is
        handed to the event loop and decoded there (one wake per batch; :meth:`drain`
        hands over at once); any other message (a heartbeat, an ack) goes at once
    read_batch_s : UDP: how long the reader thread lets datagrams gather after the first
        one before it reads them all (0: one wake per datagram)
    """

    #: s between the reader thread's checks for the link's end when nothing arrives
    IDLE_S = 0.05
    #: datagrams read per round at most (a full round means the reader is behind: no pause)
    READ_MAX = 512
    #: s, the longest pause between reads of a byte stream, serial or TCP (``read_batch_s``
    #: when shorter): 10 ms of a 921600-baud line is 1.2 KB, a fraction of the kernel's
    #: 4 KB tty buffer (a TCP socket's buffer is far larger)
    STREAM_PAUSE_S = 0.01

    def __init__(self, url, source_system=1, source_component=191, key: bytes | None = None, signed_only=False,
                 queue_size=10000, deliver_s=0.02, read_batch_s=0.005, allow_unsigned=False):
        self.endpoint = parse_url(url)
        if signed_only and key is None:
            raise ConfigError("signed-only mode needs a signing key")
        if allow_unsigned and key is None:
            raise ConfigError("allowing unsigned input means something only with a signing key")
        if signed_only and allow_unsigned:
            raise ConfigError("signed-only and allow-unsigned contradict each other: choose one")
        self.allow_unsigned = bool(allow_unsigned)
        self._frame_signed = False  # the frame being decoded carries a signature block
        self.mav = mavlink2.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self._framer = Framer(self._decode, mavlink2.mavlink_map)
        self._fast = key is None  # the IMU frames without pymavlink's general decode (no signature to check)
        self.stats = LinkStats()
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            # pymavlink asks this for an unsigned frame and for a signed one whose signature
            # failed (a wrong key, a replayed timestamp): only the first may pass, and only
            # when allowed (MAVLink's signing specification)
            self.mav.signing.allow_unsigned_callback = lambda mav, msgid: self.allow_unsigned and not self._frame_signed
        self._queue: asyncio.Queue = asyncio.Queue(queue_size)
        #: ``sink(t_arrival, msg)``, when set, takes each message in the reader's own
        #: callback instead of the queue: one event-loop wake per datagram, not two (the
        #: queue then carries only the end-of-link sentinel). It must not raise.
        self.sink = None
        #: ``frame_sink(message, sysid, compid, arrival times, payloads, frames)``, when set
        #: with ``sink`` on an unsigned link, takes runs of IMU frames (one message and
        #: sender, CRC checked) as one block: payloads a structured array
        #: (``drivers.tlogscan.DTYPES``), frames the datagrams' bytes. It must not raise.
        self.frame_sink = None
        self.dropped = 0
        self._transport = None
        self._peer = None
        self._serial = None
        self._server = None
        self._closing = False
        self._task = None
        self.queue_size = queue_size
        self.deliver_s = deliver_s
        self.read_batch_s = read_batch_s
        self._lock = threading.Lock()  # the reader thread's datagrams, not yet handed over
        self._pending: list = []
        self._handover_due = False  # a hand-over is scheduled in the loop
        self._reader: threading.Thread | None = None
        self._read_lock = threading.Lock()  # one reader of the UDP socket at a time (thread or drain)
        self._first_due = None  # when the oldest pending datagram is due for hand-over
        # one receive buffer for the link's life: a datagram is read into it and only its
        # own bytes are copied out (a 64 KiB buffer per read churns malloc)
        self._view = memoryview(bytearray(65536))
        self._stamp = False
        self._anc = 0
        #: UDP datagrams the reader thread dropped unread because the loop was that far
        #: behind (``queue_size`` waiting): in ``dropped`` too, and not in ``stats``
        self.reader_dropped = 0
        #: the latest error opening or reading the link (a missing device, a refused
        #: connection; :func:`describe_link_error` words it), None once it works again
        self.last_error: OSError | None = None

    # ----------------------------------------------------------------- input
    def _decode(self, frame: bytearray):
        """One candidate frame for the :class:`drivers.framer.Framer`: pymavlink's decode
        (CRC, then signature: a refused signature is counted in ``reject_count``), or,
        without signing, :func:`drivers.fastdecode.decode_imu` for the IMU messages."""
        if self._fast:
            m = decode_imu(frame)
            if m is not None:
                return (BAD, None) if m is FAST_BAD else (OK, m)
        r0 = self.mav.signing.reject_count
        self._frame_signed = frame[0] == 0xFD and len(frame) > 2 and bool(frame[2] & 1)
        try:
            return OK, self.mav.decode(frame)
        except Exception:  # MAVError, or struct errors on malformed payloads
            return (REFUSED if self.mav.signing.reject_count > r0 else BAD), None

    def _parse(self, data: bytes):
        """Bytes -> decoded messages, with the link's counters (in the event loop)."""
        self.stats.bytes_in += len(data)
        # a datagram holds whole frames; a stream (TCP, serial) may split them
        msgs, corrupt, refused = self._framer.feed(data, final=self.endpoint.kind in ("udpin", "udpout"))
        self.stats.corrupt += corrupt
        self.stats.signing_refused += refused
        if msgs:
            self.stats.messages += len(msgs)
        return msgs

    def _stamped(self, t: float, data: bytes) -> list:
        """Bytes that arrived at ``t`` -> ``[(t, message), ...]`` (in the event loop)."""
        msgs = self._parse(data)
        if not msgs:
            return []
        self.stats.last_rx = t
        return [(t, m) for m in msgs]

    def _feed(self, data: bytes):
        """Bytes read in the event loop (TCP, serial; and tests): decoded and delivered at once."""
        items = self._stamped(time.monotonic(), data)
        if items:
            self._deliver(items)

    def _deliver(self, items):
        """Messages to the consumer, in the event loop: the sink, or the bounded queue."""
        sink = self.sink
        lost = 0
        for item in items:
            if sink is not None:
                sink(*item)
                sink = self.sink  # (a sink may take itself off)
                continue
            try:
                self._queue.put_nowait(item)
            except asyncio.QueueFull:
                lost += 1  # the reader never waits on the consumer
        if lost:
            with self._lock:  # (the reader thread counts its own drops too)
                self.dropped += lost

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
                self._deliver(items)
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
                self._deliver(items)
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

    def unread_bytes(self) -> int:
        """Bytes waiting in the kernel, not yet read by this process (``FIONREAD`` on the
        socket or serial device; for UDP the size of the next datagram). A starved process
        has not read what has arrived: that is not a lost link. 0 where unknown."""
        fd = None
        try:
            if self._serial is not None:
                fd = self._serial.fileno()
            elif self._transport is not None:
                sock = self._transport.get_extra_info("socket")
                fd = sock.fileno() if sock is not None else None
            if fd is None or fd < 0:
                return 0
            import fcntl
            import termios

            return struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0]
        except (OSError, ValueError, AttributeError, ImportError):
            return 0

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
        if self.endpoint.kind not in ("udpin", "udpout") or self._transport is None:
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

    async def messages(self):
        """Decoded messages as ``(monotonic arrival time, message)``, until the link ends."""
        while True:
            item = await self.get()
            if item is None:
                return
            yield item

    async def get(self, timeout: float | None = None):
        """The next message, ``(monotonic arrival time, message)``, or None once the link
        has ended (:meth:`end`, :meth:`close`); :class:`asyncio.TimeoutError` when none
        comes within ``timeout`` s."""
        if self._pending:
            self.drain()
        if timeout is None:
            return await self._queue.get()
        return await asyncio.wait_for(self._queue.get(), max(0.0, timeout))

    def end(self) -> None:
        """End the consumer's :meth:`messages` / :meth:`get` (the link stays open)."""
        try:
            self._queue.put_nowait(None)
        except asyncio.QueueFull:  # the consumer is behind: the oldest message makes room for the end
            self._queue.get_nowait()
            self._queue.put_nowait(None)
            with self._lock:
                self.dropped += 1

    # ----------------------------------------------------------------- output
    def send(self, msg) -> None:
        """Send a pymavlink message (signed when a key is set)."""
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256  # pack() leaves the sequence number alone
        self.send_bytes(buf)

    def send_bytes(self, buf: bytes) -> None:
        e = self.endpoint
        if e.kind in ("udpin", "udpout"):
            if self._transport is not None and (self._peer is not None or e.kind == "udpout"):
                self._transport.sendto(buf, self._peer if e.kind == "udpin" else None)
        elif e.kind in ("tcp", "tcpin"):
            if self._transport is not None and not self._transport.is_closing():
                self._transport.write(buf)
        elif e.kind == "serial" and self._serial is not None:
            try:
                self._serial.write(buf)
            except OSError:
                pass

    # ----------------------------------------------------------------- open/close
    async def open(self):
        loop = asyncio.get_running_loop()
        e = self.endpoint
        link = self

        class _Tcp(asyncio.Protocol):
            def connection_made(self, transport):
                link._transport = self.transport = transport

            def data_received(self, data):
                link._feed(data)
                # as for serial: a pause before the next read, so that one wake reads many
                # frames (a sender with TCP_NODELAY makes a segment per frame: 10.8 % of a
                # core at 1 kHz with a wake per segment)
                pause = min(link.read_batch_s, link.STREAM_PAUSE_S)
                tr = self.transport
                if pause > 0 and not tr.is_closing():
                    tr.pause_reading()
                    asyncio.get_running_loop().call_later(pause, self._resume, tr)

            def _resume(self, tr):
                if not tr.is_closing() and not link._closing:
                    tr.resume_reading()

            def connection_lost(self, exc):
                link._transport = None

        try:
            if e.kind in ("udpin", "udpout"):
                await self._open_udp(loop)
            elif e.kind == "tcpin":
                self._server = await loop.create_server(_Tcp, e.host, e.port)
            elif e.kind == "tcp":
                self._task = asyncio.create_task(self._tcp_client(_Tcp))
            else:
                self._task = asyncio.create_task(self._serial_reader())
        except OSError as exc:
            if e.kind in ("udpin", "tcpin") and exc.errno in (errno.EADDRINUSE, errno.EACCES, errno.EADDRNOTAVAIL):
                # our mistake to fix, not a link that failed: bad input
                hint = {errno.EADDRINUSE: "another program listens there: stop it or choose another port",
                        errno.EACCES: "ports below 1024 need privileges: choose a port above 1023",
                        errno.EADDRNOTAVAIL: "that address is not one of this machine's"}[exc.errno]
                raise ConfigError(f"cannot listen on {e}: {exc.strerror} ({hint})") from None
            raise LinkError(f"cannot open {e}: {exc.strerror or exc}") from None
        return self

    async def _open_udp(self, loop):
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

    async def _tcp_client(self, proto, backoff=(0.1, 5.0)):
        loop = asyncio.get_running_loop()
        delay = backoff[0]
        while not self._closing:
            if self._transport is None:
                try:
                    await loop.create_connection(proto, self.endpoint.host, self.endpoint.port)
                    delay = backoff[0]
                    self.stats.reconnects += 1
                    self.last_error = None
                except OSError as exc:
                    self.last_error = exc
                    await asyncio.sleep(delay)
                    delay = min(delay * 2, backoff[1])
                    continue
            await asyncio.sleep(0.05)

    async def _serial_reader(self, backoff=(0.1, 5.0)):
        import serial

        loop = asyncio.get_running_loop()
        delay = backoff[0]
        while not self._closing:
            try:
                self._serial = serial.Serial(self.endpoint.device, self.endpoint.baud, timeout=0)
            except (OSError, serial.SerialException) as exc:
                self.last_error = exc if isinstance(exc, OSError) else OSError(None, str(exc))
                await asyncio.sleep(delay)
                delay = min(delay * 2, backoff[1])
                continue
            delay = backoff[0]
            self.last_error = None
            self.stats.reconnects += 1
            gone = asyncio.Event()
            fd = self._serial.fileno()
            # after a read, the bytes gather in the kernel for a pause before the next one
            # (one wake per pause instead of one per frame: at 1 kHz a wake per frame took
            # 7.4 % of a core); short, so a UART's buffer never comes near full
            pause = min(self.read_batch_s, self.STREAM_PAUSE_S)

            def readable(ser=self._serial):
                try:
                    data = os.read(fd, 65536)
                except OSError:
                    data = b""
                if not data:
                    gone.set()
                    return
                self._feed(data)
                if pause > 0 and not gone.is_set():
                    loop.remove_reader(fd)
                    loop.call_later(pause, resume, ser)

            def resume(ser):
                if not gone.is_set() and not self._closing and self._serial is ser:
                    loop.add_reader(fd, readable)

            loop.add_reader(fd, readable)
            await gone.wait()
            loop.remove_reader(fd)
            try:
                self._serial.close()
            except Exception:
                pass
            self._serial = None

    async def close(self):
        self._closing = True
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except (asyncio.CancelledError, Exception):
                pass
        if self._reader is not None:
            t_end = time.monotonic() + 2 * self.IDLE_S + 1.0
            while self._reader.is_alive() and time.monotonic() < t_end:
                await asyncio.sleep(0.005)
            self.drain(kernel=True)  # what arrived before the end (read or still in the kernel)
        if self._transport is not None:
            self._transport.close()
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
        if self._serial is not None:
            try:
                asyncio.get_running_loop().remove_reader(self._serial.fileno())
            except Exception:
                pass
            self._serial.close()
        self.end()
