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

When no heading is printed (none could be had, or a gyrocompass heading wider than
``MAX_HEADING_SIGMA``), the covariance linearized at whatever heading the filter used
is not believed: it shows one tight radial direction of the horizontal gyro bias that
the data never gave. At rest the gyros fix the mean rate ``omega_b = C^T w_ie + b_g``
and the level fixes the body down axis ``d``; with the heading free the gyro bias lies
on a circle of radius ``W cos L`` about ``c = omega_b + W sin L d`` (the measured mean
rate less the vertical Earth rate), in the plane normal to ``d``
(:func:`_unknown_heading`). The report gives the centre ``c`` (which does not depend on
the heading) and, for the heading uniform on the circle, a covariance of at least
``(W cos L)^2 / 2`` along each horizontal direction; the circle itself is in
``Estimate.raw["gyro_bias_circle"]`` (``center`` (3,) rad/s body axes, ``radius`` rad/s,
``normal`` (3,) the body down axis). A body gyro axis is printed only if that sigma is
still below ``OBSERVABLE_RATIO`` of its prior: a near-vertical axis, or a MEMS gyro whose
prior is far above Earth rate (then the centre, to about ``W cos L / sqrt(2)``); never a
horizontal tactical one. Its error is then bounded by the circle (at most ``sqrt(2)``
of that share of the sigma), not Gaussian.

A printed bias beyond ``PRIOR_FLAG`` (5) prior sigmas from the prior mean (zero) is
flagged ("outside the profile's prior: wrong `--sensor`?") and its sigma widened by
``|b| / (PRIOR_COVER sigma_prior)`` (:func:`_prior_check`): the bound on the sigma a
report with that axis's prior widened until the estimate lies ``PRIOR_COVER`` (3) of its
sigmas out would give.

Numerics: nothing is inverted that may be singular. The unobservable directions come
from ``eigh`` of the normalized covariance (eigenvalues floored at ``EIG_FLOOR``), the
combinations that trade attitude against bias from an SVD of their bias part (a basis
reduced to its independent columns: :func:`trading_directions`), and the remaining
inverses are pseudo-inverses (``PINV_RCOND``). Finite input gives finite numbers; a
non-finite attitude, bias or covariance raises :class:`aligner.errors.NumericalError`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from . import errormodel as em
from . import units as u
from .attitude import attitude_error, dcm_to_euler, euler_to_dcm, rotvec_to_dcm, skew
from .coarse import MAX_HEADING_SIGMA
from .errors import NumericalError

UNOBSERVABLE_INFO = 0.05  # data information below 5% of the prior's: unobservable
OBSERVABLE_RATIO = 2**-0.5  # posterior sigma below 1/sqrt(2) of the prior: the data say more than the prior
ALONG_UNOBSERVABLE = 0.1  # share (cos^2) of a bias axis in the unobservable span above which it is not observable
TRADING_SHARE = 0.2  # an unobservable combination with more than this share (norm^2) in the biases is projected
EIG_FLOOR = 1e-12  # least prior-normalized variance: below it a direction counts as fully determined
PINV_RCOND = 1e-10  # relative cut-off of the pseudo-inverses below
PRIOR_FLAG = 5.0  # a printed bias beyond this many prior sigmas from the prior mean (zero) is flagged
PRIOR_COVER = 3.0  # ... and its sigma widened as if the prior were wide enough to hold it within this many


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


