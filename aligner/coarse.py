"""Coarse alignment (paper section 4.1, eqs. 17-22), levelling, inertial-frame
alignment, and magnetic heading.

Every function takes plain arrays: ``f_b`` the specific force (m/s^2, FRD body; a
level resting IMU reads ~[0, 0, -g]) and ``w_b`` the body rate (rad/s).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from . import earth
from .attitude import dcm_to_euler, euler_to_dcm, rotvec_to_dcm
from .errors import BadInputError, HeadingUnavailableWarning


def eq22_inverse_transpose(lat, g):
    """``[g_n  w_ie_n  g_n x w_ie_n]^(-T)`` in closed form (eq. 22)."""
    Wn = earth.OMEGA_E * np.cos(lat)
    return np.array(
        [
            [np.tan(lat) / g, 1.0 / Wn, 0.0],
            [0.0, 0.0, 1.0 / (g * Wn)],
            [1.0 / g, 0.0, 0.0],
        ]
    )


def analytic_raw(f_mean_b, w_mean_b, lat, g):
    """Eq. 21 as printed: ``C_b_n = [g_n w_ie g_n x w_ie]^-T [g_b w_b g_b x w_b]^T``,
    with ``g_b = -mean(f~_b)``. Not orthonormal: see :func:`analytic`."""
    g_b = -np.asarray(f_mean_b, dtype=float)
    w_b = np.asarray(w_mean_b, dtype=float)
    B = np.column_stack([g_b, w_b, np.cross(g_b, w_b)])
    return eq22_inverse_transpose(lat, g) @ B.T


def analytic(f_mean_b, w_mean_b, lat, g=None):
    """Analytic coarse alignment (eq. 21) projected onto SO(3) keeping the gravity row.

    The third row of eq. 21 is gravity alone (``g_b^T / g``) and far more accurate than
    the rows that use Earth rate; a plain SVD would smear the gyro error into the tilt
    (method.md section 4). So: down from gravity, east = down x Earth rate, north =
    east x down (Gram-Schmidt in that order). Returns ``C_b_n`` (3, 3).
    """
    g_b = -np.asarray(f_mean_b, dtype=float)
    w_b = np.asarray(w_mean_b, dtype=float)
    nd = np.linalg.norm(g_b)
    if not np.isfinite(nd) or nd < 1e-6:
        raise BadInputError("coarse alignment needs a specific force; the accelerometer mean is zero or not finite")
    d = g_b / nd
    e = np.cross(d, w_b)
    ne = np.linalg.norm(e)
    if ne < 1e-15:
        raise BadInputError("coarse alignment: the gyro mean is parallel to gravity (at a pole heading is undefined)")
    e /= ne
    n = np.cross(e, d)
    return np.vstack([n, e, d])


def level(f_mean_b):
    """Roll and pitch (rad) from the accelerometers alone (method.md section 4)."""
    fx, fy, fz = np.asarray(f_mean_b, dtype=float)
    return np.arctan2(-fy, -fz), np.arctan2(fx, np.hypot(fy, fz))


@dataclass(frozen=True)
class HeadingCheck:
    """Whether the gyros resolve the horizontal Earth rate ``W cos L``.

    ``available`` False means: no gyrocompass heading. ``sigma`` is the expected heading
    sigma (rad) of a gyrocompass over the window, ``ratio`` the gyro uncertainty over
    ``W cos L``.
    """

    available: bool
    sigma: float
    ratio: float
    reason: str


MAX_HEADING_SIGMA = np.deg2rad(20.0)  # a gyrocompass heading with a larger sigma is not printed
#: a measured horizontal rate is refused as "beyond Earth rate" only past this many sigmas of
#: the bias prior, the profile's noise and the measured scatter of the mean together
HEADING_EXCESS_K = 3.0


def mean_standard_error(t, x, block_s=1.0, min_blocks=8):
    """Standard error of the time mean of ``x`` (N, k) from the spread of block means.

    Blocks are at least ``block_s`` s long and there are at least ``min_blocks`` of them
    where the span allows (longer blocks when it does: correlated noise, sway and
    vibration are then counted, which the spread of single samples would not). This is the
    floor of any sigma for a constant estimated from the mean (method.md section 11).
    Returns (k,) in the unit of ``x``; NaN with fewer than three blocks.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    n_blocks = int(span // block_s) if span > 0 else 0
    if n_blocks < 3:
        return np.full(x.shape[1], np.nan)
    n_blocks = min(n_blocks, max(min_blocks, int(span // max(block_s, span / 16.0))))
    edges = np.searchsorted(t, t[0] + span * np.arange(n_blocks + 1) / n_blocks, side="left")
    edges[-1] = len(t)
    counts = np.diff(edges)
    ok = counts > 0
    means = np.add.reduceat(x, edges[:-1][ok], axis=0) / counts[ok, None]
    if len(means) < 3:
        return np.full(x.shape[1], np.nan)
    return np.std(means, axis=0, ddof=1) / np.sqrt(len(means))


def heading_check(lat, T, gyro_bias_sigma, arw, *, max_sigma=None, w_h_measured=None, w_h_sigma=0.0) -> HeadingCheck:
    """Can a gyrocompass find heading over a window of ``T`` s?

    The horizontal gyro uncertainty is the bias prior and the noise over the window,
    ``s = sqrt(sigma_bg^2 + ARW^2 / T + w_h_sigma^2)`` (``w_h_sigma`` the measured
    standard error of the mean rate, which holds what the profile's white noise does not:
    correlated noise, sway, vibration); the heading sigma is ``s / (W cos L)``. Above
    ``max_sigma`` (or within 1 deg of a pole) heading is not available. A measured
    horizontal rate beyond ``W cos L`` by more than :data:`HEADING_EXCESS_K` ``s`` says a
    gyro bias or motion swamps Earth rate; a smaller excess still leaves the direction of
    the horizontal rate, and goes into the heading sigma.
    """
    max_sigma = MAX_HEADING_SIGMA if max_sigma is None else max_sigma
    Wn = earth.OMEGA_E * abs(np.cos(lat))
    s = float(np.sqrt(gyro_bias_sigma**2 + arw**2 / max(T, 1e-9) + float(w_h_sigma) ** 2))
    if abs(np.rad2deg(lat)) > 89.0:
        return HeadingCheck(False, np.inf, np.inf, f"latitude {np.rad2deg(lat):.2f} deg: the horizontal Earth rate vanishes near a pole")
    ratio = s / Wn
    sigma = float(np.arctan(ratio))
    if sigma > max_sigma:
        return HeadingCheck(
            False,
            sigma,
            ratio,
            f"gyros cannot see Earth rate: their uncertainty {s / (np.pi / 180 / 3600):.3g} deg/h is {ratio:.2g} times "
            f"the horizontal Earth rate {Wn / (np.pi / 180 / 3600):.3g} deg/h",
        )
    if w_h_measured is not None and w_h_measured > Wn + HEADING_EXCESS_K * s:
        return HeadingCheck(
            False,
            sigma,
            ratio,
            f"measured horizontal rate {w_h_measured / (np.pi / 180 / 3600):.3g} deg/h exceeds Earth rate "
            f"{Wn / (np.pi / 180 / 3600):.3g} deg/h by more than {HEADING_EXCESS_K:g} sigma "
            f"({s / (np.pi / 180 / 3600):.2g} deg/h): gyro bias or motion",
        )
    excess = max(0.0, float(w_h_measured) - Wn) if w_h_measured is not None else 0.0
    if excess > 0.0:
        # the direction still gives the heading; the excess widens the filter's start
        # sigma (the report's heading density weighs it properly: a bias along Earth rate
        # narrows the heading, one across it widens it)
        ratio = float(np.hypot(s, excess) / Wn)
        sigma = float(np.arctan(ratio))
    return HeadingCheck(True, sigma, ratio, "")


def magnetic_heading(mag_b, roll, pitch, declination):
    """True heading (rad) from a body-frame magnetic field (hard iron removed).

    The field is levelled with roll and pitch; its horizontal direction gives magnetic
    north, and the declination turns that into true north: ``psi = D - atan2(m_y, m_x)``
    where ``m`` is the levelled field.
    """
    m = np.asarray(mag_b, dtype=float)
    C_lev = euler_to_dcm(roll, pitch, 0.0)
    m_h = C_lev @ m
    return float(declination - np.arctan2(m_h[1], m_h[0]))


def magnetic_heading_tilt_slopes(mag_b, roll, pitch, declination, psi=None, h=1e-6):
    """How the magnetic heading of :func:`magnetic_heading` moves with the tilt it is
    levelled with: ``(d psi / d roll, d psi / d pitch)`` (about tan(dip) per radian), by
    forward differences of ``h`` rad; ``psi`` the heading at ``(roll, pitch)`` if known."""
    from .attitude import wrap_pi

    if psi is None:
        psi = magnetic_heading(mag_b, roll, pitch, declination)
    return (float(wrap_pi(magnetic_heading(mag_b, roll + h, pitch, declination) - psi)) / h,
            float(wrap_pi(magnetic_heading(mag_b, roll, pitch + h, declination) - psi)) / h)


def inertial_frame(t, gyro, accel, lat, g, n_vectors: int = 16):
    """Inertial-frame coarse alignment (the family of PSINS ``aligni0``).

    Integrates the specific force in the body frame frozen at the first sample (b0,
    through the gyros) and gravity in the navigation frame frozen at t0 (n0, through
    Earth rate), and solves the rotation b0 -> n0 from the integrated vectors at
    ``n_vectors`` times (Wahba, SVD). Sway and vibration average out of the integrals.
    Returns ``C_b_n`` at the last sample. ``gyro``/``accel`` are interval means, (N, 3).
    """
    t = np.asarray(t, dtype=float)
    dt = np.concatenate([[np.median(np.diff(t))], np.diff(t)])
    dth = gyro * dt[:, None]
    # body attitude relative to b0: compose per-sample rotations (vectorized in chunks
    # would be faster; this is run once per alignment over <= a few 10^4 samples)
    N = len(t)
    R = rotvec_to_dcm(dth)
    C_b_b0 = np.empty((N, 3, 3))
    C = np.eye(3)
    for k in range(N):
        C = C @ R[k]
        C_b_b0[k] = C
    # velocity increments rotated into b0 (mid-interval attitude ~ end attitude here)
    f_b0 = np.einsum("nij,nj->ni", C_b_b0, accel * dt[:, None])
    V_b0 = np.cumsum(f_b0, axis=0)
    w_ie = earth.omega_ie_n(lat)
    tt = t - t[0] + dt[0]
    C_n_n0 = rotvec_to_dcm(w_ie[None, :] * tt[:, None])
    minus_g = np.array([0.0, 0.0, -g])
    V_n0 = np.cumsum(np.einsum("nij,j->ni", C_n_n0, minus_g) * dt[:, None], axis=0)
    idx = np.linspace(N // n_vectors, N - 1, n_vectors).astype(int)
    B = V_n0[idx].T @ V_b0[idx]  # sum of n0 * b0^T: attitude profile matrix
    U, _, Vt = np.linalg.svd(B)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U) * np.linalg.det(Vt))])
    C_b0_n0 = U @ D @ Vt
    return C_n_n0[-1].T @ C_b0_n0 @ C_b_b0[-1]


@dataclass(frozen=True)
class CoarseResult:
    """Outcome of the coarse phase.

    Attributes
    ----------
    C_b_n : (3, 3) attitude at the end of the window (heading arbitrary when
        ``heading_source`` is ``"none"``)
    heading_source : "gyrocompass", "magnetometer", "reference" or "none"
    sigma : (3,) rad, roll/pitch/yaw sigma (yaw inf when unavailable)
    method : "analytic", "inertial", "reference"
    heading : HeadingCheck
    """

    C_b_n: np.ndarray
    heading_source: str
    sigma: np.ndarray
    method: str
    heading: HeadingCheck

    @property
    def euler(self):
        return dcm_to_euler(self.C_b_n)


def coarse_align(
    t,
    gyro,
    accel,
    lat,
    g,
    *,
    gyro_bias_sigma,
    arw,
    vrw,
    accel_bias_sigma,
    mag_b=None,
    declination=None,
    mag_heading_sigma=np.deg2rad(1.0),
    method="auto",
    disturbed=False,
    w_mean_sigma=None,
    rate_seen=None,
) -> CoarseResult:
    """Coarse alignment over a resting window, with the heading test of method.md.

    ``method``: "analytic" (eq. 21 projected), "inertial" (sway tolerant), or "auto"
    (inertial when ``disturbed`` says the window held sway, vibration or a rotation the
    gyros saw). ``w_mean_sigma`` (3,) rad/s is the measured standard error of the mean
    rate (:func:`mean_standard_error`): it widens the heading test's margin and sigma to
    what the data show. When the
    gyros cannot resolve Earth rate a :class:`HeadingUnavailableWarning` is raised
    and heading comes from the magnetometer (``mag_b`` mean, ``declination``) or is
    reported unavailable. ``rate_seen`` (:class:`aligner.swayfree.RestRate`), on a base
    the gyros saw rotate: the horizontal rate and its sigma with that rotation removed
    replace the raw mean's in the heading test (the raw mean holds the sway).
    """
    f = np.mean(accel, axis=0)
    w = np.mean(gyro, axis=0)
    T = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    d = -f / np.linalg.norm(f)
    w_hv = w - d * (w @ d)
    w_h = float(np.linalg.norm(w_hv))
    w_h_sigma = 0.0
    if w_mean_sigma is not None and np.all(np.isfinite(w_mean_sigma)) and w_h > 0:
        uh = w_hv / w_h
        w_h_sigma = float(np.sqrt(uh @ (np.asarray(w_mean_sigma, dtype=float) ** 2 * uh)))
    if rate_seen is not None:
        w_h, w_h_sigma = rate_seen.horizontal_rate, rate_seen.horizontal_sigma()
    hc = heading_check(lat, T, gyro_bias_sigma, arw, w_h_measured=w_h, w_h_sigma=w_h_sigma)
    roll, pitch = level(f)
    tilt_sigma = float(np.hypot(accel_bias_sigma, vrw / np.sqrt(max(T, 1e-9))) / g)
    if hc.available:
        use_inertial = method == "inertial" or (method == "auto" and disturbed)
        if use_inertial:
            C = inertial_frame(t, gyro, accel, lat, g)
            # keep the accelerometer tilt of the window's end attitude (gravity row)
            C = analytic(C.T @ np.array([0.0, 0.0, -g]), C.T @ earth.omega_ie_n(lat), lat, g)
            used = "inertial"
        else:
            C = analytic(f, w, lat, g)
            used = "analytic"
        return CoarseResult(C, "gyrocompass", np.array([tilt_sigma, tilt_sigma, hc.sigma]), used, hc)
    warnings.warn(hc.reason, HeadingUnavailableWarning, stacklevel=2)
    if mag_b is not None and declination is not None and np.all(np.isfinite(mag_b)):
        yaw = magnetic_heading(mag_b, roll, pitch, declination)
        return CoarseResult(
            euler_to_dcm(roll, pitch, yaw), "magnetometer", np.array([tilt_sigma, tilt_sigma, mag_heading_sigma]), "analytic", hc
        )
    if np.isfinite(hc.ratio) and hc.ratio < 3.0:
        # the gyros see Earth rate, but not well enough for a heading from this window, or
        # the measured rate is too large to trust (a gyro bias beyond its prior, or
        # motion): no heading yet, but the fine filter starts from the gyrocompass
        # solution, the heading with the smallest gyro bias, rather than from north (a
        # 15-state filter linearized 45 deg off diverged); a turn may still resolve it
        C = analytic(f, w, lat, g)
        return CoarseResult(C, "none", np.array([tilt_sigma, tilt_sigma, np.inf]), "analytic", hc)
    return CoarseResult(euler_to_dcm(roll, pitch, 0.0), "none", np.array([tilt_sigma, tilt_sigma, np.inf]), "analytic", hc)
