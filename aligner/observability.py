"""What the data could see, and the honest report of an alignment (method.md section 8).

A stationary alignment leaves combinations of attitude and bias that no measurement
distinguishes (three in one orientation with zero-velocity updates). A Kalman filter
splits each such combination between attitude and bias in proportion to its priors,
so its raw output depends on a prior the data never tested. The report instead:

1. finds the unobservable directions from the posterior covariance in prior-normalized
   coordinates (where the prior is the identity): eigen-directions whose variance the
   data reduced by less than ``UNOBSERVABLE_INFO`` of the prior's information. The
   filter is linearized at first estimates (:mod:`aligner.fine`), so these directions
   keep their prior exactly instead of leaking spurious information;
2. moves the estimate along those directions (which changes no measurement
   prediction) until the bias components along them are zero in the prior's metric:
   in one orientation that is exactly ``Da_N = Da_E = Dg_E = 0``, the attitude a
   navigator started from it will best hold, and the single-position prediction;
3. gives that attitude the covariance of the observable part plus the priors mapped
   through the same directions (tilt sigma about ``sigma_ba / g``, heading sigma about
   ``sigma_bg / (W cos L)``); a gyrocompass heading left free by one orientation is then
   taken without the small angle (:func:`_gyrocompass_heading`): its density over the
   bias prior sets the heading, its sigma and the gyro biases' covariance, and a heading
   wider than ``MAX_HEADING_SIGMA`` is not printed;
4. flags each body-axis bias observable only when its sigma is below
   ``OBSERVABLE_RATIO`` of its prior, it does not lie along the unobservable
   directions, and (gyro) its variance is not mostly the gyrocompass heading's bend; an
   unobservable bias is reported as ``None`` (``null``), not a number.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import units as u
from .attitude import attitude_error, dcm_to_euler, euler_to_dcm, rotvec_to_dcm, skew
from .coarse import MAX_HEADING_SIGMA

UNOBSERVABLE_INFO = 0.05  # data information below 5% of the prior's: unobservable
OBSERVABLE_RATIO = 2**-0.5  # posterior sigma below 1/sqrt(2) of the prior: the data say more than the prior
ALONG_UNOBSERVABLE = 0.1  # share (cos^2) of a bias axis in the unobservable span above which it is not observable


def euler_jacobian(C_b_n):
    """d(roll, pitch, yaw) / d eps at ``C_b_n`` (3x3), for ``C^ = (I - [eps x]) C``."""
    base = np.array(dcm_to_euler(C_b_n))
    J = np.zeros((3, 3))
    h = 1e-7
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        Cp = rotvec_to_dcm(-e) @ C_b_n
        d = np.array(dcm_to_euler(Cp)) - base
        d[2] = (d[2] + np.pi) % (2 * np.pi) - np.pi
        J[:, i] = d / h
    return J


def unobservable_basis(P, prior):
    """Unobservable directions of ``[eps, b_a, b_g]`` (9 states).

    In prior-normalized coordinates the filter starts with the identity covariance for
    these states, so ``J = P~^-1 - I`` is the information the data added (the marginal
    of the posterior less the prior's; process noise on these states is small over an
    alignment). Eigen-directions of ``J`` below ``UNOBSERVABLE_INFO`` are unobservable.

    Returns
    -------
    V : (9, k) orthonormal columns, prior-normalized coordinates
    lam : (9,) eigenvalues of J, ascending
    """
    D = prior[6:15]
    Pt = P[6:15, 6:15] / np.outer(D, D)
    Pt = 0.5 * (Pt + Pt.T)
    J = np.linalg.inv(Pt) - np.eye(9)  # information the data added (the prior is I)
    lam, W = np.linalg.eigh(0.5 * (J + J.T))
    return W[:, lam < UNOBSERVABLE_INFO], lam


@dataclass(frozen=True)
class AxisReport:
    value: float | None  # SI, None where unobservable or unavailable
    sigma: float  # SI
    observable: bool


@dataclass(frozen=True)
class Estimate:
    """An alignment result in SI units (the service turns it into ``aligner.result/1``).

    Attributes
    ----------
    phase : "waiting", "coarse", "fine" or "done"
    C_b_n : (3, 3) reported attitude at the end of the data, or None
    euler : (3,) rad roll, pitch, yaw (yaw None when heading is unavailable)
    euler_sigma : (3,) rad
    attitude_observable : (3,) bool, data-determined (not limited by a bias prior)
    heading_source : "gyrocompass", "magnetometer", "reference" or "none"
    accel_bias, gyro_bias : (3,) body-axis :class:`AxisReport` each, SI
    P : (9, 9) covariance of the reported errors ``[eps_n, b^_a - b_a, b^_g - b_g]``
        (estimate minus truth throughout; eps_n as in ``C^ = (I - [eps x]) C``)
    unobservable_dims : how many attitude/bias combinations the data could not see
    coarse_euler : (3,) rad coarse attitude (yaw None when unavailable)
    """

    phase: str
    C_b_n: np.ndarray | None = None
    euler: tuple = (None, None, None)
    euler_sigma: np.ndarray = field(default_factory=lambda: np.full(3, np.inf))
    attitude_observable: tuple = (False, False, False)
    heading_source: str = "none"
    accel_bias: tuple = ()
    gyro_bias: tuple = ()
    P: np.ndarray | None = None
    unobservable_dims: int = 0
    coarse_euler: tuple = (None, None, None)
    coarse_method: str | None = None
    method: str | None = None
    t: float | None = None
    n_samples: int = 0
    duration: float = 0.0
    fine_rest_s: float = 0.0
    warnings: tuple = ()
    motion_events: tuple = ()
    moving: bool = False
    nis: float = float("nan")
    raw: dict = field(default_factory=dict)

    @staticmethod
    def empty(phase, warnings=(), detector=None) -> "Estimate":
        return Estimate(
            phase=phase,
            warnings=tuple(warnings),
            motion_events=tuple(detector.events) if detector else (),
            moving=bool(detector.moving) if detector else False,
        )

    # convenience accessors in display units
    def accel_bias_ug(self):
        return [None if a.value is None else a.value / u.UG for a in self.accel_bias]

    def gyro_bias_dph(self):
        return [None if a.value is None else a.value / u.DPH for a in self.gyro_bias]


def _magnetic_heading_report(C_f, C_rep, Prep, Pn, mag_sigma, mag_tilt, w_ie_n=None):
    """A magnetic heading follows the tilt it was levelled with: ``psi_m`` moves by
    ``a droll + b dpitch`` (``mag_tilt = (a, b)``, about tan(dip) per radian). The filter
    levelled with its own tilt; the report's tilt is the projected one, so its heading
    moves with it, and the tilt's uncertainty (an unobservable accelerometer bias's, in
    one orientation) enters the heading: ``e_yaw = e_mag + a e_roll + b e_pitch``. The
    systematic magnetometer error ``mag_sigma`` (declination model, calibration) is added
    to the heading.

    The body gyro biases follow the attitude too: at rest the data fix the mean rate
    ``C^T w_ie + b_g``, so a bias read at an attitude off by ``eps`` is off by ``G eps``,
    ``G = C^T [w_ie x]``. What the heading gains here (the tilt's share, the magnetometer's
    systematic error) goes into them through ``G`` (with ``w_ie_n``; on ``mems`` about 0.3
    of the gyro noise limit per horizontal axis, which the filter's covariance did not
    hold), and the heading's move turns them by ``G delta``. Returns the attitude, the
    covariances (the report's, and the unobservable part), and that change of the gyro
    biases (rad/s)."""
    a, b = mag_tilt if mag_tilt is not None else (0.0, 0.0)
    rf, pf, yf = dcm_to_euler(C_f)
    rr, pr, _ = dcm_to_euler(C_rep)
    C_new = euler_to_dcm(rr, pr, yf + a * (rr - rf) + b * (pr - pf))
    T = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [a, b, 1.0]])
    J = euler_jacobian(C_new)
    Ji = np.linalg.inv(J)
    M = Ji @ T @ J  # eps -> eps with the heading carried by the tilt
    G = C_new.T @ skew(w_ie_n) if w_ie_n is not None else np.zeros((3, 3))
    A = np.eye(9)
    A[0:3, 0:3] = M
    A[6:9, 0:3] = G @ (M - np.eye(3))
    v = np.zeros(9)  # a yaw error of one radian, in eps and in the gyro biases
    v[0:3] = Ji[:, 2]
    v[6:9] = G @ Ji[:, 2]
    P = A @ Prep @ A.T + mag_sigma**2 * np.outer(v, v)
    Q = A @ Pn @ A.T
    db_g = G @ attitude_error(C_new, C_rep)
    return C_new, 0.5 * (P + P.T), Q, db_g


def _fiber_errors(C, w_ie_n, delta):
    """Report errors ``[eps, b^_a - b_a, b^_g - b_g]`` (N, 9) if the truth is the report
    turned by ``delta`` (N,) about the down axis, ``C_true = R_z(delta) C``, with the same
    mean gyro reading: then ``eps = delta e_D`` exactly, the accelerometers see the same
    gravity, and ``b^_g - b_g = C^T (R_z(delta)^T - I) w_ie`` with
    ``(R_z^T - I) w_ie = W cos L [cos delta - 1, -sin delta, 0]``."""
    wc = float(w_ie_n[0])
    d = np.asarray(delta, dtype=float)
    e = np.zeros((d.size, 9))
    e[:, 2] = d
    e[:, 6:9] = np.column_stack([wc * (np.cos(d) - 1.0), -wc * np.sin(d), np.zeros(d.size)]) @ C
    return e


def _gyrocompass_heading(C_rep, omega_b, Prep, sigma_g, w_ie_n):
    """The one-orientation gyrocompass without the small-angle approximation.

    In one orientation the data fix the mean gyro reading ``omega_b = C^T w_ie + b_g``
    and leave the heading ``delta`` about the down axis free: every heading has its own
    gyro bias ``b_g(delta) = omega_b - (R_z(delta) C)^T w_ie``, and the bias prior alone
    weighs them, ``p(delta) ~ exp(-1/2 |b_g(delta)|^2_prior)``. For an isotropic prior
    that is a von Mises density with ``kappa = W cos L |w_h| / sigma_bg^2`` (``w_h`` the
    measured horizontal rate): a gyro bias that cancels part of Earth rate widens it. A
    linearized filter maps the prior through the tangent instead (``sigma = sigma_bg /
    (W cos L)``, whatever was measured), and misses how the body-axis gyro biases bend
    with a large heading error (``W cos L (1 - cos delta)``). With a 3 deg/h prior those
    are tens of degrees and several deg/h, far beyond the linear covariance.

    Returns the report turned to the density's mode (where ``Dg_E = 0`` exactly), its
    gyro bias from ``omega_b``, the covariance with the linear heading share replaced by
    the density's own second moment of the errors about the mode (so that ``E[e e^T |
    data]`` is what the report claims), the density's heading sigma, and the share of
    each body gyro axis's variance that is the bend ``W cos L (1 - cos delta)`` (one-signed:
    an axis along north is set by the prior-limited heading, not by the data).
    :func:`_fiber_errors` is the same error curve, point by point (the tests check the
    closed form against it).
    """
    lam = 1.0 / np.asarray(sigma_g, dtype=float) ** 2
    wc = float(w_ie_n[0])

    def terms(C):
        # b_g(delta) = b0 + W cos L ((1 - cos) u + sin v), u and v the body axes of north
        # and east: its prior norm is a quadratic in (1 - cos, sin) with these weights
        b0 = omega_b - C.T @ w_ie_n
        u, v = C[0], C[1]
        return b0, u, v, (float(lam @ (b0 * u)), float(lam @ (b0 * v)), float(lam @ (u * u)),
                          float(lam @ (v * v)), float(lam @ (u * v)))

    def logw(k, d):
        Au, Av, Uu, Vv, Uv = k
        p, q = 1.0 - np.cos(d), np.sin(d)
        return -(wc * (p * Au + q * Av) + 0.5 * wc * wc * (p * p * Uu + q * q * Vv + 2.0 * p * q * Uv))

    # mode: a grid over the circle, a parabola through the best three points, and two
    # Newton steps (the log density is a trigonometric polynomial: smooth at any width)
    k0 = terms(C_rep)[3]
    grid = np.linspace(-np.pi, np.pi, 721)[:-1]
    lw = logw(k0, grid)
    k = int(np.argmax(lw))
    h = grid[1] - grid[0]
    y0, y1, y2 = lw[k - 1], lw[k], lw[(k + 1) % grid.size]
    den = y0 - 2 * y1 + y2
    d0 = grid[k] + (0.5 * h * (y0 - y2) / den if den < 0 else 0.0)
    for _ in range(2):
        e = 1e-5
        ym, y, yp = logw(k0, np.array([d0 - e, d0, d0 + e]))
        dd = (yp - 2 * y + ym) / e**2
        if dd < 0:
            d0 -= 0.5 * (yp - ym) / e / dd
    C = rotvec_to_dcm(np.array([0.0, 0.0, d0])) @ C_rep
    b_g, u, v, kk = terms(C)
    # the density about the new report: on the whole circle, or +-12 Laplace sigmas
    t = np.zeros(9)
    t[2], t[6:9] = 1.0, -wc * v  # the tangent, d e / d delta at 0
    V_lin = 1.0 / (wc * wc * kk[3])  # what a linear mapping of the prior gives
    curv = wc * kk[0] + wc * wc * kk[3]  # -d^2 log p / d delta^2 at the mode
    span = np.pi if curv <= 0 else min(np.pi, 12.0 / np.sqrt(curv))
    d = np.linspace(-span, span, 801)
    lw = logw(kk, d)
    w = np.exp(lw - lw.max())
    w /= w.sum()
    p, q = 1.0 - np.cos(d), np.sin(d)
    E = tuple(float(w @ x) for x in (d * d, d * p, d * q, p * p, q * q, p * q))
    P, M = _with_heading_moments(Prep, V_lin, wc, u, v, E)
    # each body gyro axis's variance from the bend alone, W cos L (1 - cos delta) along
    # north: one-signed and quadratic in a prior-limited heading
    bend = wc * wc * E[3] * u * u / np.maximum(np.diag(P)[6:9], 1e-300)
    return C, b_g, P, float(np.sqrt(M[2, 2])), bend


def _with_heading_moments(Prep, V_lin, wc, u, v, E):
    """``Prep`` with its heading share replaced by the second moments ``E = (E[d^2],
    E[d p], E[d q], E[p^2], E[q^2], E[p q])`` (``p = 1 - cos d``, ``q = sin d``) of the
    errors ``e(d) = [0, 0, d, 0, 0, 0, -W cos L (p u + q v)]`` of a heading ``d`` about
    the report. Returns ``(P, M)``, ``M`` the moments' own matrix."""
    Edd, Edp, Edq, Epp, Eqq, Epq = E
    M = np.zeros((9, 9))
    M[2, 2] = Edd
    M[2, 6:9] = M[6:9, 2] = -wc * (Edp * u + Edq * v)
    M[6:9, 6:9] = wc * wc * (Epp * np.outer(u, u) + Eqq * np.outer(v, v) + Epq * (np.outer(u, v) + np.outer(v, u)))
    # take out all that Prep ties to the heading (its Schur complement stays >= 0), give
    # back the heading's share that is not the prior's tangent (noise, sway) along the
    # same regression, and add the moments
    P22 = float(Prep[2, 2])
    r = Prep[:, 2] / P22 if P22 > 0 else np.zeros(9)
    P = Prep - P22 * np.outer(r, r) + max(P22 - V_lin, 0.0) * np.outer(r, r) + M
    return 0.5 * (P + P.T), M