def attitude_correlation(est) -> np.ndarray | None:
    """The correlations of ``est``'s roll, pitch and yaw errors, (3, 3), from its attitude
    covariance at its reported attitude: NaN in the yaw's row and column without a
    heading; None without a covariance or with a level variance that is not positive.
    With the reported sigmas they make the attitude covariance (the sigmas may be widened
    beyond the filter's: the correlations are kept)."""
    if est.P is None or est.C_b_n is None:
        return None
    J = euler_jacobian(est.C_b_n)
    Pe = J @ np.asarray(est.P, float)[0:3, 0:3] @ J.T
    d = np.sqrt(np.maximum(np.diag(Pe), 0.0))
    if not np.all(np.isfinite(Pe)) or not np.all(d[:2] > 0):
        return None
    known = np.array([True, True, est.euler[2] is not None and d[2] > 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = np.clip(Pe / np.outer(d, d), -1.0, 1.0)
    np.fill_diagonal(rho, 1.0)
    rho[~np.outer(known, known)] = np.nan
    return rho


def unobservable_basis(P, prior):
    """Unobservable directions of ``[eps, b_a, b_g]`` (9 states).

    In prior-normalized coordinates the filter starts with the identity covariance for
    these states, so ``J = P~^-1 - I`` is the information the data added (the marginal
    of the posterior less the prior's; process noise on these states is small over an
    alignment). Eigen-directions of ``J`` below ``UNOBSERVABLE_INFO`` are unobservable.

    ``J`` is never formed by inversion: it has the eigenvectors of ``P~`` (``eigh``) and
    the eigenvalues ``1 / mu - 1``, with each ``mu`` floored at :data:`EIG_FLOOR`, so a
    semidefinite or singular ``P~`` (a state the data, or a zero prior, pinned exactly)
    gives a direction of very large information, not an error. A zero or non-finite
    prior sigma normalizes by one instead.

    Parameters
    ----------
    P : (n, n) filter covariance, n >= 15 (states 6:15 are ``[eps, b_a, b_g]``)
    prior : (n,) prior sigmas of the same states (SI)

    Returns
    -------
    V : (9, k) orthonormal columns, prior-normalized coordinates
    lam : (9,) eigenvalues of J, ascending
    """
    D = _safe_scale(prior[em.ATT_BIAS])
    Pt = np.asarray(P, dtype=float)[em.ATT_BIAS, em.ATT_BIAS] / np.outer(D, D)
    mu, W = np.linalg.eigh(0.5 * (Pt + Pt.T))
    lam = 1.0 / np.maximum(mu, EIG_FLOOR) - 1.0  # information the data added (the prior is I)
    order = np.argsort(lam, kind="stable")
    lam, W = lam[order], W[:, order]
    return W[:, lam < UNOBSERVABLE_INFO], lam


def _safe_scale(D):
    """Prior sigmas usable as a normalization: zero, negative or non-finite ones become 1."""
    D = np.asarray(D, dtype=float)
    return np.where(np.isfinite(D) & (D > 0), D, 1.0)


def trading_directions(V, min_share=TRADING_SHARE):
    """The combinations of span(V) that trade attitude against bias, as orthonormal
    columns whose bias parts are mutually orthogonal: (9, k') from (9, k).

    The bias rows of ``V`` are split by an SVD, ``V_b = U S W^T``; the columns of ``V W``
    have bias parts ``U S``, and those whose bias share ``s^2`` exceeds ``min_share``
    are kept. The pure-attitude combinations of the span (``s`` about zero) are left out
    whatever basis ``eigh`` returned for a repeated eigenvalue: picking the eigenvectors
    one by one could keep, say, six columns whose bias parts were linearly dependent
    (a singular ``V_b^T V_b``). The result depends on the span alone, and its
    ``V_b^T V_b = diag(s^2)`` is at least ``min_share`` on the diagonal."""
    if V.shape[1] == 0:
        return V
    _, sv, Wt = np.linalg.svd(V[3:, :], full_matrices=False)
    return (V @ Wt.T)[:, sv**2 > min_share]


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
    nis_dof: int | None = None  # degrees of freedom the mean ``nis`` is over (None: not given)
    #: aid -> (mean NIS share per dof, dof, time its recent share first went gross or None):
    #: which update was off, and which first
    nis_by_aid: dict = field(default_factory=dict)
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
    Ji = np.linalg.pinv(J, rcond=PINV_RCOND)  # singular only at pitch +-90 deg (yaw undefined there)
    M = Ji @ T @ J  # eps -> eps with the heading carried by the tilt
    G = C_new.T @ skew(w_ie_n) if w_ie_n is not None else np.zeros((3, 3))
    A = np.eye(9)
    A[em.REP_EPS, em.REP_EPS] = M
    A[em.REP_BG, em.REP_EPS] = G @ (M - np.eye(3))
    v = _yaw_direction(C_new, Ji, w_ie_n)  # a yaw error of one radian, in eps and in the gyro biases
    P = A @ Prep @ A.T + mag_sigma**2 * np.outer(v, v)
    Q = A @ Pn @ A.T
    db_g = G @ attitude_error(C_new, C_rep)
    return C_new, 0.5 * (P + P.T), Q, db_g


def _compass_share(C_rep, Prep, mag_sigma, gyro_sigma, w_ie_n=None):
    """A gyrocompass heading the compass updates also shaped: the filter took the compass's
    updates with their white noise only, so its heading variance lacks the compass's
    systematic error (declination model, calibration), which does not average away. It
    is added with the compass's weight in the fused heading, ``w = s_g^2 / (s_g^2 +
    s_m^2)`` with ``s_g`` the coarse gyrocompass sigma (an upper bound of the gyros' own:
    the weight, and so the added variance, are conservative), along the heading and, as
    in :func:`_magnetic_heading_report`, the gyro biases it moves."""
    if not np.isfinite(gyro_sigma):
        w = 1.0
    else:
        w = gyro_sigma**2 / (gyro_sigma**2 + mag_sigma**2)
    v = _yaw_direction(C_rep, np.linalg.pinv(euler_jacobian(C_rep), rcond=PINV_RCOND), w_ie_n)
    P = Prep + (w * mag_sigma) ** 2 * np.outer(v, v)
    return 0.5 * (P + P.T)


def _yaw_direction(C, Ji, w_ie_n):
    """A yaw error of one radian at ``C`` in the report's errors ``[eps, b_a, b_g]`` (9,):
    in ``eps`` (``Ji``: the inverse Euler Jacobian) and in the gyro biases it moves (``G =
    C^T [w_ie x]``, zero without ``w_ie_n``)."""
    G = C.T @ skew(w_ie_n) if w_ie_n is not None else np.zeros((3, 3))
    v = np.zeros(9)
    v[em.REP_EPS] = Ji[:, 2]
    v[em.REP_BG] = G @ Ji[:, 2]
    return v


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
    data]`` is what the report claims), the density's heading sigma, the share of
    each body gyro axis's variance that is the bend ``W cos L (1 - cos delta)`` (one-signed:
    an axis along north is set by the prior-limited heading, not by the data), and the
    density itself: ``(delta, weight)``, the heading about the report (rad, the truth
    ``R_z(delta) C``) on a grid and its normalized weights (its tails, which a sigma
    alone does not state).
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
    t[2], t[em.REP_BG] = 1.0, -wc * v  # the tangent, d e / d delta at 0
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
    bend = wc * wc * E[3] * u * u / np.maximum(np.diag(P)[em.REP_BG], 1e-300)
    return C, b_g, P, float(np.sqrt(M[2, 2])), bend, (d, w)


