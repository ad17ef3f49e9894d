"""The least sigma the data allow each bias (docs/method.md section 11), and the report
held to it.

A profile's noise is a prior. The rest's own block means say how well their mean is
known: :func:`bias_floor` measures that standard error per body axis (with correlated
noise, a drift, a swaying and a vibrating base counted), :func:`floored` raises every
bias sigma, the level and a gyrocompass heading to it, and
:func:`vertical_rate_checked` holds the conventional filter's vertical gyro bias
against the vertical gyro's own mean when a compass set it. The functions are pure:
:class:`aligner.fine.Aligner` hands them its stored intervals and its report.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from . import earth
from . import units as u
from .observability import OBSERVABLE_RATIO, AxisReport, Estimate
from .stream import TURN_DEG
from .strapdown import Intervals, carry_back, run_starts
from .swayfree import carried, rest_rate

#: s, the least length of the block means whose spread gives a bias sigma's floor
FLOOR_BLOCK_S = 1.0
#: the least number of blocks a block length must leave to count towards the floor
FLOOR_MIN_BLOCKS = 10
#: a drift of the block means beyond this many of its sigmas is a bias instability
DRIFT_SIGMAS = 4.0

#: on a swaying base the floor is made again once the rest has grown by this share
#: (or at the end): carrying every interval costs tens of milliseconds, and a floor
#: from 10 % less data is at most 5 % wider
SWAY_FLOOR_GROWTH = 0.1


def bias_floor(iv: Intervals, rest: np.ndarray, *, swayed: bool, C_end=None, b_g=None, lat: float = 0.0,
               arw: float = 0.0):
    """The least sigma the rest data allow each body-axis bias (method.md section 11):
    the standard error of the mean from the spread of block means over each rest
    segment: at :data:`FLOOR_BLOCK_S`, or at a longer block of x 2, 4, ... (that
    leaves at least :data:`FLOOR_MIN_BLOCKS` blocks) where its spread is larger beyond
    its own uncertainty (so that correlated noise, sway and a drift are counted),
    segments in one orientation pooled and groups combined by their information. A mean
    that drifts beyond :data:`DRIFT_SIGMAS` adds the drift over half its segment: the
    bias at the end is not the mean.

    On a swaying base (``swayed``) the accelerometers' blocks are of the specific
    force with the measured rotation removed (carried back from ``C_end`` with the
    gyro bias ``b_g``: the report's), and the gyros' floor is the sigma of the rate
    seen with it removed (:func:`aligner.swayfree.rest_rate`), per rest segment.

    Returns ``(floor (6,), drift_over (6,), rest s)`` in SI (accelerometer, then gyro;
    ``drift_over`` the part a drift added), or None without enough rest."""
    idx = np.flatnonzero(rest)
    if len(idx) < 3:
        return None
    # rest segments, and groups of them in one orientation (a motion between them that
    # turned the body by less than TURN_DEG leaves the body-frame means as they were,
    # so their blocks pool: a knock splits a rest, not its statistics)
    brk = np.flatnonzero(np.diff(idx) > 1)
    seg = np.cumsum(np.concatenate([[True], np.diff(idx) > 1]))
    group = seg.copy()
    if len(brk):
        w_rest = iv.alpha[idx].sum(axis=0) / iv.T[idx].sum()
        same = []
        for b in brk:
            mv = slice(idx[b] + 1, idx[b + 1])
            turn = iv.alpha[mv].sum(axis=0) - w_rest * iv.T[mv].sum()
            same.append(np.linalg.norm(turn) < np.deg2rad(TURN_DEG))
        grp_of_seg = np.cumsum(np.concatenate([[1], ~np.asarray(same, bool)]))
        group = grp_of_seg[seg - 1]
    T = iv.T[idx]
    x = np.concatenate([iv.dv_sum[idx], iv.alpha[idx]], axis=1)  # (k, 6) integrals
    t_end = iv.t_end[idx]
    rest_s = float(T.sum())
    if swayed:
        # a swaying base: the raw means hold the sway the gyros measured; the
        # accelerometers' blocks are taken of the specific force with that rotation
        # removed, the gyros' floor from the rate seen with it removed (below)
        # (carried from the attitude and gyro bias reported at the end: Earth rate
        # removed along the coarse heading instead would tilt the carried frame by
        # W cos L times that heading's error, and a tactical gyro's 2 deg/h left in
        # would tilt it by 0.3 deg over 10 min, 6 mg of specific force)
        Cs = carried(iv, carry_back(C_end, iv, b_g, lat), lat, b_g)
        seg_rows = np.split(np.arange(len(idx)), np.flatnonzero(np.diff(idx) > 1) + 1)
        gyro_info = np.zeros(3)
        lag_sum, lag_n = np.zeros(3), 0
        for rows in seg_rows:
            sub = iv.take(idx[rows])
            C0t = Cs[idx[rows[0]]].T
            x[rows, :3] = np.einsum("ij,kjl,kl->ki", C0t, Cs[idx[rows]], sub.dv_sum + sub.dv_rot)
            if len(rows) > 2:
                r = x[rows, :3] - np.outer(sub.T, x[rows, :3].sum(axis=0) / sub.T.sum())
                lag_sum += np.sum(r[1:] * r[:-1], axis=0)
                lag_n += len(rows) - 1
            rr = rest_rate(sub, arw)
            if rr is not None:
                gyro_info += 1.0 / np.maximum(np.diag(rr.cov_w), 1e-300)
    # a vibrating base: the velocity it adds stays bounded, so each block's mean holds
    # the difference of that velocity at the block's ends, which telescopes out of the
    # whole rest's mean. The increments' lag-one covariance is minus the variance of
    # that velocity (zero for white noise; positive for a slow translation, so then
    # nothing is taken off).
    vib_var = np.zeros(6)
    if swayed and lag_n:
        vib_var[:3] = np.maximum(-lag_sum / lag_n, 0.0)

    def excess(var, nb, block):
        # a block's spread less that velocity's share 2 var(v) / b^2; a spread within
        # twice the share (the velocity at a block's two ends may be correlated, a tone
        # of the engine's) and its own uncertainty says nothing of the sensor's noise
        share = 2.0 * vib_var / block**2
        beyond = var > 2.0 * share * (1.0 + 3.0 * np.sqrt(2.0 / (nb - 1)))
        return np.where(beyond, var - share, 0.0)
    info = np.zeros(6)
    drift_over = np.zeros(6)
    for gi in np.unique(group):
        sel = group == gi
        Ts, xs, ts, sg = T[sel], x[sel], t_end[sel], seg[sel]
        # time within each segment, so that no block spans a gap
        tau = np.cumsum(Ts) - Ts
        first = run_starts(sg)
        tau = tau - np.repeat(tau[first], np.diff(np.append(first, len(tau))))
        tau = np.round(tau, 6)  # (the same blocks whatever the batching: sums differ in the last bits)
        se_max = None
        block = FLOOR_BLOCK_S
        while True:
            blk = np.floor(tau / block + 1e-9).astype(np.int64) + (sg - sg[0]) * (1 << 40)
            starts = run_starts(blk)
            bT = np.add.reduceat(Ts, starts)
            full = np.round(bT, 6) >= 0.75 * block  # (whole intervals; a short first or last block would weigh wrongly)
            nb = int(full.sum())
            if nb < FLOOR_MIN_BLOCKS:
                break
            bm = (np.add.reduceat(xs, starts, axis=0) / bT[:, None])[full]
            var = excess(np.var(bm, axis=0, ddof=1), nb, block) / nb
            # and the same blocks half a block later, averaged: a spread of some tens of
            # block means is itself uncertain by 10-20 %, and a floor must not hang on
            # where the blocks fall
            blk2 = np.floor(tau / block + 0.5 + 1e-9).astype(np.int64) + (sg - sg[0]) * (1 << 40)
            st2 = run_starts(blk2)
            bT2 = np.add.reduceat(Ts, st2)
            f2 = np.round(bT2, 6) >= 0.75 * block
            if f2.sum() >= FLOOR_MIN_BLOCKS:
                bm2 = (np.add.reduceat(xs, st2, axis=0) / bT2[:, None])[f2]
                var = 0.5 * (var + excess(np.var(bm2, axis=0, ddof=1), len(bm2), block) / len(bm2))
            se = np.sqrt(var)
            if se_max is None:
                se_max = se
            else:
                # a longer block counts where its spread exceeds the shorter ones' beyond
                # its own uncertainty (correlated noise, a drift); for white noise it is
                # the same number, and the largest of noisy estimates would only inflate it
                se_max = np.where(se > se_max * (1.0 + 2.0 / np.sqrt(2.0 * (nb - 1))), se, se_max)
            if block == FLOOR_BLOCK_S:
                bt = (np.add.reduceat(ts * Ts, starts) / bT)[full]
                tc = bt - bt.mean()
                slope = tc @ (bm - bm.mean(axis=0)) / (tc @ tc)
                res = bm - bm.mean(axis=0) - np.outer(tc, slope)
                sl_se = np.sqrt(np.sum(res**2, axis=0) / (nb - 2) / (tc @ tc))
                drift_over = np.maximum(drift_over, np.where(np.abs(slope) > DRIFT_SIGMAS * sl_se,
                                                             np.abs(slope) * float(Ts.sum()) / 2.0, 0.0))
            block *= 2.0
        if se_max is not None:
            # (a spread all of it the vibration's leaves no floor: the filter's sigma stands)
            info += np.where(se_max > 0, 1.0 / np.maximum(se_max, 1e-150) ** 2, np.inf)
    if swayed:
        info[3:] = gyro_info
        drift_over[3:] = 0.0  # (a drift slower than the sway is not told from it here)
    if not np.any(info > 0):
        return None
    floor = np.where(info > 0, 1.0 / np.sqrt(np.maximum(info, 1e-300)), 0.0)
    return np.sqrt(floor**2 + drift_over**2), drift_over, rest_s


def vertical_rate_checked(est: Estimate, floor, iv: Intervals, rest: np.ndarray, lat: float, gyro_prior) -> Estimate:
    """The conventional filter's gyro bias along the measured down, held against what
    the vertical gyro's own mean shows in one orientation: the rate along down is
    ``-W sin L + b . d`` whatever the heading, so the mean gives ``b . d`` to its standard
    error. The 15-state filter cannot use that (the gyros are its input, not a
    measurement): with a compass it reads the vertical bias from the compass heading's
    rate, and a compass that drifts sets it wrongly at a sigma that takes the compass
    to be white (both read the same samples, so they should agree well within their joint
    sigma). Beyond it the filter's sigma along down is widened to the disagreement, with
    a warning."""
    if not rest.any():
        return est
    T = float(iv.T[rest].sum())
    w = iv.alpha[rest].sum(axis=0) / T
    f = iv.dv_sum[rest].sum(axis=0) / T
    d = -f / np.linalg.norm(f)
    direct = float(w @ d) + earth.OMEGA_E * np.sin(lat)
    var_direct = float(d @ (floor[3:6] ** 2 * d))
    b = np.asarray(est.raw.get("b_report", np.zeros(6)), dtype=float)[3:6]
    Pg = est.P[6:9, 6:9]
    var_f = float(d @ Pg @ d)
    diff = float(b @ d) - direct
    if diff * diff <= var_f + var_direct:
        return est
    P = est.P.copy()
    P[6:9, 6:9] = Pg + (diff * diff - var_f) * np.outer(d, d)
    axes = []
    for i, a in enumerate(est.gyro_bias):
        sig = float(np.sqrt(P[6 + i, 6 + i]))
        obs = bool(a.observable and sig < OBSERVABLE_RATIO * gyro_prior[i])
        axes.append(AxisReport(a.value if obs else None, sig, obs))
    note = (f"the conventional filter's gyro bias along down ({float(b @ d) / u.DPH:.3g} deg/h, set by the "
            f"compass heading's drift) disagrees with the "
            f"vertical gyro's own mean ({direct / u.DPH:.3g} +- {np.sqrt(var_direct) / u.DPH:.2g} deg/h) by "
            f"{abs(diff) / np.sqrt(var_f + var_direct):.1f} joint sigma: its sigma widened to the disagreement")
    return replace(est, P=P, gyro_bias=tuple(axes), warnings=est.warnings + (note,))


def floored(est: Estimate, fl, g: float, lat: float, bias_prior) -> Estimate:
    """``est`` with every bias sigma at least the data's floor (``fl``, what
    :func:`bias_floor` returned), the level at least the accelerometer floor over ``g``,
    and a gyrocompass heading at least the east gyro floor over ``W cos L``.
    ``bias_prior`` (6,) is the sigma of each bias's prior, the measure of observable."""
    floor, drift_over, rest_s = fl
    P = est.P.copy()
    var = np.diag(P)[3:9]
    raise_ = floor**2 > var
    warnings_ = list(est.warnings)
    if not raise_.any() and not np.any(drift_over > 0):
        return est
    P[np.arange(3, 9)[raise_], np.arange(3, 9)[raise_]] = floor[raise_] ** 2
    axes = []
    for i, a in enumerate(est.accel_bias + est.gyro_bias):
        sig = float(np.sqrt(P[3 + i, 3 + i]))
        obs = bool(a.observable and sig < OBSERVABLE_RATIO * bias_prior[i])
        axes.append(AxisReport(a.value if obs else None, sig, obs))
    names = ("accelerometer x", "accelerometer y", "accelerometer z", "gyro x", "gyro y", "gyro z")
    for i in np.flatnonzero((drift_over > 0) & np.array([a.observable for a in axes])):
        unit, scale = ("micro-g", u.UG) if i < 3 else ("deg/h", u.DPH)
        warnings_.append(f"the {names[i]} mean drifted by {2 * drift_over[i] / scale:.3g} {unit} over the "
                         f"{rest_s:.0f} s of rest (bias instability): its sigma widened to {np.sqrt(P[3 + i, 3 + i]) / scale:.3g} {unit}")
    esig = np.array(est.euler_sigma, dtype=float)
    # the level is read from the mean specific force: it is known no better than that
    # mean's standard error over g, whatever the accelerometer biases' observability
    # (roll from the body's y force, pitch from its x force). Not so with a reference
    # attitude: it gives the level, and the mean specific force gives the biases
    t_floor = np.array([floor[1], floor[0], 0.0]) / g
    add = np.maximum(t_floor**2 - esig**2, 0.0)
    add[2] = 0.0
    if est.heading_source == "reference":
        add[:] = 0.0
    if add.any():
        # (about the body's x and y axes, as roll and pitch are, turned into eps_n)
        P[0:3, 0:3] += est.C_b_n @ np.diag(add) @ est.C_b_n.T
        esig[:2] = np.sqrt(esig[:2] ** 2 + add[:2])
    if "gyrocompass" in est.heading_source and est.euler[2] is not None:
        Sn = est.C_b_n @ np.diag(floor[3:6] ** 2) @ est.C_b_n.T
        h_floor = float(np.sqrt(Sn[1, 1])) / (earth.OMEGA_E * np.cos(lat))
        if h_floor > esig[2]:
            P[2, 2] += h_floor**2 - esig[2] ** 2
            esig[2] = h_floor
    if raise_.any():
        warnings_.append("bias sigmas raised to the standard error of the rest's mean (block means over "
                         f"{FLOOR_BLOCK_S:g} s): the data scatter more than the sensor profile's noise")
    return replace(est, P=P, accel_bias=tuple(axes[:3]), gyro_bias=tuple(axes[3:]), euler_sigma=esig,
                   warnings=tuple(warnings_))
