"""One IMU stream of a clean telemetry log, a chunk of the file at a time, without holding
the samples: what ``aligner noise`` reads a long tlog with.

Two passes over the file's chunks (:func:`drivers.tlogscan.scan_chunks`, which walks and
checks the records and keeps four bytes a message): :meth:`TlogStream.survey` decodes the
heartbeats (arming, the autopilot) and the IMU messages' senders, instances and times,
and keeps per stream its count and the runs of its clock; :meth:`TlogStream.samples`
decodes the chosen stream again and yields its samples chunk by chunk. The samples are
those :func:`drivers.logs.read_tlog` and :meth:`drivers.logs.LogData.pick` give: the
longest run of strictly increasing timestamps (a repeated stamp dropped), then the
screen (non-finite and saturated samples dropped), with the same warnings.
"""

from __future__ import annotations

import mmap
from dataclasses import dataclass, field

import numpy as np

from aligner.errors import NoDataError

from .decode import PREFERENCE, StreamKey, decode_records, screen, screen_note, stream_code


@dataclass
class _Clock:
    """One stream's clock as the survey saw it: samples kept (repeated stamps dropped), the
    indices among them where the clock went back, the last stamp, the first offset."""

    first_at: int
    kept: int = 0
    repeated: int = 0
    breaks: list = field(default_factory=list)
    last: float | None = None

    def add(self, t: np.ndarray) -> None:
        if not len(t):
            return
        prev = np.concatenate([[np.nan if self.last is None else self.last], t[:-1]])
        dup = t == prev
        self.repeated += int(dup.sum())
        k = t[~dup]
        if len(k):
            back = np.flatnonzero(np.diff(np.concatenate([[-np.inf if self.last is None else self.last], k])) < 0)
            self.breaks += (back + self.kept).tolist()
        self.kept += len(k)
        self.last = float(t[-1])

    def longest(self) -> tuple[int, int]:
        """``[lo, hi)`` among the kept samples: the longest run (the first of equal ones)."""
        edges = np.array([0] + self.breaks + [self.kept])
        i = int(np.argmax(np.diff(edges)))
        return int(edges[i]), int(edges[i + 1])


