"""Is the vehicle at rest? A windowed stationarity detector that tolerates sway.

A base that rocks in place (a vehicle on its gear in wind, an engine running) rotates
and accelerates, but its attitude stays within a bounded excursion about a mean and its
velocity averages zero: that is rest. A vehicle that turns, drives, is carried or takes
off leaves that bound: that is motion.

Each window (``SensorModel.rest_window``, 0.5 s by default) gives, vectorized over its
samples, the net gyro angle, the window means of the integrated gyro angle, of the time
and of the specific force. Per window, then:

- the *reference* is a straight line fitted (exponentially weighted, horizon
  ``ref_horizon_s``) to the integrated gyro angle of the rest windows: its slope is the
  long-mean rate (Earth rate, gyro bias and the rectified coning of a sway), so the sway
  itself does not leak into it; the weighted mean specific force over the same windows is
  the specific force at the line's mean attitude;
- the *excursion* is the integrated angle less the line, at the window's end and on
  average over it: a sway keeps it within its amplitude, a turn or a drift makes it grow;
- the *translation* test compares the tilt that the accelerometers see
  (``-(f_0 x f) / |f_0|^2`` from the window-mean specific force ``f``, small angles about
  the reference's first window ``f_0``) with the gyro angle across gravity: on a base that
  only rotates they differ by a constant plus the reference rate (the same line fit), so
  a sway, whatever its phase, is not taken for an acceleration, while a horizontal
  acceleration ``a`` makes them differ by ``a / g``; along gravity, the size of ``f``
  against its mean.

A window is rest while the excursion stays within ``max_excursion`` (or six sigma of
the gyro noise over the horizon, if more) and the unexplained specific-force change
within ``max_accel_change`` (or six sigma of the window mean's noise). Motion ends when
``settle_windows`` windows in a row each turn less than ``max_rotation`` (relative to
the reference rate), or when over the last ``settle_s`` the integrated angle has stayed
within ``0.75 max_excursion`` of its middle (a base that sways again once stopped); in
both cases with no acceleration left: the specific force must be gravity as the rest
attitude, carried through the motion by the gyros, sees it. As a last resort, windows
that stay still with an unchanged specific force over the whole ``settle_s`` end it too
(after a long or violent motion the carried attitude can be off by more than allowed
for). The reference then starts afresh, its rate carried over as a prior.

Limits: a rotation slower than about ``max_excursion / ref_horizon_s`` (0.03 deg/s by
default) is taken for a change of the gyro bias; once moving, a rotation of less than
``max_rotation`` per window (0.4 deg/s by default) is taken for the end of the motion.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from .strapdown import run_counts, run_starts, sample_steps

#: after a motion, a swaying base counts as stopped once its gyro angle (less the
#: reference rate) has stayed within this share of the excursion limit of its middle
#: over ``settle_s``
_SETTLE_SHARE = 0.75
#: the prior weight of the carried-over rate after a motion, s^2 per s of window: as much
#: as the windows of 10 s of rest (sum of (t - t_mean)^2 over windows of w spanning 10 s,
#: times w)
_PRIOR_S3 = 10.0**3 / 12.0
#: the fitted quantities: gyro angle (3), gyro angle across gravity less the tilt the
#: accelerometers see (3), size of the specific force (1)
_NY = 7
_R3 = range(3)
_R7 = range(_NY)
#: s of a reference before its windows count in the sway statistics: a line fitted to
#: less than a sway period or two leaves part of the sway in its residuals
_STAT_WARMUP_S = 10.0
#: least rest windows before the sway statistics can report a disturbance
_MIN_STAT_WINDOWS = 4


def _rotation(phi) -> np.ndarray:
    """The rotation matrix of rotation vector ``phi`` ((3,) rad), Rodrigues' formula."""
    a2 = float(phi @ phi)
    K = np.array([[0.0, -phi[2], phi[1]], [phi[2], 0.0, -phi[0]], [-phi[1], phi[0], 0.0]])
    if a2 < 1e-12:
        return np.eye(3) + K + 0.5 * (K @ K)
    a = math.sqrt(a2)
    return np.eye(3) + (math.sin(a) / a) * K + ((1.0 - math.cos(a)) / a2) * (K @ K)


