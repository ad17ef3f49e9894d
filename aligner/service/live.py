"""``aligner run``: the live alignment service (asyncio).

link reader -> decoder -> bounded queue -> estimator -> publishers

- The reader never waits on the consumer: over UDP it is a thread of the link's own
  (blocking reads in 10 ms rounds, handed to the event loop in batches with each
  datagram's kernel arrival time, decoded there), over TCP and serial the event loop's
  protocol callback; on overload the newest messages are dropped and counted.
- The ingest task decodes: HEARTBEAT tells the vehicle and autopilot, COMMAND_ACK
  answers our stream request, IMU messages go to a :class:`drivers.decode.StreamAssembler`
  (one stream per system, component, message and IMU instance; the vehicle's clock,
  unwrapped; repeats dropped and counted; a reboot detected).
- The estimator task takes the chosen stream's samples about ten times a second (vehicle
  time, so a vehicle that streams faster than real time aligns from its own clock) and
  runs the :class:`~aligner.service.session.Session` in a worker thread, so the event
  loop keeps reading meanwhile.
- Publishers: HEARTBEAT at 1 Hz, ATTITUDE_QUATERNION_COV at ``attitude_rate_hz``, the
  DEBUG_VECT biases and NAMED_VALUE_FLOATs every second, STATUSTEXT on each phase
  change and with the result; the dashboard or JSON lines; the raw tlog.

Phases: connecting -> waiting_for_imu (stream requested) -> waiting_for_rest -> coarse
-> fine -> result -> (daemon) monitoring.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import json
import logging
import math
import os
import signal
import socket
import struct
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import AlignerError
from ..fine import Aiding
from ..motion import RestDetector
from .result import result_dict
from .session import Convergence, Session, SessionOptions, aiding_for
from .status import HEADING_SOURCES, PHASES, LinkView, Status

from .exits import SIGNAL_EXIT, exit_for

AUTOPILOTS = {3: "ArduPilot", 12: "PX4"}  # MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4
log = logging.getLogger("aligner.live")


@dataclass(frozen=True)
class RunOptions:
    """Everything ``aligner run`` needs besides the site and the sensor."""

    connect: str
    session: SessionOptions = field(default_factory=SessionOptions)
    aiding: str = "auto"  # auto | zupt | reference
    reference_rpy_deg: tuple | None = None
    reference_sigma_deg: float = 1e-5
    message: str | None = None  # None: the best stream the vehicle sends
    sysid: int | None = None
    imu_rate_hz: float = 100.0  # what we ask for
    send: bool = True
    component_id: int = 191
    timeout_s: float = 5.0  # wall seconds without IMU data before link_lost
    daemon: bool = False
    attitude_rate_hz: float = 2.0
    log_tlog: str | None = None
    key: bytes | None = None
    signed_only: bool = False
    allow_unsigned: bool = False  # with a key: accept unsigned frames too (never wrongly signed ones)
    choose_after_s: float = 0.5  # wall seconds of data before picking a stream
    estimate_every_s: float = 0.1  # wall seconds between estimator batches
    rerequest_after_s: float = 1.5  # silence before the stream is asked for again
    queue_size: int = 10000  # messages between the reader and the decoder; beyond: dropped, counted
    write_params: bool = False  # opt-in: write the gyro offsets after a converged result
    dry_run: bool = False  # with write_params / write_heading: show what would be done, change nothing
    write_heading: bool = False  # opt-in: MAV_CMD_FIXED_MAG_CAL_YAW with the aligned heading (drivers/heading.py)
    heading_max_sigma_deg: float = 1.0  # the largest heading sigma handed to the compass calibration
    json_out: str | None = None  # the result file (aligner.result/1), see :class:`ResultFile`
    target_compid: int = 1  # the vehicle's autopilot component (MAV_COMP_ID_AUTOPILOT1)
    only_send: frozenset | None = None  # the message types sent (None: all); a recorder sends its heartbeat and the request


class LiveObserver:
    """What a :class:`LiveAligner` shows of its data to something beside it (a
    measurement, a recorder), without subclassing it: each method is called at one
    point of the pipeline and does nothing here; override those needed.

    ``message`` and ``frames`` run on the ingest path (the event loop, no awaiting);
    ``batch`` and ``reboot`` in the estimator task; ``fed`` in the estimator's worker
    thread, right after the session's feed returned.
    """

    def message(self, t_arr: float, msg) -> None:
        """One message taken off the link (``t_arr``: its arrival, ``time.monotonic()``),
        before the aligner handles it."""

    def frames(self, name: str, times, rec) -> None:
        """A block of IMU frames of one message and sender taken in one go: ``times``
        their arrivals, ``rec`` their decoded fields (a numpy record array). A block that
        goes message by message comes through :meth:`message` instead."""

    def batch(self, batch) -> bool:
        """The chosen stream's new samples (an ImuBatch, counted in the input block,
        before the stream's rate is judged); True: taken here, the estimator does not
        see them."""
        return False

    def reboot(self) -> str | None:
        """The chosen stream's vehicle rebooted (its clock went back): the warning to
        record instead of the aligner's own, or None for its own."""
        return None

    def fed(self, batch, doc, cpu_s: float) -> None:
        """The session's feed of ``batch`` returned ``doc`` (a result or None) after
        ``cpu_s`` seconds of the worker thread's CPU."""


class _Tlog:
    """The raw link, both directions, as a MAVLink telemetry log (each frame after a
    big-endian uint64 of Unix microseconds)."""

    def __init__(self, path):
        p = Path(path)
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            self.fh = p.open("ab")
        except OSError as exc:
            raise AlignerError(f"cannot write the tlog {p}: {exc.strerror}") from None
        self._n = 0

    def write(self, buf: bytes):
        self.fh.write(struct.pack(">Q", int(time.time() * 1e6)) + bytes(buf))
        self._n += 1
        if self._n % 200 == 0:
            self.fh.flush()

    def close(self):
        self.fh.flush()
        self.fh.close()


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
            tmp.write_text(json.dumps(doc, indent=2, default=_json_default) + "\n")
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


@contextlib.contextmanager
def hold_signals():
    """SIGINT and SIGTERM noted, not acted on, while a result is written: a second signal
    (a double Ctrl-C, ``timeout``'s) must not cut the shutdown short. Yields the list of
    the names of the signals held. Only in the main thread (elsewhere: no effect)."""
    held: list = []

    def note(signum, _frame):
        held.append(signal.Signals(signum).name)

    prev = {}
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            prev[sig] = signal.signal(sig, note)
    except ValueError:  # not the main thread
        pass
    try:
        yield held
    finally:
        for sig, h in prev.items():
            signal.signal(sig, h)


