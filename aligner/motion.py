"""Is the vehicle at rest? A windowed stationarity detector.

Each window (``SensorModel.rest_window``, 0.5 s by default) is compared with a
reference learnt from the rest windows before it:
- rotation: the net angle of ``gyro - reference rate`` over the window; a push of a few
  degrees per second trips it within a window, while sway of a few hundredths of a
  degree (scenario ``gusty``) does not;
- specific force: the change of the window mean against the reference mean.
Thresholds are the profile's limits or six sigma of the sensor noise over the window,
whichever is larger. Works on batches (vectorized over windows) and streams.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from .strapdown import run_counts, run_starts, sample_steps


@dataclass
class MotionEvent:
    t_start: float
    t_end: float | None
    max_rotation_deg: float
    max_accel_change_m_s2: float


@dataclass
class RestDetector:
    """Streaming detector. Feed ``(t, gyro, accel)`` arrays; read ``windows`` flags.

    Parameters
    ----------
    window : s
    max_rotation : rad per window
    max_accel_change : m/s^2
    gyro_sigma, accel_sigma : per-sample white noise sigmas (rad/s, m/s^2)
    """

    window: float
    max_rotation: float
    max_accel_change: float
    gyro_sigma: float
    accel_sigma: float
    settle_windows: int = 2
    _buf_t: list = field(default_factory=list)
    _buf_g: list = field(default_factory=list)
    _buf_a: list = field(default_factory=list)
    _ref_w: np.ndarray | None = None
    _ref_f: np.ndarray | None = None
    _n_ref: int = 0
    _quiet_run: int = 0
    moving: bool = False
    t_window_start: float | None = None
    events: list = field(default_factory=list)
    # per-window history: (t_end, at_rest, rotation_rad, accel_change)
    history_t: list = field(default_factory=list)
    history_rest: list = field(default_factory=list)

    def feed(self, t, gyro, accel):
        """Add samples; return a list of ``(t_end, at_rest)`` for each window completed."""
        out = []
        if len(t) == 0:
            return out
        if self.t_window_start is None:
            self.t_window_start = float(t[0]) - (float(t[1] - t[0]) if len(t) > 1 else 0.0)
        self._buf_t.append(np.asarray(t))
        self._buf_g.append(np.asarray(gyro))
        self._buf_a.append(np.asarray(accel))
        if math.floor((float(t[-1]) - self.t_window_start) / self.window + 1e-9) <= 0:
            return out  # no window completed: the samples wait (joining them at every small feed is quadratic)
        tt = np.concatenate(self._buf_t)
        gg = np.concatenate(self._buf_g)
        aa = np.concatenate(self._buf_a)
        # window j holds the samples with t in (start + j w, start + (j+1) w]
        k = np.ceil((tt - self.t_window_start) / self.window - 1e-9).astype(np.int64) - 1
        nwin = int(np.floor((tt[-1] - self.t_window_start) / self.window + 1e-9))
        # the samples are in time order, so the complete windows are a prefix (views)
        j = int(np.searchsorted(k, nwin)) if nwin > 0 else 0
        if j == 0:
            return out
        starts = run_starts(k[:j])
        dt = sample_steps(tt[:j], tt[0] - (tt[1] - tt[0] if len(tt) > 1 else 0.0))
        sum_w = np.add.reduceat(gg[:j] * dt[:, None], starts, axis=0)
        sum_t = np.add.reduceat(dt, starts)
        n = run_counts(starts, j)
        mean_f = np.add.reduceat(aa[:j], starts, axis=0) / n[:, None]
        t_end = tt[starts + n - 1]
        for i in range(len(starts)):
            out.append(self._judge(float(t_end[i]), sum_w[i], float(sum_t[i]), mean_f[i], int(n[i])))
        self.t_window_start += nwin * self.window
        self._buf_t = [tt[j:]]
        self._buf_g = [gg[j:]]
        self._buf_a = [aa[j:]]
        return out

    def _judge(self, t_end, sum_w, T, mean_f, n):
        if self._ref_w is None:
            self._ref_w = sum_w / T
            self._ref_f = mean_f
            self._n_ref = 1
            self.history_t.append(t_end)
            self.history_rest.append(True)
            return (t_end, True)
        d_w = sum_w - self._ref_w * T
        d_f = mean_f - self._ref_f
        rot = math.sqrt(float(d_w @ d_w))  # np.linalg.norm's sqrt of the dot, without its overhead
        dfa = math.sqrt(float(d_f @ d_f))
        rot_thr = max(self.max_rotation, 6.0 * self.gyro_sigma * math.sqrt(n) * T / n)
        acc_thr = max(self.max_accel_change, 6.0 * self.accel_sigma / math.sqrt(n))
        quiet = rot < rot_thr and dfa < acc_thr
        if quiet:
            self._quiet_run += 1
        else:
            self._quiet_run = 0
        if not self.moving and not quiet:
            self.moving = True
            self.events.append(MotionEvent(t_end - T, None, np.rad2deg(rot), dfa))
        elif self.moving:
            ev = self.events[-1]
            ev.max_rotation_deg = max(ev.max_rotation_deg, np.rad2deg(rot))
            ev.max_accel_change_m_s2 = max(ev.max_accel_change_m_s2, dfa)
            if self._quiet_run >= self.settle_windows:
                self.moving = False
                ev.t_end = t_end
                # new orientation: learn the reference afresh
                self._ref_w = sum_w / T
                self._ref_f = mean_f
                self._n_ref = 1
        at_rest = quiet and not self.moving
        if at_rest:
            a = 1.0 / min(self._n_ref + 1, 20)
            self._ref_w = (1 - a) * self._ref_w + a * sum_w / T
            self._ref_f = (1 - a) * self._ref_f + a * mean_f
            self._n_ref += 1
        self.history_t.append(t_end)
        self.history_rest.append(at_rest)
        return (t_end, at_rest)

    def forget_before(self, t: float) -> None:
        """Drop the verdicts of windows that ended before ``t`` (the caller will not ask
        about them again): the history stays as long as what is still pending, not as
        long as the stream (a copy of the detector, taken at every live feed, stays cheap)."""
        i = bisect.bisect_left(self.history_t, t - 1e-9)
        if i > 64:
            del self.history_t[:i], self.history_rest[:i]

    def rest_at(self, t_query) -> np.ndarray:
        """Rest flag of the window containing each query time (False where unknown)."""
        if not self.history_t:
            return np.zeros(np.shape(t_query), bool)
        tq = np.asarray(t_query, float)
        # queries are recent: convert only the history from the earliest one on (the
        # whole list each time would make a long stream quadratic)
        i0 = bisect.bisect_left(self.history_t, float(np.min(tq)) - 1e-9) if tq.size else 0
        ht = np.asarray(self.history_t[i0:])
        hr = np.asarray(self.history_rest[i0:])
        i = np.searchsorted(ht, tq - 1e-9)
        ok = i < len(ht)
        out = np.zeros(np.shape(t_query), bool)
        out[ok] = hr[i[ok]]
        return out
