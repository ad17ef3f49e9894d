"""Strapdown mechanization for the alignment filters (paper eqs. 3-5).

The per-sample work is vectorized: :func:`preintegrate` turns raw samples into one
record per filter interval (angle and velocity increments with coning and sculling
terms, and first-order bias Jacobians), so the filter loop runs at the filter rate
while the attitude follows every sample, turns included. :func:`nav_step` then
advances attitude, velocity and position over one interval.
"""

from __future__ import annotations

from dataclasses import dataclass

import math

import numpy as np

from . import earth
from .attitude import rot3

_FIELDS = ("t_end", "T", "alpha", "beta", "dv_sum", "dv_rot", "s_tdv", "s_thdt", "c_con", "mag", "n")


@dataclass
class Intervals:
    """Preintegrated IMU, one row per filter interval (raw: no bias removed).

    Attributes
    ----------
    t_end : (K,) s, time of the interval's last sample
    T : (K,) s, interval length (sum of sample intervals)
    alpha : (K, 3) rad, sum of angle increments
    beta : (K, 3) rad, coning term ``1/2 sum_j theta_{<j} x dtheta_j``
    dv_sum : (K, 3) m/s, sum of velocity increments
    dv_rot : (K, 3) m/s, rotation and sculling terms (to second order)
    s_tdv, s_thdt, c_con : (K, 3) first-order bias Jacobian sums (see :func:`compensate`)
    mag : (K, 3) tesla, mean magnetometer (NaN where none)
    n : (K,) samples in the interval
    """

    t_end: np.ndarray
    T: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    dv_sum: np.ndarray
    dv_rot: np.ndarray
    s_tdv: np.ndarray
    s_thdt: np.ndarray
    c_con: np.ndarray
    mag: np.ndarray
    n: np.ndarray

    def __len__(self) -> int:
        return len(self.t_end)

    @property
    def mean_f(self) -> np.ndarray:
        """(K, 3) mean specific force, m/s^2 (raw)."""
        return self.dv_sum / self.T[:, None]

    @property
    def mean_w(self) -> np.ndarray:
        """(K, 3) mean rate, rad/s (raw)."""
        return self.alpha / self.T[:, None]

    def take(self, sl) -> "Intervals":
        return Intervals(*(getattr(self, f)[sl] for f in _FIELDS))

    @staticmethod
    def concat(parts: list["Intervals"]) -> "Intervals":
        parts = [p for p in parts if len(p)]
        if not parts:
            return empty_intervals()
        return Intervals(*(np.concatenate([getattr(p, f) for p in parts]) for f in _FIELDS))


def empty_intervals() -> Intervals:
    z3 = np.empty((0, 3))
    return Intervals(np.empty(0), np.empty(0), z3, z3, z3, z3, z3, z3, z3, z3, np.empty(0, dtype=int))


