"""Byte-stream links: TCP (``tcp:HOST:PORT``, a client that reconnects with backoff;
``tcpin:HOST:PORT``, a server, one peer at a time) and serial (``DEVICE[,BAUD]``, pyserial,
read through the event loop's file-descriptor watcher, reopened with backoff when the
device goes away). Both are read in the event loop, with a short pause after each read so
that one wake reads many frames; nothing blocks the loop.
"""

from __future__ import annotations

import asyncio
import os

from .linkbase import LinkBase

#: s, the longest pause between reads of a byte stream, serial or TCP (``read_batch_s``
#: when shorter): 10 ms of a 921600-baud line is 1.2 KB, a fraction of the kernel's
#: 4 KB tty buffer (a TCP socket's buffer is far larger)
STREAM_PAUSE_S = 0.01


class _ByteStream(LinkBase):
    """A link over a byte stream, read in the event loop by a task of its own; the
    parameters are :class:`LinkBase`'s (``read_batch_s``: the pause after a read, at
    most :data:`STREAM_PAUSE_S`)."""

    STREAM_PAUSE_S = STREAM_PAUSE_S

    def __init__(self, url, *args, **kwargs):
        super().__init__(url, *args, **kwargs)
        self._task = None

    async def _end_task(self) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except (asyncio.CancelledError, Exception):
                pass


class TcpLink(_ByteStream):
    """A TCP link: ``tcp`` a client that reconnects with backoff, ``tcpin`` a server."""

    def __init__(self, url, *args, **kwargs):
        super().__init__(url, *args, **kwargs)
        self._transport = None
        self._server = None

    @property
    def is_open(self) -> bool:
        return self._transport is not None

    @property
    def can_send(self) -> bool:
        return self._transport is not None and not self._transport.is_closing()

    def _fileno(self):
        sock = self._transport.get_extra_info("socket") if self._transport is not None else None
        return sock.fileno() if sock is not None else None

    def send_bytes(self, buf: bytes) -> None:
        if self._transport is not None and not self._transport.is_closing():
            self._transport.write(buf)

    def _protocol(self):
        link = self

        class _Tcp(asyncio.Protocol):
            def connection_made(self, transport):
                link._transport = self.transport = transport

            def data_received(self, data):
                link.stats.reads += 1
                link.feed(data)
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

        return _Tcp

    async def _open(self, loop) -> None:
        e = self.endpoint
        if e.kind == "tcpin":
            self._server = await loop.create_server(self._protocol(), e.host, e.port)
        else:
            self._task = asyncio.create_task(self._tcp_client(self._protocol()))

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

    async def _shut(self) -> None:
        await self._end_task()
        if self._transport is not None:
            self._transport.close()
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()


class SerialLink(_ByteStream):
    """A serial device (``DEVICE[,BAUD]``), reopened with backoff when it goes away."""

    def __init__(self, url, *args, **kwargs):
        super().__init__(url, *args, **kwargs)
        self._serial = None

    @property
    def is_open(self) -> bool:
        return self._serial is not None

    def _fileno(self):
        return self._serial.fileno() if self._serial is not None else None

    def send_bytes(self, buf: bytes) -> None:
        if self._serial is not None:
            try:
                self._serial.write(buf)
            except OSError:
                pass

    async def _open(self, loop) -> None:
        self._task = asyncio.create_task(self._serial_reader())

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
                self.stats.reads += 1
                self.feed(data)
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

    async def _shut(self) -> None:
        await self._end_task()
        if self._serial is not None:
            try:
                asyncio.get_running_loop().remove_reader(self._serial.fileno())
            except Exception:
                pass
            self._serial.close()