def _with_heading_moments(Prep, V_lin, wc, u, v, E):
    """``Prep`` with its heading share replaced by the second moments ``E = (E[d^2],
    E[d p], E[d q], E[p^2], E[q^2], E[p q])`` (``p = 1 - cos d``, ``q = sin d``) of the
    errors ``e(d) = [0, 0, d, 0, 0, 0, -W cos L (p u + q v)]`` of a heading ``d`` about
    the report. Returns ``(P, M)``, ``M`` the moments' own matrix."""
    Edd, Edp, Edq, Epp, Eqq, Epq = E
    M = np.zeros((9, 9))
    M[2, 2] = Edd
    M[2, em.REP_BG] = M[em.REP_BG, 2] = -wc * (Edp * u + Edq * v)
    M[em.REP_BG, em.REP_BG] = wc * wc * (Epp * np.outer(u, u) + Eqq * np.outer(v, v) + Epq * (np.outer(u, v) + np.outer(v, u)))
    # take out all that Prep ties to the heading (its Schur complement stays >= 0), give
    # back the heading's share that is not the prior's tangent (noise, sway) along the
    # same regression, and add the moments
    P22 = float(Prep[2, 2])
    r = Prep[:, 2] / P22 if P22 > 0 else np.zeros(9)
    P = Prep - P22 * np.outer(r, r) + max(P22 - V_lin, 0.0) * np.outer(r, r) + M
    return 0.5 * (P + P.T), M


