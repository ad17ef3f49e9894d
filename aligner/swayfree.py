"""Rest means with the base's own rotation removed (a swaying base, docs/method.md item 12).

On a base that rocks in place the raw means of a rest window hold the sway: over 30 s a
0.3-deg sway at 0.35 Hz leaves tens of deg/h in the mean rate, several times the
horizontal Earth rate, and a mean specific force tilted by whatever part of a period the
window cut. The gyros measured that rotation, so it can be taken out before anything is
averaged: the specific force is carried into the body frame frozen at the window's start
(``b0``, through the gyros: the family of the inertial-frame coarse alignment), where the
sway is gone and gravity turns only with the Earth and with the gyro bias.

Then, in ``b0``:

* the horizontal rate is the turn of gravity: ``u' = W x u`` for the specific force
  ``u``, so ``W_h = u x u' / |u|^2``, where ``W`` is what a gyro triad at rest reads
  (Earth rate plus its bias), with no sway in it;
* the rate along gravity is the trend of the gyros' own rotation about it (a sway is
  bounded, a rate grows; the rectified coning of a two-axis sway is rotation the
  composed increments carry and the trend does not see);
* the standard errors come from the residuals of those fits, so they hold what the
  sensor and the base left, not what a profile says.

:func:`rest_rate` returns the rate as a triad at rest would read it, in the body frame
at the window's start, and its covariance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import earth
from .attitude import dcm_to_rotvec, rot3, rotvec_to_dcm, skew
from .strapdown import Intervals, run_starts

#: s, the block over which the carried specific force and rotation are averaged
BLOCK_S = 1.0
#: the least number of blocks a fit needs
MIN_BLOCKS = 8
#: s, beyond this span the Earth's turn of gravity in b0 is fitted as a cubic, not a line
CUBIC_S = 120.0
#: variance of a fitted slope of a random walk of intensity q over T, in q / T: 6/5 for a
#: line, 2.5 for the cubic's slope at the centre (both by simulation, 4000 walks)
WALK_FACTOR = {1: 1.2, 3: 2.5}


@dataclass(frozen=True)
class RestRate:
    """Rate and specific force of a rest window with the base's rotation removed.

    Attributes
    ----------
    w_b : (3,) rad/s, the rate a gyro triad at rest reads (Earth rate plus its bias), in
        the body frame at the window's start
    cov_w : (3, 3) (rad/s)^2, its covariance: the fits' residuals and the gyros' angle
        random walk (``arw`` of :func:`rest_rate`)
    f_b : (3,) m/s^2, specific force in the same frame at the window's centre (from the
        fit: gravity there as the Earth turned it; for the tilt, not for a bias)
    down_b : (3,) unit vector of gravity in that frame
    T : s, the window
    n_blocks : blocks fitted
    """

    w_b: np.ndarray
    cov_w: np.ndarray
    f_b: np.ndarray
    down_b: np.ndarray
    T: float
    n_blocks: int

    @property
    def horizontal_rate(self) -> float:
        """rad/s, magnitude of the rate across gravity."""
        d = self.down_b
        return float(np.linalg.norm(self.w_b - d * (self.w_b @ d)))

    def horizontal_sigma(self) -> float:
        """rad/s, sigma of the rate across gravity along its own direction."""
        d = self.down_b
        h = self.w_b - d * (self.w_b @ d)
        n = float(np.linalg.norm(h))
        if n == 0.0:
            return float(np.sqrt(np.trace(self.cov_w) / 3.0))
        e = h / n
        return float(np.sqrt(max(e @ self.cov_w @ e, 0.0)))


def _prefix_products(R) -> np.ndarray:
    """(K, 3, 3) exclusive prefix products ``R_0 R_1 ... R_{k-1}`` (identity first) of a
    stack of rotations, by doubling: log2(K) vectorized products instead of K in turn."""
    S = np.array(R, dtype=float)
    shift = 1
    while shift < len(S):
        S[shift:] = S[:-shift] @ S[shift:]
        shift *= 2
    out = np.empty_like(S)
    out[0] = np.eye(3)
    out[1:] = S[:-1]
    return out


def _attitudes(iv: Intervals) -> np.ndarray:
    """(K, 3, 3) body attitude relative to b0 at the start of each interval (raw gyros)."""
    return _prefix_products(rotvec_to_dcm(iv.alpha + iv.beta))


def _fit(t, y, deg):
    """Least-squares polynomial of ``deg`` in t (centred) of the columns of y: the value
    and slope at the centre and their variances from the residuals."""
    tc = t - t.mean()
    s = max(float(np.max(np.abs(tc))), 1e-9)
    X = np.vander(tc / s, deg + 1, increasing=True)
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    res = y - X @ coef
    dof = max(len(t) - (deg + 1), 1)
    s2 = np.sum(res * res, axis=0) / dof
    XtXi = np.linalg.inv(X.T @ X)
    return coef[0], coef[1] / s, s2 * XtXi[0, 0], s2 * XtXi[1, 1] / s**2


def rest_rate(iv: Intervals, arw: float = 0.0) -> RestRate | None:
    """:class:`RestRate` of one contiguous rest (the intervals of one segment, raw), or
    None when it is shorter than :data:`MIN_BLOCKS` blocks. ``arw`` (rad/sqrt(s)), the
    gyros' white noise: its angle random walk carries b0 and so every fitted trend; the
    fits' residuals, taken as white, do not show it (:data:`WALK_FACTOR`)."""
    if len(iv) < 2:
        return None
    C = _attitudes(iv)
    u = np.einsum("kij,kj->ki", C, iv.dv_sum + iv.dv_rot)  # velocity increments in b0
    tau = np.cumsum(iv.T) - iv.T
    blk = np.floor(np.round(tau, 6) / BLOCK_S + 1e-9).astype(np.int64)
    starts = run_starts(blk)
    bT = np.add.reduceat(iv.T, starts)
    full = bT >= 0.75 * BLOCK_S
    n = int(full.sum())
    if n < MIN_BLOCKS:
        return None
    tm = (np.add.reduceat((tau + 0.5 * iv.T) * iv.T, starts) / bT)[full]
    um = (np.add.reduceat(u, starts, axis=0) / bT[:, None])[full]
    T = float(iv.T.sum())
    deg = 3 if T > CUBIC_S else 1
    u0, du, _, var_du = _fit(tm, um, deg)
    g = float(np.linalg.norm(u0))
    d = -u0 / g
    # across gravity: W_h = u x u' / |u|^2 (the value and slope at the window's centre)
    w_h = np.cross(u0, du) / g**2
    # along gravity: the trend of the rotation about it (the body's rotation from b0 at
    # each block's start: 15 deg over an hour of Earth rate, far from any wrap)
    rho = dcm_to_rotvec(C[starts[full]]) @ d
    _, drho, _, var_drho = _fit(tm, rho[:, None], deg)
    w_b = w_h + d * float(drho[0])
    # covariance: the slopes' variances, across gravity through u x (.) / |u|^2, and along
    S = skew(d)
    cov = S @ np.diag(var_du) @ S.T / g**2 + np.outer(d, d) * float(var_drho[0])
    cov = cov + np.eye(3) * WALK_FACTOR[deg] * arw**2 / T
    return RestRate(w_b=w_b, cov_w=cov, f_b=u0, down_b=d, T=T, n_blocks=n)


