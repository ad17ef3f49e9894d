"""Checks of the site against what the resting data showed (method.md section 11, "The
site in the data"): the latitude the gyros imply and the measured gravity. The aids'
checks (the compass, a reference attitude) are :mod:`aligner.aidchecks`, on the same
conventions.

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



def checked_vec3(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (3,):
        raise BadInputError(f"{name} must be a 3-vector, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise BadInputError(f"{name} is not finite: {a.tolist()}")
    return a


def checked_scalar(x, name: str, *, positive: bool = False, nonneg: bool = False) -> float:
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


def down_of(f_b_mean) -> tuple[np.ndarray, float]:
    f = checked_vec3(f_b_mean, "f_b_mean")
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
    w = checked_vec3(w_b_mean, "w_b_mean")
    d, nf = down_of(f_b_mean)
    T = checked_scalar(T, "T", positive=True)
    arw = checked_scalar(arw, "arw", nonneg=True)
    sbg = checked_scalar(gyro_bias_sigma, "gyro_bias_sigma", nonneg=True)
    lat_s = checked_scalar(lat_stated, "lat_stated")
    if abs(lat_s) > math.pi / 2 + 1e-12:
        raise BadInputError(f"lat_stated must be within [-pi/2, pi/2] rad, got {lat_s}")
    lat_ss = checked_scalar(lat_stated_sigma, "lat_stated_sigma", nonneg=True)
    sba = checked_scalar(accel_bias_sigma, "accel_bias_sigma", nonneg=True)
    vrw = checked_scalar(vrw, "vrw", nonneg=True)
    k = checked_scalar(k, "k", positive=True)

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
    _, g_meas = down_of(f_b_mean)
    g0 = checked_scalar(g_model, "g_model", positive=True)
    sba = checked_scalar(accel_bias_sigma, "accel_bias_sigma", nonneg=True)
    vrw = checked_scalar(vrw, "vrw", nonneg=True)
    T = checked_scalar(T, "T", positive=True)
    sgm = checked_scalar(gravity_sigma, "gravity_sigma", nonneg=True)
    k = checked_scalar(k, "k", positive=True)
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