def _unknown_heading(C_rep, Prep, sigma_g, w_ie_n):
    """The report's covariance when no heading could be had (the coarse check refused
    it: a measured horizontal rate beyond Earth rate, from a gyro bias or motion): every
    heading about the down axis is possible, and each has its own gyro bias
    ``b_g(delta) = b_g + W cos L ((1 - cos delta) u + sin delta v)`` (as in
    :func:`_gyrocompass_heading`). The heading's share of ``Prep`` is replaced by the
    second moments of the errors for a heading uniform on the circle about the report
    (``E[(1 - cos)^2] = 3/2``, ``E[sin^2] = 1/2``, ``E[delta sin] = 1``, the rest 0).
    Returns the covariance. A gyro axis is then observable only if its sigma, the
    missing heading included, is still well below its prior (a MEMS gyro's bias is
    known to about Earth rate, far better than its prior; a tactical gyro's horizontal
    biases are not)."""
    wc = float(w_ie_n[0])
    u, v = C_rep[0], C_rep[1]
    lam = 1.0 / np.asarray(sigma_g, dtype=float) ** 2
    V_lin = 1.0 / max(wc * wc * float(lam @ (v * v)), 1e-300)
    return _with_heading_moments(Prep, V_lin, wc, u, v, (np.pi**2 / 3.0, 0.0, 1.0, 1.5, 0.5, 0.0))[0]


