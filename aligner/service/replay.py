"""``aligner replay``: align a recorded log through the same core the live service uses.

Log timestamps drive everything. Motion that does not end within ``max_motion_s`` (a
takeoff, a drive) ends the alignment: the result comes from the rest before it and is
never blended with what follows.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from ..errors import BadInputError, NoDataError
from ..fine import Aligner
from ..imu import ImuBatch
from ..motion import RestDetector
from ..record import AlignmentRecord, Note, Status, as_note
from .convergence import Convergence
from .result import result_document
from .session import Session, SessionOptions, aiding_for

MIN_RATE_HZ = 50.0


@dataclass(frozen=True)
class ReplayOptions:
    method: str = "proposed"
    aiding: str = "auto"  # auto | zupt | reference
    reference_rpy_deg: tuple | None = None
    reference_sigma_deg: float = 1e-5
    message: str | None = None
    sysid: int | None = None
    coarse_s: float = 30.0
    fine_s: float | None = None  # longest fine alignment (None: the profile's max_fine_s, or the data)
    early_stop: bool = True  # end once converged (False: filter to the end of the data or of fine_s)
    max_motion_s: float = 20.0
    chunk_s: float = 1.0
    speed: float = 0.0  # real-time factor; 0: as fast as possible


def _motion_cut(batch: ImuBatch, sensor, opts: ReplayOptions):
    """Where lasting motion starts (vehicle time), or None; and every motion event."""
    rate = batch.rate_hz
    d = RestDetector(sensor.rest_window, sensor.rest_max_rotation, sensor.rest_max_accel_change,
                     sensor.gyro_sample_sigma(rate), sensor.accel_sample_sigma(rate))
    d.feed(batch.t, batch.gyro, batch.accel)
    t_end = float(batch.t[-1])
    rest_run_start = None
    for i, ev in enumerate(d.events):
        ends = ev.t_end if ev.t_end is not None else np.inf
        prev_end = d.events[i - 1].t_end if i else float(batch.t[0])
        if rest_run_start is None and ev.t_start - prev_end >= opts.coarse_s:
            rest_run_start = prev_end
        lasting = (ends - ev.t_start) > opts.max_motion_s or (ev.t_end is None and t_end - ev.t_start > 2 * sensor.rest_window)
        if lasting and rest_run_start is not None:
            return ev.t_start, d.events
    return None, d.events


def replay(path, site, sensor, opts: ReplayOptions | None = None, convergence: Convergence | None = None,
           on_progress=None) -> dict:
    """Align a log; returns the ``aligner.result/1`` document (never raises for a bad
    file or bad data: the status and message say what was wrong). ``convergence``: the
    sensor profile's thresholds (defaults when None). ``on_progress(done_s, total_s)``:
    called after each chunk with the log seconds aligned so far and in all."""
    return result_document(replay_record(path, site, sensor, opts, convergence, on_progress))


def replay_record(path, site, sensor, opts: ReplayOptions | None = None, convergence: Convergence | None = None,
                  on_progress=None) -> AlignmentRecord:
    """:func:`replay`'s alignment record (SI), before it becomes a document."""
    from drivers.logs import read_log

    opts = opts or ReplayOptions()
    if convergence is None:
        from ..configfiles import sensor_profile_names
        from .config import load_convergence

        convergence = load_convergence(sensor.name) if sensor.name in sensor_profile_names() else Convergence()
    notes: list[Note] = []
    info = {"source": str(path), "message": None, "samples": 0, "rate_hz": None, "duration_s": None,
            "dropped": 0, "corrupt": 0}
    aid_names: list[str] = []

    def fail(status, msg):
        return AlignmentRecord(status=status, message=msg, method=opts.method, aiding=aid_names, site=site,
                               input=info, notes=notes)

    try:
        log = read_log(path)
        info["corrupt"] = log.corrupt
        key, batch = log.pick(opts.message, opts.sysid)
        notes += [as_note(w, "log") for w in log.warnings]
    except BadInputError as exc:
        return fail(Status.BAD_INPUT, str(exc))
    except NoDataError as exc:
        return fail(Status.NO_DATA, str(exc))
    info.update(message=key.message, samples=len(batch), rate_hz=round(batch.rate_hz, 3),
                duration_s=round(batch.duration, 3), stream=str(key))
    if log.autopilot:
        info["autopilot"] = log.autopilot
        notes.append(Note("autopilot_calibrated",
                          f"{log.autopilot} already calibrates its IMU: the biases are the residuals on top of the "
                          "autopilot's own calibration", {"autopilot": log.autopilot}))
    if len(batch) < 2:
        return fail(Status.NO_DATA, f"{key}: {len(batch)} sample(s), nothing to align")
    if batch.rate_hz < MIN_RATE_HZ:
        why = f"{key.message} arrives at {batch.rate_hz:.3g} Hz, too low for the method (it needs {MIN_RATE_HZ:g} Hz or more"
        why += "; ask the autopilot for a faster stream)"
        if log.armed_at:
            why += "; and the vehicle is armed, so it is not at rest"
        return fail(Status.BAD_INPUT, why)

    # aiding
    if opts.aiding == "reference" and opts.reference_rpy_deg is None:
        return fail(Status.BAD_INPUT, "--aiding reference needs --reference-rpy R,P,Y (degrees)")
    aid = aiding_for(site, batch, opts.aiding, opts.reference_rpy_deg, opts.reference_sigma_deg)
    aid_names = aid.names()

    # arming ends the rest: spinning propellers, and a steady hover looks like rest to an IMU
    data = batch
    if log.armed_at:
        t_arm = float(min(log.armed_at))
        if t_arm <= batch.t[0] + Aligner.MIN_REST_S:
            return fail(Status.MOTION, f"the vehicle is armed from t = {t_arm - batch.t[0]:.1f} s into the log, "
                                  f"before {Aligner.MIN_REST_S:g} s of rest: align it disarmed and at rest")
        data = batch.window(batch.t[0], t_arm)
        notes.append(Note("armed", f"armed at {t_arm - batch.t[0]:.2f} s into the log: the result is from the rest "
                                   "before arming", {"t_s": t_arm - batch.t[0]}))
        _, after = _motion_cut(batch.window(t_arm, batch.t[-1] + 1.0), sensor, opts)
        if after:
            notes.append(Note("motion_after_arming",
                              f"motion at {after[0].t_start - batch.t[0]:.2f} s into the log (after arming: takeoff?) "
                              "is not blended in", {"t_s": after[0].t_start - batch.t[0]}))
    # lasting motion ends the alignment
    cut, events = _motion_cut(data, sensor, opts)
    if cut is not None:
        data = batch.window(batch.t[0], cut)
        notes.append(Note("motion_lasting",
                          f"motion from t = {cut:.2f} s did not stop within {opts.max_motion_s:g} s (takeoff or "
                          "drive?): the result is from the rest before it", {"t_s": cut, "max_motion_s": opts.max_motion_s}))
    sess = Session(site, sensor, aid, SessionOptions(method=opts.method, coarse_s=opts.coarse_s, fine_s=opts.fine_s,
                                                     early_stop=opts.early_stop, max_motion_s=opts.max_motion_s),
                   convergence, input_info=info, notes=notes)
    t0 = data.t[0]
    wall0 = time.monotonic()
    # whole chunks of the log's clock (indices, not times, so no sample is fed twice)
    step = max(1, int(round(opts.chunk_s * batch.rate_hz)))
    for i0 in range(0, len(data), step):
        part = data[i0:i0 + step]
        if opts.speed > 0:  # the log's clock, scaled, paces the replay
            wait = (part.t[-1] - t0) / opts.speed - (time.monotonic() - wall0)
            if wait > 0:
                time.sleep(wait)
        done = sess.feed(part) is not None
        if on_progress is not None:
            on_progress(float(part.t[-1] - t0), float(data.t[-1] - t0))
        if done:
            break
    rec = sess.finish()
    if rec.status == Status.NO_DATA and events:
        rec = replace(rec, status=Status.MOTION)
    return rec