class TlogStream:
    """A clean tlog read in chunks (:meth:`open`; None for a log the vectorized scan does
    not understand, which the whole-file reader then reads)."""

    def __init__(self, path, buf, scan):
        self.path = path
        self.source = str(path)
        self._buf, self._sc = buf, scan
        self.clocks: dict = {}  # StreamKey -> _Clock
        self.arm_log_t: list = []
        self.autopilot: str | None = None
        self.warnings: list = []
        self.key: StreamKey | None = None

    @classmethod
    def open(cls, path, done=None):
        """The log's chunk index (``done(fraction)`` as the scan goes), or None."""
        from .logs import check_file
        from .tlogscan import NotClean, scan_chunks

        p = check_file(path)
        with open(p, "rb") as fh:
            buf = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            sc = scan_chunks(buf, done=None if done is None else (lambda pos: done(pos / len(buf))))
        except NotClean:
            buf.close()
            return None
        return cls(p, buf, sc)

    def close(self) -> None:
        self._sc = None
        self._buf.close()

    # ------------------------------------------------------------------ the passes
    def _imu_chunks(self, done=None, only: str | None = None):
        """Per chunk: its heartbeats (or None), and per IMU message (``only`` that one):
        ``(name, sender and instance codes, t, gyro, accel, log_t, use, frame offsets)``."""
        from .tlogscan import HEARTBEAT_ID, IMU_IDS, release_pages

        sc, freed = self._sc, 0
        n = len(sc.chunks)
        for i, (_, end, st) in enumerate(sc.chunks):
            hb = sc.unpack(i, HEARTBEAT_ID) if HEARTBEAT_ID in st and only is None else None
            parts = []
            for mid, name in IMU_IDS.items():
                if mid in st and (only is None or name == only):
                    rec, sysid, compid, log_t, at = sc.unpack(i, mid)
                    t, w, acc, _, inst, use = decode_records(name, rec)
                    code = stream_code(sysid, compid, inst)
                    parts.append((name, code, t, w, acc, log_t, use, at))
            yield hb, parts
            freed = release_pages(self._buf, end, freed)
            if done is not None:
                done((i + 1) / n)

    def survey(self, done=None) -> None:
        """Pass 1: arming, the autopilot, and each stream's count and clock."""
        from .logs import LogData, note_heartbeat

        seen = LogData(self.source)
        for hb, parts in self._imu_chunks(done):
            if hb is not None:
                rec, _, _, log_t, _ = hb
                for ty, ap, bm, lt in zip(rec["type"].tolist(), rec["autopilot"].tolist(), rec["base_mode"].tolist(),
                                          log_t.tolist()):
                    note_heartbeat(seen, ty, ap, bm, lt, self.arm_log_t)
            for name, code, t, _, _, _, use, at in parts:
                every = bool(use.all())
                cu, tu, au = (code, t, at) if every else (code[use], t[use], at[use])
                if not len(cu):
                    continue
                one = bool((cu == cu[0]).all())  # (the usual log: one sender, one instance; no unique's sort)
                for cc in ([int(cu[0])] if one else np.unique(cu).tolist()):
                    k = slice(None) if one else cu == cc
                    key = StreamKey(cc >> 16, (cc >> 8) & 0xFF, name, cc & 0xFF)
                    if key not in self.clocks:
                        self.clocks[key] = _Clock(first_at=int(au[k][0]))
                    self.clocks[key].add(tu[k])
        self.autopilot = seen.autopilot

    def pick(self, message: str | None = None, sysid: int | None = None) -> StreamKey:
        """:meth:`drivers.logs.LogData.pick`'s choice, from the survey."""
        keys = [k for k in sorted(self.clocks, key=lambda k: self.clocks[k].first_at)
                if (message is None or k.message == message) and (sysid is None or k.sysid == sysid)]
        if not keys:
            have = ", ".join(str(k) for k in self.clocks) or "none"
            want = " ".join(x for x in (message or "", f"from system {sysid}" if sysid is not None else "") if x)
            raise NoDataError(f"{self.source}: no IMU stream {want or ''} in the log (streams: {have})".replace("  ", " "))
        length = {k: (lambda lo_hi: lo_hi[1] - lo_hi[0])(self.clocks[k].longest()) for k in keys}
        self.key = min(keys, key=lambda k: (PREFERENCE.get(k.message, 0), -length[k]))
        return self.key

    def samples(self, key: StreamKey | None = None, done=None):
        """Pass 2: ``(t, gyro, accel, log_t)`` of the chosen stream a chunk at a time (its
        longest run, screened); the warnings read_tlog and pick give are in :attr:`warnings`
        once it has run through."""
        key = key or self.key
        clock = self.clocks[key]
        lo, hi = clock.longest()
        code = int(stream_code(key.sysid, key.compid, key.instance))
        where = f"{self.path.name} {key}"
        if clock.repeated:
            self.warnings.append(f"{where}: {clock.repeated} repeated timestamp(s) dropped")
        if len(clock.breaks):
            self.warnings.append(f"{where}: the clock went back {len(clock.breaks)} time(s) (reboot?); using the "
                                 f"longest run, {hi - lo} of {clock.kept} samples")
        kept, last, n_nf, n_sat, n_all = 0, None, 0, 0, 0
        for _, parts in self._imu_chunks(done, only=key.message):
            for name, cc, t, w, a, log_t, use, _ in parts:
                sel = use & (cc == code)
                if not sel.any():
                    continue
                t, w, a, log_t = t[sel], w[sel], a[sel], log_t[sel]
                prev = np.concatenate([[np.nan if last is None else last], t[:-1]])
                last = float(t[-1])
                nd = t != prev
                t, w, a, log_t = t[nd], w[nd], a[nd], log_t[nd]
                idx = kept + np.arange(len(t))
                kept += len(t)
                inrun = (idx >= lo) & (idx < hi)
                if not inrun.any():
                    continue
                t, w, a, log_t = t[inrun], w[inrun], a[inrun], log_t[inrun]
                keep, nf, ns = screen(key.message, t, w, a)
                n_nf, n_sat, n_all = n_nf + nf, n_sat + ns, n_all + len(t)
                if not keep.all():
                    t, w, a, log_t = t[keep], w[keep], a[keep], log_t[keep]
                if len(t):
                    yield t, w, a, log_t
        self.warnings += screen_note(str(key), n_nf, n_sat, n_all)
