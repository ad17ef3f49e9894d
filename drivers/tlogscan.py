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

from .imu_messages import IMU  # noqa: E402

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


IMU_IDS = {m.id: m.name for m in IMU}  # (drivers.imu_messages)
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


#: bytes of the longest record: the 8-byte stamp and a signed MAVLink 2 frame of 255 bytes
MAX_RECORD = 8 + 12 + 255 + 13
_EXIT, _BAD, _END = 0, 1, 2  # how a walk ends: past the chunk's limit, on bytes that are no record, at the end


def _walk(a: np.ndarray, p0: int, final: bool):
    """The records chained from offset ``p0`` of the uint8 array ``a``, all at once.

    Every offset whose ninth byte is a MAVLink magic is a candidate record start, its
    successor the offset after the frame its header describes; the chain from ``p0`` is
    then read off by pointer doubling (``log2`` gathers over the candidates instead of a
    Python step per record). ``final``: ``a`` ends where the file does, and the chain
    must end exactly there; else records are followed while they start before
    ``len(a) - MAX_RECORD`` (wholly inside ``a``) and the walk stops at the first one that
    does not.

    Returns ``(frame starts, msgids, frame sizes, how, next)``: ``how`` one of ``_EXIT``
    (``next`` the offset the next chunk starts at), ``_BAD`` or ``_END``.
    """
    n = len(a)
    hi = n - 8 if final else max(p0, n - MAX_RECORD)  # the record starts considered: [p0, hi)
    empty = np.zeros(0, dtype=np.int64)
    if p0 >= hi:
        return empty, empty, empty, (_END if p0 == n else _BAD) if final else _EXIT, p0
    mag_ = a[p0 + 8:hi + 8]
    r = np.flatnonzero((mag_ == 0xFD) | (mag_ == 0xFE)) + p0
    if not len(r) or r[0] != p0:
        return empty, empty, empty, _BAD, p0
    j = r + 8
    v2 = a[j] == 0xFD
    head_ok = np.where(v2, j + 10 <= n, j + 6 <= n)
    g = lambda k: a[np.minimum(j + k, n - 1)].astype(np.int64)  # noqa: E731
    b1, b2 = g(1), g(2)
    size = np.where(v2, 12 + b1 + np.where(b2 & 1, 13, 0), 8 + b1)
    mid = np.where(v2, g(7) | (g(8) << 8) | (g(9) << 16), g(5))
    nxt = j + size
    k = len(r)
    idx = np.searchsorted(r, nxt)
    hit = (idx < k) & (r[np.minimum(idx, k - 1)] == nxt)
    step = np.where(hit, idx, k + _BAD)
    if final:
        step[~hit & (nxt == n)] = k + _END
    else:
        step[~hit & (nxt >= hi)] = k + _EXIT
    step[~head_ok] = k + _BAD
    step = np.concatenate([step, k + np.arange(3)]).astype(np.int32 if k < 2**31 - 3 else np.int64)
    levels = [step]  # levels[i][v]: the node 2**i records after v (a sentinel >= k past the chain's end)
    while levels[-1][0] < k:
        levels.append(levels[-1][levels[-1]])
    cur = np.zeros(1, dtype=step.dtype)
    for lv in reversed(levels[:-1]):
        both = np.empty(2 * len(cur), dtype=cur.dtype)
        both[0::2] = cur
        both[1::2] = lv[cur]
        cur = both[both < k]
    last = int(cur[-1])
    how = int(step[last]) - k
    return j[cur], mid[cur], size[cur], how, int(nxt[last])


def walk_records(buf: bytes):
    """Record offsets of a tlog: (frame starts, msgids, frame sizes) or None when the
    records do not tile the file exactly."""
    a = np.frombuffer(buf, dtype=np.uint8)
    starts, ids, sizes, how, _ = _walk(a, 0, True)
    if how != _END:
        return None
    return starts, ids, sizes