class LiveAligner:
    """One ``aligner run``: link, pipeline, publishers; :meth:`run` returns the result.

    Parameters
    ----------
    opts : :class:`RunOptions`
    site, sensor : the core's Site and SensorModel
    convergence : the sensor profile's :class:`Convergence`
    on_status : called with the :class:`Status` about ten times a second (dashboard)
    on_event : called with each JSON-able event (headless lines: phase, status, result)
    observer : a :class:`LiveObserver` that sees the messages, batches and feeds
    """

    def __init__(self, opts: RunOptions, site, sensor, convergence: Convergence | None = None,
                 on_status=None, on_event=None, observer: LiveObserver | None = None):
        from drivers.decode import StreamAssembler
        from drivers.publish import check_component

        self.opts = opts
        self.site, self.sensor = site, sensor
        self.conv = convergence or Convergence()
        try:
            self.compid = check_component(opts.component_id)
        except ValueError as exc:
            raise AlignerError(str(exc)) from None
        self.on_status = on_status or (lambda st: None)
        self.on_event = on_event or (lambda ev: None)
        self.observer = observer or LiveObserver()
        self.assembler = StreamAssembler()
        self.link = None
        self.phase = "connecting"
        self.vehicle: dict = {}  # sysid -> {"compid", "autopilot", "type"}
        self.key = None  # the StreamKey in use
        self.session: Session | None = None
        self.result: dict | None = None  # the latest result
        self.results: list = []
        self.warnings: list[str] = []
        self.requested: str | None = None
        self._stop_reason: str | None = None
        self._stop = asyncio.Event()
        self._first_imu_wall: float | None = None
        self._last_imu_wall: float | None = None
        self._last_request_wall: float | None = None
        self._start_wall = time.monotonic()
        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="estimator")
        self._busy = False
        self._monitor: RestDetector | None = None
        self._monitor_moved = False
        self._reboots_seen = 0
        self._msg_seq = 0
        self._tlog = _Tlog(opts.log_tlog) if opts.log_tlog else None
        self.input_info = {"source": opts.connect, "message": None, "samples": 0, "rate_hz": None,
                           "duration_s": None, "dropped": 0, "corrupt": 0}
        from drivers.request import RateMeter

        self.rate = RateMeter(window_s=2.0)
        self.hist_heading: list = []
        self.hist_level: list = []
        self._t0_vehicle: float | None = None
        self._published = None
        self.ingested = 0  # messages taken off the link's queue
        self._params = None  # a ParamClient while parameters are being written
        self._heading_ack = None  # an AckWaiter while the heading is being handed on
        self._after_result_task = None  # the opt-in writes after the first result (parameters, heading)
        self.kernel_dropped = 0
        self._kernel_read_at = -1.0
        # the daemon's state: the result file, the link quiet (no IMU data for timeout_s)
        self.file = ResultFile(opts.json_out, keep=opts.daemon) if opts.json_out else None
        self.quiet = False
        self._link_note = None  # the link's latest error, as logged
        self._realign = False  # daemon: align again from the next batch (a reboot, a quiet link)
        self._init_component()

    # ------------------------------------------------------------------ control
    def stop(self, reason: str = "stopped"):
        """End the run (signal, key ``q``): the partial result is written."""
        if self._stop_reason is None:
            self._stop_reason = reason
        self._stop.set()

    def restart(self):
        """Key ``r``: start the alignment again from the next samples."""
        self.warnings.append("alignment restarted by the operator")
        self._new_session()

    # ------------------------------------------------------------------ run
    async def run(self) -> dict:
        from drivers.links import MavLink

        o = self.opts
        sysid_out = o.sysid if o.sysid else 1
        self.link = MavLink(o.connect, source_system=sysid_out, source_component=self.compid, key=o.key,
                            signed_only=o.signed_only, allow_unsigned=o.allow_unsigned, queue_size=o.queue_size,
                            # the estimator takes what has arrived at each of its steps (drain,
                            # which reads the socket too), so the link's own hand-over and its
                            # reader thread's rounds can be slow (a heartbeat or an ack waits at
                            # most a round)
                            deliver_s=0.1, read_batch_s=min(0.05, o.estimate_every_s / 2))
        await self.link.open()
        loop = asyncio.get_running_loop()
        prev_handlers = {}  # restored after: a hold_signals() around the run keeps holding them
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                prev_handlers[sig] = signal.getsignal(sig)
                loop.add_signal_handler(sig, self.stop, sig.name)
            except (NotImplementedError, RuntimeError, ValueError):
                prev_handlers.pop(sig, None)
        log.info("listening on %s%s", o.connect, " (daemon)" if o.daemon else "")
        sd_notify(f"READY=1\nSTATUS=listening on {o.connect}")
        self._set_phase("waiting_for_imu" if o.connect else "connecting")
        tasks = [asyncio.create_task(self._guard(c)) for c in (self._ingest(), self._estimate_loop(),
                                                               self._publish_loop(), self._watchdog())]
        try:
            await self._stop.wait()
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            for sig, prev in prev_handlers.items():
                try:
                    loop.remove_signal_handler(sig)
                    signal.signal(sig, prev if prev is not None else signal.SIG_DFL)
                except (NotImplementedError, RuntimeError, ValueError, TypeError):
                    pass
        sd_notify(f"STOPPING=1\nSTATUS=stopping ({self._stop_reason})")
        doc = self._with_counts(self._final_doc())
        if o.send:
            from drivers.publish import heartbeat, result_messages, statustext

            if self._stop_reason != "result":  # (a result that ended the run is already out)
                self._send_extras(doc)
                for m in result_messages(doc, self._time_usec(), self._next_msg_id(), self._boot_ms()):
                    self._send(m)
            if self._stop_reason in SIGNAL_EXIT:
                for m in statustext(f"ALN stopped by {self._stop_reason}", 4, self._next_msg_id()):
                    self._send(m)
            self._send(heartbeat(False))
            await asyncio.sleep(0.05)  # let the transport flush
        await self.link.close()
        self._pool.shutdown(wait=True)
        if self._tlog:
            self._tlog.close()
        if self.file is not None:
            self.file.offer(doc)
        log.info("end: %s: %s", doc["status"], doc["message"])  # (an error is the CLI's line on stderr)
        self.on_event({"event": "result", "result": doc})
        return doc

    async def _guard(self, coro):
        """A pipeline task that fails ends the run with a sentence, never silently (a dead
        publisher would leave the vehicle without heartbeats)."""
        try:
            await coro
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # a bug of ours: say which task and what
            name = getattr(coro, "__name__", "task").lstrip("_")
            self.warnings.append(f"internal error in the {name} task: {type(exc).__name__}: {exc}")
            self.stop("error")

    def _final_doc(self) -> dict:
        """The result to hand back: the latest one, or a partial one when stopped early."""
        reason = self._stop_reason
        if self.session is not None and not self.session.done and reason in SIGNAL_EXIT:
            doc = self.session.interrupt(reason)
            if self.result is not None:  # (a daemon's earlier result is the one that stands)
                return dict(self.result, interrupted=reason)
            self._remember(doc)
            return doc
        if reason == "link_lost":
            lost = self._lost_message()
            partial = None
            s = self.session
            if s is not None and not s.done and s.phase == "fine" and s.fine_elapsed_s >= self.conv.min_fine_s:
                # the stream ended after enough fine alignment: what replay of the same data
                # gives at their end (the session's own rule for a gap), not a lost link
                s.notes.append(f"{lost}: the result is from the data before it")
                doc = s.finish(reason="the end of the IMU stream")
                self._remember(doc)
                return doc
            if self.session is not None and not self.session.done and self.session.phase == "fine":
                partial = self.session.finish(reason="link lost")
            doc = self._doc("link_lost", lost, partial)
            self._remember(doc)
            return doc
        if self.result is not None:
            return dict(self.result, interrupted=reason) if reason in SIGNAL_EXIT else self.result
        status = "no_data" if self._first_imu_wall is None else "not_converged"
        if reason in SIGNAL_EXIT:
            status = "interrupted"
        why = self.warnings[-1] if reason == "error" and self.warnings else (
            f"interrupted by {reason}" if reason in SIGNAL_EXIT else f"stopped ({reason})")
        doc = self._doc(status, f"{why} before a result"
                        + ("" if self._first_imu_wall is not None else ": no IMU data had arrived"))
        if reason in SIGNAL_EXIT:
            doc["interrupted"] = reason
        return doc

    def _doc(self, status, message, partial=None):
        if partial is not None:
            return dict(partial, status=status, message=f"{message}; the estimate so far is attached")
        return result_dict(status=status, message=message, method=self.opts.session.method, aiding=[],
                           site=self.site, input_info=dict(self.input_info), warnings=self.warnings)

    def _lost_message(self):
        t = self.opts.timeout_s
        err = getattr(self.link, "last_error", None) if self.link is not None else None
        if err is not None and (self._first_imu_wall is None or self.quiet):
            return f"no IMU data on {self.opts.connect} within {t:g} s: {self._link_error_text(err)}"
        if self._first_imu_wall is None:
            who = f"vehicle {self.opts.sysid}" if self.opts.sysid else "the vehicle"
            seen = "heard" if self.vehicle else "no HEARTBEAT either"
            refused = self.link.stats.signing_refused if self.link is not None else 0
            if refused:
                return (f"no IMU data from {who} on {self.opts.connect} within {t:g} s: {refused} message(s) refused "
                        "for their signature (signed-only mode: unsigned, wrongly signed or replayed); check that the "
                        "vehicle signs with the same key")
            return (f"no IMU data from {who} on {self.opts.connect} within {t:g} s ({seen}; stream asked for by "
                    f"{self.requested or 'nothing yet'}): check the link and that the autopilot streams IMU messages")
        why = f": {self._link_error_text(err)}" if err is not None else ""
        return f"the IMU stream stopped: no data for {t:g} s on {self.opts.connect} (link lost){why}"

    def _with_counts(self, doc):
        from drivers.decode import screen_note

        doc = dict(doc)
        self._kernel_read_at = -1.0  # a result: the latest count
        a = self.assembler
        doc["input"] = dict(doc.get("input") or {}, dropped=self._dropped(), corrupt=self._corrupt(),
                            missing=int(a.missing.get(self.key, 0)), repeated=int(a.repeated.get(self.key, 0)))
        doc["warnings"] = list(doc.get("warnings") or []) + [w for w in self._link_notes()
                                                              if w not in (doc.get("warnings") or [])]
        if self._stream_low is not None:
            doc["input"]["stream_low"] = dict(self._stream_low)
        if self._vehicle_sysid is not None:
            doc["input"]["vehicle"] = {"sysid": self._vehicle_sysid, "compid": self.opts.target_compid,
                                       "others": sorted(self._others)}
        if self.key is not None:
            nf, ns = a.nonfinite.get(self.key, 0), a.saturated.get(self.key, 0)
            notes = screen_note(str(self.key), nf, ns, a.counts.get(self.key, 0) + nf + ns)
            doc["warnings"] = list(doc.get("warnings") or []) + [w for w in notes if w not in (doc.get("warnings") or [])]
        return doc

    def _remember(self, doc):
        self.result = doc
        self.results.append(doc)

    # ------------------------------------------------------------------ ingest
    async def _ingest(self):
        """Messages from the link: taken in the link's reader callback (its ``sink``), so
        a datagram costs one event-loop wake; what was queued before, and the link's end,
        come through its queue. An error in the handling ends this task as it would
        have in the loop (the reader itself must not raise)."""
        link = self.link
        failed: list = []

        def sink(t_arr, msg):
            try:
                self._on_message(t_arr, msg)
            except Exception as exc:  # noqa: BLE001 - re-raised below, in this task
                link.sink = None
                failed.append(exc)
                link.end()

        def frame_sink(*block):
            try:
                self._on_frames(*block)
            except Exception as exc:  # noqa: BLE001 - re-raised below, in this task
                link.sink = link.frame_sink = None
                failed.append(exc)
                link.end()

        link.sink = sink
        link.frame_sink = frame_sink
        try:
            async for t_arr, msg in link.messages():
                self._on_message(t_arr, msg)
        finally:
            if link.sink is sink:
                link.sink = None
            if link.frame_sink is frame_sink:
                link.frame_sink = None
        if failed:
            raise failed[0]

    def _on_message(self, t_arr, msg):
        """One message off the link (the ingest path; no awaiting)."""
        self.observer.message(t_arr, msg)
        self.ingested += 1
        if self._tlog:
            try:
                self._tlog.write(msg.get_msgbuf())
            except (OSError, ValueError):
                pass
        if self._component_message(msg):
            return
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            self._heartbeat(msg)
            return
        if mtype == "COMMAND_ACK":
            if self._heading_ack is not None and self._heading_ack.on_message(msg):
                return
            self._ack(msg)
            return
        if mtype == "PARAM_VALUE":
            if self._params is not None:
                self._params.on_message(msg)
            return
        if not self._from_vehicle(msg.get_srcSystem(), msg.get_srcComponent()):
            return
        try:
            key = self.assembler.add(msg)
        except (ValueError, TypeError, OverflowError):
            self.input_info["corrupt"] += 1
            return
        if key is None:
            return
        if self.key is None or key == self.key:
            self._last_imu_wall = t_arr
            if self._first_imu_wall is None:
                self._first_imu_wall = t_arr
            if key == self.key:
                self.rate.add(t_arr)

    def _on_frames(self, name, sysid, compid, times, rec, frames) -> bool:
        """Consecutive IMU frames of one message and sender (unsigned, CRC checked) as
        one block, :meth:`_on_message` for each of them in one go. A block with samples
        that path would ignore, or of several IMU instances, goes message by message
        (False)."""
        from drivers.decode import StreamKey, decode_records

        t, w, a, m, inst, use = decode_records(name, rec)
        if not use.all() or bool((inst != inst[0]).any()):
            from drivers.fastdecode import decode_imu

            for t_arr, fr in zip(times, frames):
                self._on_message(t_arr, decode_imu(bytearray(fr)))
            return False
        self.ingested += len(times)
        if self._tlog:
            try:
                for fr in frames:
                    self._tlog.write(fr)
            except (OSError, ValueError):
                pass
        self.observer.frames(name, times, rec)
        if not self._from_vehicle(sysid, compid):
            return True
        key = self.assembler.add_block(StreamKey(sysid, compid, name, int(inst[0])), t, w, a, m)
        if self.key is None or key == self.key:
            self._last_imu_wall = times[-1]
            if self._first_imu_wall is None:
                self._first_imu_wall = times[0]
            if key == self.key:
                self.rate.add_many(times)
        return True

    def _heartbeat(self, msg):
        from drivers.component import is_autopilot, is_mavlink1

        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if not is_autopilot(msg, self.opts.target_compid):  # a ground station, a peripheral, another aligner
            return
        name = AUTOPILOTS.get(msg.autopilot, f"autopilot {msg.autopilot}")
        if self._vehicle_sysid is None and (not self.opts.sysid or self.opts.sysid == sysid):
            self._choose_vehicle(sysid)
        if sysid != self._vehicle_sysid:
            self._others[sysid] = name  # heard, not aligned
            return
        v = self.vehicle.setdefault(sysid, {"compid": compid})
        v["autopilot"] = name
        v["armed"] = bool(msg.base_mode & 128)
        self._vehicle_v1 = is_mavlink1(msg) and self.opts.key is None  # (signing needs MAVLink 2)
        if self._last_request_wall is None and self.opts.send:
            self._request(sysid, compid)

    def _target(self):
        if self.key is not None:
            return self.key.sysid, self.key.compid
        if self.opts.sysid and self.opts.sysid in self.vehicle:
            return self.opts.sysid, self.vehicle[self.opts.sysid]["compid"]
        if self.vehicle:
            sysid = next(iter(self.vehicle))
            return sysid, self.vehicle[sysid]["compid"]
        return (self.opts.sysid or 1), 1

    def _request(self, sysid=None, compid=None):
        """Ask for the stream: SET_MESSAGE_INTERVAL; its COMMAND_ACK decides on the
        REQUEST_DATA_STREAM fallback (and no answer within a second too)."""
        from drivers.request import set_message_interval

        if not self.opts.send:
            return
        if sysid is None:
            sysid, compid = self._target()
        from drivers.decode import IMU_MESSAGES

        msg = self.opts.message if self.opts.message in IMU_MESSAGES else None
        msg = msg or (self.key.message if self.key is not None else "HIGHRES_IMU")
        self._send(set_message_interval(sysid, compid, msg, self.opts.imu_rate_hz))
        self._rate_t = np.empty(0)  # the rate is judged on what comes after this request
        self._last_request_wall = time.monotonic()
        self._pending_ack = (sysid, compid, self._last_request_wall)
        self.requested = f"SET_MESSAGE_INTERVAL {msg} {self.opts.imu_rate_hz:g} Hz"

    def _ack(self, msg):
        from drivers.links import mavlink2 as mv
        from drivers.request import request_data_stream

        if msg.command != mv.MAV_CMD_SET_MESSAGE_INTERVAL or getattr(self, "_pending_ack", None) is None:
            return
        sysid, compid, _ = self._pending_ack
        self._pending_ack = None
        if msg.result == mv.MAV_RESULT_ACCEPTED:
            self.requested += " (accepted)"
        else:
            self._send(request_data_stream(sysid, compid, self.opts.imu_rate_hz))
            self.requested = f"REQUEST_DATA_STREAM RAW_SENSORS {self.opts.imu_rate_hz:g} Hz (interval refused)"

    # ------------------------------------------------------------------ estimator
    def _choose(self):
        if self.key is not None or self._first_imu_wall is None:
            return
        if time.monotonic() - self._first_imu_wall < self.opts.choose_after_s:
            return
        msg = self.opts.message if self.opts.message else None
        key = self._best_stream(msg)
        if key is None:
            return
        self.key = key
        self.input_info.update(message=key.message, stream=str(key))
        ap = self.vehicle.get(key.sysid, {}).get("autopilot")
        if ap:
            self.input_info["autopilot"] = ap
            self.warnings.append(f"{ap} already calibrates its IMU: the biases are the residuals on top of the "
                                 "autopilot's own calibration")
        for other in self.assembler.counts:
            if other != key:
                self.assembler.take(other)  # not kept: only the chosen stream is aligned
        self._reboots_seen = self.assembler.reboots.get(key, 0)
        self._new_session()

    def _aiding(self, batch) -> Aiding:
        o = self.opts
        return aiding_for(self.site, batch, o.aiding, o.reference_rpy_deg, o.reference_sigma_deg)

    def _new_session(self):
        self.session = None  # made on the next batch (the aiding depends on what it holds)
        self.hist_heading, self.hist_level = [], []

    async def _estimate_loop(self):
        loop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(self.opts.estimate_every_s)
            if self.link is not None:
                # what has arrived, without waiting for the link's hand-over or its reader's round
                self.link.drain(kernel=True)
            self._choose()
            if self.key is None:
                continue
            reboots = self.assembler.reboots.get(self.key, 0)
            if reboots != self._reboots_seen:
                self._reboots_seen = reboots
                self.warnings.append(self.observer.reboot()
                                     or "the vehicle rebooted (its clock went back): alignment restarted")
                self.on_event({"event": "reboot", "stream": str(self.key)})
                self._new_session()
                self._monitor = None
                # the input block describes the data after the reboot (its clock restarted)
                self._t0_vehicle = None
                self.input_info["samples"] = 0
                self._realign = self.opts.daemon  # (a daemon aligns again after a reboot)
                self._request()  # a reboot forgets SET_MESSAGE_INTERVAL: ask for our rate again
            batch = self.assembler.take(self.key)
            if batch is None or len(batch) == 0:
                continue
            if self.quiet:
                self._daemon_back()
            self._count(batch)
            if self.observer.batch(batch):
                continue
            self._keep_stream(batch)
            if (self.result is not None and (self.session is None or self.session.done)
                    and not self._realign and not self._restart_asked):
                if not self.opts.daemon:
                    continue
                self._watch(batch)
                continue
            if self.session is None or (self._realign and self.session.done):
                self._realign = False
                self.session = Session(self.site, self.sensor, self._aiding(batch), self.opts.session, self.conv,
                                       input_info=self.input_info, notes=list(self.warnings))
                self._restart_asked = False
                self._set_phase("waiting_for_rest")  # data: now the rest detector's verdict
            # at most a second of vehicle time per step, so every phase shows (a backlog
            # after the stream choice, or a vehicle at 20x real time, comes in bigger batches)
            step = max(1, int(round(batch.rate_hz or 100.0)))
            for i0 in range(0, len(batch), step):
                self._busy = True
                try:
                    doc = await loop.run_in_executor(self._pool, self._feed, self.session, batch[i0:i0 + step])
                finally:
                    self._busy = False
                self._track()
                if doc is not None:
                    self._on_result(doc)
                    if self.opts.daemon and i0 + step < len(batch):
                        self._watch(batch[i0 + step:])
                    break

    def _feed(self, session, batch):
        """The estimator's worker thread: the session's step, shown to the observer."""
        c0 = time.thread_time()
        doc = session.feed(batch)
        self.observer.fed(batch, doc, time.thread_time() - c0)
        return doc

    def _count(self, batch):
        info = self.input_info
        info["samples"] += len(batch)
        if self._t0_vehicle is None:
            self._t0_vehicle = float(batch.t[0])
        info["duration_s"] = round(float(batch.t[-1]) - self._t0_vehicle, 3)
        if info["duration_s"] > 0:
            info["rate_hz"] = round((info["samples"] - 1) / info["duration_s"], 3)


    def _track(self):
        s = self.session
        if s is None:
            return
        self._set_phase(s.phase if not s.done else "result")
        d = s.doc
        if d and d.get("attitude") and s.history:
            t = s.fine_elapsed_s
            sig = d["attitude"]["sigma_deg"]
            if sig[2] is not None and d["attitude"]["yaw_deg"] is not None:
                self.hist_heading.append((t, sig[2]))
            if sig[0] is not None:
                self.hist_level.append((t, max(sig[0], sig[1])))
            del self.hist_heading[:-300], self.hist_level[:-300]

    def _on_result(self, doc):
        doc = self._with_counts(doc)
        self._remember(doc)
        if self.opts.daemon:
            if self.file is not None and self.file.offer(doc):
                log.info("wrote %s: %s", self.file.path, doc["status"])
            log.log(logging.INFO if doc["status"] == "aligned" else logging.WARNING, "result %d: %s",
                    len(self.results), doc["message"] if doc["message"].startswith(doc["status"].replace("_", " "))
                    else f"{doc['status']}: {doc['message']}")
        self._set_phase("result")
        self._publish_result(doc)
        self._finish_command(doc)
        if (self.opts.write_params or self.opts.write_heading) and self._after_result_task is None:
            # opt-in: the gyro offsets and the heading, after this first result only
            self._after_result_task = asyncio.create_task(self._after_result(doc))
            if not self.opts.daemon:
                self._after_result_task.add_done_callback(lambda _t: self.stop("result"))
        if self.opts.daemon:
            self._monitor = None
            self._monitor_moved = False
            self._set_phase("monitoring")
        elif self._after_result_task is None or self._after_result_task.done():
            self.stop("result")

    async def _after_result(self, doc):
        if self.opts.write_params:
            await self._write_params(doc)
        if self.opts.write_heading:
            await self._write_heading(doc)

    async def _write_heading(self, doc):
        """Hand the aligned heading to the autopilot's compass calibration (opt-in,
        drivers/heading.py); the report goes into the result as ``heading_write``."""
        from drivers.heading import MAV_CMD_FIXED_MAG_CAL_YAW, AckWaiter, HeadingError, write_heading

        target = self._target()
        self._heading_ack = AckWaiter(MAV_CMD_FIXED_MAG_CAL_YAW, source=target)
        moving = bool(self.session is not None and self.session.moving)
        try:
            rep = await write_heading(self._send, self._heading_ack, target, doc, self.opts.heading_max_sigma_deg,
                                      moving=moving, dry_run=self.opts.dry_run)
        except HeadingError as exc:
            rep = {"command": MAV_CMD_FIXED_MAG_CAL_YAW, "error": str(exc), "result": None}
        finally:
            self._heading_ack = None
        doc["heading_write"] = rep
        if rep.get("error"):
            doc["warnings"].append(f"heading not handed to the autopilot: {rep['error']}")
        self.on_event({"event": "heading_write", "heading_write": rep})

    async def _write_params(self, doc):
        """Read the current offsets, show the plan, write (unless dry run) and confirm by
        the echo; the report goes into the result as ``params``."""
        from drivers.params import ParamClient, ParamError, write_gyro_offsets

        sysid, compid = self._target()
        autopilot = self.vehicle.get(sysid, {}).get("autopilot")
        self._params = ParamClient(self._send, sysid, compid)
        try:
            if doc["status"] != "aligned":
                raise ParamError(f"the result is {doc['status']}, not aligned: no parameter is written")
            rep = await write_gyro_offsets(self._params, doc, autopilot, dry_run=self.opts.dry_run)
        except ParamError as exc:
            rep = {"error": str(exc), "written": []}
        finally:
            self._params = None
        doc["params"] = rep
        for w in rep.get("warnings", []):
            doc["warnings"].append(w)
        self.on_event({"event": "params", "params": rep})

    def _watch(self, batch):
        """Daemon: after a result, notice motion, and align again once the vehicle rests."""
        if self._monitor is None:
            s = self.sensor
            rate = batch.rate_hz or self.input_info.get("rate_hz") or 100.0
            self._monitor = RestDetector(s.rest_window, s.rest_max_rotation, s.rest_max_accel_change,
                                         s.gyro_sample_sigma(rate), s.accel_sample_sigma(rate))
        self._monitor.feed(batch.t, batch.gyro, batch.accel)
        m = self._monitor
        del m.history_t[:-10], m.history_rest[:-10]  # bounded: only the latest verdicts matter here
        if m.moving and not self._monitor_moved:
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

    # ------------------------------------------------------------------ watchdog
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
            if (self.opts.send and self._last_request_wall is not None and silent > self.opts.rerequest_after_s
                    and now - self._last_request_wall > self.opts.rerequest_after_s):
                self._request()  # asked again when the stream goes silent
            if (self._last_request_wall is not None and getattr(self, "_pending_ack", None) is not None
                    and now - self._last_request_wall > 1.0):
                from drivers.request import request_data_stream

                sysid, compid, _ = self._pending_ack
                self._pending_ack = None
                self._send(request_data_stream(sysid, compid, self.opts.imu_rate_hz))
                self.requested = f"REQUEST_DATA_STREAM RAW_SENSORS {self.opts.imu_rate_hz:g} Hz (no answer to the interval)"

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
            ses.notes.append(f"{lost}: the result is from the data before it")
            self._on_result(ses.finish(reason="the end of the IMU stream"))
        sd_notify("STATUS=waiting for the vehicle (link quiet)")
        if self.file is not None:
            self.file.mark_stale()
        if self.result is not None:
            self.result = dict(self.result, stale=True)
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

    # ------------------------------------------------------------------ publish
    def _send(self, msg, mavlink1: bool | None = None):
        """Send one message: MAVLink 1 to a MAVLink 1 vehicle (``mavlink1`` None) or when
        answering a MAVLink 1 request (``mavlink1`` True); ids above 255 always MAVLink 2."""
        if not self.opts.send or self.link is None:
            return
        if self.opts.only_send is not None and msg.get_type() not in self.opts.only_send:
            return
        from drivers.publish import FORBIDDEN

        if msg.get_type() in FORBIDDEN:  # never: autopilots fuse these as navigation input
            raise AssertionError(f"refusing to send {msg.get_type()}")
        v1 = self._vehicle_v1 if mavlink1 is None else mavlink1
        try:
            buf = msg.pack(self.link.mav, force_mavlink1=bool(v1 and msg.id < 256))
            self.link.mav.seq = (self.link.mav.seq + 1) % 256
            self.link.send_bytes(buf)
        except (OSError, struct.error):
            return
        if self._tlog:
            self._tlog.write(buf)

    def _next_msg_id(self):
        self._msg_seq += 1
        return self._msg_seq

    def _time_usec(self):
        s = self.session
        t = s.t_last if s is not None and s.t_last is not None else time.monotonic() - self._start_wall
        return int(max(t, 0.0) * 1e6)

    def _set_phase(self, phase):
        if phase == self.phase:
            return
        self.phase = phase
        from drivers.publish import statustext

        t = self.session.t_last if self.session is not None else None
        self.on_event({"event": "phase", "phase": phase, "t_vehicle": t, "wall_s": round(time.monotonic() - self._start_wall, 3)})
        if phase not in ("result",):
            text = {"waiting_for_imu": "ALN waiting for IMU data", "waiting_for_rest": "ALN waiting for rest",
                    "coarse": "ALN coarse alignment", "fine": "ALN fine alignment",
                    "monitoring": "ALN monitoring"}.get(phase, f"ALN {phase}")
            for m in statustext(text, 6, self._next_msg_id()):  # MAV_SEVERITY_INFO
                self._send(m)
        # the phase value itself goes out now, not at the next 1 Hz status: a phase shorter
        # than a second (a fast convergence, a replayed backlog) is still seen by a monitor
        # (with a heartbeat first: its system state follows the phase, and a monitor that
        # has not heard one yet does not know this component is an aligner)
        from drivers.publish import phase_value

        self._send(self._own_heartbeat())
        if phase in PHASES:
            self._send(phase_value(phase, self._boot_ms()))

    def _own_heartbeat(self):
        from drivers.publish import heartbeat

        return heartbeat(self.phase not in ("result", "monitoring"))  # CALIBRATING while aligning

    def _publish_result(self, doc):
        from drivers.publish import result_messages

        # the heading source and ETA before the result's STATUSTEXT: a monitor may stop at
        # that text, and the 1 Hz status may still carry an earlier phase's source
        self._send_extras(doc)
        for m in result_messages(doc, self._time_usec(), self._next_msg_id(), self._boot_ms()):
            self._send(m)
        self._published = doc
        if self.opts.daemon:
            self.on_event({"event": "result", "result": doc, "final": False})

    def _live_doc(self):
        if self.session is not None and not self.session.done and self.session.doc is not None:
            return self.session.doc
        return self.result

    async def _publish_loop(self):
        from drivers.links import mavlink2 as mv
        from drivers.publish import attitude_cov, bias_vectors, named_values

        comp = self.component
        att, dbg, nvf = (mv.MAVLINK_MSG_ID_ATTITUDE_QUATERNION_COV, mv.MAVLINK_MSG_ID_DEBUG_VECT,
                         mv.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT)
        next_att = next_1hz = next_ui = next_dbg = next_nvf = time.monotonic()
        while True:
            now = time.monotonic()
            doc = self._live_doc()
            if now >= next_1hz:
                next_1hz = now + 1.0
                self._send(self._own_heartbeat())
                if comp.pending is not None:  # a restart under way: IN_PROGRESS with its progress
                    v1 = comp.pending.mavlink1
                    self._send(comp.progress(100.0 * self._progress()), mavlink1=v1)
                self.on_event({"event": "status", **self._status_line()})
            # each message at its interval (MAV_CMD_SET_MESSAGE_INTERVAL; None: off)
            iv = comp.interval(dbg)
            if iv is not None and now >= next_dbg:
                next_dbg = now + iv
                for m in bias_vectors(doc, self._time_usec()) if doc is not None else []:
                    self._send(m)
            iv = comp.interval(nvf)
            if iv is not None and now >= next_nvf:
                next_nvf = now + iv
                for m in named_values(doc or {}, self.phase, self._progress(), self._boot_ms()):
                    self._send(m)
                self._send_extras(doc)
                self._send_warnings(doc)
                self.on_event({"event": "status", **self._status_line()})
            iv = comp.interval(att)
            if iv is not None and now >= next_att and doc is not None:
                next_att = now + iv
                m = attitude_cov(doc, self._time_usec())
                if m is not None:
                    self._send(m)
            if now >= next_ui:
                next_ui = now + 0.1
                self.on_status(self.status())
            # a wake when something is due, not a poll (each wake of the loop costs CPU)
            dues = [next_1hz, next_ui] + [d for d, k in ((next_att, att), (next_dbg, dbg), (next_nvf, nvf))
                                          if comp.interval(k) is not None and d > now]
            await asyncio.sleep(min(0.1, max(0.005, min(dues) - time.monotonic())))

    def _send_extras(self, doc):
        """NAMED_VALUE_FLOATs the monitor needs beyond drivers.publish: heading source, ETA."""
        from drivers.links import mavlink2 as mv

        tb = self._boot_ms()
        src = (doc or {}).get("attitude") or {}
        hs = HEADING_SOURCES.index(src.get("heading_source", "none")) if src else 0
        self._send(mv.MAVLink_named_value_float_message(tb, b"ALN_HSRC", float(hs)))
        eta = self.session.eta_s if self.session is not None and not self.session.done else None
        self._send(mv.MAVLink_named_value_float_message(tb, b"ALN_ETA", float("nan") if eta is None else float(eta)))
        weta, imu = self._wall_eta(eta), self.input_info.get("rate_hz")
        self._send(mv.MAVLink_named_value_float_message(tb, b"ALN_ETAW", float("nan") if weta is None else weta))
        self._send(mv.MAVLink_named_value_float_message(tb, b"ALN_IMUHZ", float("nan") if not imu else float(imu)))

    def _wall_eta(self, eta_s):
        """``eta_s`` (vehicle s) in wall seconds, at the vehicle's pace so far: its clock's
        seconds per wall second of arrival (a SITL at 10x: a tenth)."""
        vs, t0, t1 = self.input_info.get("duration_s"), self._first_imu_wall, self._last_imu_wall
        if eta_s is None or not vs or t0 is None or t1 is None or t1 - t0 < 1.0:
            return None
        return float(eta_s) * (t1 - t0) / vs

    def _send_warnings(self, doc):
        """Each warning once as a STATUSTEXT "ALN ! ..." (MAV_SEVERITY_WARNING): a monitor
        shows them as the aligner's."""
        from drivers.publish import statustext

        sent = self.__dict__.setdefault("_warned", set())
        for w in list(self.warnings) + list((doc or {}).get("warnings") or []):
            if w not in sent:
                sent.add(w)
                for m in statustext(f"ALN ! {w}", 4, self._next_msg_id()):
                    self._send(m)

    def _progress(self):
        if self.phase in ("result", "monitoring"):
            return 1.0
        return self.session.progress if self.session is not None else 0.0

    def _dropped(self):
        """Overload drops (the queue to the decoder), stream repeats, and datagrams the
        kernel dropped (UDP on Linux)."""
        d = self.link.dropped if self.link is not None else 0
        now = time.monotonic()
        if self.link is not None and now - self._kernel_read_at >= 0.5:  # a /proc read: not at every call
            self._kernel_read_at = now
            k = self.link.kernel_drops()
            if k is not None:
                self.kernel_dropped = k
        return int(d + sum(self.assembler.dropped.values()) + self.kernel_dropped)

    def _corrupt(self):
        return int((self.link.stats.corrupt if self.link is not None else 0) + self.input_info.get("corrupt", 0))

    def _status_line(self):
        s = self.session
        d = self._live_doc() or {}
        a = d.get("attitude") or {}
        return {
            "phase": self.phase,
            "progress": round(self._progress(), 3),
            "eta_s": None if s is None or s.eta_s is None or s.done else round(s.eta_s, 1),
            "t_vehicle": None if s is None or s.t_last is None else round(s.t_last, 3),
            "rate_hz": round(self.rate.rate_hz, 1),
            "samples": self.input_info["samples"],
            "dropped": self._dropped(),
            "corrupt": self._corrupt(),
            "moving": bool(s.moving) if s is not None else False,
            "attitude": {k: a.get(k) for k in ("roll_deg", "pitch_deg", "yaw_deg", "sigma_deg", "heading_source")} if a else None,
            "results": len(self.results),
        }

    def status(self) -> Status:
        """What the dashboard shows."""
        s = self.session
        sysid = self.key.sysid if self.key is not None else (next(iter(self.vehicle)) if self.vehicle else None)
        v = self.vehicle.get(sysid, {}) if sysid is not None else {}
        since = None if self._last_imu_wall is None else time.monotonic() - self._last_imu_wall
        link = LinkView(endpoint=self.opts.connect, sysid=sysid, compid=v.get("compid"), autopilot=v.get("autopilot"),
                        message=self.key.message if self.key is not None else None, rate_hz=self.rate.rate_hz,
                        imu_rate_hz=self.input_info.get("rate_hz"),
                        dropped=self._dropped(), corrupt=self._corrupt(), since_last_s=since, requested=self.requested)
        rest = 0.0
        if s is not None and s.aligner.detector is not None:
            d = s.aligner.detector
            if not d.moving:
                t0 = d.events[-1].t_end if d.events and d.events[-1].t_end is not None else s.aligner.t_first
                rest = (s.t_last - t0) if (t0 is not None and s.t_last is not None) else 0.0
        warnings = list(self.warnings)
        doc = self._live_doc()
        if doc:
            warnings += [w for w in doc.get("warnings", []) if w not in warnings]
        eta = None if s is None or s.done else s.eta_s
        return Status(phase=self.phase, progress=self._progress(), eta_s=eta, eta_wall_s=self._wall_eta(eta),
                      t_vehicle=None if s is None else s.t_last,
                      moving=bool(s.moving) if s is not None else False, rest_s=max(rest, 0.0),
                      method=self.opts.session.method, doc=doc, heading_sigma_hist=list(self.hist_heading),
                      level_sigma_hist=list(self.hist_level), warnings=warnings, link=link,
                      alignments=len(self.results), final_status=self.result["status"] if self.result else None)

    # ------------------------------------------------------------------ component (docs/mavlink.md)
    STREAM_WINDOW_S = 2.0  # vehicle seconds the stream's rate is measured over
    STREAM_LOW = 0.8  # below this fraction of the rate asked for, the stream is low
    STREAM_ASKS = 3  # requests again before a low stream is warned about

    def _init_component(self):
        """The aligner's MAVLink component (:mod:`drivers.component`): its parameters,
        the intervals of what it publishes, and the state of the vehicle choice and of
        the stream watch."""
        from drivers.component import Component, Param, ParamTable
        from drivers.links import mavlink2 as mv

        from .. import __version__
        from ..fine import METHODS

        o = self.opts
        so = o.session
        self._vehicle_sysid: int | None = None  # the vehicle aligned (chosen by its first autopilot heartbeat)
        self._vehicle_v1 = False  # it speaks MAVLink 1: so do we
        self._others: dict = {}  # sysid -> autopilot: other vehicles heard, not aligned
        self._restart_asked = False
        self._rate_t = np.empty(0)  # vehicle times (s) of the chosen stream's latest samples
        self._stream_asks = 0  # requests again since the rate went low
        self._stream_low: dict | None = None  # the structured note of a stream below the rate asked
        self._stream_notes: list = []
        params = ParamTable([
            Param("ALN_METHOD", float(METHODS.index(so.method)), "fine method: 0 proposed, 1 conventional",
                  settable=True, valid=lambda v: v in range(len(METHODS))),
            Param("ALN_FINE_MAX_S", float(so.fine_s or 0.0), "limit on fine alignment, s (0: the sensor profile's)",
                  settable=True, valid=lambda v: v == 0 or 1.0 <= v <= 86400.0),
            Param("ALN_EARLY_STOP", float(bool(so.early_stop)), "stop at convergence: 1 yes, 0 run to the limit",
                  settable=True, valid=lambda v: v in (0.0, 1.0)),
            Param("ALN_COARSE_S", float(so.coarse_s), "coarse alignment, s (read-only)"),
            Param("ALN_IMU_RATE", float(o.imu_rate_hz), "IMU rate asked for, Hz (read-only)"),
            Param("ALN_TGT_SYSID", float(o.sysid or 0), "vehicle system id (0: the first autopilot heard; read-only)"),
            Param("ALN_TGT_COMPID", float(o.target_compid), "vehicle autopilot component (read-only)"),
            Param("ALN_TIMEOUT_S", float(o.timeout_s), "silence before link_lost, s (read-only)"),
            Param("ALN_DAEMON", float(bool(o.daemon)), "align again after motion: 1 yes (read-only)"),
        ], on_set=self._param_set)
        intervals = {mv.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
                     mv.MAVLINK_MSG_ID_ATTITUDE_QUATERNION_COV: 1.0 / o.attitude_rate_hz if o.attitude_rate_hz > 0 else None,
                     mv.MAVLINK_MSG_ID_DEBUG_VECT: 1.0, mv.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: 1.0}
        self.component = Component(self.compid, o.sysid or 1, params, intervals, __version__,
                                   control=self._control, provide=self._provide)

    def _component_message(self, msg) -> bool:
        """The component's hook on the ingest path: answers what is addressed to it (in
        the requester's MAVLink version); True when the message was for it."""
        from drivers.component import is_mavlink1

        replies = self.component.handle(msg)
        if replies is None:
            return False
        v1 = is_mavlink1(msg) and self.opts.key is None
        for m in replies:
            self._send(m, mavlink1=v1)
        return True

    def _param_set(self, name, value):
        """A parameter set from the ground: it applies from the next alignment (the
        running one keeps its settings)."""
        from ..fine import METHODS

        so = self.opts.session
        if name == "ALN_METHOD":
            so = replace(so, method=METHODS[int(value)])
        elif name == "ALN_FINE_MAX_S":
            so = replace(so, fine_s=None if value == 0 else float(value))
        elif name == "ALN_EARLY_STOP":
            so = replace(so, early_stop=bool(value))
        self.opts = replace(self.opts, session=so)
        self.on_event({"event": "param", "name": name, "value": value})

    def _control(self, action) -> int:
        """The operator's commands: ``restart`` (IN_PROGRESS; the final answer with the
        result) and ``stop`` (the run ends with the partial result, as the dashboard's q)."""
        from drivers.component import ACCEPTED, IN_PROGRESS

        if action == "restart":
            if self.component.pending is not None:
                # a second restart supersedes the first: its answer is CANCELLED
                from drivers.component import CANCELLED

                pend = self.component.pending
                self._send(self.component.finish(CANCELLED), mavlink1=pend.mavlink1)
            self.restart()
            self._restart_asked = True
            self.on_event({"event": "command", "command": "restart"})
            return IN_PROGRESS
        self.on_event({"event": "command", "command": "stop"})
        self.stop("operator")
        return ACCEPTED

    def _finish_command(self, doc):
        """The final COMMAND_ACK of an operator's restart: ACCEPTED when aligned, else FAILED."""
        from drivers.component import ACCEPTED, FAILED

        pend = self.component.pending
        if pend is not None:
            self._send(self.component.finish(ACCEPTED if doc["status"] == "aligned" else FAILED), mavlink1=pend.mavlink1)

    def _provide(self, message_id):
        """MAV_CMD_REQUEST_MESSAGE for one of our messages: what to send now ([] when
        there is no estimate yet), None for a message we do not publish."""
        from drivers.links import mavlink2 as mv
        from drivers.publish import attitude_cov, bias_vectors, named_values, result_statustext

        doc = self._live_doc()
        if message_id == mv.MAVLINK_MSG_ID_HEARTBEAT:
            return [self._own_heartbeat()]
        if message_id == mv.MAVLINK_MSG_ID_ATTITUDE_QUATERNION_COV:
            m = attitude_cov(doc, self._time_usec()) if doc else None
            return [] if m is None else [m]
        if message_id == mv.MAVLINK_MSG_ID_DEBUG_VECT:
            return bias_vectors(doc, self._time_usec()) if doc else []
        if message_id == mv.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
            return named_values(doc or {}, self.phase, self._progress(), self._boot_ms())
        if message_id == mv.MAVLINK_MSG_ID_STATUSTEXT:
            return result_statustext(self.result, self._next_msg_id()) if self.result else []
        return None

    def _choose_vehicle(self, sysid):
        """Align ``sysid``: we speak as a component of its system from now on."""
        self._vehicle_sysid = sysid
        self.component.sysid = sysid
        if self.link is not None:
            self.link.mav.srcSystem = sysid

    def _from_vehicle(self, sysid, compid, choosing=False) -> bool:
        """Whether an IMU message is to be kept: once a stream is chosen (or when
        ``choosing`` it), only the aligned vehicle's autopilot's; before, any (or the
        system asked for)."""
        if self._vehicle_sysid is not None and (choosing or self.key is not None):
            return sysid == self._vehicle_sysid and compid == self.opts.target_compid
        return not self.opts.sysid or sysid == self.opts.sysid

    def _best_stream(self, message):
        """The stream to align: the vehicle's autopilot's, the preferred message."""
        from drivers.decode import PREFERENCE

        a = self.assembler
        keys = [k for k in a.counts if self._from_vehicle(k.sysid, k.compid, choosing=True)
                and (message is None or k.message == message)]
        return min(keys, key=lambda k: (PREFERENCE.get(k.message, 0), -a.counts[k])) if keys else None

    def _boot_ms(self) -> int:
        """Our own clock for ``time_boot_ms``: milliseconds since the run started (monotonic)."""
        return int((time.monotonic() - self._start_wall) * 1000)

    def _link_notes(self) -> list:
        """Warnings about the link: other vehicles heard, the stream's rate."""
        out = list(self._stream_notes)
        if self._others and self._vehicle_sysid is not None:
            heard = ", ".join(f"system {k} ({v})" for k, v in sorted(self._others.items()))
            out.append(f"other vehicles on the link were heard and not aligned: {heard}; aligned system "
                       f"{self._vehicle_sysid} (--sysid chooses)")
        return out

    def _keep_stream(self, batch):
        """The chosen stream's rate by the vehicle's clock over the last
        ``STREAM_WINDOW_S``: below ``STREAM_LOW`` of the rate asked for (another request
        overrode ours), ask again, up to ``STREAM_ASKS`` times; still low: a warning and
        ``input.stream_low``; back up after a request: a warning that says so."""
        o = self.opts
        if not o.send or self._last_request_wall is None or len(batch) == 0:
            return
        t = np.concatenate([self._rate_t, np.asarray(batch.t, float)])
        self._rate_t = t = t[t >= t[-1] - self.STREAM_WINDOW_S]
        span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
        if span < 0.9 * self.STREAM_WINDOW_S:
            return
        rate = (len(t) - 1) / span
        low = rate < self.STREAM_LOW * o.imu_rate_hz
        if not low:
            if self._stream_asks and self._stream_low is None:
                self._stream_notes.append(
                    f"the IMU stream fell below {self.STREAM_LOW * o.imu_rate_hz:g} Hz (another request?) and came back "
                    f"to {rate:.1f} Hz after asking again {self._stream_asks} time(s)")
            self._stream_asks = 0
            return
        if self._stream_low is not None:
            self._stream_low["measured_hz"] = round(min(rate, self._stream_low["measured_hz"]), 3)
            return
        if self._stream_asks < self.STREAM_ASKS:
            self._stream_asks += 1
            self.on_event({"event": "stream_low", "rate_hz": round(rate, 3), "asked_hz": o.imu_rate_hz,
                           "t_vehicle": float(t[-1]), "ask": self._stream_asks})
            self._request()
            return
        self._stream_low = {"asked_hz": o.imu_rate_hz, "measured_hz": round(rate, 3), "since_t": round(float(t[0]), 3),
                            "asks": self._stream_asks}
        self._stream_notes.append(
            f"the IMU stream stayed at {rate:.1f} Hz, below the {o.imu_rate_hz:g} Hz asked for, after asking again "
            f"{self._stream_asks} times (from vehicle time {float(t[0]):.1f} s): another request overrides ours; "
            "the estimate is from the slower stream")
        self.warnings.append(self._stream_notes[-1])