def _unknown_heading(C_rep, b_g, Prep, w_ie_n):
    """The report when no heading is printed (none could be had, or a gyrocompass heading
    too wide to print): every heading about the down axis is possible, and the linear
    covariance, made at the heading the filter happened to be linearized at, is not.

    At rest the data fix the mean gyro reading ``omega_b = C^T w_ie + b_g``. With
    ``w_ie = W cos L e_N - W sin L e_D`` and the body down axis ``d = C^T e_D`` known from
    the level, ``b_g = c - W cos L n(psi)``: the gyro bias lies on a circle of radius
    ``W cos L`` about the centre ``c = omega_b + W sin L d`` (the measured mean rate less
    the vertical Earth rate), in the plane normal to ``d``; ``n(psi)``, the body axes of
    north, turns with the unknown heading. The report gives the centre, which does not
    depend on the heading, and for a heading uniform on the circle about the report
    (``delta``), the errors ``c - b_g = W cos L (cos delta u - sin delta v)``, ``u, v``
    the body axes of north and east at the report: covariance ``(W cos L)^2 / 2 (u u^T
    + v v^T)``, heading variance ``pi^2 / 3`` and the cross moment ``-W cos L v``. They
    replace everything ``Prep`` tied to the heading (its regression on the heading is
    taken out, which leaves the data's own share).

    Parameters
    ----------
    C_rep : (3, 3) reported attitude (its heading arbitrary)
    b_g : (3,) rad/s reported gyro bias at ``C_rep`` (``omega_b - C_rep^T w_ie``)
    Prep : (9, 9) report covariance (estimate minus truth)
    w_ie_n : (3,) rad/s Earth rate in n

    Returns
    -------
    P : (9, 9) covariance with the heading uniform
    c : (3,) rad/s the circle's centre, body axes (the reported gyro bias)
    circle_share : (3,) share of each body gyro axis's variance that is the circle
    circle : dict ``center`` (3,) rad/s, ``radius`` rad/s, ``normal`` (3,) body down axis
    """
    wc = float(w_ie_n[0])
    ws = -float(w_ie_n[2])
    u, v, d = C_rep[0], C_rep[1], C_rep[2]
    c = np.asarray(b_g, dtype=float) + wc * u
    P22 = float(Prep[2, 2])
    r = Prep[:, 2] / P22 if P22 > 0 else np.zeros(9)
    M = np.zeros((9, 9))
    M[2, 2] = np.pi**2 / 3.0
    M[2, em.REP_BG] = M[em.REP_BG, 2] = -wc * v
    M[em.REP_BG, em.REP_BG] = 0.5 * wc * wc * (np.outer(u, u) + np.outer(v, v))
    P = Prep - P22 * np.outer(r, r) + M
    P = 0.5 * (P + P.T)
    share = np.diag(M)[em.REP_BG] / np.maximum(np.diag(P)[em.REP_BG], 1e-300)
    omega_b = c - ws * d
    circle = {"center": c, "radius": wc, "normal": d.copy(), "mean_rate": omega_b}
    return P, c, share, circle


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


def _finite(*xs) -> bool:
    return all(np.all(np.isfinite(np.asarray(x, dtype=float))) for x in xs)


def inflated(est: Estimate, factor: float, note: str | None = None) -> Estimate:
    """``est`` with every sigma (attitude, biases) and ``P`` widened by ``factor`` (>= 1),
    and ``note`` added to its warnings: for a noise model the innovations showed too
    small (the session's consistency gate)."""
    f = float(factor)

    def axes(a):
        return tuple(AxisReport(x.value, x.sigma * f, x.observable) for x in a)

    return replace(est, euler_sigma=np.asarray(est.euler_sigma, dtype=float) * f,
                   accel_bias=axes(est.accel_bias), gyro_bias=axes(est.gyro_bias),
                   P=None if est.P is None else est.P * f * f,
                   warnings=tuple(est.warnings) + ((note,) if note else ()))


