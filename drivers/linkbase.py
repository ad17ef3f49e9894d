"""What every MAVLink link shares, whatever carries its bytes: signing, framing, decoding,
the arrival stamps, the bounded hand-over to the consumer and the sending.

Bytes go through :class:`drivers.framer.Framer` (which, unlike pymavlink's own parser,
loses no good frame to a false header in line noise) into pymavlink's ``decode``; every
message is stamped with a monotonic arrival time. MAVLink 2 signing: a 32-byte secret
signs outgoing messages, and wrongly signed, replayed and (unless allowed) unsigned
input is refused and counted. The transports are subclasses: :mod:`drivers.udplink`,
:mod:`drivers.streamlink` (TCP, serial) and :mod:`drivers.loopback` (in memory, for tests);
:class:`drivers.links.MavLink` picks one from a connection string.
"""

from __future__ import annotations

import asyncio
import errno
import os
import struct
import threading
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from aligner.errors import ConfigError, LinkError  # noqa: E402

from .endpoint import Endpoint, parse_url  # noqa: E402
from .fastdecode import BAD as FAST_BAD  # noqa: E402
from .fastdecode import decode_imu  # noqa: E402
from .framer import BAD, OK, REFUSED, Framer  # noqa: E402


@dataclass
class LinkStats:
    bytes_in: int = 0
    messages: int = 0
    corrupt: int = 0
    signing_refused: int = 0  # unsigned, wrongly signed or replayed (old timestamp) in signed-only mode
    reconnects: int = 0
    last_rx: float | None = None
    reads: int = 0  # reads of a byte stream (TCP segments taken, serial reads)


class LinkBase:
    """One MAVLink link. ``await link.open()``; ``async for t, msg in link.messages()``;
    ``link.send(msg)``; ``await link.close()``.

    Parameters
    ----------
    url : connection string (:func:`drivers.endpoint.parse_url`) or an :class:`Endpoint`
    source_system, source_component : our ids for outgoing messages
    key : 32-byte signing secret or None. With a key, a signed frame must carry a good
        signature with a timestamp not older than the sender's last (a wrong key or a
        replay is refused and counted in ``stats.signing_refused``), and a frame with no
        signature is refused too unless ``allow_unsigned``
    signed_only : refuse unsigned input (needs ``key``; the default with a key)
    allow_unsigned : with ``key``, accept frames that carry no signature at all (never a
        wrongly signed or replayed one)
    queue_size : messages held for the consumer; beyond, the newest are dropped and counted
    deliver_s, read_batch_s : how long input may wait before it is read and handed over
        (:class:`drivers.udplink.UdpLink`, :class:`drivers.streamlink.TcpLink`)
    """

    #: the transport carries datagrams, each of whole frames (a frame cut short is
    #: damage), rather than a byte stream that may split a frame between reads
    DATAGRAMS = False

    def __init__(self, url, source_system=1, source_component=191, key: bytes | None = None, signed_only=False,
                 queue_size=10000, deliver_s=0.02, read_batch_s=0.005, allow_unsigned=False):
        self.endpoint = url if isinstance(url, Endpoint) else parse_url(url)
        self.datagrams = self.DATAGRAMS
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
        #: with ``sink`` on an unsigned UDP link, takes runs of IMU frames (one message and
        #: sender, CRC checked) as one block: payloads a structured array
        #: (``drivers.tlogscan.DTYPES``), frames the datagrams' bytes. It must not raise.
        self.frame_sink = None
        self.dropped = 0
        self._closing = False
        self.queue_size = queue_size
        self.deliver_s = deliver_s
        self.read_batch_s = read_batch_s
        self._lock = threading.Lock()  # the drop count, which a reader thread updates too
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
        msgs, corrupt, refused = self._framer.feed(data, final=self.datagrams)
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

    def feed(self, data: bytes) -> None:
        """Bytes as the transport reads them (one datagram, or a piece of a byte stream),
        now: decoded and delivered at once. In the event loop."""
        items = self._stamped(time.monotonic(), data)
        if items:
            self.deliver(items)

    def deliver(self, items) -> None:
        """``(arrival time, message)`` pairs to the consumer, in the event loop: the sink,
        or the bounded queue (beyond ``queue_size``, the newest dropped and counted)."""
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
        """Hand over now what has been read and not yet handed over; returns how many
        messages. A byte stream hands over as it reads: nothing waits (0)."""
        return 0

    def _handover(self) -> None:
        """Before a :meth:`get`: hand over what waits (a transport that batches)."""

    def backlog(self) -> int:
        """Messages that have arrived and are not yet consumed."""
        return self._queue.qsize()

    def queued(self) -> int:
        """Messages in the queue to the consumer now (not what waits to be handed over)."""
        return self._queue.qsize()

    def get_nowait(self):
        """The next queued ``(monotonic arrival time, message)`` without waiting (None
        once the link has ended); :class:`asyncio.QueueEmpty` when nothing is queued."""
        return self._queue.get_nowait()

    def _fileno(self) -> int | None:
        """The file descriptor the kernel holds our unread input in, or None."""
        return None

    def unread_bytes(self) -> int:
        """Bytes waiting in the kernel, not yet read by this process (``FIONREAD`` on the
        socket or serial device; for UDP the size of the next datagram). A starved process
        has not read what has arrived: that is not a lost link. 0 where unknown."""
        try:
            fd = self._fileno()
            if fd is None or fd < 0:
                return 0
            import fcntl
            import termios

            return struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0]
        except (OSError, ValueError, AttributeError, ImportError):
            return 0

    def kernel_drops(self) -> int | None:
        """Datagrams the kernel dropped for us (UDP); None where there is no such count."""
        return None

    @property
    def is_open(self) -> bool:
        """The transport is up: a socket bound or connected, a device open."""
        return False

    @property
    def can_send(self) -> bool:
        """A message sent now has somewhere to go (a UDP listener has heard its peer, a
        TCP connection is up)."""
        return True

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
        self._handover()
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
        """Send packed frames as they are (lost, not raised, when there is no peer)."""
        raise NotImplementedError

    # ----------------------------------------------------------------- open/close
    async def open(self):
        e = self.endpoint
        try:
            await self._open(asyncio.get_running_loop())
        except OSError as exc:
            if e.kind in ("udpin", "tcpin") and exc.errno in (errno.EADDRINUSE, errno.EACCES, errno.EADDRNOTAVAIL):
                # our mistake to fix, not a link that failed: bad input
                hint = {errno.EADDRINUSE: "another program listens there: stop it or choose another port",
                        errno.EACCES: "ports below 1024 need privileges: choose a port above 1023",
                        errno.EADDRNOTAVAIL: "that address is not one of this machine's"}[exc.errno]
                raise ConfigError(f"cannot listen on {e}: {exc.strerror} ({hint})") from None
            raise LinkError(f"cannot open {e}: {exc.strerror or exc}") from None
        return self

    async def _open(self, loop) -> None:
        """Open the transport (an OSError says why it cannot be)."""
        raise NotImplementedError

    async def close(self):
        self._closing = True
        await self._shut()
        self.end()

    async def _shut(self) -> None:
        """Close the transport, handing over first what had arrived."""
