"""Async MAVLink links in pymavlink's ``mavutil`` connection-string style.

``udpin:HOST:PORT`` (listen; replies go to the last sender), ``udpout:HOST:PORT`` (send
to a peer), ``tcp:HOST:PORT`` (client, reconnects with backoff), ``tcpin:HOST:PORT``
(server, one peer at a time), and serial as ``DEVICE[,BAUD]`` (pyserial, read through the
event loop's file-descriptor watcher, reopened with backoff when the device goes away).

:class:`Link` is what the service uses of a link; :class:`MavLink` makes the one a
connection string names, as python-can's ``Bus`` does for an interface:

- :mod:`drivers.linkbase`: what every link shares (signing, framing, decoding, the
  arrival stamps, the bounded queue to the consumer, sending);
- :mod:`drivers.udplink`: UDP, read by a thread of its own in rounds;
- :mod:`drivers.streamlink`: TCP and serial, read in the event loop;
- :mod:`drivers.loopback`: in memory, the links on one channel hear each other (tests);
- :mod:`drivers.endpoint`: connection strings, link errors in words, the signing key file.

Nothing blocks the event loop.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from .endpoint import Endpoint, describe_link_error, load_key, parse_url
from .linkbase import LinkBase, LinkStats, mavlink2
from .loopback import LoopbackLink
from .streamlink import SerialLink, TcpLink
from .udplink import UdpLink


@runtime_checkable
class Link(Protocol):
    """What the live service, the monitor, the stream request and the emulated vehicle
    use of a link (every class here has it)."""

    endpoint: Endpoint
    mav: object  # pymavlink's MAVLink: our ids, the sequence number, signing
    stats: LinkStats
    dropped: int  # messages lost to overload (the queue to the consumer, the reader)
    last_error: OSError | None
    sink: object  # ``sink(t_arrival, msg)`` or None: each message instead of the queue
    frame_sink: object  # runs of IMU frames as blocks (UDP), or None

    async def open(self) -> "Link": ...

    async def close(self) -> None: ...

    def messages(self): ...

    async def get(self, timeout: float | None = None): ...

    def end(self) -> None: ...

    def send(self, msg) -> None: ...

    def send_bytes(self, buf: bytes) -> None: ...

    def drain(self, kernel: bool = False) -> int: ...

    def backlog(self) -> int: ...

    def unread_bytes(self) -> int: ...

    def kernel_drops(self) -> int | None: ...

    @property
    def is_open(self) -> bool: ...

    @property
    def can_send(self) -> bool: ...


#: the class of each kind of connection string
TRANSPORTS = {"udpin": UdpLink, "udpout": UdpLink, "tcp": TcpLink, "tcpin": TcpLink, "serial": SerialLink}


class MavLink:
    """The link a connection string names: ``MavLink(url, ...)`` makes a
    :class:`~drivers.udplink.UdpLink`, :class:`~drivers.streamlink.TcpLink` or
    :class:`~drivers.streamlink.SerialLink` (the parameters are
    :class:`~drivers.linkbase.LinkBase`'s). ``await link.open()``; ``async for t, msg in
    link.messages()``; ``link.send(msg)``; ``await link.close()``. (What it returns is an
    instance of that class, not of this one.)"""

    def __new__(cls, url, *args, **kwargs):
        endpoint = url if isinstance(url, Endpoint) else parse_url(url)
        return TRANSPORTS[endpoint.kind](endpoint, *args, **kwargs)


__all__ = ["Endpoint", "Link", "LinkBase", "LinkStats", "LoopbackLink", "MavLink", "SerialLink", "TcpLink",
           "TRANSPORTS", "UdpLink", "describe_link_error", "load_key", "mavlink2", "parse_url"]
