"""The stream side of the aligner: samples in, phases, stored intervals.

:class:`Stream` is the part of :class:`aligner.fine.Aligner` that takes the samples
(:meth:`~Stream.feed`, any batch size), holds them until the rest detector's verdicts
are final, collects the coarse window (restarting it on motion, keeping the longest
short rest for :meth:`~aligner.fine.Aligner.finalize`), cuts the fine data into filter
intervals (preintegrated, with their rest verdicts and their noise thinning), stores
them, and compacts the store (recent blocks consolidated, old rest merged to
:attr:`~Stream.MERGE_S` intervals) so that memory grows with the rest's length, not
with the IMU rate. Phases: ``"coarse"`` until the coarse window is complete, then
``"fine"``, ``"done"`` after :meth:`~aligner.fine.Aligner.finalize`.

It calls back into the aligner for what the phases do: ``_do_coarse(buf)`` when a
coarse window is complete, ``_run(pass, intervals, rest)`` for each new block of
intervals. The state it reads and writes is the aligner's (made in
``Aligner.__init__``): ``_pending``, ``_coarse_buf``, ``_intervals``, ``_rest``,
``_n_merged``, ``_n_big``, ``_detector``, the verdict times, the time and rate fields.
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING

import numpy as np

from . import units as u
from .errors import BadInputError, NoDataError
from .imu import ImuBatch, validate
from .motion import RestDetector
from .strapdown import Intervals, merge_rest, preintegrate, run_starts, sample_steps

if TYPE_CHECKING:
    from .fine import Aligner

#: a motion inside the fine data that turned the vehicle more than this (deg) is a new
#: orientation: the fine filter is re-run over the stored data
TURN_DEG = 2.0


class Stream:
    """Buffering, phases and interval storage of :class:`aligner.fine.Aligner` (which
    inherits it; not used alone)."""

    # ------------------------------------------------------------------ input and the coarse phase
    def _setup(self, batch: ImuBatch):
        rate = batch.rate_hz
        if rate <= 0:
            raise NoDataError("need at least two samples to know the IMU rate")
        if rate < 2.0 * self.config.filter_rate_hz:
            raise BadInputError(
                f"IMU rate {rate:.3g} Hz is too low for the method: it needs at least "
                f"{2 * self.config.filter_rate_hz:.0f} Hz (twice the {self.config.filter_rate_hz:g} Hz filter rate), "
                f"and 50 Hz or more for a useful alignment"
            )
        if not self._lsb_set and (batch.accel_lsb or batch.gyro_lsb):
            self.sensor = self.sensor.with_quantization(batch.accel_lsb, batch.gyro_lsb)
            self._lsb_set = True
        self.rate = rate
        self._dt_nominal = 1.0 / rate
        self._run_const = None  # made from the rate and the sensor
        step = self.sensor.gyro_bias_sigma / self.config.filter_rate_hz  # rad: a prior bias over one filter step
        if self.config.method == "conventional" and self.config.filter_rate_hz < 5.0 and step > 2.5e-3:
            # measured, not a bound: the conventional filter starts at zero gyro bias, and a
            # MEMS bias turns the attitude beyond its linear error model within a slow step
            self.warnings.append(
                f"the conventional filter at {self.config.filter_rate_hz:g} Hz with this gyro's bias prior "
                f"({self.sensor.gyro_bias_sigma / u.DPH:.0f} deg/h, {np.degrees(step):.2f} deg over one filter step) "
                "may report sigmas that are too small: on industrial MEMS it was measured inconsistent below 5 Hz "
                "(NEES 26.9 over 4 seeds at 2 Hz, 4.5 over 50 at 5 and 10 Hz); use 5 Hz or more, or the proposed method"
            )
        s = self.sensor
        self._detector = RestDetector(
            window=s.rest_window,
            max_rotation=s.rest_max_rotation,
            max_accel_change=s.rest_max_accel_change,
            gyro_sigma=s.gyro_sample_sigma(rate),
            accel_sigma=s.accel_sample_sigma(rate),
        )

    def feed(self, batch: ImuBatch) -> None:
        """Add consecutive samples (any batch size)."""
        if len(batch) == 0:
            return
        validate(batch, g=self.site.g)
        if self._t_last is not None and batch.t[0] <= self._t_last:
            raise BadInputError(
                f"sample time {batch.t[0]:.6f} s is not after the previous {self._t_last:.6f} s: the clock went back (reboot?)"
            )
        if self._detector is None:
            self._setup(batch)
            self.t_first = float(batch.t[0])
        self._t_last = float(batch.t[-1])
        self.n_samples += len(batch)
        self._final = None
        verdicts = self._detector.feed(batch.t, batch.gyro, batch.accel)
        self._pending.append(batch)
        if any(not r for _, r in verdicts):
            self._motion_seen = True
        if self.phase == "coarse":
            self._coarse_step()
        if self.phase == "fine":
            self._fine_step()

    def snapshot(self) -> "Aligner":
        """A copy to continue or finalize independently (cheap: the stored intervals and
        batches are never modified in place, so only the mutable state is copied)."""
        c = copy.copy(self)
        c._pass = copy.deepcopy(self._pass)
        c._detector = copy.deepcopy(self._detector)
        for name in ("_intervals", "_rest", "_pending", "_coarse_buf", "warnings"):
            setattr(c, name, list(getattr(self, name)))
        return c

    @property
    def detector(self) -> RestDetector | None:
        """The stationarity detector (None before the first sample)."""
        return self._detector

    def coarse_rest_s(self) -> float:
        """Seconds of uninterrupted rest collected towards the coarse window (coarse phase)."""
        parts = [b for b in self._coarse_buf if len(b)] if self.phase == "coarse" else []
        if not parts:
            return 0.0
        return float(parts[-1].t[-1] - parts[0].t[0] + self._dt_nominal)

    def _judged_until(self) -> float:
        """The time up to which the rest detector's verdicts are final (every verdict at
        the end of the data)."""
        det = self._detector
        if self._flushing:
            return det.history_t[-1] if det.history_t else -np.inf
        return det.final_until

    def _coarse_step(self):
        """Collect the first ``coarse_s`` of uninterrupted rest; restart on motion. What
        follows the window stays pending for the fine filter."""
        judged = self._judged_until()
        if judged == self._coarse_judged:
            return  # no new verdict since the last step: nothing to take (a small feed)
        self._coarse_judged = judged
        allb = ImuBatch.concat(self._pending)
        # the samples are in time order, so the judged ones are a prefix
        j = int(np.searchsorted(allb.t, judged + 1e-9, side="right"))
        new, later = allb[:j], allb[j:]
        self._pending = [later]
        if len(new) == 0:
            return
        # the buffer holds only rest that was judged before (a window's verdict does not
        # change), so only the new samples are looked up, and the buffer is joined only
        # when there is something to decide (a batch at a time, joining it at every
        # call would make the coarse window quadratic)
        nb = sum(len(b) for b in self._coarse_buf)
        rest_new = self._detector.rest_at(new.t)
        if rest_new.all():
            t0 = next(b.t[0] for b in self._coarse_buf if len(b)) if nb else new.t[0]
            if not new.t[-1] - t0 + self._dt_nominal >= self.config.coarse_s - 1e-9:
                self._coarse_buf.append(new)
                return
        cand = ImuBatch.concat(self._coarse_buf + [new])
        self._coarse_buf = []
        rest = np.concatenate([np.ones(nb, bool), rest_new]) if nb else rest_new
        start = 0
        while start < len(cand):
            moving = np.flatnonzero(~rest[start:]) + start
            end = int(moving[0]) if len(moving) else len(cand)
            if end > start and cand.t[end - 1] - cand.t[start] + self._dt_nominal >= self.config.coarse_s - 1e-9:
                i_end = start + int(np.searchsorted(cand.t[start:end], cand.t[start] + self.config.coarse_s - self._dt_nominal - 1e-9)) + 1
                self._pending = [cand[i_end:], later]
                self._do_coarse(cand[start:i_end])
                return
            if not len(moving):
                self._coarse_buf = [cand[start:]]
                return
            if end > start:
                self._keep_short_rest(cand[start:end])
                self.warnings.append(
                    f"motion at t = {cand.t[end]:.2f} s during coarse alignment: coarse window restarted"
                )
            after = np.flatnonzero(rest[end:])
            if not len(after):
                return
            start = end + int(after[0])

    #: s, the least rest an alignment is made from when the data hold no full coarse window
    #: (before the vehicle moves or the log ends): its sigmas are then that span's
    MIN_REST_S = 5.0

    def _keep_short_rest(self, buf: ImuBatch):
        """Keep the longest rest span shorter than the coarse window, for :meth:`finalize`
        when no full window comes (at most ``coarse_s`` of samples)."""
        if len(buf) < 2:
            return
        have = float(buf.t[-1] - buf.t[0]) + self._dt_nominal
        best = self._short_rest
        if have >= self.MIN_REST_S - 1e-9 and (best is None or have > best.duration + self._dt_nominal):
            self._short_rest = buf

    def _align_short_rest(self) -> bool:
        """At the end of data without a full coarse window: align from the longest rest
        there was, if it reaches :attr:`MIN_REST_S`. Returns whether it did."""
        parts = [b for b in self._coarse_buf if len(b)]
        if parts:
            self._keep_short_rest(ImuBatch.concat(parts))
        buf = self._short_rest
        if buf is None:
            return False
        have = float(buf.t[-1] - buf.t[0]) + self._dt_nominal
        self.warnings.append(
            f"only {have:.1f} s of rest before the vehicle moved or the data ended (the coarse window asks "
            f"{self.config.coarse_s:g} s): aligned from that span, with the sigmas it allows")
        self._coarse_buf, self._pending = [], []
        self._do_coarse(buf)
        return True

    #: an interval holding fewer samples than the rate the stream began at gives by this
    #: factor or more is counted as thinned (below it: a stream's ordinary jitter)
    THIN_MIN = 1.5

    def _thinning(self, iv: Intervals) -> np.ndarray:
        """(K,) factor on each interval's noise variance: 1, or ``T rate / n`` where the
        stream fell below the rate it began at (another request overrode ours, a log that
        thins out). A stream thinned by an autopilot keeps one sample in several: that
        sample carries the full noise of one at the first rate, not the smaller noise of a
        mean over its longer interval that the preintegration takes it to be."""
        with np.errstate(divide="ignore", invalid="ignore"):
            f = np.where(iv.n > 0, iv.T * self.rate / np.maximum(iv.n, 1), 1.0)
        f = np.where(f >= self.THIN_MIN, np.round(f, 1), 1.0)
        if np.any(f > 1.0) and not self._thin_warned:
            self._thin_warned = True
            k = int(np.argmax(f > 1.0))
            self.warnings.append(
                f"the IMU stream thinned to about {self.rate / float(f[k]):.3g} Hz from {self.rate:.3g} Hz at "
                f"t = {float(iv.t_end[k]):.1f} s: its samples are taken as single samples at the first rate, "
                "not as means over the longer interval, and the sigmas widened accordingly")
        return f

    def _fine_step(self):
        judged = self._judged_until()
        if judged == self._fine_judged:
            # no new verdict since the last step, so no interval can have completed (the
            # step before took every one that had): the samples wait, unjoined
            return
        self._fine_judged = judged
        allb = ImuBatch.concat(self._pending)
        if len(allb) == 0:
            return
        period = 1.0 / self.config.filter_rate_hz
        # complete intervals whose samples are all judged by the rest detector
        kidx = np.ceil((allb.t - self._t0_filter) / period - 1e-9).astype(np.int64) - 1
        last_complete = int(np.floor((min(judged, allb.t[-1]) - self._t0_filter) / period + 1e-9))
        # the samples are in time order (imu.validate), so the complete intervals are a prefix
        j = int(np.searchsorted(kidx, last_complete))
        if j == 0:
            self._pending = [allb]
            return
        use = allb[:j]
        self._pending = [allb[j:]]
        t, t_prev = use.t, self._t_prev_end()
        dt = sample_steps(t, t[0] - self._dt_nominal if t_prev is None else t_prev)
        np.minimum(dt, 5 * self._dt_nominal, out=dt)
        starts = run_starts(kidx[:j])
        iv = preintegrate(t, use.gyro, use.accel, dt, starts, use.mag)
        rest = self._detector.rest_at(np.concatenate([iv.t_end, iv.t_end - iv.T + 1e-6])).reshape(2, -1).all(axis=0)
        self._intervals.append(iv)
        self._rest.append(rest)
        self._fine_rest_s += float(np.sum(iv.T[rest]))
        self._fine_rest_thin_s += float(np.sum((iv.T * self._thinning(iv))[rest]))
        self._run(self._pass, iv, rest)
        # the next intervals start where this one ended
        self._detector.forget_before(float(iv.t_end[-1] - iv.T[-1]) - 2 * self.sensor.rest_window)
        if len(self._intervals) - self._n_big > 256:
            self._compact()

    #: s of the newest stored intervals kept at the filter rate (the longest max_fine_s of
    #: the sensor profiles: an alignment within them never sees a coarsened interval)
    KEEP_FULL_S = 900.0
    #: s, the length of a coarsened rest interval
    MERGE_S = 1.0

    def _compact(self):
        """Consolidate the recent small blocks into one (copies of this aligner share the
        blocks), and merge rest older than the newest :attr:`KEEP_FULL_S` into
        :attr:`MERGE_S` intervals: what a second pass needs of a long rest is its sums,
        so memory grows with the rest's length over MERGE_S, not with the filter rate
        (the current pass has already used every stored interval). Blocks are never
        re-concatenated, so a long stream does not churn (and fragment) the heap with
        ever larger copies.

        The second pass over 1-s steps is a little less efficient (the conventional
        filter's bias sigma 3% larger on two-position with all of its rest coarsened),
        and says so in its own sigma."""
        nb = self._n_big
        self._intervals[nb:] = [Intervals.concat(self._intervals[nb:])]
        self._rest[nb:] = [np.concatenate(self._rest[nb:])]
        self._n_big = nb + 1
        nm = self._n_merged
        keep = int(self.KEEP_FULL_S * self.config.filter_rate_hz)
        full = [len(b) for b in self._intervals[nm:]]
        if sum(full) <= keep + max(256, keep // 4):
            return
        # the oldest full-rate blocks, as long as the newest `keep` intervals stay
        k, left = 0, sum(full)
        while k < len(full) - 1 and left - full[k] >= keep:
            left -= full[k]
            k += 1
        if k == 0:
            return
        old = Intervals.concat(self._intervals[nm:nm + k])
        merged, mrest = merge_rest(old, np.concatenate(self._rest[nm:nm + k]), self.MERGE_S)
        self._intervals[nm:nm + k] = [merged]
        self._rest[nm:nm + k] = [mrest]
        self._n_merged = nm + 1
        self._n_big -= k - 1

    def _t_prev_end(self):
        for iv in reversed(self._intervals):
            if len(iv):
                return float(iv.t_end[-1])
        return None

    # one pass over intervals ------------------------------------------------
    def _all_intervals(self):
        iv = Intervals.concat(self._intervals)
        rest = np.concatenate(self._rest) if self._rest else np.zeros(0, bool)
        self._intervals = [iv]
        self._rest = [rest]
        self._n_merged, self._n_big = 0, 1
        return iv, rest

    def _fine_motion(self) -> list:
        """The motion events inside the fine filter's data (motion before the coarse
        window, such as handling at power-up, is simply not part of it)."""
        if self._detector is None:
            return []
        first = self._intervals[0] if self._intervals else None
        t_fine0 = float(first.t_end[0] - first.T[0]) if first is not None and len(first) else np.inf
        margin = self.sensor.rest_window
        return [e for e in self._detector.events if e.t_end is None or e.t_end > t_fine0 + margin]

    def _turn_end(self) -> float | None:
        """End time of the latest turn inside the fine data when the vehicle is at rest
        again, else None."""
        if self._detector is None or self._detector.moving:
            return None
        ends = [e.t_end for e in self._fine_motion() if e.t_end is not None and e.max_rotation_deg > TURN_DEG]
        return max(ends) if ends else None

    def _status_phase(self):
        if self._detector is None:
            return "waiting"
        return self.phase
