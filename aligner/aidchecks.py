"""Checks of the aids against what the resting data showed (method.md section 11, "The
compass in the data"): the magnetometer's field against the WMM, its heading against the
gyrocompass, what to do with it, and a reference attitude against the level and the
gyrocompass. Input conventions, ``k`` and the shape of every result: :mod:`aligner.checks`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import units as u
from .attitude import dcm_to_euler, wrap_pi
from .checks import K_DEFAULT, checked_scalar, checked_vec3, down_of
from .errors import BadInputError

#: Default tolerances of the compass field check. Consumer compasses are calibrated to a
#: few percent in scale and are mostly used indoors or near a vehicle's steel, and the
#: WMM leaves out the crustal field. On the shared real recordings at rest (1-s blocks):
#: BROAD trials 02 and 28 (a consumer IMU in a Berlin laboratory) read 43.6-43.8 uT with a
#: dip of 69.1-69.3 deg against the WMM's 50.1 uT and 68.1 deg, i.e. 13 % weak and 1.1 deg
#: steep; the x-io CSV reads 43.6 uT and 69.5 deg (against Bristol's 49.0 uT and 66.4 deg,
#: if it was recorded there: 11 % weak, 3.1 deg steep). A uniform scale error leaves the
#: field's direction, and so the heading, unchanged, so strength is the weaker evidence:
#: 20 % (ArduPilot's pre-arm check allows 100 mGauss against the WMM, about 20 % of a
#: 50 uT field). The dip is what a disturbance in the magnetic meridian plane moves: 5 deg
#: keeps the real rests above inside and catches a field tilted by a tenth of its strength.
STRENGTH_TOL = 0.20
DIP_TOL = 5.0 * u.DEG

#: In :func:`compass_action` a compass whose heading disagrees with the gyrocompass by
#: more than this many joint sigmas (but at most ``k``) is widened rather than used.
K_USE = 2.0


# ------------------------------------------------------------------------- compass


@dataclass(frozen=True)
class CompassFieldCheck:
    """The measured magnetic field's strength and dip against the WMM at the site.

    Attributes
    ----------
    ok : both within tolerance
    strength_ok, dip_ok : each on its own
    strength, strength_expected : T, measured ``|m|`` and the WMM's
    strength_sigma : T, noise of the measured strength
    strength_tol : fraction of ``strength_expected`` allowed for calibration and site
    strength_z : ``(strength - strength_expected) / strength_sigma`` (noise only)
    dip, dip_expected : rad, positive down; measured with the accelerometers' down
    dip_sigma : rad, noise and tilt of the measured dip
    dip_tol : rad
    dip_z : ``(dip - dip_expected) / dip_sigma``
    message : one sentence
    """

    ok: bool
    strength_ok: bool
    dip_ok: bool
    strength: float
    strength_expected: float
    strength_sigma: float
    strength_tol: float
    strength_z: float
    dip: float
    dip_expected: float
    dip_sigma: float
    dip_tol: float
    dip_z: float
    message: str


def field_strength_dip(field_n) -> tuple[float, float]:
    """Strength (T) and dip (rad, positive down) of a NED field vector (3,)."""
    F = checked_vec3(field_n, "field_n")
    return float(np.linalg.norm(F)), float(math.atan2(F[2], math.hypot(F[0], F[1])))


def compass_field_check(
    mag_b_mean,
    f_b_mean,
    field_n_wmm,
    mag_noise,
    n,
    strength_tol: float = STRENGTH_TOL,
    dip_tol: float = DIP_TOL,
    *,
    tilt_sigma: float = 0.0,
    k: float = K_DEFAULT,
) -> CompassFieldCheck:
    """The compass's field against the WMM: strength ``|m|`` and dip
    ``asin(m . d_b / |m|)`` with ``d_b = -f / |f|`` (method.md section 11).

    A fixed tolerance covers what the noise does not: calibration and the site's own field
    (see :data:`STRENGTH_TOL`, :data:`DIP_TOL`). A quantity passes when its difference is
    within ``hypot(tol, k sigma)``: the tolerance and the measurement's ``k``-sigma bound
    taken as independent. The strength's sigma is the per-axis noise over the window,
    ``mag_noise / sqrt(n)``; the dip's adds the levelling tilt ``tilt_sigma`` (a tilt
    about the axis across the magnetic meridian moves the dip by the same angle).

    A disturbance across the meridian plane (along magnetic east) changes neither
    strength nor dip: it turns the heading, and only :func:`heading_agreement` against a
    gyrocompass sees it.

    Parameters
    ----------
    mag_b_mean : (3,) T, mean field, body FRD (hard iron removed)
    f_b_mean : (3,) m/s^2
    field_n_wmm : (3,) T, NED, from :func:`aligner.magnetic.earth_field`
    mag_noise : T, per-axis per-sample noise sigma
    n : number of samples averaged
    strength_tol : fraction of the WMM strength
    dip_tol : rad
    tilt_sigma : rad, per-axis sigma of the accelerometers' level (bias prior / g)
    k : sigmas of a fault
    """
    m = checked_vec3(mag_b_mean, "mag_b_mean")
    d, _ = down_of(f_b_mean)
    B0, dip0 = field_strength_dip(field_n_wmm)
    if B0 <= 0.0:
        raise BadInputError("field_n_wmm is zero: give the WMM field at the site in tesla")
    noise = checked_scalar(mag_noise, "mag_noise", nonneg=True)
    n = checked_scalar(n, "n", positive=True)
    stol = checked_scalar(strength_tol, "strength_tol", nonneg=True)
    dtol = checked_scalar(dip_tol, "dip_tol", nonneg=True)
    tilt = checked_scalar(tilt_sigma, "tilt_sigma", nonneg=True)
    k = checked_scalar(k, "k", positive=True)
    B = float(np.linalg.norm(m))
    if B < 1e-9:
        raise BadInputError(
            f"the mean magnetic field is {B / u.UT_T:.3g} uT: give the magnetometer in tesla, or it reads no field"
        )
    dip = float(math.asin(max(-1.0, min(1.0, float(m @ d) / B))))
    sB = noise / math.sqrt(n)
    sdip = math.hypot(sB / B, tilt)
    dB, ddip = B - B0, dip - dip0
    s_ok = abs(dB) <= math.hypot(stol * B0, k * sB)
    d_ok = abs(ddip) <= math.hypot(dtol, k * sdip)
    zB = dB / sB if sB > 0 else (0.0 if dB == 0 else math.copysign(math.inf, dB))
    zd = ddip / sdip if sdip > 0 else (0.0 if ddip == 0 else math.copysign(math.inf, ddip))
    ok = s_ok and d_ok
    what = (f"the compass reads {B / u.UT_T:.1f} uT at a dip of {u.deg(dip):.1f} deg against the WMM's "
            f"{B0 / u.UT_T:.1f} uT and {u.deg(dip0):.1f} deg ({100 * dB / B0:+.0f} %, {u.deg(ddip):+.1f} deg)")
    if ok:
        msg = f"{what}: the field is undisturbed within {100 * stol:.0f} % and {u.deg(dtol):.0f} deg"
    else:
        parts = ((f"strength beyond {100 * stol:.0f} %", s_ok), (f"dip beyond {u.deg(dtol):.0f} deg", d_ok))
        bad = " and ".join(x for x, good in parts if not good)
        msg = f"{what}: {bad}, a disturbed field (steel, a magnet, hard iron) or a bad calibration"
    return CompassFieldCheck(ok, s_ok, d_ok, B, B0, sB, stol, zB, dip, dip0, sdip, dtol, zd, msg)


# ------------------------------------------------------------------------- heading


@dataclass(frozen=True)
class HeadingAgreement:
    """Two headings of one attitude against their joint sigma.

    Attributes
    ----------
    ok : ``|z| <= k``
    psi_gyro, sigma_gyro : rad, the gyrocompass heading and its sigma
    psi_mag, sigma_mag : rad, the other heading (compass or reference) and its sigma
    difference : rad, ``psi_mag - psi_gyro`` wrapped into (-pi, pi]
    sigma : rad, joint sigma ``hypot(sigma_gyro, sigma_mag)``
    z : ``difference / sigma``
    k : sigmas of a fault
    message : one sentence
    """

    ok: bool
    psi_gyro: float
    sigma_gyro: float
    psi_mag: float
    sigma_mag: float
    difference: float
    sigma: float
    z: float
    k: float
    message: str

    @property
    def difference_deg(self) -> float:
        """``difference`` in degrees (for reports)."""
        return u.deg(self.difference)


def heading_agreement(psi_gyro, sigma_gyro, psi_mag, sigma_mag, k=K_DEFAULT, *, other: str = "compass") -> HeadingAgreement:
    """Compass (or reference) heading against the gyrocompass heading, wrapped, in joint
    sigmas (method.md section 11).

    Parameters
    ----------
    psi_gyro, sigma_gyro : rad
    psi_mag, sigma_mag : rad (the compass's sigma includes the declination's)
    k : sigmas of a fault
    other : the word for the second heading in the message ("compass", "reference")
    """
    pg = checked_scalar(psi_gyro, "psi_gyro")
    sg = checked_scalar(sigma_gyro, "sigma_gyro", nonneg=True)
    pm = checked_scalar(psi_mag, "psi_mag")
    sm = checked_scalar(sigma_mag, "sigma_mag", nonneg=True)
    k = checked_scalar(k, "k", positive=True)
    joint = math.hypot(sg, sm)
    if joint <= 0.0:
        raise BadInputError("heading_agreement needs a positive sigma for at least one heading")
    diff = float(wrap_pi(pm - pg))
    z = diff / joint
    ok = abs(z) <= k
    verdict = "agree" if ok else "disagree"
    msg = (f"the {other} heading {u.deg(pm) % 360:.2f} +- {u.deg(sm):.2f} deg and the gyrocompass heading "
           f"{u.deg(pg) % 360:.2f} +- {u.deg(sg):.2f} deg {verdict}: {u.deg(diff):+.2f} deg apart, "
           f"{abs(z):.2g} joint sigmas")
    return HeadingAgreement(ok, pg, sg, pm, sm, diff, joint, z, k, msg)


@dataclass(frozen=True)
class CompassAction:
    """What to do with the compass.

    Attributes
    ----------
    action : "use" (it agrees), "widen" (use it with ``sigma_mag`` widened to what the
        disagreement shows) or "drop" (do not use it)
    sigma_mag : rad, the compass heading sigma to use (``inf`` when dropped)
    ok : ``action == "use"``
    message : one sentence
    """

    action: str
    sigma_mag: float
    message: str

    @property
    def ok(self) -> bool:
        return self.action == "use"


def compass_action(
    agreement: HeadingAgreement | None = None,
    field: CompassFieldCheck | None = None,
    *,
    sigma_mag: float | None = None,
    k_use: float = K_USE,
) -> CompassAction:
    """Decide from the checks whether the compass is used, widened or dropped.

    - ``field`` not ok: drop (a disturbed field misleads the heading whatever it agrees with);
    - no ``agreement`` (no gyrocompass heading): use it at its own sigma;
    - ``|z| <= k_use``: use;
    - ``k_use < |z| <= agreement.k``: widen the compass sigma to
      ``sqrt(difference^2 - sigma_gyro^2)``, so that the disagreement is one joint sigma
      (the one draw of the compass error the data give);
    - beyond ``agreement.k``: drop.

    ``sigma_mag`` (rad) is the compass sigma when there is no ``agreement``.
    """
    k_use = checked_scalar(k_use, "k_use", positive=True)
    if field is not None and not field.ok:
        return CompassAction("drop", math.inf, f"compass dropped: {field.message}")
    if agreement is None:
        if sigma_mag is None:
            raise BadInputError("compass_action without a heading agreement needs the compass's sigma_mag")
        s0 = checked_scalar(sigma_mag, "sigma_mag", nonneg=True)
        return CompassAction("use", s0, "compass used: no gyrocompass heading to check it against")
    a = agreement
    if abs(a.z) <= k_use:
        return CompassAction("use", a.sigma_mag, f"compass used: {a.message}")
    if abs(a.z) <= a.k:
        s_new = math.sqrt(max(a.difference**2 - a.sigma_gyro**2, a.sigma_mag**2))
        return CompassAction(
            "widen", s_new, f"compass sigma widened from {u.deg(a.sigma_mag):.2f} to {u.deg(s_new):.2f} deg: {a.message}"
        )
    return CompassAction("drop", math.inf, f"compass dropped: {a.message}")


# ----------------------------------------------------------------------- reference


@dataclass(frozen=True)
class ReferenceCheck:
    """A reference attitude's tilt against the accelerometers' level, and its heading
    against a gyrocompass heading where one exists.

    Attributes
    ----------
    ok : tilt agrees (``nis <= threshold``) and the heading agrees or was not judged
    tilt_ok : the tilt part alone
    roll_ref, pitch_ref, yaw_ref : rad, the reference's Euler angles
    roll_acc, pitch_acc : rad, the accelerometers' level
    roll_difference, pitch_difference : rad, reference minus accelerometers
    tilt : rad, angle between the reference's down and the accelerometers' down
    nis : the tilt disagreement against its joint covariance (chi-square, 2 dof)
    threshold : the 2-dof chi-square bound of the same probability as ``k`` sigmas
    heading : :class:`HeadingAgreement` or None (no gyrocompass heading given)
    message : one sentence
    """

    ok: bool
    tilt_ok: bool
    roll_ref: float
    pitch_ref: float
    yaw_ref: float
    roll_acc: float
    pitch_acc: float
    roll_difference: float
    pitch_difference: float
    tilt: float
    nis: float
    threshold: float
    heading: HeadingAgreement | None
    message: str


def chi2_2dof_bound(k: float) -> float:
    """The 2-dof chi-square value exceeded with the probability that a normal variable
    exceeds ``k`` sigmas: ``-2 ln(erfc(k / sqrt 2))`` (11.83 for k = 3)."""
    return -2.0 * math.log(math.erfc(k / math.sqrt(2.0)))


def reference_check(
    C_ref_b_n,
    f_b_mean,
    sigma_ref,
    accel_bias_sigma,
    g,
    *,
    vrw: float = 0.0,
    T: float = math.inf,
    psi_gyro: float | None = None,
    sigma_gyro: float | None = None,
    k: float = K_DEFAULT,
) -> ReferenceCheck:
    """The reference's tilt against the accelerometers' level, within the accelerometer
    bias prior and the reference's sigma; its heading against a gyrocompass heading
    through :func:`heading_agreement`.

    The comparison is of the down vectors in the body frame, so it holds at any attitude:
    the reference's ``C_ref^T [0, 0, 1]`` against ``-f / |f|``. Their difference is
    projected on the plane across the reference's down (2 dof); its covariance is the
    accelerometers' ``(sigma_ba^2 + vrw^2 / T) / g^2`` per axis plus the reference's roll
    and pitch sigmas mapped through the down vector's Euler Jacobian.

    Parameters
    ----------
    C_ref_b_n : (3, 3) the reference attitude, body to NED
    f_b_mean : (3,) m/s^2
    sigma_ref : rad, scalar or (3,) roll, pitch, yaw sigmas of the reference
    accel_bias_sigma : m/s^2, per axis
    g : m/s^2
    vrw : m/s/sqrt(s), with ``T`` (s) the noise of the mean
    psi_gyro, sigma_gyro : rad, a gyrocompass heading and its sigma, if any
    k : sigmas of a fault
    """
    C = np.asarray(C_ref_b_n, dtype=float)
    if C.shape != (3, 3) or not np.all(np.isfinite(C)):
        raise BadInputError(f"C_ref_b_n must be a finite 3x3 rotation, got shape {C.shape}")
    if np.max(np.abs(C @ C.T - np.eye(3))) > 1e-6 or np.linalg.det(C) < 0:
        raise BadInputError("C_ref_b_n is not a rotation matrix (C C^T != I or det < 0)")
    d_acc, _ = down_of(f_b_mean)
    sr = np.broadcast_to(np.asarray(sigma_ref, dtype=float), (3,))
    if not np.all(np.isfinite(sr)) or np.any(sr < 0):
        raise BadInputError(f"sigma_ref must be non-negative and finite, got {np.asarray(sigma_ref).tolist()}")
    sba = checked_scalar(accel_bias_sigma, "accel_bias_sigma", nonneg=True)
    g = checked_scalar(g, "g", positive=True)
    vrw = checked_scalar(vrw, "vrw", nonneg=True)
    T = float(T)
    if not T > 0:
        raise BadInputError(f"T must be positive, got {T}")
    k = checked_scalar(k, "k", positive=True)

    roll, pitch, yaw = (float(x) for x in dcm_to_euler(C))
    d_ref = C[2, :].copy()  # C^T e_3: the reference's down in body
    # Jacobian of d_ref = [-s_th, s_ph c_th, c_ph c_th] with respect to (roll, pitch)
    sp, cp, st, ct = math.sin(roll), math.cos(roll), math.sin(pitch), math.cos(pitch)
    J = np.array([[0.0, -ct], [cp * ct, -sp * st], [-sp * ct, -cp * st]])
    P_ref = J @ np.diag(sr[:2] ** 2) @ J.T
    s_acc2 = (sba**2 + (vrw**2 / T if math.isfinite(T) else 0.0)) / g**2
    P_acc = s_acc2 * (np.eye(3) - np.outer(d_acc, d_acc))
    # basis across the reference's down
    a = np.eye(3)[int(np.argmin(np.abs(d_ref)))]
    e1 = np.cross(d_ref, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d_ref, e1)
    E = np.vstack([e1, e2])
    r = E @ (d_acc - d_ref)
    S = E @ (P_ref + P_acc) @ E.T
    w, V = np.linalg.eigh(S)
    floor = 1e-30
    if w[-1] <= floor:
        raise BadInputError("reference_check needs a positive sigma: give sigma_ref or accel_bias_sigma")
    w = np.maximum(w, w[-1] * 1e-12)
    nis = float(np.sum((V.T @ r) ** 2 / w))
    thr = chi2_2dof_bound(k)
    tilt = float(math.atan2(np.linalg.norm(np.cross(d_ref, d_acc)), float(d_ref @ d_acc)))
    f_lev = -d_acc
    roll_acc, pitch_acc = math.atan2(-f_lev[1], -f_lev[2]), math.atan2(f_lev[0], math.hypot(f_lev[1], f_lev[2]))
    dr, dp = float(wrap_pi(roll - roll_acc)), float(wrap_pi(pitch - pitch_acc))
    tilt_ok = nis <= thr
    head = None
    if psi_gyro is not None:
        if sigma_gyro is None:
            raise BadInputError("reference_check: psi_gyro needs its sigma_gyro")
        head = heading_agreement(psi_gyro, sigma_gyro, yaw, sr[2], k, other="reference")
    ok = tilt_ok and (head is None or head.ok)
    tilt_msg = (f"the reference's level (roll {u.deg(roll):.3f}, pitch {u.deg(pitch):.3f} deg) is {u.deg(tilt):.3f} deg "
                f"from the accelerometers' (roll {u.deg(roll_acc):.3f}, pitch {u.deg(pitch_acc):.3f} deg), "
                f"chi-square {nis:.3g} against {thr:.3g}")
    if ok:
        msg = f"{tilt_msg}: the data agree with the reference" + ("" if head is None else f"; {head.message}")
    elif not tilt_ok:
        msg = f"{tilt_msg}: the data contradict the reference's level" + ("" if head is None else f"; {head.message}")
    else:
        msg = f"{tilt_msg}, but {head.message}: the data contradict the reference's heading"
    return ReferenceCheck(ok, tilt_ok, roll, pitch, yaw, roll_acc, pitch_acc, dr, dp, tilt, nis, thr, head, msg)
