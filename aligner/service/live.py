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
  change, with the result and for the guided turn (:mod:`.guidance`: the ``guidance``
  events); the dashboard or JSON lines; the raw tlog.

Phases: connecting -> waiting_for_imu (stream requested) -> waiting_for_rest -> coarse
-> fine -> result -> (daemon) monitoring.

The parts live beside this module: ingest.py, stream_request.py, publisher.py, daemon.py
(the watch, the result file, systemd) and live_component.py.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import json
import logging
import signal
import struct
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from ..errors import AlignerError
from ..fine import Aiding
from ..motion import RestDetector
from ..record import AlignmentRecord, Note, Status
from .convergence import Convergence
from .daemon import DaemonWatchMixin, ResultFile, json_default, sd_notify
from .exits import SIGNAL_EXIT, exit_for
from .ingest import IngestMixin
from .live_component import ComponentMixin
from .publisher import PublisherMixin
from .result import result_document
from .session import Session, SessionOptions, aiding_for
from .status import sigma_points
from .stream_request import StreamRequestMixin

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

    def fed(self, batch, rec, cpu_s: float) -> None:
        """The session's feed of ``batch`` returned ``rec`` (the result's record or None) after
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


class LiveAligner(IngestMixin, StreamRequestMixin, PublisherMixin, DaemonWatchMixin, ComponentMixin):
    """One ``aligner run``: link, pipeline, publishers; :meth:`run` returns the result
    (its ``aligner.result/1`` document; :attr:`result` and :attr:`results` hold the
    records).

    This class holds the run's state, runs its tasks and makes its result; its parts
    are the ingest path (:mod:`.ingest`), the stream request (:mod:`.stream_request`),
    what it sends and shows (:mod:`.publisher`), the watch of the link and, for a
    daemon, of the vehicle (:mod:`.daemon`), and its MAVLink component
    (:mod:`.live_component`).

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
        self.result: AlignmentRecord | None = None  # the latest result
        self.results: list[AlignmentRecord] = []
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
        rec = self._with_counts(self._final_record())
        if o.send:
            from drivers.publish import heartbeat, result_messages, statustext

            if self._stop_reason != "result":  # (a result that ended the run is already out)
                self._send_extras(rec)
                for m in result_messages(rec, self._time_usec(), self._next_msg_id(), self._boot_ms()):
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
        doc = result_document(rec)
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

    def _final_record(self) -> AlignmentRecord:
        """The result to hand back: the latest one, or a partial one when stopped early."""
        reason = self._stop_reason
        if self.session is not None and not self.session.done and reason in SIGNAL_EXIT:
            rec = self.session.interrupt(reason)
            if self.result is not None:  # (a daemon's earlier result is the one that stands)
                return self.result.with_extra(interrupted=reason)
            self._remember(rec)
            return rec
        if reason == "link_lost":
            lost = self._lost_message()
            partial = None
            s = self.session
            if s is not None and not s.done and s.phase == "fine" and s.fine_elapsed_s >= self.conv.min_fine_s:
                # the stream ended after enough fine alignment: what replay of the same data
                # gives at their end (the session's own rule for a gap), not a lost link
                s.notes.append(Note("stream_ended", f"{lost}: the result is from the data before it"))
                rec = s.finish(reason="the end of the IMU stream")
                self._remember(rec)
                self._set_phase("result")  # (as a result during the run announces it)
                return rec
            if self.session is not None and not self.session.done and self.session.phase == "fine":
                partial = self.session.finish(reason="link lost")
            rec = self._record(Status.LINK_LOST, lost, partial)
            self._remember(rec)
            return rec
        if self.result is not None:
            return self.result.with_extra(interrupted=reason) if reason in SIGNAL_EXIT else self.result
        status = Status.NO_DATA if self._first_imu_wall is None else Status.NOT_CONVERGED
        if reason in SIGNAL_EXIT:
            status = Status.INTERRUPTED
        why = self.warnings[-1] if reason == "error" and self.warnings else (
            f"interrupted by {reason}" if reason in SIGNAL_EXIT else f"stopped ({reason})")
        rec = self._record(status, f"{why} before a result"
                           + ("" if self._first_imu_wall is not None else ": no IMU data had arrived"))
        if reason in SIGNAL_EXIT:
            rec = rec.with_extra(interrupted=reason)
        return rec

    def _record(self, status, message, partial=None) -> AlignmentRecord:
        """A result of the service's own (no session's result): ``partial``, the estimate
        so far, with this status, or no estimate."""
        if partial is not None:
            return replace(partial, status=status, message=f"{message}; the estimate so far is attached")
        return AlignmentRecord(status=status, message=message, method=self.opts.session.method, site=self.site,
                               input=self.input_info, notes=self.warnings)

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
            asked = (f"the stream asked for with {self.requested}" if self.requested
                     else "no stream asked for: --no-send" if not self.opts.send
                     else "no stream asked for yet: that waits for the vehicle's HEARTBEAT")
            return (f"no IMU data from {who} on {self.opts.connect} within {t:g} s ({seen}; {asked}): check the link "
                    "and that the autopilot streams IMU messages")
        why = f": {self._link_error_text(err)}" if err is not None else ""
        return f"the IMU stream stopped: no data for {t:g} s on {self.opts.connect} (link lost){why}"


    def _remember(self, rec):
        self.result = rec
        self.results.append(rec)

    def _amend(self, rec, new) -> None:
        """``new`` stands for ``rec`` (the same result with what the writes after it
        reported) wherever ``rec`` is held."""
        if self.result is rec:
            self.result = new
        self.results = [new if r is rec else r for r in self.results]


    # ------------------------------------------------------------------ estimator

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
            session = self.session
            for i0 in range(0, len(batch), step):
                self._busy = True
                try:
                    rec = await loop.run_in_executor(self._pool, self._feed, session, batch[i0:i0 + step])
                finally:
                    self._busy = False
                if self.session is not session:
                    # restarted (the operator, a reboot) while that step ran: what it gave
                    # belongs to the alignment left behind; the new one starts at the next batch
                    break
                self._track()
                self._publish_guidance()
                if rec is not None:
                    self._on_result(rec)
                    if self.opts.daemon and i0 + step < len(batch):
                        self._watch(batch[i0 + step:])
                    break

    def _feed(self, session, batch):
        """The estimator's worker thread: the session's step, shown to the observer."""
        c0 = time.thread_time()
        rec = session.feed(batch)
        self.observer.fed(batch, rec, time.thread_time() - c0)
        return rec


    def _track(self):
        s = self.session
        if s is None:
            return
        self._set_phase(s.phase if not s.done else "result")
        est = s.running.attitude if s.running is not None else None
        if est is not None and s.history:  # the sparklines
            t = s.fine_elapsed_s
            heading, level = sigma_points(est)
            if heading is not None:
                self.hist_heading.append((t, heading))
            if level is not None:
                self.hist_level.append((t, level))
            del self.hist_heading[:-300], self.hist_level[:-300]

    def _on_result(self, rec):
        rec = self._with_counts(rec)
        self._remember(rec)
        if self.opts.daemon:
            if self.file is not None and self.file.offer(result_document(rec)):
                log.info("wrote %s: %s", self.file.path, rec.status)
            status = rec.status.value
            log.log(logging.INFO if rec.status == Status.ALIGNED else logging.WARNING, "result %d: %s",
                    len(self.results), rec.message if rec.message.startswith(status.replace("_", " "))
                    else f"{status}: {rec.message}")
        self._set_phase("result")
        self._publish_result(rec)
        self._finish_command(rec)
        if (self.opts.write_params or self.opts.write_heading) and self._after_result_task is None:
            # opt-in: the gyro offsets and the heading, after this first result only
            self._after_result_task = asyncio.create_task(self._after_result(rec))
            if not self.opts.daemon:
                self._after_result_task.add_done_callback(lambda _t: self.stop("result"))
        if self.opts.daemon:
            self._monitor = None
            self._monitor_moved = False
            self._set_phase("monitoring")
        elif self._after_result_task is None or self._after_result_task.done():
            self.stop("result")

    async def _after_result(self, rec):
        if self.opts.write_params:
            rec = self._reported(rec, "params", await self._write_params(rec))
        if self.opts.write_heading:
            self._reported(rec, "heading_write", await self._write_heading(rec))

    def _reported(self, rec, key, rep) -> AlignmentRecord:
        """The result ``rec`` with a write's report (``key``) and its warnings, in its place."""
        warn = list(rep.get("warnings", [])) if key == "params" else (
            [f"heading not handed to the autopilot: {rep['error']}"] if rep.get("error") else [])
        new = replace(rec.with_extra(**{key: rep}), notes=rec.notes + tuple(Note(key, w) for w in warn))
        self._amend(rec, new)
        return new

    async def _write_heading(self, rec):
        """Hand the aligned heading to the autopilot's compass calibration (opt-in,
        drivers/heading.py); the report goes into the result as ``heading_write``."""
        from drivers.heading import MAV_CMD_FIXED_MAG_CAL_YAW, AckWaiter, HeadingError, write_heading

        target = self._target()
        self._heading_ack = AckWaiter(MAV_CMD_FIXED_MAG_CAL_YAW, source=target)
        moving = bool(self.session is not None and self.session.moving)
        try:
            rep = await write_heading(self._send, self._heading_ack, target, result_document(rec),
                                      self.opts.heading_max_sigma_deg, moving=moving, dry_run=self.opts.dry_run)
        except HeadingError as exc:
            rep = {"command": MAV_CMD_FIXED_MAG_CAL_YAW, "error": str(exc), "result": None}
        finally:
            self._heading_ack = None
        self.on_event({"event": "heading_write", "heading_write": rep})
        return rep

    async def _write_params(self, rec):
        """Read the current offsets, show the plan, write (unless dry run) and confirm by
        the echo; the report (returned) goes into the result as ``params``."""
        from drivers.params import ParamClient, ParamError, write_gyro_offsets

        sysid, compid = self._target()
        autopilot = self.vehicle.get(sysid, {}).get("autopilot")
        self._params = ParamClient(self._send, sysid, compid)
        try:
            if rec.status != Status.ALIGNED:
                raise ParamError(f"the result is {rec.status}, not aligned: no parameter is written")
            rep = await write_gyro_offsets(self._params, result_document(rec), autopilot, dry_run=self.opts.dry_run)
        except ParamError as exc:
            rep = {"error": str(exc), "written": []}
        finally:
            self._params = None
        self.on_event({"event": "params", "params": rep})
        return rep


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
    if kind == "guidance":
        return f"guidance: {ev['guidance']['message']}"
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
            sys.stdout.write(json.dumps(ev, default=json_default) + "\n")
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


def exit_code(doc, live) -> int:
    """The run's exit code (:mod:`aligner.service.exits`): the result's, or the signal's
    when a signal ended the run."""
    return exit_for(doc["status"], live._stop_reason)


__all__ = ["RunOptions", "LiveObserver", "LiveAligner", "run_live", "exit_code", "replace"]