@dataclass
class MotionEvent:
    """One motion: from the start of the window that first left rest to the end of the
    window that ended it (None while it lasts).

    Attributes
    ----------
    t_start, t_end : s
    max_rotation_deg : deg, largest net rotation within one window, relative to the
        reference rate
    max_accel_change_m_s2 : m/s^2, largest change of a window-mean specific force that
        the attitude excursion does not explain
    max_excursion_deg : deg, largest angle of the integrated gyro from the rest attitude
        before the motion (a 180 deg turn reaches about 180)
    """

    t_start: float
    t_end: float | None
    max_rotation_deg: float
    max_accel_change_m_s2: float
    max_excursion_deg: float = 0.0


@dataclass(frozen=True)
class Disturbance:
    """What the base did during the current rest (since the stream started or the last
    motion ended).

    Attributes
    ----------
    swaying : bool, the attitude excursion rms is above 5 sigma of what the profile's
        gyro white noise gives it: the gyros saw the base rotate (sway, rocking, or more
        gyro noise than the profile says)
    rest_s : s of rest windows the statistics cover (the first 10 s of a rest, while
        the reference is still young, are not among them)
    excursion_rms : (3,) rad, rms of the attitude excursion about the reference (body axes)
    excursion_max : rad, largest excursion angle
    sway_rate_rms : (3,) rad/s, rms of the window-mean rate about the reference rate
    excursion_noise : rad, 1 sigma of the excursion that the profile's gyro white noise
        alone gives (over ``ref_horizon_s``)

    Notes
    -----
    Broadband vibration (tens of Hz) moves the attitude by micro-radians and averages out
    within a window: it shows here only through the sway it comes with. Its sample spread
    is the noise estimator's to measure.
    """

    swaying: bool
    rest_s: float
    excursion_rms: np.ndarray
    excursion_max: float
    sway_rate_rms: np.ndarray
    excursion_noise: float


