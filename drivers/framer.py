"""MAVLink frames out of a byte stream, without losing good frames to damage.

pymavlink's parser trusts a header's length byte: a false header in line noise (0xFD or
0xFE followed by a large length) makes it take the next bytes as that frame, and when
the CRC then fails, it drops them all, with the good frames among them (up to 280
bytes). :class:`Framer` consumes a candidate frame only when it decodes (pymavlink's own
``decode``: the CRC with the message's CRC_EXTRA, the signature); at a candidate that
fails, it moves on by one byte, so the frames inside a false frame's span are still
found. MAVLink 2 frames of message ids the dialect does not know cannot be checked, and
are passed over the same way (nothing here uses them).
"""

from __future__ import annotations

OK, REFUSED, BAD = "ok", "refused", "bad"


class Framer:
    """``msgs, corrupt, refused = framer.feed(data)``.

    ``known``: the message ids of the decoder's dialect (a container).

    ``decode(frame) -> (OK, msg) | (REFUSED, None) | (BAD, None)`` checks a candidate
    frame (pymavlink's ``MAVLink.decode``: CRC with CRC_EXTRA, then the signature). A
    good frame is consumed whole, and so is a refused one (a good frame whose signature
    is refused: counted apart); at a bad one the framer moves on by one byte. ``corrupt``
    counts damaged stretches (a run of bad candidates and junk counts once). A partial
    frame at the end waits for the next call, unless ``final`` (a datagram: what it did
    not complete never will be)."""

    def __init__(self, decode, known):
        self._decode = decode
        self._known = known  # the message ids the decoder's dialect has (it checks the CRC of these only)
        self._buf = bytearray()
        self._bad_run = False

    def _bad(self) -> int:
        if self._bad_run:
            return 0
        self._bad_run = True
        return 1

    def feed(self, data: bytes, final: bool = False):
        if not self._buf and len(data) >= 8:
            # the common case, one whole frame (a datagram): no buffering
            b0 = data[0]
            if b0 == 0xFD and len(data) >= 10 and not data[2] & ~1:
                size, mid = 12 + data[1] + (13 if data[2] & 1 else 0), data[7] | (data[8] << 8) | (data[9] << 16)
            elif b0 == 0xFE:
                size, mid = 8 + data[1], data[5]
            else:
                size = mid = -1
            if size == len(data) and mid in self._known:
                verdict, msg = self._decode(bytearray(data))
                if verdict == OK:
                    self._bad_run = False
                    return [msg], 0, 0
                if verdict == REFUSED:
                    self._bad_run = False
                    return [], 0, 1
        buf = self._buf
        buf += data
        out = []
        corrupt = refused = 0
        i, n = 0, len(buf)
        nfd = nfe = -2  # the next 0xFD / 0xFE at or after i (-1: none; searched again only when passed)
        while i < n:
            if -1 < nfd < i or nfd == -2:
                nfd = buf.find(b"\xfd", i)
            if -1 < nfe < i or nfe == -2:
                nfe = buf.find(b"\xfe", i)
            j = nfe if nfd < 0 else (nfd if nfe < 0 else min(nfd, nfe))
            if j < 0:  # no magic byte left: junk
                corrupt += self._bad()
                i = n
                break
            if j > i:
                corrupt += self._bad()  # junk before the magic
            i = j
            v2 = buf[i] == 0xFD
            hdr = 10 if v2 else 6
            if n - i < hdr:
                if not final:
                    break
                corrupt += self._bad()
                i += 1
                continue
            L = buf[i + 1]
            if v2:
                flags = buf[i + 2]
                size = hdr + L + 2 + (13 if flags & 1 else 0)
                mid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
                if flags & ~1:  # an incompatibility flag MAVLink 2 does not define: not a frame
                    corrupt += self._bad()
                    i += 1
                    continue
            else:
                size = hdr + L + 2
                mid = buf[i + 5]
            if mid not in self._known:  # cannot be checked (pymavlink would not check it either): move on
                i += 1
                continue
            if n - i < size:
                if not final:
                    break
                corrupt += self._bad()
                i += 1
                continue
            verdict, msg = self._decode(bytearray(buf[i:i + size]))
            if verdict == BAD:
                corrupt += self._bad()
                i += 1
                continue
            self._bad_run = False
            if verdict == OK:
                out.append(msg)
            else:
                refused += 1
            i += size
        del buf[:i]
        if final:
            buf.clear()
        return out, corrupt, refused
