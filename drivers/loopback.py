"""An in-memory MAVLink link for tests, after python-can's virtual bus: the links open on
one channel hear each other. What one sends is packed (and signed) by pymavlink as on a
wire and reaches every other open link on the channel as bytes, which go through the
same framing, signature checks, decoding, counters and bounded queue as a socket's; no
socket, no thread. Bytes can also be fed in directly (:meth:`LinkBase.feed`), as one
datagram each, or as pieces of a byte stream with ``stream=True``.
"""

from __future__ import annotations

import asyncio

from .endpoint import Endpoint
from .linkbase import LinkBase


class LoopbackLink(LinkBase):
    """A link on the in-memory ``channel``; the other parameters are :class:`LinkBase`'s.

    stream : the bytes are a byte stream that may split a frame between feeds (as TCP and
        serial), instead of datagrams of whole frames (as UDP)
    """

    #: channel name -> the links open on it
    _channels: dict = {}

    def __init__(self, channel: str = "loopback", *args, stream: bool = False, **kwargs):
        super().__init__(Endpoint("loopback", host=channel), *args, **kwargs)
        self.channel = channel
        self.datagrams = not stream
        self._opened = False

    @property
    def is_open(self) -> bool:
        return self._opened

    async def _open(self, loop) -> None:
        self._channels.setdefault(self.channel, []).append(self)
        self._opened = True

    async def _shut(self) -> None:
        peers = self._channels.get(self.channel, [])
        if self in peers:
            peers.remove(self)
        if not peers:
            self._channels.pop(self.channel, None)
        self._opened = False

    def send_bytes(self, buf: bytes) -> None:
        """To every other open link on the channel: in the event loop's next round when
        one runs (a consumer that answers from its sink must not recurse into the
        sender), else at once."""
        data = bytes(buf)
        for peer in list(self._channels.get(self.channel, [])):
            if peer is self:
                continue
            try:
                asyncio.get_running_loop().call_soon(peer.feed, data)
            except RuntimeError:  # no event loop in this thread
                peer.feed(data)
