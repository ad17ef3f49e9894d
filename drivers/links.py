"""Async MAVLink links in pymavlink's ``mavutil`` connection-string style.

``udpin:HOST:PORT`` (listen; replies go to the last sender), ``udpout:HOST:PORT`` (send
to a peer), ``tcp:HOST:PORT`` (client, reconnects with backoff), ``tcpin:HOST:PORT``
(server, one peer at a time), and serial as ``DEVICE[,BAUD]`` (pyserial, read through the
event loop's file-descriptor watcher, reopened with backoff when the device goes away).

Bytes go through :class:`drivers.framer.Framer` (which, unlike pymavlink's own parser,
loses no good frame to a false header in line noise) into pymavlink's ``decode``; every
message is stamped with a monotonic arrival time. Nothing blocks the event loop. MAVLink 2 signing:
a 32-byte secret (or a passphrase, hashed with SHA-256) signs outgoing messages, and in
signed-only mode unsigned or wrongly signed input is refused and counted.
"""

from __future__ import annotations

import asyncio
import hashlib
import os
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from aligner.errors import ConfigError, LinkError  # noqa: E402

from .framer import BAD, OK, REFUSED, Framer  # noqa: E402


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


def load_key(path) -> bytes:
    """The MAVLink 2 signing secret from a file: 32 raw bytes, 64 hex digits, or a
    passphrase (SHA-256 of it). The file must not be readable by other users."""
    try:
        st = os.stat(path)
        data = open(path, "rb").read()
    except OSError as exc:
        raise ConfigError(f"signing key {path}: {exc.strerror}") from None
    if st.st_mode & 0o077:
        raise ConfigError(f"signing key {path} is readable by other users: run chmod 600 {path}")
    data = data.strip()
    if len(data) == 32:
        return data
    try:
        if len(data) == 64:
            return bytes.fromhex(data.decode())
    except ValueError:
        pass
    if not data:
        raise ConfigError(f"signing key {path} is empty")
    return hashlib.sha256(data).digest()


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


class MavLink:
    """One MAVLink link. ``await link.open()``; ``async for t, msg in link.messages()``;
    ``link.send(msg)``; ``await link.close()``.

    Parameters
    ----------
    url : connection string (see module docstring)
    source_system, source_component : our ids for outgoing messages
    key : 32-byte signing secret or None
    signed_only : refuse unsigned input (needs ``key``)
    """

    def __init__(self, url, source_system=1, source_component=191, key: bytes | None = None, signed_only=False,
                 queue_size=10000):
        self.endpoint = parse_url(url)
        if signed_only and key is None:
            raise ConfigError("signed-only mode needs a signing key")
        self.mav = mavlink2.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self._framer = Framer(self._decode, mavlink2.mavlink_map)
        self.stats = LinkStats()
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            self.mav.signing.allow_unsigned_callback = (lambda mav, msgid: False) if signed_only else (lambda mav, msgid: True)
        self._queue: asyncio.Queue = asyncio.Queue(queue_size)
        #: ``sink(t_arrival, msg)``, when set, takes each message in the reader's own
        #: callback instead of the queue: one event-loop wake per datagram, not two (the
        #: queue then carries only the end-of-link sentinel). It must not raise.
        self.sink = None
        self.dropped = 0
        self._transport = None
        self._peer = None
        self._serial = None
        self._server = None
        self._closing = False
        self._task = None

    # ----------------------------------------------------------------- input
    def _decode(self, frame: bytearray):
        """One candidate frame for the :class:`drivers.framer.Framer`: pymavlink's decode
        (CRC, then signature: a refused signature is counted in ``reject_count``)."""
        r0 = self.mav.signing.reject_count
        try:
            return OK, self.mav.decode(frame)
        except Exception:  # MAVError, or struct errors on malformed payloads
            return (REFUSED if self.mav.signing.reject_count > r0 else BAD), None

    def _feed(self, data: bytes):
        now = time.monotonic()
        self.stats.bytes_in += len(data)
        # a datagram holds whole frames; a stream (TCP, serial) may split them
        msgs, corrupt, refused = self._framer.feed(data, final=self.endpoint.kind in ("udpin", "udpout"))
        self.stats.corrupt += corrupt
        self.stats.signing_refused += refused
        sink = self.sink
        for m in msgs:
            self.stats.messages += 1
            self.stats.last_rx = now
            if sink is not None:
                sink(now, m)
                continue
            try:
                self._queue.put_nowait((now, m))
            except asyncio.QueueFull:
                self.dropped += 1  # the reader never waits on the consumer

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
        """Decoded messages as ``(monotonic arrival time, message)``."""
        while True:
            item = await self._queue.get()
            if item is None:
                return
            yield item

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

        class _Udp(asyncio.DatagramProtocol):
            def datagram_received(self, data, addr):
                link._peer = addr
                link._feed(data)

        class _Tcp(asyncio.Protocol):
            def connection_made(self, transport):
                link._transport = transport

            def data_received(self, data):
                link._feed(data)

            def connection_lost(self, exc):
                link._transport = None

        try:
            if e.kind == "udpin":
                self._transport, _ = await loop.create_datagram_endpoint(_Udp, local_addr=(e.host, e.port))
            elif e.kind == "udpout":
                self._transport, _ = await loop.create_datagram_endpoint(_Udp, remote_addr=(e.host, e.port))
            if e.kind in ("udpin", "udpout"):
                _grow_receive_buffer(self._transport)
            elif e.kind == "tcpin":
                self._server = await loop.create_server(_Tcp, e.host, e.port)
            elif e.kind == "tcp":
                self._task = asyncio.create_task(self._tcp_client(_Tcp))
            else:
                self._task = asyncio.create_task(self._serial_reader())
        except OSError as exc:
            raise LinkError(f"cannot open {e}: {exc.strerror or exc}") from None
        return self

    async def _tcp_client(self, proto, backoff=(0.1, 5.0)):
        loop = asyncio.get_running_loop()
        delay = backoff[0]
        while not self._closing:
            if self._transport is None:
                try:
                    await loop.create_connection(proto, self.endpoint.host, self.endpoint.port)
                    delay = backoff[0]
                    self.stats.reconnects += 1
                except OSError:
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
            except (OSError, serial.SerialException):
                await asyncio.sleep(delay)
                delay = min(delay * 2, backoff[1])
                continue
            delay = backoff[0]
            self.stats.reconnects += 1
            gone = asyncio.Event()
            fd = self._serial.fileno()

            def readable(ser=self._serial):
                try:
                    data = os.read(fd, 65536)
                except OSError:
                    data = b""
                if not data:
                    gone.set()
                    return
                self._feed(data)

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
        try:
            self._queue.put_nowait(None)
        except asyncio.QueueFull:
            pass