def carried(iv: Intervals, C0, lat, b_g=None) -> np.ndarray:
    """(K, 3, 3) attitude at the start of each interval, carried from ``C0`` by the gyros
    (``b_g`` removed, rad/s) with Earth rate removed (at rest: no transport rate). The
    specific force turned by it into the navigation frame has the base's rotation out."""
    phis = iv.alpha + iv.beta
    if b_g is not None:
        phis = phis - np.asarray(b_g, dtype=float)[None, :] * iv.T[:, None]
    # C_k = exp(-[w_ie x] tau_k) C0 R_0 ... R_{k-1}: the Earth's turns share one axis
    tau = np.cumsum(iv.T) - iv.T
    E = rotvec_to_dcm(-earth.omega_ie_n(lat)[None, :] * tau[:, None])
    return E @ np.asarray(C0, dtype=float) @ _prefix_products(rotvec_to_dcm(phis))


class SwayMeans:
    """The proposed method's eq. 23-24 on a swaying base, kept as the rest goes on.

    Eq. 24 takes the mean of the raw samples; on a swaying base those hold the sway (the
    window's cut through a period, and the rectified coning, 4.3 deg/h along the vertical
    on `sway`). Here each rest interval's velocity increment is carried into the body
    frame of the rest's start (``C_B``) by the gyros, less ``b_g0`` and Earth rate, as
    the mechanization carries it: the sway is out of it. Then, in that frame:

    * ``b_a = f_B(0) + C_B^T g_n``, eq. 23 with the motion-removed specific force at the
      rest's start, where the carried frame is ``C_B``: its mean, less the trend's turn
      across gravity over half the rest (the carried frame turns away from ``C_B`` at the
      rate left in it, which is not a bias; along gravity the mean stands);
    * ``b_g = b_g0 + f x f' / |f|^2 + (rho' . d) d``: what the gyros still leave after
      ``b_g0`` and Earth rate along ``C_B`` (so eq. 23's ``w - C^T w_ie``, with its
      dependence on the attitude), read from the turn of the carried specific force
      across gravity and the trend of the carried rotation ``rho`` along it (the sway is
      bounded, a residual rate grows).

    The trends are weighted least squares over the intervals, kept as running sums.
    """

    def __init__(self, C_B, b_g0, lat):
        self.C_B = np.array(C_B, dtype=float)
        self.C = self.C_B.copy()  # the carried attitude
        self.b_g0 = np.array(b_g0, dtype=float)
        self.w_ie = earth.omega_ie_n(lat)
        self.t = 0.0  # s since the rest's start
        self.S = np.zeros(3)  # sum T, sum T t, sum T t^2
        self.Sf = np.zeros((2, 3))  # sum T f_B, sum T t f_B
        self.Sr = np.zeros((2, 3))  # sum T rho, sum T t rho

    @property
    def T(self) -> float:
        return float(self.S[0])

    def add(self, T, phi_raw, dv_b):
        """One rest interval: ``phi_raw`` its raw rotation vector, ``dv_b`` its velocity
        increment, both in the body frame."""
        tm = self.t + 0.5 * T
        f = self.C_B.T @ (self.C @ np.asarray(dv_b, dtype=float)) / T
        rho = dcm_to_rotvec(self.C_B.T @ self.C)
        self.S += T * np.array([1.0, tm, tm * tm])
        self.Sf[0] += T * f
        self.Sf[1] += T * tm * f
        self.Sr[0] += T * rho
        self.Sr[1] += T * tm * rho
        self.C = rot3(-self.w_ie * T) @ self.C @ rot3(np.asarray(phi_raw, dtype=float) - self.b_g0 * T)
        self.t += T

    def means(self, g_n):
        """``(b_a, b_g)`` of eq. 23 from the motion-removed data so far."""
        S0, S1, S2 = self.S
        f = self.Sf[0] / S0
        det = S0 * S2 - S1 * S1
        if det <= 1e-12 * S0 * S0 * max(S2 / S0, 1e-9):
            return f + self.C_B.T @ g_n, self.b_g0.copy()
        df = (S0 * self.Sf[1] - S1 * self.Sf[0]) / det
        dr = (S0 * self.Sr[1] - S1 * self.Sr[0]) / det
        g2 = float(f @ f)
        d = -f / np.sqrt(g2)
        b_g = self.b_g0 + np.cross(f, df) / g2 + d * float(dr @ d)
        # the carried frame turns away from C_B at the rate b_g reads, so the specific
        # force's turn across gravity is no bias: the mean holds it at the rest's middle,
        # the trend takes it back to the start, where the frame is C_B (along gravity the
        # mean stands: the turn has no share there, and a trend's end would double the noise)
        df_across = df - d * float(df @ d)
        return f - df_across * (S1 / S0) + self.C_B.T @ g_n, b_g

    def reading_now(self, b_g):
        """(3,) rad/s, what a triad at rest reads in the body frame at the end of the data
        (the carried attitude's), given eq. 23's ``b_g`` (the rate read in ``C_B``'s
        frame less ``C_B^T w_ie``): the gyrocompass of a report at the end takes the rate
        there, and the sway has turned the body since ``C_B``."""
        return self.C.T @ (self.C_B @ np.asarray(b_g, dtype=float) + self.w_ie)


def base_velocity_sigma(iv: Intervals, C0, lat, g, vrw) -> float:
    """m/s, the base's own velocity as the zero-velocity update sees it at the filter's
    interval, on a rest whose rotation the gyros measured: the velocity increments with
    that rotation removed (:func:`carried`, gravity added back) change from one interval
    to the next by the base's translation and by the accelerometer noise. That change is
    the velocity's second difference: beyond the noise's ``2 vrw^2 T`` its variance is
    six times the base velocity's, for a velocity white at the interval (vibration). A
    pure rotation about the sensor leaves none; a slow translation (a lever arm on a
    sway) shows only in part, and the consistency check widens what is left."""
    if len(iv) < 8:
        return 0.0
    C = carried(iv, C0, lat)
    dv = np.einsum("kij,kj->ki", C, iv.dv_sum + iv.dv_rot)
    dv[:, 2] += g * iv.T
    # a tilt or bias error drifts the increments smoothly: their differences are what
    # the base and the noise add
    d = np.diff(dv, axis=0)
    excess = float(np.mean(np.var(d, axis=0))) - 2.0 * vrw**2 * float(np.mean(iv.T))
    return float(np.sqrt(max(excess, 0.0) / 6.0))