def without_heading(est: Estimate, w_ie_n, why: str) -> Estimate:
    """``est`` with its gyrocompass heading withdrawn, as :func:`report` withdraws one too
    wide to print (``why``, its warning): no yaw, heading source ``none``, the covariance
    and the gyro biases those of a heading uniform on the circle (:func:`_unknown_heading`);
    a gyro axis stays observable only where it was and the circle is not most of its
    variance. For a heading that only the session's widening of every sigma made too wide."""
    b_rep = np.asarray(est.raw.get("b_report", np.full(6, np.nan)), dtype=float)
    if est.P is None or est.C_b_n is None or not np.all(np.isfinite(b_rep)):
        return replace(est, euler=(est.euler[0], est.euler[1], None), heading_source="none",
                       euler_sigma=np.concatenate([np.asarray(est.euler_sigma, float)[:2], [np.inf]]),
                       attitude_observable=(*est.attitude_observable[:2], False),
                       gyro_bias=tuple(AxisReport(None, a.sigma, False) for a in est.gyro_bias),
                       warnings=tuple(est.warnings) + (why,))
    P, c, share, circle = _unknown_heading(est.C_b_n, b_rep[3:], np.asarray(est.P, float), np.asarray(w_ie_n, float))
    circle["share"] = share
    # no sigma below the one given before the heading went (the circle takes the heading's
    # ties out of the covariance, which the widening had scaled with everything else)
    bsig = np.maximum(np.sqrt(np.maximum(np.diag(P)[em.REP_BG], 0.0)), [a.sigma for a in est.gyro_bias])
    gyro = tuple(AxisReport(float(c[i]) if (a.observable and share[i] < 0.5) else None, float(bsig[i]),
                            bool(a.observable and share[i] < 0.5)) for i, a in enumerate(est.gyro_bias))
    J = euler_jacobian(est.C_b_n)
    esig = np.sqrt(np.maximum(np.diag(J @ P[em.REP_EPS, em.REP_EPS] @ J.T), 0.0))
    esig[:2] = np.maximum(esig[:2], np.asarray(est.euler_sigma, float)[:2])
    esig[2] = np.inf
    raw = {**est.raw, "gyro_bias_circle": circle}
    raw.pop("heading_density", None)
    return replace(est, euler=(est.euler[0], est.euler[1], None), euler_sigma=esig, heading_source="none",
                   attitude_observable=(*est.attitude_observable[:2], False), gyro_bias=gyro, P=P, raw=raw,
                   warnings=tuple(est.warnings) + (why,))


_BIAS_NAMES = [f"accelerometer {a} bias" for a in "xyz"] + [f"gyro {a} bias" for a in "xyz"]


def _prior_check(axes, Prep, bprior, warnings):
    """Flag each printed bias beyond :data:`PRIOR_FLAG` prior sigmas from the prior mean
    (zero) and widen its sigma (and its row and column of ``Prep``) by ``k = |b| /
    (PRIOR_COVER sigma_prior)``: the sigma a report would have with that axis's prior
    ``k`` times wider, so that the estimate lies ``PRIOR_COVER`` prior sigmas out, is at
    most ``k`` times the one reported (a wider prior gives ``(P0^-1 / k^2 + J)^-1 <= k^2
    (P0^-1 + J)^-1``), and this takes the bound. An estimate that far out says the profile
    (the prior, and with it the noise the filter assumed) is not this sensor's."""
    axes = list(axes)
    for i, a in enumerate(axes):
        if not a.observable or a.value is None or not bprior[i] > 0:
            continue
        z = abs(a.value) / bprior[i]
        if z <= PRIOR_FLAG:
            continue
        k = z / PRIOR_COVER
        scale, unit = (u.UG, "micro-g") if i < 3 else (u.DPH, "deg/h")
        warnings.append(
            f"{_BIAS_NAMES[i]} {a.value / scale:.4g} {unit} is {z:.3g} prior sigmas ({bprior[i] / scale:.3g} {unit}) "
            f"from zero, outside the profile's prior: wrong `--sensor`? Its sigma is widened {k:.3g} times, to "
            f"{a.sigma * k / scale:.3g} {unit}, as for a prior that holds it within {PRIOR_COVER:g} sigmas"
        )
        axes[i] = AxisReport(a.value, a.sigma * k, a.observable)
        Prep[3 + i, :] *= k
        Prep[:, 3 + i] *= k
    return axes


