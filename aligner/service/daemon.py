"""The live service's watch (:class:`~aligner.service.live.LiveAligner`): a lost or quiet
link, systemd's notify socket and watchdog, and for ``--daemon`` the motion after a
result, the result file that keeps the best result (:class:`ResultFile`), and the
alignment again when the vehicle rests, reboots or comes back.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import os
import socket
import time
from pathlib import Path

import numpy as np

from ..motion import RestDetector
from ..record import Note
from .session import Session

log = logging.getLogger("aligner.live")


#: how good a result is, for :class:`ResultFile`: a result replaces the file's only when
#: at least as good (an aligned result is never overwritten by a lost link)
RESULT_RANK = {"aligned": 3, "not_converged": 2, "interrupted": 1}


class ResultFile:
    """The ``--json`` file: written atomically (a temporary file in the same directory,
    renamed over it), and only with a result at least as good as the one it holds
    (:data:`RESULT_RANK`); every document carries ``stale`` (false when written, true
    once :meth:`mark_stale` says the link went quiet: the vehicle may have moved since).

    Parameters
    ----------
    path : the file; its directory must exist (nothing is created unasked)
    keep : take the file's present result as the one to beat (a daemon restarted by its
        supervisor keeps the last good result, marked stale)
    """

    def __init__(self, path, keep=False):
        self.path = Path(path)
        self.doc: dict | None = None
        if keep:
            try:
                doc = json.loads(self.path.read_text())
            except (OSError, ValueError):
                doc = None
            if isinstance(doc, dict) and doc.get("schema") == "aligner.result/1":
                self.doc = doc
                self.mark_stale()

    @staticmethod
    def rank(doc) -> int:
        return RESULT_RANK.get((doc or {}).get("status"), 0)

    def offer(self, doc) -> bool:
        """Write ``doc`` if it is at least as good as the file's; True when written."""
        if self.doc is not None and self.rank(doc) < self.rank(self.doc):
            return False
        self._write(dict(doc, stale=False))
        return True

    def mark_stale(self) -> None:
        """The link went quiet: the result stays, marked stale (rewritten once)."""
        if self.doc is not None and not self.doc.get("stale"):
            self._write(dict(self.doc, stale=True))

    def _write(self, doc):
        from ..errors import BadInputError

        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            tmp.write_text(json.dumps(doc, indent=2, default=json_default) + "\n")
            os.replace(tmp, self.path)
        except OSError as exc:
            with contextlib.suppress(OSError):
                tmp.unlink()
            raise BadInputError(f"cannot write {self.path}: {exc.strerror}") from None
        self.doc = doc


def sd_notify(state: str) -> bool:
    """Tell systemd (``Type=notify``) ``state`` ("READY=1", "WATCHDOG=1", "STOPPING=1",
    "STATUS=..."), when it gave a ``NOTIFY_SOCKET``; True when sent."""
    addr = os.environ.get("NOTIFY_SOCKET")
    if not addr:
        return False
    if addr[0] == "@":  # an abstract socket
        addr = "\0" + addr[1:]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
            s.connect(addr)
            s.sendall(state.encode())
    except OSError:
        return False
    return True


def watchdog_period_s() -> float | None:
    """Half of systemd's ``WATCHDOG_USEC`` (how often to send WATCHDOG=1), or None."""
    try:
        usec = int(os.environ.get("WATCHDOG_USEC", ""))
    except ValueError:
        return None
    pid = os.environ.get("WATCHDOG_PID")
    if usec <= 0 or (pid and pid != str(os.getpid())):
        return None
    return usec / 2e6


def json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return str(x)


