"""The IMU messages decoded without pymavlink's general path, to the same objects.

A vehicle streams its IMU at up to 1 kHz, one frame per sample, and pymavlink's
``MAVLink.decode`` spends most of its 12 us per frame on what a fixed-layout message
without arrays, strings or a signature does not need (a header struct, checks of every
field's type, a re-ordering loop). :func:`decode_imu` takes an unsigned frame of one of
the IMU messages and builds the same pymavlink message object (class, fields, header,
``_msgbuf``, ``_payload``, ``_crc``) in a third of the time; anything else (other
messages, signed frames) returns None and goes through pymavlink. A test checks it
against pymavlink's own decode on random and damaged frames of every IMU message.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

try:  # pymavlink's own choice of CRC (fastcrc is one of our dependencies)
    from fastcrc.crc16 import mcrf4xx as _crc
except ImportError:  # pragma: no cover - the pure-Python CRC, through pymavlink
    def _crc(data: bytes, initial: int = 0xFFFF) -> int:
        c = mavlink2.x25crc()
        c.crc = initial
        c.accumulate(data)
        return c.crc

from .decode import IMU_MESSAGES  # noqa: E402

BAD = "bad"


def _spec(cls):
    # the unpacked struct is in wire order; the constructor takes the fields in
    # declaration order (``orders``): none of these messages has arrays
    assert sum(cls.lengths) == len(cls.lengths)
    order = None if list(cls.orders) == list(range(len(cls.orders))) else tuple(cls.orders)
    return cls, bytes([cls.crc_extra]), cls.unpacker, cls.unpacker.size, order


_SPECS = {cls.id: _spec(cls) for cls in mavlink2.mavlink_map.values() if cls.msgname in IMU_MESSAGES}
#: the message ids this module decodes
IDS = frozenset(_SPECS)
_Header = mavlink2.MAVLink_header


def check_imu(frame):
    """One whole candidate frame (bytes or bytearray) -> ``(msgid, header length, payload,
    crc)`` for an unsigned IMU frame with a good CRC (the payload padded or cut to the
    message's full wire size), :data:`BAD` when its CRC fails, or None when it is not an
    unsigned IMU frame (too short, another message, signed, a length byte that is not
    the frame's)."""
    n = len(frame)
    b0 = frame[0] if n else 0
    if b0 == 0xFD:
        if n < 12 or frame[2]:  # signed (or an unknown incompatibility flag): pymavlink's path
            return None
        mid, hl = frame[7] | (frame[8] << 8) | (frame[9] << 16), 10
    elif b0 == 0xFE:
        if n < 8:
            return None
        mid, hl = frame[5], 6
    else:
        return None
    spec = _SPECS.get(mid)
    if spec is None:
        return None
    mlen, size = frame[1], spec[3]
    if n != hl + mlen + 2:
        return None
    crc = frame[-2] | (frame[-1] << 8)
    if _crc(bytes(frame[1:-2]) + spec[1]) != crc:
        return BAD
    payload = frame[hl:-2]
    if mlen < size:  # MAVLink 2 drops the payload's trailing zeros
        payload = payload + bytes(size - mlen)
    elif mlen > size:
        payload = payload[:size]
    return mid, hl, payload, crc


def decode_imu(frame: bytearray):
    """One whole candidate frame (as the framer cuts it) -> the pymavlink message, or
    :data:`BAD` when its CRC fails, or None when it is not an unsigned IMU frame (the
    caller then uses pymavlink's decode)."""
    r = check_imu(frame)
    if r is None or r is BAD:
        return r
    mid, hl, payload, crc = r
    if hl == 10:
        incompat, compat, seq, src, comp = 0, frame[3], frame[4], frame[5], frame[6]
    else:
        incompat, compat, seq, src, comp = 0, 0, frame[2], frame[3], frame[4]
    cls, _, unpacker, _, order = _SPECS[mid]
    t = unpacker.unpack(payload)
    m = cls(*t) if order is None else cls(*[t[i] for i in order])
    m._signed = False
    m._msgbuf = frame
    m._payload = frame[6:-2]
    m._crc = crc
    m._header = _Header(mid, incompat, compat, frame[1], seq, src, comp)
    return m