@dataclass
class RestDetector:
    """Streaming detector. Feed ``(t, gyro, accel)`` arrays; read the verdicts.

    Parameters
    ----------
    window : s
    max_rotation : rad per window; once moving, windows turning less than this (with no
        acceleration left) end the motion
    max_accel_change : m/s^2, largest acceleration (specific force that the attitude
        excursion does not explain) still called rest
    gyro_sigma, accel_sigma : per-sample white noise sigmas (rad/s, m/s^2)
    settle_windows : quiet windows in a row that end a motion
    max_excursion : rad, largest attitude excursion about the reference still called rest
        (``SensorModel.rest_max_excursion``)
    ref_horizon_s : s, time constant of the reference's exponential weights
    settle_s : s, span over which a swaying base must stay within bounds to end a motion

    Attributes
    ----------
    moving : bool, a motion is in progress
    events : list of :class:`MotionEvent`
    history_t, history_rest : per-window end time (s) and rest verdict
    swaying : bool (property), the gyros saw the base rotate during the current rest
    """

    window: float
    max_rotation: float
    max_accel_change: float
    gyro_sigma: float
    accel_sigma: float
    settle_windows: int = 2
    max_excursion: float = math.radians(1.0)
    ref_horizon_s: float = 30.0
    settle_s: float = 6.0
    _buf_t: list = field(default_factory=list)
    _buf_g: list = field(default_factory=list)
    _buf_a: list = field(default_factory=list)
    _E: list = field(default_factory=lambda: [0.0, 0.0, 0.0])  # raw gyro angle at the last window end, rad
    _t0: float = 0.0  # time origin of the line fit, s
    # exponentially weighted sums over the reference's rest windows (tau = t - _t0):
    # w, w tau, w tau^2 (floats); w y, w tau y (_NY lists); w f (3)
    _S: list | None = None
    _bp: list | None = None  # prior slope of y (_NY)
    _P: float = 0.0  # its weight, s^2
    _f0: list | None = None  # the specific force of the reference's first window, m/s^2
    _f0_2: float = 0.0
    _u0: list | None = None
    _b: list | None = None  # the reference rate at the latest window, rad/s
    _quiet_run: int = 0
    _Cm: np.ndarray | None = None  # during a motion: the body now from the rest attitude
    _turned: float = 0.0  # rad turned since the motion started
    _k_moving: int = 0  # windows since the motion started
    _cone: float = 0.0  # rad, how much the motion's window rotations failed to commute
    _dw_prev: list | None = None
    _recent: deque | None = None
    _stat: list | None = None
    _ramps: dict = field(default_factory=dict)
    moving: bool = False
    t_window_start: float | None = None
    events: list = field(default_factory=list)
    # per-window history: (t_end, at_rest)
    history_t: list = field(default_factory=list)
    history_rest: list = field(default_factory=list)

    # ------------------------------------------------------------------ feeding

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
        g = gg[:j]
        n = run_counts(starts, j)
        ends = starts + n - 1
        T = np.add.reduceat(dt, starts)
        t_mean = np.add.reduceat(tt[:j], starts) / n
        mean_f = np.add.reduceat(aa[:j], starts, axis=0) / n[:, None]
        # the gyro angle E (E_k = E_start + sum_{i <= k} g_i dt_i): its value at each
        # window's end, its net change over the window, and its mean over the window's
        # samples, all from one running sum
        cs = g * dt[:, None]
        np.cumsum(cs, axis=0, out=cs)
        E0 = np.asarray(self._E, dtype=float)
        cs_end = cs[ends]
        w_all = cs_end.copy()
        w_all[1:] -= cs_end[:-1]
        E_means = (E0 + np.add.reduceat(cs, starts, axis=0) / n[:, None]).tolist()
        E_ends = (E0 + cs_end).tolist()
        for m, te, tm, Ti, f, w, E, E_mean in zip(n.tolist(), tt[ends].tolist(), t_mean.tolist(), T.tolist(),
                                                  mean_f.tolist(), w_all.tolist(), E_ends, E_means):
            out.append(self._judge(te, tm, Ti, m, w, E, E_mean, f))
        self._E = E_ends[-1]
        self.t_window_start += nwin * self.window
        self._buf_t = [tt[j:]]
        self._buf_g = [gg[j:]]
        self._buf_a = [aa[j:]]
        return out

    # ------------------------------------------------------------------ the verdict

    def _restart(self, t_origin: float, b_prior) -> None:
        """A new reference (stream start, or a new orientation after a motion, with the
        rate before it as a prior)."""
        self._t0 = t_origin
        self._S = [0.0, 0.0, 0.0, [0.0] * _NY, [0.0] * _NY, [0.0] * 3]
        self._bp = [0.0] * _NY
        self._P = 0.0
        if b_prior is not None:
            self._bp[:3] = list(b_prior)
            self._P = _PRIOR_S3 / self.window
        self._f0 = None
        # rest statistics: windows, rest s, sum x^2 (3), max |x|, sum rate dev^2 (3),
        # sum of the excursion's noise variance
        self._stat = [0, 0.0, [0.0] * 3, 0.0, [0.0] * 3, 0.0]

    def _ramp(self, m: int) -> np.ndarray:
        """``(m - r) / m`` for ``r = 0 .. m-1``: how many of a window's m samples each
        sample's increment reaches, over m."""
        r = self._ramps.get(m)
        if r is None:
            r = self._ramps[m] = (m - np.arange(m, dtype=float)) / m
        return r

    def _judge(self, t_end, t_mean, T, n, w, E_end, E_mean, f):
        """The verdict of one window: times (s), duration T (s), n samples, net gyro angle
        w, gyro angle at the end and mean over the window (rad), mean specific force f
        (m/s^2); all lists."""
        if self._S is None:
            self._restart(t_end - T, None)
            self._recent = deque(maxlen=max(self.settle_windows, int(math.ceil(self.settle_s / self.window))))
        if self._f0 is None:
            self._f0 = f
            self._f0_2 = max(f[0] * f[0] + f[1] * f[1] + f[2] * f[2], 1e-12)  # (no free fall at rest)
            r = 1.0 / math.sqrt(self._f0_2)
            self._u0 = [f[0] * r, f[1] * r, f[2] * r]
            bp = self._bp
            u0 = self._u0
            ub = u0[0] * bp[0] + u0[1] * bp[1] + u0[2] * bp[2]
            bp[3:6] = [bp[i] - u0[i] * ub for i in _R3]  # the prior rate across gravity
        S = self._S
        f0, u0, f0_2 = self._f0, self._u0, self._f0_2
        # what is fitted: the window-mean gyro angle E; d, the gyro angle across gravity
        # plus the tilt the accelerometers see, (f0 x f) / |f0|^2 (a constant plus the
        # reference rate on a base that only rotates, a jump where it accelerates); |f|
        uE = u0[0] * E_mean[0] + u0[1] * E_mean[1] + u0[2] * E_mean[2]
        y = E_mean + [
            E_mean[0] - u0[0] * uE + (f0[1] * f[2] - f0[2] * f[1]) / f0_2,
            E_mean[1] - u0[1] * uE + (f0[2] * f[0] - f0[0] * f[2]) / f0_2,
            E_mean[2] - u0[2] * uE + (f0[0] * f[1] - f0[1] * f[0]) / f0_2,
            math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]),
        ]
        lam = math.exp(-T / self.ref_horizon_s)
        tau = t_mean - self._t0
        if self.moving:
            # the reference of the rest before the motion, without the moving window
            s0, s1, s2, sY, s1Y, sf = S
            P = self._P
        else:
            # the reference with this window in it (a fresh one has only this window)
            s0 = lam * S[0] + 1.0
            s1 = lam * S[1] + tau
            s2 = lam * S[2] + tau * tau
            sY = [lam * a + b for a, b in zip(S[3], y)]
            s1Y = [lam * a + tau * b for a, b in zip(S[4], y)]
            sf = [lam * a + b for a, b in zip(S[5], f)]
            P = lam * self._P
        if s0 <= 0.0:  # moving since the first window: no rest to refer to yet, only this window
            s0, s1, s2, sY, s1Y = 1.0, tau, tau * tau, list(y), [tau * v for v in y]
        tbar = s1 / s0
        Ybar = [v / s0 for v in sY]
        stt = max(s2 - s1 * tbar, 0.0) + P
        if stt > 1e-9 * T * T:
            bY = [(s1Y[i] - tbar * sY[i] + P * self._bp[i]) / stt for i in _R7]
            bY[6] = 0.0  # the size of the specific force: its mean
        else:  # one window: its own mean rate
            b = [v / T for v in w]
            ub = u0[0] * b[0] + u0[1] * b[1] + u0[2] * b[2]
            bY = b + [b[i] - u0[i] * ub for i in _R3] + [0.0]
        b = bY[:3]
        dtau = tau - tbar
        res = [y[i] - Ybar[i] - bY[i] * dtau for i in _R7]
        de = t_end - self._t0 - tbar
        x_end = [E_end[i] - Ybar[i] - b[i] * de for i in _R3]
        d_w = [w[i] - b[i] * T for i in _R3]
        rot = math.sqrt(d_w[0] * d_w[0] + d_w[1] * d_w[1] + d_w[2] * d_w[2])
        xe2 = x_end[0] * x_end[0] + x_end[1] * x_end[1] + x_end[2] * x_end[2]
        exc = math.sqrt(max(xe2, res[0] * res[0] + res[1] * res[1] + res[2] * res[2]))
        # acceleration across gravity and along it
        dfa = math.sqrt((res[3] * res[3] + res[4] * res[4] + res[5] * res[5]) * f0_2 + res[6] * res[6])
        sig_win = self.gyro_sigma * T / math.sqrt(n)  # noise of one window's net angle
        sig_x = sig_win * math.sqrt(self.ref_horizon_s / T)
        rot_thr = max(self.max_rotation, 6.0 * sig_win)
        exc_thr = max(self.max_excursion, 6.0 * sig_x)
        acc_thr = max(self.max_accel_change, 6.0 * self.accel_sigma / math.sqrt(n))
        quiet = exc < exc_thr and dfa < acc_thr
        if self.moving:
            dfa, acc_thr = self._carry(t_end, t_mean, T, w, E_end, E_mean, f, b, d_w, rot, sf, s0, sig_win, acc_thr)
        elif not quiet:
            self.moving = True
            self._quiet_run = 0
            self._Cm = _rotation(np.array(x_end))  # the body at this window's end from the rest attitude
            self._turned = math.sqrt(xe2)
            self._k_moving = 0
            self._cone = 0.0
            self._dw_prev = d_w
            self.events.append(MotionEvent(t_end - T, None, math.degrees(rot), dfa, math.degrees(exc)))
            if self.history_rest and self.history_rest[-1]:
                # the onset guard: a motion starts within the window before the one that
                # crossed the thresholds (a turn's ramp, a drive's first push), so that
                # window is not rest either
                self.history_rest[-1] = False
        self._recent.append((t_end, E_end, rot, dfa, f))
        self._b = b
        if self.moving and self._k_moving > 0:
            ev = self.events[-1]
            ev.max_rotation_deg = max(ev.max_rotation_deg, math.degrees(rot))
            ev.max_accel_change_m_s2 = max(ev.max_accel_change_m_s2, dfa)
            ev.max_excursion_deg = max(ev.max_excursion_deg, math.degrees(exc))
            if self._settled(b, rot_thr, exc_thr, acc_thr):
                self.moving = False
                ev.t_end = t_end
                # new orientation: learn the reference afresh from this window
                self._restart(t_end - T, b)
                self._judge_seed(t_mean, E_mean, f)
                self.history_t.append(t_end)
                self.history_rest.append(True)
                return (t_end, True)
        at_rest = quiet and not self.moving
        if at_rest:
            self._S = [s0, s1, s2, sY, s1Y, sf]
            self._P = P
        if at_rest and t_end - self._t0 > _STAT_WARMUP_S:
            st = self._stat
            st[0] += 1
            st[1] += T
            st[2] = [a + v * v for a, v in zip(st[2], x_end)]
            st[3] = max(st[3], math.sqrt(xe2))
            st[4] = [a + v * v / (T * T) for a, v in zip(st[4], d_w)]
            st[5] += sig_x * sig_x
        self.history_t.append(t_end)
        self.history_rest.append(at_rest)
        return (t_end, at_rest)

    def _judge_seed(self, t_mean, E, f) -> None:
        """Seed a fresh reference with one window (the one that ended a motion)."""
        self._f0 = f
        self._f0_2 = max(f[0] * f[0] + f[1] * f[1] + f[2] * f[2], 1e-12)
        r = 1.0 / math.sqrt(self._f0_2)
        u0 = self._u0 = [f[0] * r, f[1] * r, f[2] * r]
        bp = self._bp
        ub = u0[0] * bp[0] + u0[1] * bp[1] + u0[2] * bp[2]
        bp[3:6] = [bp[i] - u0[i] * ub for i in _R3]
        uE = u0[0] * E[0] + u0[1] * E[1] + u0[2] * E[2]
        y = E + [E[i] - u0[i] * uE for i in _R3] + [math.sqrt(self._f0_2)]
        tau = t_mean - self._t0
        self._S = [1.0, tau, tau * tau, y, [tau * v for v in y], list(f)]

    def _carry(self, t_end, t_mean, T, w, E_end, E_mean, f, b, d_w, rot, sf, s0, sig_win, acc_thr):
        """During a motion: carry the rest attitude through it with the gyros (less the
        reference rate), so that gravity is told from acceleration at any angle. Returns
        the acceleration left and its threshold."""
        bb = np.array(b)
        # to the window's mean: the mean angle less the angle at its start
        C_mid = self._Cm @ _rotation(np.array(E_mean) - np.array(E_end) + np.array(w) - bb * (t_mean - t_end + T))
        self._Cm = self._Cm @ _rotation(np.array(d_w))
        self._turned += rot
        self._k_moving += 1
        # composing window rotations drops the coning within them: as much as the
        # windows' rotations fail to commute with each other, allowed for
        p = self._dw_prev
        c = (p[1] * d_w[2] - p[2] * d_w[1], p[2] * d_w[0] - p[0] * d_w[2], p[0] * d_w[1] - p[1] * d_w[0])
        self._cone += math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
        self._dw_prev = d_w
        f_ref = np.array(sf) / s0
        d_f = np.array(f) - f_ref @ C_mid
        dfa = math.sqrt(float(d_f @ d_f))
        # what the gyro noise, a 0.2 % scale factor and that coning let the carried
        # attitude err by
        g_ref = math.sqrt(float(f_ref @ f_ref))
        err = 6.0 * sig_win * math.sqrt(self._k_moving) + 2e-3 * self._turned + self._cone
        return dfa, max(acc_thr, g_ref * err)

    def _settled(self, b, rot_thr, exc_thr, acc_thr) -> bool:
        """Whether the motion has ended with this window (the newest in ``_recent``):
        ``settle_windows`` still windows in a row, or a base swaying within bounds over
        the last ``settle_s``, either with no acceleration left (the specific force is
        gravity carried through the motion by the gyros); or, as a last resort, windows
        still and a specific force unchanged over the whole ``settle_s`` (after a long or
        violent motion the carried attitude can be off by more than allowed for)."""
        t_new, _, rot, dfa, f_new = self._recent[-1]
        self._quiet_run = self._quiet_run + 1 if (rot < rot_thr and dfa < acc_thr) else 0
        if self._quiet_run >= self.settle_windows:
            return True
        if self._k_moving < self._recent.maxlen:  # the span holds only windows of the motion
            return False
        if max(r[2] for r in self._recent) < rot_thr:
            lim = self.max_accel_change * self.max_accel_change
            if all((r[4][0] - f_new[0]) ** 2 + (r[4][1] - f_new[1]) ** 2 + (r[4][2] - f_new[2]) ** 2 < lim
                   for r in self._recent):
                return True
        if max(r[3] for r in self._recent) >= acc_thr:
            return False
        dt = np.array([r[0] for r in self._recent]) - t_new
        E = np.array([r[1] for r in self._recent]) - np.array(b)[None, :] * dt[:, None]
        return bool(np.max(np.ptp(E, axis=0)) <= 2.0 * _SETTLE_SHARE * exc_thr)

    # ------------------------------------------------------------------ what was seen

    def disturbance(self) -> Disturbance:
        """Sway seen during the current rest (see :class:`Disturbance`); all zero and
        False before a few rest windows."""
        z = np.zeros(3)
        st = self._stat
        if st is None or st[0] < _MIN_STAT_WINDOWS:
            return Disturbance(False, 0.0 if st is None else st[1], z, 0.0, z, 0.0)
        k = st[0]
        x_rms = np.sqrt(np.array(st[2]) / k)
        sig_x = math.sqrt(st[5] / k)
        return Disturbance(bool(np.max(x_rms) > 5.0 * sig_x), st[1], x_rms, st[3], np.sqrt(np.array(st[4]) / k), sig_x)

    @property
    def swaying(self) -> bool:
        """Whether the gyros saw the base rotate during the current rest (see
        :attr:`Disturbance.swaying`)."""
        return self.disturbance().swaying

    @property
    def reference_rate(self) -> np.ndarray | None:
        """(3,) rad/s, the reference rate (long-mean gyro over the rest) at the latest window."""
        return None if self._b is None else np.array(self._b)

    # ------------------------------------------------------------------ history

    def forget_before(self, t: float) -> None:
        """Drop the verdicts of windows that ended before ``t`` (the caller will not ask
        about them again): the history stays as long as what is still pending, not as
        long as the stream (a copy of the detector, taken at every live feed, stays cheap)."""
        i = bisect.bisect_left(self.history_t, t - 1e-9)
        if i > 64:
            del self.history_t[:i], self.history_rest[:i]

    @property
    def final_until(self) -> float:
        """End time of the windows whose verdicts are final (-inf before the first): a
        motion verdict is at once, a rest verdict once the next window is judged (the
        onset guard may still take it out of the rest)."""
        h = self.history_t
        if not h:
            return -math.inf
        if not self.history_rest[-1]:
            return h[-1]
        return h[-2] if len(h) > 1 else -math.inf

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