class DaemonWatchMixin:
    """The watch of :class:`~aligner.service.live.LiveAligner`: the link's silence
    (lost, or for a daemon quiet and back), systemd's watchdog, the link's errors, and
    for a daemon the motion after a result that starts the next alignment."""

    def _watch(self, batch):
        """Daemon: after a result, notice motion, and align again once the vehicle rests."""
        if self._monitor is None:
            s = self.sensor
            rate = batch.rate_hz or self.input_info.get("rate_hz") or 100.0
            self._monitor = RestDetector(s.rest_window, s.rest_max_rotation, s.rest_max_accel_change,
                                         s.gyro_sample_sigma(rate), s.accel_sample_sigma(rate))
        m = self._monitor
        n_events = len(m.events)
        m.feed(batch.t, batch.gyro, batch.accel)
        del m.history_t[:-10], m.history_rest[:-10]  # bounded: only the latest verdicts matter here
        # (a motion that began and ended within this batch counts too: a backlog, or a
        # vehicle far faster than real time, brings a whole turn and the rest after it at once)
        if (m.moving or len(m.events) > n_events) and not self._monitor_moved:
            self._monitor_moved = True
            self.on_event({"event": "motion", "t": float(batch.t[-1])})
        if self._monitor_moved and not m.moving:
            self.warnings = [w for w in self.warnings if "restarted" not in w]
            self.warnings.append(f"the vehicle moved after result {len(self.results)}: aligning again")
            self._monitor = None
            self._new_session()
            self.session = Session(self.site, self.sensor, self._aiding(batch), self.opts.session, self.conv,
                                   input_info=self.input_info, notes=list(self.warnings))
            self._set_phase("waiting_for_rest")

    async def _watchdog(self):
        wd_period = watchdog_period_s()
        next_wd = time.monotonic()
        while True:
            await asyncio.sleep(0.1)
            now = time.monotonic()
            if wd_period is not None and now >= next_wd:  # systemd's watchdog: the event loop is alive
                next_wd = now + wd_period
                sd_notify("WATCHDOG=1")
            last = self._last_imu_wall if self._last_imu_wall is not None else self._start_wall
            silent = now - last
            # lost: silent for the timeout, and everything that came has been used (a
            # loaded host may still be working through a backlog of what arrived, or not
            # have read it from the kernel yet)
            if (silent > self.opts.timeout_s and not self._busy
                    and not (self.link is not None and (self.link.backlog() > 0 or self.link.unread_bytes() > 0))):
                if not self.opts.daemon:
                    self.stop("link_lost")
                    return
                self._daemon_quiet(silent)
            self._note_link_error()
            self._dropped()  # the kernel's drop count while the socket is open (read at most every 0.5 s)
            self._watch_request(now, silent)

    def _daemon_quiet(self, silent):
        """Daemon: the link is quiet. It waits on (the link reconnects by itself); the last
        result stays in the file, marked stale; data that come back align again."""
        if self.quiet:
            return
        self.quiet = True
        lost = self._lost_message()
        log.warning("%s: waiting for the vehicle", lost)
        ses = self.session
        if ses is not None and not ses.done and ses.phase == "fine" and ses.fine_elapsed_s >= self.conv.min_fine_s:
            # enough fine alignment before the stream stopped: its result now (as at the end
            # of a log), not when, or if, the vehicle comes back
            ses.notes.append(Note("stream_ended", f"{lost}: the result is from the data before it"))
            self._on_result(ses.finish(reason="the end of the IMU stream"))
        sd_notify("STATUS=waiting for the vehicle (link quiet)")
        if self.file is not None:
            self.file.mark_stale()
        if self.result is not None:
            self.result = self.result.with_extra(stale=True)
        self.on_event({"event": "link", "state": "quiet", "silent_s": round(silent, 1)})

    def _daemon_back(self):
        """Daemon: IMU data again after a quiet link: whatever the vehicle did meanwhile
        (a reboot, a move), the alignment starts again."""
        self.quiet = False
        log.info("IMU data again on %s: aligning again", self.opts.connect)
        sd_notify("STATUS=aligning")
        self.on_event({"event": "link", "state": "back"})
        if self.session is not None and not self.session.done:
            return  # (an alignment in progress: its own gap rule decides)
        if self.result is not None:
            self.warnings = [w for w in self.warnings if "link was quiet" not in w]
            self.warnings.append(f"the link was quiet after result {len(self.results)}: aligning again")
        self._monitor = None
        self._monitor_moved = False
        self._new_session()
        self._realign = True

    def _note_link_error(self):
        """Log the link's latest error (a missing device, a refused connection) once."""
        err = getattr(self.link, "last_error", None) if self.link is not None else None
        note = None if err is None else self._link_error_text(err)
        if note != self._link_note:
            self._link_note = note
            if note is not None:
                log.log(logging.WARNING if self.opts.daemon else logging.INFO, "%s (retrying)", note)

    def _link_error_text(self, err):
        from drivers.links import describe_link_error

        return describe_link_error(self.link.endpoint, err)
