"""A clean telemetry log decoded with numpy instead of one pymavlink object per frame.

A ``.tlog`` is records of an 8-byte big-endian microsecond stamp followed by one MAVLink
frame. :func:`scan_tlog` walks the records (a few byte reads each), checks every frame's
CRC for all frames at once (the X.25 CRC run column by column over frames of equal
length), and unpacks the IMU messages with numpy structured dtypes built from
pymavlink's own wire formats. The values are the ones pymavlink would give: the same
float32 and int16 fields, converted the same way.

It accepts only a file it understands completely: every record where the previous one
ended, every frame's CRC right, every message id known to the dialect. Anything else
(random bytes between frames, a truncated or corrupted frame) returns None, and the
caller uses pymavlink's parser, which resynchronizes after damage. So damage costs
speed, never data.
"""

from __future__ import annotations

import os
import re

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as _dialect  # noqa: E402  (the dialect mavutil reads tlogs with)

_NP = {"Q": "<u8", "q": "<i8", "I": "<u4", "i": "<i4", "H": "<u2", "h": "<i2", "B": "u1", "b": "i1", "f": "<f4",
       "d": "<f8", "c": "S1"}


def _dtype(cls) -> np.dtype:
    """The numpy dtype of a message's wire payload (full length, before truncation)."""
    fmt = cls.unpacker.format
    fmt = fmt.decode() if isinstance(fmt, (bytes, bytearray)) else fmt
    codes = re.findall(r"(\d*)([A-Za-z])", fmt.lstrip("<"))
    if any(n for n, _ in codes):
        raise ValueError(f"{cls.msgname}: array fields are not unpacked here")
    return np.dtype([(name, _NP[c]) for name, (_, c) in zip(cls.ordered_fieldnames, codes)])


IMU_IDS = {105: "HIGHRES_IMU", 26: "SCALED_IMU", 116: "SCALED_IMU2", 129: "SCALED_IMU3", 27: "RAW_IMU"}
HEARTBEAT_ID = 0
_CLASSES = {i: _dialect.mavlink_map[i] for i in list(IMU_IDS) + [HEARTBEAT_ID]}
DTYPES = {i: _dtype(c) for i, c in _CLASSES.items()}
_EXTRA = {mid: cls.crc_extra for mid, cls in _dialect.mavlink_map.items()}


class Scan:
    """What a clean tlog holds: per IMU message id, the payloads (structured array), the
    sender ids, and the log stamps; the heartbeats likewise."""

    def __init__(self):
        self.messages: dict = {}  # msgid -> (payloads (n,) structured, sysid, compid, log_t s, byte offset): each (n,)
        self.frames = 0


def walk_records(buf: bytes):
    """Record offsets of a tlog: (frame starts, msgids, frame sizes) or None when the
    records do not tile the file exactly."""
    n = len(buf)
    starts, ids, sizes = [], [], []
    add_s, add_i, add_z = starts.append, ids.append, sizes.append
    i = 0
    while i + 8 < n:
        j = i + 8
        magic = buf[j]
        if magic == 0xFD:
            if j + 10 > n:
                return None
            size = 12 + buf[j + 1] + (13 if buf[j + 2] & 1 else 0)
            mid = buf[j + 7] | (buf[j + 8] << 8) | (buf[j + 9] << 16)
        elif magic == 0xFE:
            if j + 6 > n:
                return None
            size = 8 + buf[j + 1]
            mid = buf[j + 5]
        else:
            return None
        add_s(j)
        add_i(mid)
        add_z(size)
        i = j + size
    if i != n:
        return None
    return np.array(starts, dtype=np.int64), np.array(ids, dtype=np.int64), np.array(sizes, dtype=np.int64)


CHUNK = 1 << 16  # frames per vectorized block (bounds the index arrays to a few MB)


def _crc_ok(a: np.ndarray, starts: np.ndarray, v2: np.ndarray, plen: np.ndarray, extra: np.ndarray) -> np.ndarray:
    """X.25 CRC (MAVLink's, seeded 0xFFFF, with the message's CRC_EXTRA) of every frame,
    compared with the two bytes after its payload. Vectorized over frames of one header
    version and payload length."""
    ok = np.zeros(len(starts), bool)
    for ver in (True, False):
        hdr = 9 if ver else 5  # bytes after the magic that the CRC covers before the payload
        for L in np.unique(plen[v2 == ver]):
            every = np.flatnonzero((v2 == ver) & (plen == L))
            for b0 in range(0, len(every), CHUNK):
                sel = every[b0:b0 + CHUNK]
                ok[sel] = _crc_block(a, starts[sel], hdr + int(L), extra[sel])
    return ok


def _crc_block(a, s, m, extra):
    """CRC check of frames starting at ``s`` that all cover ``m`` bytes after the magic."""
    cols = a[s[:, None] + 1 + np.arange(m)[None, :]].astype(np.uint16)
    crc = np.full(len(s), 0xFFFF, dtype=np.uint16)
    for c in range(m + 1):
        b = cols[:, c] if c < m else extra.astype(np.uint16)
        tmp = (b ^ (crc & 0xFF)) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = (crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)
    got = a[s + 1 + m].astype(np.uint16) | (a[s + 2 + m].astype(np.uint16) << 8)
    return crc == got


def scan_tlog(buf: bytes) -> Scan | None:
    """Decode a clean tlog, or None (see the module's docstring)."""
    w = walk_records(buf)
    if w is None or not len(w[0]):
        return None
    starts, ids, sizes = w
    a = np.frombuffer(buf, dtype=np.uint8)
    v2 = a[starts] == 0xFD
    plen = a[starts + 1].astype(np.int64)
    if not np.all(sizes[v2] >= 12 + plen[v2]):
        return None
    if np.any(a[starts[v2] + 2] & 0xFE):  # an incompatibility flag other than "signed": pymavlink refuses it
        return None
    uid, inv = np.unique(ids, return_inverse=True)
    try:
        extra = np.array([_EXTRA[int(m)] for m in uid.tolist()], dtype=np.uint8)[inv.reshape(-1)]
    except KeyError:
        return None  # a message id the dialect does not know (its CRC cannot be checked): pymavlink's reader
    if not _crc_ok(a, starts, v2, plen, extra).all():
        return None
    out = Scan()
    out.frames = len(starts)
    for mid, dt in DTYPES.items():
        sel = np.flatnonzero(ids == mid)
        if not len(sel):
            continue
        s, L, ver = starts[sel], plen[sel], v2[sel]
        hdr = np.where(ver, 10, 6)
        full = dt.itemsize
        if np.any(L > full):
            return None
        # MAVLink 2 drops the payload's trailing zero bytes: pad them back
        k = np.arange(full)[None, :]
        pay = np.empty((len(sel), full), dtype=np.uint8)
        for b0 in range(0, len(sel), CHUNK):
            b1 = b0 + CHUNK
            src = np.minimum(s[b0:b1, None] + hdr[b0:b1, None] + k, len(a) - 1)
            pay[b0:b1] = np.where(k < L[b0:b1, None], a[src], 0)
        rec = pay.view(dt).reshape(-1)
        sysid = np.where(ver, a[s + 5], a[s + 3]).astype(np.int64)
        compid = np.where(ver, a[s + 6], a[s + 4]).astype(np.int64)
        us = np.zeros(len(sel), dtype=np.uint64)
        for c in range(8):  # the record's big-endian stamp, byte by byte
            us = (us << np.uint64(8)) | a[s - 8 + c].astype(np.uint64)
        out.messages[mid] = (rec, sysid, compid, us * 1e-6, s)
    return out
