"""Checks of the site and of the aids against what the resting data showed
(method.md section 11, "The site in the data" and "The compass in the data").

Each check takes means over a resting window and the sensor's priors, and returns a
frozen value with ``ok`` (the data agree, or cannot judge), the measured and expected
numbers with their sigmas, and a one-sentence ``message`` in plain words. Everything is
SI and radians inside; degrees, deg/h, micro-tesla and milli-g appear in the messages
only.

Shared input conventions
------------------------
``w_b_mean`` (3,) rad/s, mean gyro rate, body FRD.
``f_b_mean`` (3,) m/s^2, mean specific force, body FRD (a level resting IMU reads
    about ``[0, 0, -g]``); its direction is the measured down, ``d_b = -f / |f|``.
``T`` s, length of the window the means were taken over.
``arw`` rad/sqrt(s), ``vrw`` m/s/sqrt(s): white noise densities, so that the mean over
    ``T`` has the per-axis sigma ``arw / sqrt(T)`` and ``vrw / sqrt(T)``.
``gyro_bias_sigma`` rad/s, ``accel_bias_sigma`` m/s^2: per-axis turn-on bias priors.
``k``: the number of sigmas beyond which a disagreement is a fault (two-sided 3 sigma
    is exceeded by consistent data 0.27 % of the time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import earth
from . import units as u
from .attitude import dcm_to_euler, wrap_pi
from .errors import BadInputError

K_DEFAULT = 3.0

#: The gyros judge the site only while their per-axis uncertainty is at most this
#: fraction of Earth rate (the rate vector then stands 3 sigma clear of the noise, and the
#: latitude sigma, ``s / W``, is at most 19 deg). MEMS gyros (0.1-1 deg/s against Earth's
#: 15 deg/h) are hundreds of times beyond it.
SITE_MAX_RATIO = 1.0 / 3.0

#: Uncertainty of WGS-84 normal gravity as the local value: gravity anomalies are
#: 10-100 micro-g (method.md section 2); 100 micro-g keeps a real site inside.
GRAVITY_MODEL_SIGMA = 100.0 * u.UG

#: Free-air gradient of normal gravity, 1/s^2 (gravity falls 3.086e-6 m/s^2 per metre).
FREE_AIR_GRADIENT = -3.086e-6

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


def _vec3(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (3,):
        raise BadInputError(f"{name} must be a 3-vector, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise BadInputError(f"{name} is not finite: {a.tolist()}")
    return a


def _scalar(x, name: str, *, positive: bool = False, nonneg: bool = False) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise BadInputError(f"{name} must be a number, got {x!r}") from None
    if not math.isfinite(v):
        raise BadInputError(f"{name} is not finite: {v!r}")
    if positive and not v > 0.0:
        raise BadInputError(f"{name} must be positive, got {v}")
    if nonneg and v < 0.0:
        raise BadInputError(f"{name} must not be negative, got {v}")
    return v


def _down(f_b_mean) -> tuple[np.ndarray, float]:
    f = _vec3(f_b_mean, "f_b_mean")
    nf = float(np.linalg.norm(f))
    if nf < 1.0:
        raise BadInputError(
            f"the mean specific force is {nf:.3g} m/s^2, not gravity: give the mean of a resting accelerometer in m/s^2"
        )
    return -f / nf, nf


def _dph(x: float) -> float:
    return x / u.DPH


# --------------------------------------------------------------------------- the site


@dataclass(frozen=True)
class SiteCheck:
    """The latitude the gyros' Earth rate implies, against the stated one.

    Attributes
    ----------
    available : the gyros resolve Earth rate (per-axis uncertainty at most
        :data:`SITE_MAX_RATIO` of it); when False nothing was judged and ``ok`` is True
    ok : the stated latitude agrees within ``k`` joint sigmas (or is not judged)
    lat : rad, latitude implied by the levelled mean rate, ``atan2(-w_D, w_h)`` (``w_h``
        less its noise bias)
    lat_sigma : rad, its sigma
    lat_stated, lat_stated_sigma : rad, the stated latitude and its sigma
    difference : rad, ``lat - lat_stated``
    z : ``difference`` in joint sigmas (signed)
    rate, rate_expected : rad/s, the measured rate's magnitude and Earth rate
    rate_sigma : rad/s, per-axis gyro uncertainty used, ``sqrt(sigma_bg^2 + arw^2 / T)``,
        widened to the measured magnitude's excess over Earth rate when that is larger
        than ``k`` of it (sway, motion or a bias beyond the prior)
    ratio : ``rate_sigma / W``
    message : one sentence
    """

    available: bool
    ok: bool
    lat: float
    lat_sigma: float
    lat_stated: float
    lat_stated_sigma: float
    difference: float
    z: float
    rate: float
    rate_expected: float
    rate_sigma: float
    ratio: float
    message: str


def site_from_rates(
    w_b_mean,
    f_b_mean,
    T,
    arw,
    gyro_bias_sigma,
    lat_stated,
    *,
    lat_stated_sigma: float = 0.0,
    accel_bias_sigma: float = 0.0,
    vrw: float = 0.0,
    k: float = K_DEFAULT,
    max_ratio: float = SITE_MAX_RATIO,
) -> SiteCheck:
    """Where the gyros see Earth rate: the latitude they imply, against the stated one.

    The mean rate is split along the measured down ``d_b = -f / |f|`` into
    ``w_D = w . d_b`` and the horizontal magnitude ``w_h = |w - w_D d_b|``; at rest
    ``w_D = -W sin L`` and ``w_h = W cos L``, so ``L = atan2(-w_D, w_h)`` (method.md
    section 11), at any heading.

    Sigma. The mean rate's per-axis error has the sigma ``s = sqrt(sigma_bg^2 + arw^2 / T)``
    (the bias prior and the noise over the window), the same in every direction. ``L`` is
    the angle of the rate vector above the level plane, so to first order only the error
    across the vector in the vertical plane moves it: ``s / W`` at every latitude (at the
    equator the vertical part is small, but so is its lever; nothing is singular there). A
    tilt of the measured down about the level axis across the horizontal rate moves ``L``
    by the same angle: ``sqrt(sigma_ba^2 + vrw^2 / T) / g`` is added. Near a pole ``w_h``
    comes within a few ``s`` of zero and its magnitude is biased by the noise across it
    (a 2-D vector's length, Rayleigh): ``w_h^2 - s^2`` (floored at zero) is used for
    ``w_h^2``, and the rate term is multiplied by ``sqrt(1 + s^2 / (w_h^2 + s^2))``, up to
    sqrt(2) at the pole. Simulated (20,000 draws a case, ``s / W`` from 0.0007 to 0.33,
    latitudes 0-89.9 deg) the normalized error then has an rms of 0.82-1.02 and exceeds 3
    in at most 0.6 % of draws for ``s / W <= 0.2`` and 1.2 % at 0.33 (without the two
    corrections: rms up to 1.27, 1.4 % near the pole).

    The measured magnitude ``|w|`` must be Earth rate (``sqrt(W^2 + 2 s^2)`` with the
    noise across it). An excess beyond ``k s`` (a gyro scale error, sway, motion, a bias
    beyond the prior) widens ``s`` to that excess: the one draw of the rate's error the
    data give. An unmodelled rate across the rate vector does not show in ``|w|``; it
    moves ``L`` as a wrong latitude would, which the message says.

    Parameters
    ----------
    w_b_mean : (3,) rad/s, mean gyro rate, body FRD
    f_b_mean : (3,) m/s^2, mean specific force, body FRD
    T : s, window length
    arw : rad/sqrt(s)
    gyro_bias_sigma : rad/s, per-axis bias prior
    lat_stated : rad
    lat_stated_sigma : rad, how well the stated latitude is known
    accel_bias_sigma : m/s^2, per-axis; with ``vrw`` (m/s/sqrt(s)) the levelling's tilt
    k : sigmas of a fault
    max_ratio : largest ``s / W`` at which the gyros judge the site

    Returns
    -------
    SiteCheck
    """
    w = _vec3(w_b_mean, "w_b_mean")
    d, nf = _down(f_b_mean)
    T = _scalar(T, "T", positive=True)
    arw = _scalar(arw, "arw", nonneg=True)
    sbg = _scalar(gyro_bias_sigma, "gyro_bias_sigma", nonneg=True)
    lat_s = _scalar(lat_stated, "lat_stated")
    if abs(lat_s) > math.pi / 2 + 1e-12:
        raise BadInputError(f"lat_stated must be within [-pi/2, pi/2] rad, got {lat_s}")
    lat_ss = _scalar(lat_stated_sigma, "lat_stated_sigma", nonneg=True)
    sba = _scalar(accel_bias_sigma, "accel_bias_sigma", nonneg=True)
    vrw = _scalar(vrw, "vrw", nonneg=True)
    k = _scalar(k, "k", positive=True)

    W = earth.OMEGA_E
    w_D = float(w @ d)
    w_h = float(np.linalg.norm(w - w_D * d))
    rate = float(np.linalg.norm(w))
    s = math.hypot(sbg, arw / math.sqrt(T))
    excess = abs(rate - math.sqrt(W * W + 2.0 * s * s))
    widened = excess > k * s
    if widened:
        s = excess
    ratio = s / W
    w_h_c = math.sqrt(max(w_h * w_h - s * s, 0.0))  # the horizontal magnitude less its noise bias
    lat = math.atan2(-w_D, w_h_c)

    if ratio > max_ratio:
        why = (
            f"the measured rate {_dph(rate):.3g} deg/h is not Earth rate ({_dph(W):.4g} deg/h)"
            if widened
            else f"their uncertainty {_dph(s):.3g} deg/h is {ratio:.3g} times Earth rate {_dph(W):.4g} deg/h"
        )
        return SiteCheck(
            False, True, lat, math.inf, lat_s, lat_ss, math.nan, math.nan, rate, W, s, ratio,
            f"the gyros cannot check the site: {why}; the stated latitude {u.deg(lat_s):.4f} deg is used unchecked",
        )

    tilt = math.hypot(sba, vrw / math.sqrt(T)) / nf
    rate_term = (s / W) * math.sqrt(1.0 + s * s / (w_h_c * w_h_c + s * s))
    lat_sigma = math.hypot(rate_term, tilt)
    diff = lat - lat_s
    joint = math.hypot(lat_sigma, lat_ss)
    z = diff / joint
    ok = abs(z) <= k
    found = f"the gyros' Earth rate puts the site at latitude {u.deg(lat):.3f} +- {u.deg(lat_sigma):.3f} deg"
    if ok:
        msg = f"{found}, as stated ({u.deg(lat_s):.3f} deg, {abs(z):.1f} sigma)"
    else:
        sign = " and its sign" if lat * lat_s < 0 else ""
        msg = (f"{found}, not the stated {u.deg(lat_s):.3f} deg ({abs(z):.3g} sigma off): "
               f"check the site's latitude{sign} (a gyro bias beyond the profile's prior or a swaying base "
               f"would move it too)")
    if widened:
        msg += f"; the measured rate {_dph(rate):.4g} deg/h is off Earth rate by {_dph(excess):.3g} deg/h, which sets its sigma"
    return SiteCheck(True, ok, lat, lat_sigma, lat_s, lat_ss, diff, z, rate, W, s, ratio, msg)


# ------------------------------------------------------------------------- gravity


@dataclass(frozen=True)
class GravityCheck:
    """The measured magnitude of the specific force against the gravity model.

    Attributes
    ----------
    ok : within ``k`` sigmas
    g_measured : m/s^2, ``|f_b_mean|``
    g_model : m/s^2
    sigma : m/s^2, joint sigma: the vertical bias prior, the noise over the window and
        the model's own uncertainty
    difference : m/s^2, ``g_measured - g_model``
    z : ``difference / sigma``
    height_offset : m, the height error that would explain the difference (free-air)
    scale_error : the accelerometer scale error that would explain it, ``g_measured / g_model - 1``
    message : one sentence
    """

    ok: bool
    g_measured: float
    g_model: float
    sigma: float
    difference: float
    z: float
    height_offset: float
    scale_error: float
    message: str


def gravity_check(f_b_mean, g_model, accel_bias_sigma, vrw, T, gravity_sigma=GRAVITY_MODEL_SIGMA, *, k=K_DEFAULT) -> GravityCheck:
    """Measured gravity ``|f|`` against the model, within the accelerometer's vertical
    bias prior and noise (method.md section 11).

    At rest ``|f~| = g + b_a . d + n . d`` to first order (``d`` the down axis), so the
    sigma is ``sqrt(sigma_ba^2 + vrw^2 / T + gravity_sigma^2)``.

    Parameters
    ----------
    f_b_mean : (3,) m/s^2
    g_model : m/s^2, normal gravity at the stated site (or the user's value)
    accel_bias_sigma : m/s^2, per-axis bias prior
    vrw : m/s/sqrt(s)
    T : s
    gravity_sigma : m/s^2, uncertainty of ``g_model`` as the local value
    k : sigmas of a fault
    """
    _, g_meas = _down(f_b_mean)
    g0 = _scalar(g_model, "g_model", positive=True)
    sba = _scalar(accel_bias_sigma, "accel_bias_sigma", nonneg=True)
    vrw = _scalar(vrw, "vrw", nonneg=True)
    T = _scalar(T, "T", positive=True)
    sgm = _scalar(gravity_sigma, "gravity_sigma", nonneg=True)
    k = _scalar(k, "k", positive=True)
    sigma = math.sqrt(sba**2 + vrw**2 / T + sgm**2)
    if sigma <= 0.0:
        raise BadInputError("gravity_check needs a positive sigma: give accel_bias_sigma, vrw or gravity_sigma")
    diff = g_meas - g0
    z = diff / sigma
    dh = diff / FREE_AIR_GRADIENT
    scale = g_meas / g0 - 1.0
    ok = abs(z) <= k
    head = (f"the accelerometers measure gravity {g_meas:.4f} m/s^2 against the model's {g0:.4f} m/s^2 "
            f"({diff / u.MG:+.2f} mg, {abs(z):.3g} sigma)")
    if ok:
        msg = f"{head}: they agree"
    else:
        msg = (f"{head}: a height {dh:+.0f} m from the stated one, an accelerometer scale error of "
               f"{100 * scale:+.2f} %, or a bias beyond the profile's prior (wrong sensor profile?)")
    return GravityCheck(ok, g_meas, g0, sigma, diff, z, dh, scale, msg)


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
    F = _vec3(field_n, "field_n")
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
    m = _vec3(mag_b_mean, "mag_b_mean")
    d, _ = _down(f_b_mean)
    B0, dip0 = field_strength_dip(field_n_wmm)
    if B0 <= 0.0:
        raise BadInputError("field_n_wmm is zero: give the WMM field at the site in tesla")
    noise = _scalar(mag_noise, "mag_noise", nonneg=True)
    n = _scalar(n, "n", positive=True)
    stol = _scalar(strength_tol, "strength_tol", nonneg=True)
    dtol = _scalar(dip_tol, "dip_tol", nonneg=True)
    tilt = _scalar(tilt_sigma, "tilt_sigma", nonneg=True)
    k = _scalar(k, "k", positive=True)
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
    pg = _scalar(psi_gyro, "psi_gyro")
    sg = _scalar(sigma_gyro, "sigma_gyro", nonneg=True)
    pm = _scalar(psi_mag, "psi_mag")
    sm = _scalar(sigma_mag, "sigma_mag", nonneg=True)
    k = _scalar(k, "k", positive=True)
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
    k_use = _scalar(k_use, "k_use", positive=True)
    if field is not None and not field.ok:
        return CompassAction("drop", math.inf, f"compass dropped: {field.message}")
    if agreement is None:
        if sigma_mag is None:
            raise BadInputError("compass_action without a heading agreement needs the compass's sigma_mag")
        s0 = _scalar(sigma_mag, "sigma_mag", nonneg=True)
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
    d_acc, _ = _down(f_b_mean)
    sr = np.broadcast_to(np.asarray(sigma_ref, dtype=float), (3,))
    if not np.all(np.isfinite(sr)) or np.any(sr < 0):
        raise BadInputError(f"sigma_ref must be non-negative and finite, got {np.asarray(sigma_ref).tolist()}")
    sba = _scalar(accel_bias_sigma, "accel_bias_sigma", nonneg=True)
    g = _scalar(g, "g", positive=True)
    vrw = _scalar(vrw, "vrw", nonneg=True)
    T = float(T)
    if not T > 0:
        raise BadInputError(f"T must be positive, got {T}")
    k = _scalar(k, "k", positive=True)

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