def _crs(a, b, out):
    """Cross products of the columns of two (3, N) arrays, into out (3, N)."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    np.multiply(a1, b2, out=out[0])
    out[0] -= a2 * b1
    np.multiply(a2, b0, out=out[1])
    out[1] -= a0 * b2
    np.multiply(a0, b1, out=out[2])
    out[2] -= a1 * b0
    return out


def _cross(a, b):
    """Row-wise cross products of two (N, 3) arrays (:func:`_crs` on their transposes)."""
    return _crs(a.T, b.T, np.empty((3, len(a)))).T


def preintegrate(t, gyro, accel, dt, starts, mag=None) -> Intervals:
    """Group samples into intervals and preintegrate them (vectorized).

    Parameters
    ----------
    t : (N,) s, sample times (interval ends)
    gyro, accel : (N, 3) rad/s, m/s^2 mean rates over each sample interval (raw)
    dt : (N,) s, each sample's interval
    starts : (K,) int, index of the first sample of each filter interval (ascending, starts[0] = 0)
    mag : (N, 3) tesla or None

    The per-sample terms are computed component-major, (3, N), so that every operation
    runs over one contiguous series, into one (rows, N) array that a single ``reduceat``
    sums per interval.
    """
    N = len(t)
    starts = np.asarray(starts, dtype=np.intp)
    counts = run_counts(starts, N)
    has_mag = mag is not None
    W = np.empty((26 if has_mag else 22, N))
    # rows summed per interval: T | alpha | dv_sum | 2 beta | dv_rot | s_tdv | s_thdt | c_con [| ok | mag]
    W[0] = dt
    dth = np.multiply(gyro.T, dt, out=W[1:4])
    dv = np.multiply(accel.T, dt, out=W[4:7])
    # exclusive, interval-relative running sums of angle and time
    th_prev = np.empty((3, N))
    th_prev[:, 0] = 0.0
    np.cumsum(dth[:, :-1], axis=1, out=th_prev[:, 1:])
    tau_prev = np.empty(N)
    tau_prev[0] = 0.0
    np.cumsum(dt[:-1], out=tau_prev[1:])
    th_prev -= np.repeat(th_prev[:, starts], counts, axis=1)
    tau_prev -= np.repeat(tau_prev[starts], counts)
    thm = th_prev + 0.5 * dth
    _crs(th_prev, dth, W[7:10])
    c1 = _crs(thm, dv, np.empty((3, N)))
    d = _crs(thm, c1, W[10:13])
    d *= 0.5
    d += c1
    np.multiply(tau_prev + 0.5 * dt, dv, out=W[13:16])
    np.multiply(thm, dt, out=W[16:19])
    cc = np.multiply(tau_prev, dth, out=W[19:22])
    cc -= th_prev * dt
    if has_mag:
        fin = np.isfinite(mag.T)
        ok = fin[0] & fin[1] & fin[2]
        W[22] = ok
        if ok.all():
            W[23:26] = mag.T
        else:
            W[23:26] = 0.0
            np.copyto(W[23:26], mag.T, where=ok)
    S = np.add.reduceat(W, starts, axis=1).T
    if has_mag:
        cnt = S[:, 22:23]
        with np.errstate(invalid="ignore", divide="ignore"):
            magm = np.where(cnt > 0, S[:, 23:26] / cnt, np.nan)
    else:
        magm = np.full((len(starts), 3), np.nan)
    return Intervals(t_end=t[starts + counts - 1], T=S[:, 0], alpha=S[:, 1:4], beta=0.5 * S[:, 7:10], dv_sum=S[:, 4:7],
                     dv_rot=S[:, 10:13], s_tdv=S[:, 13:16], s_thdt=S[:, 16:19], c_con=S[:, 19:22], mag=magm, n=counts)


def merge_rest(iv: Intervals, rest: np.ndarray, max_T: float) -> tuple[Intervals, np.ndarray]:
    """Coarsen runs of consecutive rest intervals into intervals of at most ``max_T`` s.

    The merged quantities are those :func:`preintegrate` gives over the union of the
    samples: exact for ``T``, ``alpha``, ``beta``, ``dv_sum``, ``s_tdv``, ``s_thdt``,
    ``c_con`` and ``n``; ``dv_rot`` is exact to first order and its second-order terms
    assume a constant rate and specific force within each part (rest: the error is the
    cube of the interval's rotation, 1e-10 m/s for a 0.3 deg/s MEMS gyro over 1 s).
    Motion intervals are kept as they are. A long rest stored for a second pass then
    costs memory in proportion to its length over ``max_T``, not to the filter rate.
    """
    K = len(iv)
    if K < 2:
        return iv, rest
    rest = np.asarray(rest, bool)
    # a group starts at every motion interval, after one, at a run's first interval, and
    # wherever the run's running time crosses a multiple of max_T
    run_start = np.concatenate([[True], ~rest[:-1] | ~rest[1:]])
    run_id = np.cumsum(run_start) - 1
    T = iv.T
    cT = np.cumsum(T)
    run_t0 = (cT - T)[run_start][run_id]
    slot = np.floor((cT - T - run_t0) / max_T + 1e-9).astype(np.int64)
    new = run_start | np.concatenate([[True], slot[1:] != slot[:-1]])
    new |= ~rest
    starts = np.flatnonzero(new)
    if len(starts) == K:
        return iv, rest
    grp = np.cumsum(new) - 1
    red = lambda a: np.add.reduceat(a, starts, axis=0)  # noqa: E731
    # prefix sums within each group, exclusive: A_j = sum of alpha before j, S_j of T
    ca = np.cumsum(iv.alpha, axis=0)
    A = (ca - iv.alpha) - (ca - iv.alpha)[starts][grp]
    S = (cT - T) - (cT - T)[starts][grp]
    Tc = T[:, None]
    Adv = _cross(A, iv.dv_sum)
    with np.errstate(invalid="ignore", divide="ignore"):
        thm_mean = iv.s_thdt / Tc  # sum(thm dt) / T: the part's mean mid-sample angle
    dv_rot = iv.dv_rot + Adv + 0.5 * _cross(A, Adv) + 0.5 * _cross(A, iv.dv_rot) + 0.5 * _cross(thm_mean, Adv)
    ok = np.all(np.isfinite(iv.mag), axis=1)
    w = np.where(ok, iv.n, 0).astype(float)
    wsum = red(w)
    msum = red(np.where(ok[:, None], iv.mag, 0.0) * w[:, None])
    with np.errstate(invalid="ignore", divide="ignore"):
        mag = np.where(wsum[:, None] > 0, msum / wsum[:, None], np.nan)
    ends = np.append(starts[1:], K) - 1
    out = Intervals(
        t_end=iv.t_end[ends],
        T=red(T),
        alpha=red(iv.alpha),
        beta=red(iv.beta + 0.5 * _cross(A, iv.alpha)),
        dv_sum=red(iv.dv_sum),
        dv_rot=red(dv_rot),
        s_tdv=red(iv.s_tdv + S[:, None] * iv.dv_sum),
        s_thdt=red(iv.s_thdt + A * Tc),
        c_con=red(iv.c_con + S[:, None] * iv.alpha - A * Tc),
        mag=mag,
        n=red(iv.n),
    )
    return out, rest[starts]


def interval_starts(t, t0, period) -> np.ndarray:
    """Indices where a new filter interval of length ``period`` begins (t in s)."""
    return run_starts(np.floor((np.asarray(t) - t0) / period + 1e-9).astype(np.int64))


# run helpers for the per-batch grouping (filter intervals, rest windows): np.diff's and
# np.append's arithmetic without their per-call overhead, which a live feed pays ten
# times a second


def run_starts(labels) -> np.ndarray:
    """Indices where a run of equal labels begins (labels in ascending order)."""
    k = np.asarray(labels)
    return np.flatnonzero(np.concatenate(([True], k[1:] != k[:-1])))


def run_counts(starts, n: int) -> np.ndarray:
    """Length of each run, from its start indices (non-empty) and the total ``n``."""
    counts = np.empty(len(starts), np.intp)
    counts[:-1] = starts[1:] - starts[:-1]
    counts[-1] = n - starts[-1]
    return counts


def sample_steps(t, t_before: float) -> np.ndarray:
    """Each sample's interval: ``t[0] - t_before``, then the differences of ``t``."""
    dt = np.empty(len(t))
    dt[0] = t[0] - t_before
    np.subtract(t[1:], t[:-1], out=dt[1:])
    return dt


def compensate(iv: Intervals, k: int, b_a, b_g):
    """Bias-compensated rotation vector ``phi`` and body velocity increment of interval k.

    First order in the bias, and the one second-order term that matters kept: the
    sculling term's bias product ``(b_g x b_a) T^2 / 2`` (exact; 90 micro-g of specific
    force over a 0.2-s interval for MEMS biases of 0.5 deg/s and 30 mg, which the
    conventional filter read into the vertical accelerometer bias after a turn, RMS z 4.3).
    The dropped terms are ``(b_g T)^2``: 2.5e-7 rad for a MEMS gyro bias of 0.3 deg/s over
    0.1 s (100 times that over 1-s intervals, checked not to be what makes the conventional
    filter inconsistent at 1 Hz with a MEMS gyro: the warning of Aligner._setup), and at rest
    ``b_g x (b_g x f) T^2 / 6`` of specific force, 6 micro-g for a 3.5-sigma MEMS gyro bias
    over 0.2 s.
    """
    return compensate_rows(float(iv.T[k]), iv.alpha[k] + iv.beta[k], iv.c_con[k], iv.dv_sum[k] + iv.dv_rot[k],
                           iv.s_tdv[k], iv.s_thdt[k], b_a, b_g)


def compensate_rows(T, ab, cc, dd, st, sh, b_a, b_g):
    """:func:`compensate` on one interval's rows, given as 3-sequences: ``ab`` = alpha +
    beta, ``cc`` = c_con, ``dd`` = dv_sum + dv_rot, ``st`` = s_tdv, ``sh`` = s_thdt."""
    a0, a1, a2 = b_a.tolist() if isinstance(b_a, np.ndarray) else map(float, b_a)
    g0, g1, g2 = b_g.tolist() if isinstance(b_g, np.ndarray) else map(float, b_g)
    c0, c1, c2 = cc
    s0, s1, s2 = st
    h0, h1, h2 = sh
    phi = np.array([ab[0] - g0 * T - 0.5 * (g1 * c2 - g2 * c1),
                    ab[1] - g1 * T - 0.5 * (g2 * c0 - g0 * c2),
                    ab[2] - g2 * T - 0.5 * (g0 * c1 - g1 * c0)])
    # the sculling term's bias product, (b_g x b_a) sum(tau_mid dt) = (b_g x b_a) T^2 / 2
    # exactly: second order, but a MEMS gyro and accelerometer bias (0.5 deg/s, 30 mg)
    # make it 90 micro-g over a 0.2-s interval, ten times what an alignment reads the
    # accelerometer bias to
    hT2 = 0.5 * T * T
    dvb = np.array([dd[0] - a0 * T - (g1 * s2 - g2 * s1) - (h1 * a2 - h2 * a1) + hT2 * (g1 * a2 - g2 * a1),
                    dd[1] - a1 * T - (g2 * s0 - g0 * s2) - (h2 * a0 - h0 * a2) + hT2 * (g2 * a0 - g0 * a2),
                    dd[2] - a2 * T - (g0 * s1 - g1 * s0) - (h0 * a1 - h1 * a0) + hT2 * (g0 * a1 - g1 * a0)])
    return phi, dvb


@dataclass
class NavState:
    """Navigation solution: ``C_b_n`` (3, 3), ``v_n`` (3,) m/s, ``r`` = [l, L, h]."""

    C_b_n: np.ndarray
    v_n: np.ndarray
    r: np.ndarray

    def copy(self) -> "NavState":
        return NavState(self.C_b_n.copy(), self.v_n.copy(), self.r.copy())


def nav_step(nav: NavState, phi, dv_b, T, g=None) -> NavState:
    """Advance the navigation solution over one interval (eqs. 3-4, discrete).

    ``C(k+1) = exp(-[zeta x]) C(k) exp([phi x])`` with ``zeta = omega_in_n T``;
    ``v(k+1) = v + (I - [zeta x]/2) C(k) dv_b + (g_n - (2 w_ie + w_en) x v) T``.
    (Scalar arithmetic: this runs once per filter interval.)
    """
    lon, lat, h = nav.r.tolist()
    vN, vE, vD = nav.v_n.tolist()
    sL, cL = math.sin(lat), math.cos(lat)
    d = 1.0 - earth.E2 * sL * sL
    N = earth.R_E / math.sqrt(d)
    M = earth.R_E * (1.0 - earth.E2) / (d * math.sqrt(d))
    W = earth.OMEGA_E
    ieN, ieD = W * cL, -W * sL
    enN, enE, enD = vE / (N + h), -vN / (M + h), -vE * sL / cL / (N + h)
    zN, zE, zD = (ieN + enN) * T, enE * T, (ieD + enD) * T
    C = nav.C_b_n
    a, b, c = (C @ dv_b).tolist()
    # dvn - 0.5 zeta x dvn
    a, b, c = a - 0.5 * (zE * c - zD * b), b - 0.5 * (zD * a - zN * c), c - 0.5 * (zN * b - zE * a)
    gv = earth.gravity_scalar(lat, h) if g is None else g
    wN, wE, wD = 2 * ieN + enN, enE, 2 * ieD + enD  # 2 w_ie + w_en
    nN = vN + a - (wE * vD - wD * vE) * T
    nE = vE + b - (wD * vN - wN * vD) * T
    nD = vD + c + (gv - (wN * vE - wE * vN)) * T
    C_new = rot3((-zN, -zE, -zD)) @ C @ rot3(phi)
    mN, mE, mD = 0.5 * (vN + nN), 0.5 * (vE + nE), 0.5 * (vD + nD)
    r_new = np.array([lon + mE / ((N + h) * cL) * T, lat + mN / (M + h) * T, h - mD * T])
    return NavState(C_new, np.array([nN, nE, nD]), r_new)


def carry_back(C_end, iv: Intervals, b_g, lat) -> np.ndarray:
    """Carry an attitude at the end of ``iv`` back to its start through the recorded gyros
    (bias ``b_g`` removed), at rest (transport rate zero). Returns ``C_b_n`` at the start."""
    w_ie = earth.omega_ie_n(lat)
    phis = body_rotations(iv, b_g)
    C = C_end
    for k in range(len(iv) - 1, -1, -1):
        C = rot3(w_ie * iv.T[k]) @ C @ rot3(phis[k]).T
    return C


def held_trajectory(C_end, iv: Intervals, rest, b_g, lat) -> np.ndarray:
    """Attitude at the start of every interval, carried back from ``C_end`` (the end of
    the last interval): constant through rest intervals (the true attitude does not
    change at rest, and following the noisy gyros there would move the linearization
    point), following the recorded gyros (bias ``b_g`` removed) through motion.
    Returns (K, 3, 3)."""
    w_ie = earth.omega_ie_n(lat)
    phis = body_rotations(iv, b_g)
    out = np.empty((len(iv), 3, 3))
    C = C_end
    for k in range(len(iv) - 1, -1, -1):
        if not rest[k]:
            C = rot3(w_ie * iv.T[k]) @ C @ rot3(phis[k]).T
        out[k] = C
    return out


def forward_trajectory(C0, iv: Intervals, rest, b_g, lat) -> np.ndarray:
    """:func:`held_trajectory` the other way: the attitude at the start of every interval
    from ``C0`` at the start of the first (held through rest, carried by the gyros with
    ``b_g`` removed through motion). Returns (K, 3, 3)."""
    w_ie = earth.omega_ie_n(lat)
    phis = body_rotations(iv, b_g)
    out = np.empty((len(iv), 3, 3))
    C = C0
    for k in range(len(iv)):
        out[k] = C
        if not rest[k]:
            C = rot3(-w_ie * iv.T[k]) @ C @ rot3(phis[k])
    return out


def body_rotations(iv: Intervals, b_g) -> np.ndarray:
    """(K, 3) bias-compensated rotation vectors of every interval (vectorized)."""
    b = np.asarray(b_g, dtype=float)
    return iv.alpha - b[None, :] * iv.T[:, None] + iv.beta - 0.5 * _cross(np.broadcast_to(b, iv.c_con.shape), iv.c_con)
