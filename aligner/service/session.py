"""One alignment of one IMU stream, phase by phase, driven by the vehicle's clock.

The :class:`Session` is the pipeline's estimator stage, shared by ``aligner replay`` and
``aligner run``: it takes consecutive sample batches, runs the core's coarse and fine
alignment, tracks the phase, decides when the fine filter has converged (and the ETA
to that), and gives the end of it as an :class:`~aligner.record.AlignmentRecord` (SI;
:func:`aligner.service.result.result_document` makes its ``aligner.result/1``
document). It does no I/O, so replay and the live service differ only in where batches
come from.

When the fine filter has converged (the targets, the trend of each sigma, the ETA) is
:mod:`aligner.service.convergence`'s; the session stops on it (early stop) or at
``max_fine_s`` (or the user's ``--fine-s``) or at the end of the data.

Whether the end can be believed (the consistency test, the physical range of the numbers,
the estimator's numerical failures) is :mod:`aligner.service.consistency`'s.

Motion during fine alignment is carried through (a turn then a rest is a second
orientation). Motion that lasts longer than ``max_motion_s`` (a takeoff, a drive) ends
the session with the result of the rest before it: the aligner is copied when the
motion starts, and that copy gives the result.
"""

from __future__ import annotations

import warnings as _warnings
from dataclasses import dataclass, replace

import numpy as np

from ..errors import AlignerError, BadInputError, NoDataError
from ..fine import AlignConfig, Aiding, Aligner
from ..imu import ImuBatch
from .. import units as u
from ..record import AlignmentRecord, Note, Status, as_note
from .consistency import consistency, divergence_cause, is_numerical, numerical_message, unphysical
from .convergence import Convergence, judge, quantities, unmet_targets
from .guidance import TurnGuide


@dataclass(frozen=True)
class SessionOptions:
    method: str = "proposed"
    coarse_s: float = 30.0
    fine_s: float | None = None  # the user's limit on fine time (None: the profile's max_fine_s)
    early_stop: bool = True
    max_motion_s: float = 20.0
    filter_rate_hz: float = 5.0
    status_every_s: float = 1.0  # vehicle seconds between convergence checks
    #: with a turn asked for (aligner.service.guidance), no early stop until it has come and
    #: its rest settled, or the fine limit: a MEMS level at its one-orientation floor waits
    #: for the operator instead of ending with the turn as advice
    wait_for_turn: bool = False


def aiding_for(site, batch, aiding="auto", reference_rpy_deg=None, reference_sigma_deg=1e-5) -> Aiding:
    """The aiding a stream allows: zero velocity and the known site always; a reference
    attitude when asked; the magnetometer (with the WMM declination) in ``auto`` mode when
    most samples carry one."""
    ref = tuple(np.deg2rad(reference_rpy_deg)) if aiding == "reference" and reference_rpy_deg is not None else None
    has_mag = batch.mag is not None and np.isfinite(batch.mag).all(axis=1).mean() > 0.5
    decl = None
    if has_mag and aiding == "auto":
        from ..magnetic import declination

        s = site.as_dict()
        decl = declination(s["lat_deg"], s["lon_deg"], s["alt_m"])
    return Aiding(zupt=True, position=True, reference_rpy=ref, reference_sigma=(np.deg2rad(reference_sigma_deg),) * 3,
                  magnetometer=decl is not None, declination=decl)