CHUNK = 1 << 16  # frames per vectorized block (bounds the index arrays to a few MB)
#: the X.25 CRC of MAVLink (CRC-16/MCRF4XX, reflected polynomial 0x8408) over one byte and
#: over two bytes (a 16-bit register is replaced whole by two bytes: ``T16[crc ^ word]``)
_T8 = np.zeros(256, dtype=np.uint16)
for _v in range(256):
    _c = _v
    for _ in range(8):
        _c = (_c >> 1) ^ 0x8408 if _c & 1 else _c >> 1
    _T8[_v] = _c
_w = np.arange(1 << 16, dtype=np.uint32)
_T16 = ((_T8[_w & 0xFF].astype(np.uint32) >> 8) ^ _T8[(_T8[_w & 0xFF] ^ (_w >> 8)) & 0xFF]).astype(np.uint16)
del _v, _c, _w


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
    """CRC check of frames starting at ``s`` that all cover ``m`` bytes after the magic:
    the bytes and the CRC_EXTRA as a (frames, m + 1) copy, folded two bytes a step."""
    cols = np.empty((len(s), m + 1 + (m + 1) % 2), dtype=np.uint8)
    cols[:, :m] = np.lib.stride_tricks.sliding_window_view(a, m)[s + 1]
    cols[:, m] = extra
    words = np.ascontiguousarray(cols.view("<u2")[:, : (m + 1) // 2].T)
    crc = np.full(len(s), 0xFFFF, dtype=np.uint16)
    for w in words:
        crc = _T16[crc ^ w]
    if (m + 1) % 2:  # the last byte alone
        crc = (crc >> 8) ^ _T8[(crc ^ cols[:, m]) & 0xFF]
    got = a[s + 1 + m].astype(np.uint16) | (a[s + 2 + m].astype(np.uint16) << 8)
    return crc == got


class NotClean(Exception):
    """A tlog :func:`scan_chunks` does not understand completely (pymavlink's reader's)."""


def _check_records(a: np.ndarray, starts, ids, sizes) -> bool:
    """Whether every frame at ``starts`` (frame offsets in ``a``) is one pymavlink would
    accept: header flags, a message id the dialect knows, the CRC, a payload no longer
    than its message's."""
    v2 = a[starts] == 0xFD
    plen = a[starts + 1].astype(np.int64)
    if not np.all(sizes[v2] >= 12 + plen[v2]):
        return False
    if np.any(a[starts[v2] + 2] & 0xFE):  # an incompatibility flag other than "signed": pymavlink refuses it
        return False
    uid, inv = np.unique(ids, return_inverse=True)
    try:
        extra = np.array([_EXTRA[int(m)] for m in uid.tolist()], dtype=np.uint8)[inv.reshape(-1)]
    except KeyError:
        return False  # a message id the dialect does not know (its CRC cannot be checked): pymavlink's reader
    if not _crc_ok(a, starts, v2, plen, extra).all():
        return False
    for mid, dt in DTYPES.items():
        if np.any(plen[ids == mid] > dt.itemsize):
            return False
    return True


def _unpack(a: np.ndarray, mid: int, s: np.ndarray, base: int = 0):
    """The messages ``mid`` whose (checked) frames start at ``s`` in ``a``: ``(payloads
    (structured, ``DTYPES[mid]``), sysid, compid, log_t s, byte offset + base)``."""
    dt = DTYPES[mid]
    L = a[s + 1].astype(np.int64)
    ver = a[s] == 0xFD
    full = dt.itemsize
    # MAVLink 2 drops the payload's trailing zero bytes: pad them back
    src = s + np.where(ver, 10, 6)
    near = src + full > len(a)  # the last frames of the file: a window would run past it
    if not near.any():
        pay = np.lib.stride_tricks.sliding_window_view(a, full)[src]
    else:
        pay = np.empty((len(s), full), dtype=np.uint8)
        pay[~near] = np.lib.stride_tricks.sliding_window_view(a, full)[src[~near]]
        pay[near] = a[np.minimum(src[near, None] + np.arange(full)[None, :], len(a) - 1)]
    lens = np.unique(L)
    if len(lens) == 1:  # frames of one length (the usual log): the bytes past it zeroed at once
        pay[:, int(lens[0]):] = 0
    else:
        for n_pay in lens[lens < full].tolist():
            pay[np.flatnonzero(L == n_pay), n_pay:] = 0
    rec = pay.view(dt).reshape(-1)
    sysid = np.where(ver, a[s + 5], a[s + 3]).astype(np.int64)
    compid = np.where(ver, a[s + 6], a[s + 4]).astype(np.int64)
    us = np.lib.stride_tricks.sliding_window_view(a, 8)[s - 8].view(">u8").reshape(-1).astype(np.uint64)
    return rec, sysid, compid, us * 1e-6, s + base


def scan_tlog(buf: bytes) -> Scan | None:
    """Decode a clean tlog, or None (see the module's docstring)."""
    a = np.frombuffer(buf, dtype=np.uint8)
    starts, ids, sizes, how, _ = _walk(a, 0, True)
    if how != _END or not len(starts) or not _check_records(a, starts, ids, sizes):
        return None
    out = Scan()
    out.frames = len(starts)
    for mid in DTYPES:
        sel = ids == mid
        if sel.any():
            out.messages[mid] = _unpack(a, mid, starts[sel])
    return out


#: bytes of a tlog walked and checked at a time by :func:`scan_chunks`
CHUNK_BYTES = 1 << 21


class Chunks:
    """A clean tlog's records of the messages of :data:`DTYPES`, by chunk of the file
    (:func:`scan_chunks`): ``counts[msgid]`` frames in all, and per chunk ``(offset, end,
    {msgid: frame starts from offset, int32})``; :meth:`unpack` gives a chunk's messages."""

    def __init__(self, buf):
        self.buf = buf
        self.counts: dict = {}
        self.chunks: list = []

    def unpack(self, i: int, mid: int):
        """:func:`_unpack` of message ``mid`` in chunk ``i`` (offsets in the file)."""
        pos, end, st = self.chunks[i]
        a = np.frombuffer(self.buf, dtype=np.uint8, count=end - pos, offset=pos)
        return _unpack(a, mid, st[mid].astype(np.int64), pos)


def release_pages(buf, upto: int, freed: int) -> int:
    """An ``mmap``'s pages below ``upto`` given back (a mapped file's pages count in the
    process's memory); the new bound."""
    import mmap

    upto = (upto // mmap.PAGESIZE) * mmap.PAGESIZE
    if upto > freed and isinstance(buf, mmap.mmap) and hasattr(mmap, "MADV_DONTNEED"):
        try:
            buf.madvise(mmap.MADV_DONTNEED, freed, upto - freed)
        except (OSError, ValueError):
            pass
    return max(upto, freed)


def scan_chunks(buf, chunk_bytes: int = CHUNK_BYTES, done=None) -> Chunks:
    """:func:`scan_tlog`'s walk and checks, ``chunk_bytes`` of the file at a time: what
    the scan holds is a chunk's bytes and index arrays and four bytes a message of
    :data:`DTYPES`, not the file. Raises :class:`NotClean` where :func:`scan_tlog` returns
    None. ``done(offset)``: called after each chunk with the bytes done."""
    n = len(buf)
    if not n:
        raise NotClean("empty")
    chunk_bytes = max(int(chunk_bytes), 4 * MAX_RECORD)
    out = Chunks(buf)
    pos = freed = 0
    while pos < n:
        end = min(n, pos + chunk_bytes)
        a = np.frombuffer(buf, dtype=np.uint8, count=end - pos, offset=pos)
        starts, ids, sizes, how, nxt = _walk(a, 0, end == n)
        if how == _BAD or not len(starts) or not _check_records(a, starts, ids, sizes):
            raise NotClean(f"bytes {pos}-{end} are not all clean records")
        del a
        st = {}
        for mid in DTYPES:
            sel = ids == mid
            if sel.any():
                st[mid] = starts[sel].astype(np.int32)
                out.counts[mid] = out.counts.get(mid, 0) + len(st[mid])
        out.chunks.append((pos, end, st))
        pos = n if how == _END else pos + nxt
        freed = release_pages(buf, pos, freed)
        if done is not None:
            done(pos)
    return out