def _plain_line(ev) -> str | None:
    """An event as one line of plain text (no TTY for the dashboard), or None."""
    kind = ev.get("event")
    if kind == "phase":
        from .status import PHASE_LABEL

        t = ev.get("t_vehicle")
        return f"{PHASE_LABEL.get(ev['phase'], ev['phase'])}" + (f" (vehicle t = {t:.1f} s)" if t is not None else "")
    if kind == "link":
        return "link quiet: waiting for the vehicle" if ev["state"] == "quiet" else "IMU data again"
    if kind == "reboot":
        return "the vehicle rebooted: aligning again"
    if kind == "motion":
        return f"the vehicle moved (vehicle t = {ev['t']:.1f} s)"
    if kind == "result" and ev.get("final") is False:
        r = ev["result"]
        return f"result: {r['status']}: {r['message']}"
    return None


def run_live(opts: RunOptions, site, sensor, convergence=None, headless=False, json_out=None, console=None,
             companion=None, plain=False):
    """Run the service to its end in this thread (the CLI's entry); returns ``(result,
    LiveAligner, companion's return)``. ``companion``: something with ``async run()`` and
    ``stop()`` to run beside it in the same loop (the demo's emulated vehicle). ``plain``:
    no dashboard, a plain line per phase change on stdout (no terminal to draw on)."""

    def emit(ev):
        if headless:
            sys.stdout.write(json.dumps(ev, default=_json_default) + "\n")
            sys.stdout.flush()
        elif plain:
            line = _plain_line(ev)
            if line:
                print(line, flush=True)

    dash = keys = None
    if not headless and not plain:
        from .dashboard import Dashboard, KeyReader

        dash = Dashboard(console)
        keys = KeyReader()

    if json_out:
        opts = replace(opts, json_out=str(json_out))

    async def main():
        live = LiveAligner(opts, site, sensor, convergence, on_status=None, on_event=emit)
        if dash is not None:
            def show(st):
                k = keys.read_keys()
                for _ in range(k.count("w")):
                    dash.key_w([st])
                dash.update([st])
                if "q" in k:
                    live.stop("quit")
                if "r" in k:
                    live.restart()

            live.on_status = show
        ctask = asyncio.create_task(companion.run()) if companion is not None else None
        try:
            doc = await live.run()
        finally:
            if ctask is not None:
                companion.stop()
        other = (await asyncio.gather(ctask, return_exceptions=True))[0] if ctask is not None else None
        return doc, live, other

    if dash is not None:
        dash.start()
        keys.start()
    try:
        with hold_signals():  # (the run's own handlers while it runs; held after, till the result is out)
            return asyncio.run(main())
    finally:
        if dash is not None:
            keys.stop()
            dash.stop()


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return str(x)


def exit_code(doc, live) -> int:
    """The run's exit code (:mod:`aligner.service.exits`): the result's, or the signal's
    when a signal ended the run."""
    return exit_for(doc["status"], live._stop_reason)


__all__ = ["RunOptions", "LiveObserver", "LiveAligner", "run_live", "exit_code", "replace"]