class Session:
    """Coarse + fine alignment of one stream with phases, convergence and a result.

    Parameters
    ----------
    site, sensor : the core's Site and SensorModel
    aiding : :class:`aligner.fine.Aiding`
    options : :class:`SessionOptions`
    convergence : :class:`~aligner.service.convergence.Convergence` (the sensor profile's)
    input_info : the result's ``input`` block; the caller may update it in place
    notes : warnings to carry into the result (e.g. the residual-bias note): each a
        :class:`~aligner.record.Note` or a sentence

    Attributes
    ----------
    result : the final :class:`~aligner.record.AlignmentRecord`, None until the end
    running : the running estimate's record (status ``running``), from the latest
        convergence check
    """

    #: vehicle s between the copies kept for a motion that does not stop: a copy per batch
    #: of the live service's 0.1 s, and no more often for smaller batches (a copy costs
    #: about a millisecond, which a batch of one or two samples would pay every time)
    SNAPSHOT_EVERY_S = 0.05

    def __init__(self, site, sensor, aiding: Aiding, options: SessionOptions | None = None,
                 convergence: Convergence | None = None, input_info: dict | None = None, notes=()):
        self.site, self.sensor, self.aiding = site, sensor, aiding
        self.opts = options or SessionOptions()
        self.conv = convergence or Convergence()
        self.input_info = input_info if input_info is not None else {}
        self.notes: list[Note] = [as_note(n) for n in notes]
        self.aligner = Aligner(site, sensor, AlignConfig(method=self.opts.method, coarse_s=self.opts.coarse_s,
                                                         filter_rate_hz=self.opts.filter_rate_hz), aiding)
        self.result: AlignmentRecord | None = None
        self.running: AlignmentRecord | None = None
        self.history: list = []  # (t_fine of the estimate's data, {quantity: sigma})
        self.eta_s: float | None = None
        self._next_check: float | None = None
        self._snapshot: Aligner | None = None
        self._snapshot_event = None
        self._ring: list = []  # (t_last, Aligner copy) before each of the latest feeds
        self._hold: ImuBatch | None = None  # a lone first sample, until the next arrives
        self._fine_t0: float | None = None
        self._next_trial = 0.0
        self._trial_wait = 0.0
        self.t_last: float | None = None
        self._last_unmet: list = []  # the targets the last judged result did not meet
        self._noise_cache: tuple | None = None  # (the measurement, its noise block)
        self.guide = TurnGuide(self.conv)  # the guided turn (aligner.service.guidance)

    # ------------------------------------------------------------------ state
    @property
    def done(self) -> bool:
        return self.result is not None

    @property
    def phase(self) -> str:
        if self.result is not None:
            return "result"
        al = self.aligner
        if al.detector is None:
            return "waiting_for_imu"
        if al.phase == "coarse":
            return "coarse" if al.coarse_rest_s() > 0 and not al.detector.moving else "waiting_for_rest"
        return "fine"

    @property
    def moving(self) -> bool:
        d = self.aligner.detector
        return bool(d.moving) if d is not None else False

    @property
    def fine_elapsed_s(self) -> float:
        if self._fine_t0 is None or self.t_last is None:
            return 0.0
        return self.t_last - self._fine_t0

    @property
    def fine_limit_s(self) -> float:
        return self.opts.fine_s if self.opts.fine_s is not None else self.conv.max_fine_s

    @property
    def progress(self) -> float:
        """0..1 within the current phase."""
        ph = self.phase
        if ph == "coarse":
            return min(1.0, self.aligner.coarse_rest_s() / self.opts.coarse_s)
        if ph == "fine":
            el = self.fine_elapsed_s
            left = self.eta_s if self.eta_s is not None else max(self.fine_limit_s - el, 0.0)
            return min(1.0, el / max(el + left, 1e-9))
        return 1.0 if ph == "result" else 0.0

    # ------------------------------------------------------------------ input
    @property
    def gap_s(self) -> float:
        """A pause in the samples longer than this is a gap: what the vehicle did meanwhile
        is unknown, so the data on either side are not one alignment."""
        return max(1.0, 3.0 * self.sensor.rest_window)

    def feed(self, batch: ImuBatch) -> AlignmentRecord | None:
        """Add consecutive samples; returns the result's record when the session ends.

        A gap (no samples for more than :attr:`gap_s`) ends the session with the result of
        the data before it if the fine alignment had run ``min_fine_s``; otherwise the
        alignment starts again after the gap."""
        if self.result is not None or len(batch) == 0:
            return self.result
        prev = self.t_last
        if prev is not None and batch.t[0] - prev > self.gap_s:
            if self._gap(prev, float(batch.t[0])):
                return self.result
        d = np.diff(batch.t)
        cut = np.flatnonzero(d > self.gap_s)
        if len(cut):
            i = int(cut[0]) + 1
            if self.feed(batch[:i]) is not None:
                return self.result
            return self.feed(batch[i:])
        if self._fine_t0 is not None and self.aligner.phase == "fine":
            # the fine limit falls inside this batch: up to the first sample at or past it,
            # so the fine time is the limit whatever the batching (a loaded machine hands
            # over bigger batches), and the samples after it are not used
            i = int(np.searchsorted(batch.t, self._fine_t0 + self.fine_limit_s)) + 1
            if i < len(batch):
                batch = batch[:i]
        return self._feed(batch)

    def _gap(self, t0, t1) -> bool:
        """Handle a gap from ``t0`` to ``t1``; True when it ended the session."""
        what = f"no IMU data for {t1 - t0:.1f} s from t = {t0:.2f} s (a pause or a lost link: the vehicle may have moved)"
        gap = {"gap_s": t1 - t0, "t_s": t0}
        if self.aligner.phase == "fine" and self.fine_elapsed_s >= self.conv.min_fine_s:
            self.notes.append(Note("gap_end", what + ": the result is from the data before it", gap))
            self._end_converged(reason="the data stopped")
            return True
        self.notes.append(Note("gap_restart", what + ": alignment restarted after it", gap))
        self.aligner = Aligner(self.site, self.sensor, self.aligner.config, self.aiding)
        self.history, self.eta_s, self._fine_t0, self.t_last = [], None, None, None
        self._snapshot, self._snapshot_event, self._ring, self._hold = None, None, [], None
        self._next_trial, self._trial_wait, self._next_check = 0.0, 0.0, None
        self.guide = TurnGuide(self.conv)
        return False

    def _feed(self, batch: ImuBatch) -> AlignmentRecord | None:
        al = self.aligner
        if al.detector is None:
            # the first samples: the core needs two to know the IMU rate
            if self._hold is not None:
                batch = ImuBatch.concat([self._hold, batch])
                self._hold = None
            if len(batch) < 2:
                self._hold = batch
                return None
        if al.phase == "fine" and self._snapshot is None and (
                not self._ring or self._ring[-1][0] is None or self.t_last - self._ring[-1][0] >= self.SNAPSHOT_EVERY_S):
            # copies from before the latest batches: the rest before a motion that the
            # detector reports a window late
            self._ring.append((self.t_last, al.snapshot()))
            keep_from = self.t_last - 3 * self.sensor.rest_window  # the detector's lag, and a margin
            while len(self._ring) > 2 and self._ring[1][0] <= keep_from:
                self._ring.pop(0)
        try:
            with _warnings.catch_warnings():
                _warnings.simplefilter("ignore")
                al.feed(batch)
        except BadInputError as exc:
            return self._end(Status.BAD_INPUT, str(exc))
        except Exception as exc:
            if not is_numerical(exc):
                raise
            return self._fail(exc)
        self.t_last = float(batch.t[-1])
        if al.phase == "fine" and self._fine_t0 is None:
            self._fine_t0 = al.coarse_t_end
            self._next_check = self.t_last
        if al.phase != "fine":
            return None
        self._watch_motion()
        if self.result is not None:
            return self.result
        if self.t_last >= self._next_check or self.fine_elapsed_s >= self.fine_limit_s:
            self._next_check = self.t_last + self.opts.status_every_s
            self._check()
        return self.result

    def _watch_motion(self):
        d = self.aligner.detector
        ev = d.events[-1] if d.events else None
        ongoing = ev is not None and ev.t_end is None
        if ongoing and self._snapshot is None and ev is not self._snapshot_event:
            # the rest before this motion, kept in case the motion does not stop
            before = [a for t, a in self._ring if t is not None and t <= ev.t_start]
            self._snapshot = before[-1] if before else (self._ring[0][1] if self._ring else self.aligner.snapshot())
            self._snapshot_event = ev
            self._ring = []
        elif not ongoing and self._snapshot is not None:
            self._snapshot = None  # it stopped: carried through (a new orientation)
        if ongoing and self._snapshot is not None and self.t_last - ev.t_start > self.opts.max_motion_s:
            self.aligner = self._snapshot
            self._snapshot = None
            self.t_last = self.aligner._t_last
            self.notes.append(Note(
                "motion_lasting",
                f"motion from t = {ev.t_start:.2f} s did not stop within {self.opts.max_motion_s:g} s "
                "(takeoff or drive?): the result is from the rest before it",
                {"t_s": ev.t_start, "max_motion_s": self.opts.max_motion_s}))
            fine = (ev.t_start - self._fine_t0) if self._fine_t0 is not None else 0.0
            if fine < self.conv.min_fine_s:
                self._end(Status.MOTION, f"the vehicle moved after {max(fine, 0.0):.1f} s of fine alignment "
                                    f"({self.conv.min_fine_s:g} s needed): align it at rest", final=True)
            else:
                self._end_converged(reason="the vehicle moved away")

    # ------------------------------------------------------------------ convergence
    def _check(self):
        try:
            est = self.aligner.estimate()
        except Exception as exc:
            if not is_numerical(exc):
                raise
            self._fail(exc)
            return
        self.running = self._make(Status.RUNNING, "aligning", est)
        d = self.aligner.detector
        if self.guide.update(self.t_last, self.fine_elapsed_s, est, d.events if d is not None else [], self.moving):
            self.running = replace(self.running, guidance=self.guide.as_dict())
        q = quantities(est)
        t = self.fine_elapsed_s
        # the history is kept by the time of the data each estimate is from: after a turn
        # the running estimate is a re-run repeated as the rest doubles, and a value that
        # stands between re-runs is one estimate, not a flat trend
        self._record(est, q)
        self._trim_history()
        state = judge(q, t, self.history, self.conv, self.fine_limit_s, self.opts.early_stop)
        # waiting for the operator's turn: when it ends is the operator's, not the sigmas'
        # (no ETA; the progress runs toward the fine limit, where the wait ends)
        waiting = self.opts.wait_for_turn and self.guide.state in ("turn", "turning", "resting")
        self.eta_s = None if waiting else state["eta"]
        if t >= self.fine_limit_s:
            self._end_converged(reason=f"{self.fine_limit_s:g} s of fine alignment")
        elif (self.opts.early_stop and t >= self.conv.min_fine_s and state["stop"] and t >= self._next_trial
              and not self.moving and not waiting):  # never stop in the middle of a motion
            self._try_stop(q)

    def _trial_backoff(self):
        """Not yet: try again later, each time twice as late (a trial re-runs the filter)."""
        self._trial_wait = 2 * self._trial_wait if self._trial_wait else self.conv.settle_s / 2
        self._next_trial = self.fine_elapsed_s + self._trial_wait

    def _try_stop(self, running):
        """Finalize a copy: after a turn the re-run over all the data may report a larger
        attitude sigma than the running first pass; stop only if the attitude still meets
        its targets (or is no worse than the running value). The biases were judged on
        the running estimate; the re-run's are the honest ones and are what is reported."""
        trial = self.aligner.snapshot()
        try:
            with _warnings.catch_warnings():
                _warnings.simplefilter("ignore")
                est = trial.finalize()
        except Exception as exc:
            if is_numerical(exc):
                self._fail(exc)
                return
            if not isinstance(exc, AlignerError):
                raise
            self._trial_backoff()
            return
        self._noise_block()  # (once per measurement, with its note)
        q = quantities(est)
        for name in ("level", "heading"):
            if name not in q:
                continue
            sig, key = q[name][0], q[name][1]
            if sig > getattr(self.conv, key) and sig > (1 + self.conv.settle_tol) * running.get(name, (np.inf,))[0]:
                self._trial_backoff()
                return
        self.aligner = trial
        self._end_converged(reason="converged")

    def _record(self, est, q):
        t = self.fine_elapsed_s
        t_est = t if est.t is None or self._fine_t0 is None else min(float(est.t) - self._fine_t0, t)
        vals = {k: v[0] for k, v in q.items()}
        if self.history and self.history[-1][0] >= t_est - 1e-9:
            self.history[-1] = (self.history[-1][0], vals)  # the same estimate again
        else:
            self.history.append((t_est, vals))

    def _trim_history(self):
        keep_from = self.fine_elapsed_s - 2 * self.conv.settle_s
        while len(self.history) > 2 and self.history[1][0] < keep_from:
            self.history.pop(0)

    # ------------------------------------------------------------------ the end
    def _end_converged(self, reason):
        """Finalize the core and set the status from the convergence state."""
        self._end(None, reason, final=True)

    def finish(self, reason="end of the data") -> AlignmentRecord:
        """End now (end of a log, a signal, link loss is the caller's): the result."""
        if self.result is None:
            self._end(None, reason, final=True)
        return self.result

    def interrupt(self, reason: str) -> AlignmentRecord:
        """End now because the run was stopped before its result (``reason``: "SIGINT",
        "SIGTERM", "quit"): status ``interrupted``, never ``aligned``, with the estimate so
        far (the fine alignment's, finalized, or the coarse one's) and what the targets
        said of it. A finding about the data (``bad_input``, ``failed``) stands."""
        if self.result is not None:
            return self.result
        fine = self.fine_elapsed_s
        where = f"after {fine:.1f} s of fine alignment" if self._fine_t0 is not None else f"in phase {self.phase}"
        self._end(None, f"{fine:.1f} s of fine alignment", final=True)
        r = self.result
        if r.status in (Status.BAD_INPUT, Status.FAILED):
            return r
        judged = {Status.ALIGNED: "its sigmas met their targets or settled",
                  Status.NOT_CONVERGED: "not converged yet"}.get(r.status)
        if judged is None:  # (no fine alignment yet: the core had no result to give)
            judged = f"{r.status.value.replace('_', ' ')}: {r.message}"
        elif r.status == Status.NOT_CONVERGED and "; not yet: " in r.message:
            judged += " (" + r.message.split("; not yet: ", 1)[1] + ")"
        elif fine < self.conv.min_fine_s:
            # stopped before the profile's least fine time: not judged converged, whatever
            # sigmas sit at their floors already (the end of a log is judged by them)
            unmet = ", ".join(f"{n} {sg:.3g} > {th:.3g}" for n, sg, th in self._last_unmet if n in ("level", "heading"))
            judged = (f"not converged yet ({fine:.1f} of the {self.conv.min_fine_s:g} s of fine alignment the profile asks"
                      + (f"; {unmet}" if unmet else "") + ")")
        what = "the estimate so far is attached" if r.attitude is not None else "no estimate yet"
        self.result = replace(r, status=Status.INTERRUPTED, message=f"interrupted by {reason} {where}: {what}; {judged}",
                              extra={**r.extra, "interrupted": reason})
        return self.result

    def _fail(self, exc) -> AlignmentRecord:
        """A numerical failure of the estimator: status ``failed``, one sentence."""
        self.result = self._make(Status.FAILED, numerical_message(exc), None)
        return self.result

    def _end(self, status, message, final=False):
        al = self.aligner
        est = None
        if status is None:
            try:
                with _warnings.catch_warnings():
                    _warnings.simplefilter("ignore")
                    est = al.finalize()
            except Exception as exc:
                if is_numerical(exc):
                    return self._fail(exc)
                if not isinstance(exc, AlignerError):
                    raise
                moved = isinstance(exc, NoDataError) and bool(al.detector and al.detector.events)
                status = ("motion" if moved else "no_data") if isinstance(exc, NoDataError) else "bad_input"
                self.result = self._make(Status.MOTION if moved else Status.NO_DATA
                                         if isinstance(exc, NoDataError) else Status.BAD_INPUT,
                                         str(exc) + ("; the vehicle moved" if moved else ""), self._running(al))
                return self.result
            est, diverged, misfit = consistency(est, self.aligner)
            widened = (misfit,) if misfit is not None else ()
            if diverged:
                # innovations far larger than the filter's own covariance predicts: it has
                # diverged (a wrong linearization), and its sigmas mean nothing
                self.result = self._make(
                    Status.NOT_CONVERGED,
                    f"the fine filter diverged (mean normalized innovation {est.nis:.3g}, about 1 expected): "
                    f"{divergence_cause(est, self.aligner, self._noise_block())}; the attitude and its sigma are not "
                    "trustworthy", est, withheld=True)
                return self.result
            why = unphysical(est)
            if why is not None:
                self.result = self._make(Status.FAILED, f"the estimator gave no physical result ({why}): no attitude is "
                                                        "given; check that --sensor matches the IMU and align again at "
                                                        "rest", None)
                return self.result
            self._noise_block()  # (once per measurement: its note goes before the judgement's)
            self.guide.finish(self.t_last, est)
            q = quantities(est)
            self._record(est, q)
            state = judge(q, self.fine_elapsed_s, self.history, self.conv, self.fine_limit_s,
                          self.opts.early_stop)
            status = Status.ALIGNED if state["done"] else Status.NOT_CONVERGED
            unmet = state["unmet"]
            self._last_unmet = unmet_targets(q, self.conv)
            for name, sig, thr in state["unmet"]:
                if name not in ("level", "heading"):
                    self.notes.append(Note("bias_not_converged",
                                           f"{name.replace('_', ' ')} sigma {sig:.3g} is above its {thr:g} target and "
                                           "still falling: a longer rest would give a better value",
                                           {"quantity": name, "sigma": sig, "target": thr}))
            gyro_heading = q.get("heading", (0, 0, False, False))
            if status == Status.ALIGNED and gyro_heading[2] and gyro_heading[0] > self.conv.heading_sigma_deg:
                self.notes.append(Note(
                    "heading_one_orientation",
                    f"heading sigma {gyro_heading[0]:.3g} deg is above the {self.conv.heading_sigma_deg:g} deg target: "
                    "one orientation cannot separate the east gyro bias from the heading (nor the horizontal "
                    "accelerometer biases from the tilt); turn the vehicle by 90 deg or more and let it rest again, "
                    "or give a reference",
                    {"heading_sigma_deg": gyro_heading[0], "target_deg": self.conv.heading_sigma_deg}))
            yaw = est.euler[2]
            head = (f"aligned ({self.opts.method}): roll {np.rad2deg(est.euler[0]):.3f}, pitch "
                    f"{np.rad2deg(est.euler[1]):.3f} deg, "
                    + (f"heading {np.rad2deg(yaw) % 360:.2f} deg ({est.heading_source})" if yaw is not None
                       else "heading unavailable"))
            if status == Status.NOT_CONVERGED:
                why = ", ".join(f"{n} {s:.3g} > {t:.3g}" for n, s, t in unmet if n in ("level", "heading"))
                head = head.replace("aligned", "not converged", 1) + f" after {message}; not yet: {why}"
            else:
                head += f" ({message})"
            self.result = self._make(status, head, est, widened)
            return self.result
        self.result = self._make(status, message, est if est is not None else self._running(al))
        return self.result

    @staticmethod
    def _running(al):
        """The running estimate for a result that ends early, or None when the estimator
        cannot give one (a numerical failure)."""
        try:
            return al.estimate()
        except Exception as exc:
            if not (is_numerical(exc) or isinstance(exc, AlignerError)):
                raise
            return None

    #: a profile fits the measured white noise when its distance (``noise.white_distance``,
    #: rms of the log ratios) is below this, and the given one does not when above
    #: :data:`PROFILE_MISFIT` (a factor e**0.5 = 1.6 and e = 2.7 on average)
    PROFILE_FIT = 0.5
    PROFILE_MISFIT = 1.0

    def _noise_block(self) -> dict | None:
        """The result's ``noise`` block (docs/result-schema.md): the white noise measured over
        the coarse window beside the profile's and what the filters used, the base's
        disturbance, and the profile (shipped or the user's) it is closest to. Once per
        measurement, with the warning when another profile fits and the given one does not."""
        al = self.aligner
        m = al.noise
        if m is None:
            return None
        if self._noise_cache is not None and self._noise_cache[0] is m:
            return self._noise_cache[1]
        from ..configfiles import load_sensor_profile, sensor_profile_names
        from ..noise import white_distance

        ok = al.noise_informative()
        arw = np.where(ok[:3], m.density[:3], np.nan)
        vrw = np.where(ok[3:], m.density[3:], np.nan)

        def digits(unit):
            return 5 if unit == u.ARW_DEG_RTH else 2

        def vals(x, unit):
            return [None if not np.isfinite(v) else round(float(v) / unit, digits(unit)) for v in x]

        def interval(lo, hi, unit):
            return [[round(float(a) / unit, digits(unit)), round(float(b) / unit, digits(unit))]
                    if np.isfinite(a) and np.isfinite(b) else None for a, b in zip(lo, hi)]

        prof, used = al.profile, al.sensor
        block = {
            "gyro_arw_deg_rth": vals(arw, u.ARW_DEG_RTH),
            "accel_vrw_ug_rthz": vals(vrw, u.VRW_UG_RTHZ),
            "gyro_arw_interval_deg_rth": interval(m.lo[:3], m.hi[:3], u.ARW_DEG_RTH),
            "accel_vrw_interval_ug_rthz": interval(m.lo[3:], m.hi[3:], u.VRW_UG_RTHZ),
            "profile": {"name": prof.name, "gyro_arw_deg_rth": [round(prof.arw / u.ARW_DEG_RTH, 5)] * 3,
                        "accel_vrw_ug_rthz": [round(prof.vrw / u.VRW_UG_RTHZ, 2)] * 3},
            "in_filter": {"gyro_arw_deg_rth": round(used.arw / u.ARW_DEG_RTH, 5),
                          "accel_vrw_ug_rthz": round(used.vrw / u.VRW_UG_RTHZ, 2)},
            "disturbance": {"accel_rms_ug": round(float(getattr(al, "_disturbance", 0.0)) / u.UG, 1),
                            "swaying": bool(al.detector is not None and al.detector.swaying)},
            "closest_profile": None,
        }
        if ok.any():
            dist = {}
            for name in sensor_profile_names():
                try:
                    dist[name] = white_distance(arw, vrw, load_sensor_profile(name))
                except AlignerError:
                    continue  # (a broken user profile is the user's, said where it is used)
            if dist:
                best = min(dist, key=dist.get)
                block["closest_profile"] = {"name": best, "distance": round(dist[best], 3)}
                own = white_distance(arw, vrw, prof)
                if best != prof.name and dist[best] < self.PROFILE_FIT and own > self.PROFILE_MISFIT:
                    arw_max, vrw_max = al.measured_white()
                    seen = []
                    if arw_max is not None:
                        seen.append(f"gyro ARW {arw_max / u.ARW_DEG_RTH:.3g} deg/sqrt(h) against "
                                    f"{prof.arw / u.ARW_DEG_RTH:.3g}")
                    if vrw_max is not None:
                        seen.append(f"accelerometer VRW {vrw_max / u.VRW_UG_RTHZ:.3g} micro-g/sqrt(Hz) against "
                                    f"{prof.vrw / u.VRW_UG_RTHZ:.3g}")
                    self.notes.append(Note(
                        "profile_mismatch",
                        f"the measured white noise is that of the '{best}' profile, not the '{prof.name}' one given "
                        f"({', '.join(seen)}): `--sensor {best}` gives its bias priors and targets (or the base "
                        "vibrates)",
                        {"closest_profile": best, "profile": prof.name, "gyro_arw": arw_max, "accel_vrw": vrw_max}))
        self._noise_cache = (m, block)
        return block

    def _make(self, status, message, est, widened=(), withheld=False) -> AlignmentRecord:
        """The record of ``est`` (or of no estimate) with ``status`` and ``message``: the
        input statistics with the time aligned, the session's notes and, with an attitude,
        the estimate's warnings and then ``widened`` (the consistency test's), each once."""
        info = dict(self.input_info)
        if self.aligner.t_first is not None and self.t_last is not None:
            info["aligned_s"] = round(self.t_last - self.aligner.t_first, 3)
        info["fine_s"] = round(self.fine_elapsed_s, 3)
        if est is not None and est.fine_rest_s:
            info["rest_s"] = round(float(est.fine_rest_s), 3)  # the rest the estimate is made of
        noise = self._noise_block()
        notes = list(self.notes)
        if est is not None and est.C_b_n is not None:
            seen, merged = set(), []
            for n in notes + [Note("estimator", w) for w in est.warnings] + list(widened):
                if n.text not in seen:
                    seen.add(n.text)
                    merged.append(n)
            notes = merged
        return AlignmentRecord(status=status, message=message, method=self.opts.method, aiding=self.aiding.names(),
                               site=self.site, input=info, estimate=est, notes=notes, withheld=withheld, noise=noise,
                               guidance=self.guide.as_dict(), session_blocks=True)