def _heading_tied_axes(C, sigma_heading, k=2.0):
    """Body gyro axes that lie along the unobservable east bias at some heading within
    ``k`` sigmas of a prior-limited gyrocompass heading: (3,) bool.

    In one orientation the east gyro bias is the heading's (unobservable), the north one
    is read against Earth rate, and which body axis is north is known only as well as the
    heading. Judged at the reported heading alone, an axis came out along north (and
    observable) just when that heading was about two of its sigmas off, 30 deg on
    ``self-tactical``, which is when the axis's bias carries the heading's bend: 10-11 of
    400 seeds printed a horizontal gyro bias 2.3-3.4 sigma off, all one-signed. An axis
    is observable only if its share along east, ``h^2 sin^2(alpha)`` (``h`` its
    horizontal part, ``alpha`` its angle from the north-south line), stays below
    :data:`ALONG_UNOBSERVABLE` over the heading's range."""
    n, e = C[0], C[1]  # each body axis's north and east components
    h2 = n * n + e * e
    alpha = np.arctan2(np.abs(e), np.abs(n))
    worst = np.sin(np.minimum(alpha + k * float(sigma_heading), np.pi / 2)) ** 2
    return h2 * worst >= ALONG_UNOBSERVABLE


def report(*, C_b_n, b_a, b_g, P, prior, coarse, gravity_sigma, mag_sigma, method, phase, t,
           n_samples, duration, fine_rest_s, warnings, detector, nis, mag_tilt=None,
           w_ie_n=None) -> Estimate:
    """Turn a filter's state into the honest report described in the module docstring."""
    D = prior[6:15]
    V, lam = unobservable_basis(P, prior)
    # directions that trade attitude against bias: projected; pure-attitude ones stay
    beta = np.sum(V[3:, :] ** 2, axis=0)
    Vp = V[:, beta > 0.2]
    b = np.concatenate([b_a, b_g])
    P9 = P[6:15, 6:15]
    Pt = P9 / np.outer(D, D)
    C_rep = C_b_n
    b_rep = b.copy()
    Pn = np.zeros((9, 9))
    proj_b = np.zeros((6, 6))
    if Vp.shape[1]:
        Vb = Vp[3:, :]
        Minv = np.linalg.inv(Vb.T @ Vb)
        alpha = -Minv @ Vb.T @ (b / D[3:])
        delta = D * (Vp @ alpha)
        C_rep = rotvec_to_dcm(delta[0:3]) @ C_b_n
        b_rep = b + delta[3:]
        E = np.zeros((6, 9))
        E[:, 3:] = np.eye(6)
        Tt = np.eye(9) - Vp @ Minv @ Vb.T @ E
        Pn = Vp @ Minv @ Vp.T
        Pt = Tt @ Pt @ Tt.T + Pn
        proj_b = Vb @ Minv @ Vb.T
    Prep = Pt * np.outer(D, D)
    Pn = Pn * np.outer(D, D)
    # gravity uncertainty is indistinguishable from a vertical accelerometer bias
    C_n_b = C_rep.T
    Prep[3:6, 3:6] += C_n_b @ np.diag([0.0, 0.0, gravity_sigma**2]) @ C_n_b.T
    Prep = 0.5 * (Prep + Prep.T)
    # the filter's bias error is b - b^ (eq. 16); the report's is b^ - b like the
    # attitude's (C^ = (I - [eps x]) C): every component "estimate minus truth"
    S = np.concatenate([np.ones(3), -np.ones(6)])
    Prep = Prep * np.outer(S, S)

    if mag_sigma is not None and coarse.heading_source == "magnetometer":
        C_rep, Prep, Pn, db_g = _magnetic_heading_report(C_b_n, C_rep, Prep, Pn, mag_sigma, mag_tilt, w_ie_n)
        b_rep[3:] += db_g
    J = euler_jacobian(C_rep)
    Pe = J @ Prep[0:3, 0:3] @ J.T
    Pen = J @ Pn[0:3, 0:3] @ J.T
    frac = np.diag(Pen) / np.maximum(np.diag(Pe), 1e-300)
    att_obs = [bool(frac[i] < 0.5) for i in range(3)]
    heading_source = coarse.heading_source
    warnings = list(warnings)
    bent = np.zeros(6)  # share of each bias's variance from the gyrocompass heading's bend
    tied = np.zeros(6, bool)  # a gyro axis whose observability the heading's own range decides
    if heading_source == "gyrocompass" and not att_obs[2] and w_ie_n is not None:
        # heading along an unobservable direction: weigh every heading, not the tangent
        omega_b = C_b_n.T @ w_ie_n + np.asarray(b_g, dtype=float)
        C_rep, b_g_new, Prep, sig_h, bend = _gyrocompass_heading(C_rep, omega_b, Prep, prior[12:15], w_ie_n)
        bent = np.concatenate([np.zeros(3), bend])
        tied[3:] = _heading_tied_axes(C_rep, sig_h)
        b_rep = np.concatenate([b_rep[:3], b_g_new])
        J = euler_jacobian(C_rep)
        Pe = J @ Prep[0:3, 0:3] @ J.T
    elif heading_source == "none" and not att_obs[2] and w_ie_n is not None:
        # no heading at all: the body gyro biases are known only up to Earth rate turned
        # to any heading (before, a 3-sigma tactical gyro bias that the coarse check
        # refused left one axis reported 280 sigma off)
        Prep = _unknown_heading(C_rep, Prep, prior[12:15], w_ie_n)
        J = euler_jacobian(C_rep)
        Pe = J @ Prep[0:3, 0:3] @ J.T
    esig = np.sqrt(np.maximum(np.diag(Pe), 0.0))
    roll, pitch, yaw = (float(x) for x in dcm_to_euler(C_rep))
    if heading_source == "gyrocompass" and esig[2] > MAX_HEADING_SIGMA:
        warnings.append(
            f"heading not resolved: the gyrocompass heading sigma is {np.rad2deg(esig[2]):.0f} deg (above "
            f"{np.rad2deg(MAX_HEADING_SIGMA):.0f}); the measured horizontal rate is too small against the gyro bias prior"
        )
        heading_source = "none"
    if heading_source == "none":
        yaw_out = None
        esig[2] = np.inf
        att_obs[2] = False
    else:
        yaw_out = yaw
    bsig = np.sqrt(np.maximum(np.diag(Prep)[3:], 0.0))
    bprior = prior[9:15]
    along = np.diag(proj_b)
    axes = []
    for i in range(6):
        obs = bool(bsig[i] < OBSERVABLE_RATIO * bprior[i] and along[i] < ALONG_UNOBSERVABLE and bent[i] < 0.5
                   and not tied[i])
        axes.append(AxisReport(float(b_rep[i]) if obs else None, float(bsig[i]), obs))
    cr, cp, cy = (float(x) for x in dcm_to_euler(coarse.C_b_n))
    return Estimate(
        phase=phase,
        C_b_n=C_rep,
        euler=(roll, pitch, yaw_out),
        euler_sigma=esig,
        attitude_observable=tuple(att_obs),
        heading_source=heading_source,
        accel_bias=tuple(axes[:3]),
        gyro_bias=tuple(axes[3:]),
        P=Prep,
        unobservable_dims=int(Vp.shape[1]),
        coarse_euler=(cr, cp, cy if coarse.heading_source != "none" else None),
        coarse_method=coarse.method,
        method=method,
        t=t,
        n_samples=n_samples,
        duration=duration,
        fine_rest_s=fine_rest_s,
        warnings=tuple(warnings),
        motion_events=tuple(detector.events) if detector else (),
        moving=bool(detector.moving) if detector else False,
        nis=nis,
        raw={"C_b_n": C_b_n, "b_a": np.asarray(b_a), "b_g": np.asarray(b_g), "info_eigs": lam, "b_report": b_rep},
    )