def report(*, C_b_n, b_a, b_g, P, prior, coarse, gravity_sigma, mag_sigma, method, phase, t,
           n_samples, duration, fine_rest_s, warnings, detector, nis, mag_tilt=None,
           w_ie_n=None, nis_dof=None, nis_by_aid=None, rate_noise=None) -> Estimate:
    """Turn a filter's state into the honest report described in the module docstring.

    ``nis`` is the mean normalized innovation squared per degree of freedom and
    ``nis_dof`` the number of degrees of freedom it is the mean of (None: unknown).
    ``rate_noise`` (3,) rad/s: the sigma of the rest's mean gyro reading from the noise
    alone, which the one-orientation heading density adds to the bias prior.
    Raises :class:`aligner.errors.NumericalError` when the filter's attitude, biases or
    covariance are not finite (the session turns it into status ``failed``); for
    finite inputs, however singular, the report's numbers are finite (a heading it
    cannot give is ``None`` with an infinite sigma)."""
    if not _finite(C_b_n, b_a, b_g, np.asarray(P, dtype=float)[em.ATT_BIAS, em.ATT_BIAS]):
        raise NumericalError("the fine filter's attitude, biases or covariance are not finite numbers")
    D = _safe_scale(prior[em.ATT_BIAS])
    V, lam = unobservable_basis(P, prior)
    # directions that trade attitude against bias: projected; pure-attitude ones stay
    Vp = trading_directions(V)
    b = np.concatenate([b_a, b_g])
    P9 = np.asarray(P, dtype=float)[em.ATT_BIAS, em.ATT_BIAS]
    Pt = P9 / np.outer(D, D)
    C_rep = C_b_n
    b_rep = b.copy()
    Pn = np.zeros((9, 9))
    proj_b = np.zeros((6, 6))
    if Vp.shape[1]:
        Vb = Vp[3:, :]
        Minv = np.linalg.pinv(Vb.T @ Vb, rcond=PINV_RCOND, hermitian=True)  # diag(1 / s^2), s^2 > TRADING_SHARE
        alpha = -Minv @ Vb.T @ (b / D[3:])
        delta = D * (Vp @ alpha)
        C_rep = rotvec_to_dcm(delta[em.REP_EPS]) @ C_b_n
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
    Prep[em.REP_BA, em.REP_BA] += C_n_b @ np.diag([0.0, 0.0, gravity_sigma**2]) @ C_n_b.T
    Prep = 0.5 * (Prep + Prep.T)
    # the filter's bias error is b - b^ (eq. 16); the report's is b^ - b like the
    # attitude's (C^ = (I - [eps x]) C): every component "estimate minus truth"
    S = np.concatenate([np.ones(3), -np.ones(6)])
    Prep = Prep * np.outer(S, S)

    if mag_sigma is not None and coarse.heading_source == "magnetometer":
        C_rep, Prep, Pn, db_g = _magnetic_heading_report(C_b_n, C_rep, Prep, Pn, mag_sigma, mag_tilt, w_ie_n)
        b_rep[3:] += db_g
    elif mag_sigma is not None and coarse.heading_source == "gyrocompass":
        Prep = _compass_share(C_rep, Prep, mag_sigma, float(coarse.sigma[2]), w_ie_n)
    J = euler_jacobian(C_rep)
    Pe = J @ Prep[em.REP_EPS, em.REP_EPS] @ J.T
    Pen = J @ Pn[em.REP_EPS, em.REP_EPS] @ J.T
    frac = np.diag(Pen) / np.maximum(np.diag(Pe), 1e-300)
    att_obs = [bool(frac[i] < 0.5) for i in range(3)]
    heading_source = coarse.heading_source
    warnings = list(warnings)
    bent = np.zeros(6)  # share of each bias's variance from the gyrocompass heading's bend
    tied = np.zeros(6, bool)  # a gyro axis whose observability the heading's own range decides
    linear = (C_rep, b_rep.copy(), Prep.copy())  # the report before any heading density
    density = None
    if heading_source == "gyrocompass" and not att_obs[2] and w_ie_n is not None:
        # heading along an unobservable direction: weigh every heading, not the tangent
        omega_b = C_b_n.T @ w_ie_n + np.asarray(b_g, dtype=float)
        # the mean reading is itself uncertain by the gyro noise over the rest: the
        # density weighs every heading by the prior and that noise together (the reading
        # minus Earth rate at that heading is the bias plus the noise)
        sig_g = _safe_scale(prior[em.BG])
        if rate_noise is not None:
            sig_g = np.sqrt(sig_g**2 + np.asarray(rate_noise, dtype=float) ** 2)
        C_rep, b_g_new, Prep, sig_h, bend, density = _gyrocompass_heading(C_rep, omega_b, Prep, sig_g,
                                                                          w_ie_n)
        bent = np.concatenate([np.zeros(3), bend])
        tied[3:] = _heading_tied_axes(C_rep, sig_h)
        b_rep = np.concatenate([b_rep[:3], b_g_new])
        J = euler_jacobian(C_rep)
        Pe = J @ Prep[em.REP_EPS, em.REP_EPS] @ J.T
    esig = np.sqrt(np.maximum(np.diag(Pe), 0.0))
    if heading_source == "gyrocompass" and not esig[2] <= MAX_HEADING_SIGMA:
        warnings.append(
            f"heading not resolved: the gyrocompass heading sigma is {np.rad2deg(esig[2]):.0f} deg (above "
            f"{np.rad2deg(MAX_HEADING_SIGMA):.0f}); the measured horizontal rate is too small against the gyro bias prior"
        )
        heading_source = "none"
        C_rep, b_rep, Prep = linear
        bent[:], tied[:] = 0.0, False
        density = None
    circle = None
    along = np.diag(proj_b).copy()
    if heading_source == "none" and w_ie_n is not None:
        # no heading printed: the gyro bias is known only up to Earth rate turned to any
        # heading (a circle), whatever a covariance linearized at one heading says
        Prep, b_rep[3:], share, circle = _unknown_heading(C_rep, b_rep[3:], Prep, w_ie_n)
        circle["share"] = share
        # the circle's covariance is the whole effect of the missing heading: a gyro axis
        # is judged on it alone (which axis lies along east depended on the heading the
        # filter was linearized at)
        along[3:] = 0.0
        J = euler_jacobian(C_rep)
        Pe = J @ Prep[em.REP_EPS, em.REP_EPS] @ J.T
        esig = np.sqrt(np.maximum(np.diag(Pe), 0.0))
    roll, pitch, yaw = (float(x) for x in dcm_to_euler(C_rep))
    if heading_source == "none":
        yaw_out = None
        esig[2] = np.inf
        att_obs[2] = False
    else:
        yaw_out = yaw
    bsig = np.sqrt(np.maximum(np.diag(Prep)[3:], 0.0))
    bprior = np.asarray(prior[em.BIAS], dtype=float)
    axes = []
    for i in range(6):
        obs = bool(bsig[i] < OBSERVABLE_RATIO * bprior[i] and along[i] < ALONG_UNOBSERVABLE and bent[i] < 0.5
                   and not tied[i])
        axes.append(AxisReport(float(b_rep[i]) if obs else None, float(bsig[i]), obs))
    axes = _prior_check(axes, Prep, bprior, warnings)
    if not _finite(C_rep, b_rep, Prep, esig[:2]):
        raise NumericalError("the alignment report's attitude, biases or covariance came out non-finite")
    cr, cp, cy = (float(x) for x in dcm_to_euler(coarse.C_b_n))
    raw = {"C_b_n": C_b_n, "b_a": np.asarray(b_a), "b_g": np.asarray(b_g), "info_eigs": lam, "b_report": b_rep}
    if circle is not None:
        raw["gyro_bias_circle"] = circle
    if density is not None:
        raw["heading_density"] = {"delta": density[0], "weight": density[1]}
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
        nis_dof=None if nis_dof is None else int(nis_dof),
        nis_by_aid=dict(nis_by_aid or {}),
        raw=raw,
    )
