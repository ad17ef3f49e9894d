"""An IMU's noise measured from rest data, per axis: what the sensor adds and what the base does.

Model
-----
For a rate series ``w(t)`` (gyro, rad/s) or a specific-force series ``f(t)`` (accelerometer,
m/s^2) sampled at ``rate_hz``, the overlapping Allan variance at octave-spaced averaging times
``tau = m / rate_hz`` (``m = 1, 2, 4, ...``) is fitted, weighted by its confidence interval, as
the sum of the IEEE Std 952 / 1293 terms and of the base's periodic motion::

    AVAR(tau) = 3 Q^2 / tau^2           white angle (velocity) / quantization; also a base whose
                                        integral is bounded (sway, vibration) at taus past its period
              + N^2 / tau               white rate (specific-force) noise: ARW, VRW -- the sensor's
                                        own white noise, what the filter's Q needs
              + (2 ln 2 / pi) B^2       bias instability (flicker floor: ADEV = 0.664 B)
              + K^2 tau / 3             rate random walk (acceleration random walk)
              + sum_j a_j^2 g(f_j, tau) a sinusoid of rate amplitude a_j at a frequency f_j seen
                                        in the spectrum: a swaying base

with, for a sampled sinusoid (the Dirichlet kernel of an ``m``-sample mean)::

    g(f, tau) = sin^4(pi f tau) / (m sin(pi f / rate_hz))^2        (-> sin^4(x) / x^2, x = pi f tau)

A base that really rotates or accelerates with a bounded excursion (its velocity or attitude
oscillates about a mean) has a bounded integral, so at taus beyond its period it falls as
``tau^-2``, not as ``tau^-1``: it does not enter N. Below its period a sinusoid rises as
``tau^2``; the ``g`` term carries that part, so the white term is not asked to absorb it.

Units: Q rad (m/s), N rad/sqrt(s) (m/s/sqrt(s)), B rad/s (m/s^2), K rad/s/sqrt(s) (m/s^2/sqrt(s)),
a rad/s (m/s^2). The coefficients are found by non-negative least squares on the Allan
variance, each point weighted by the variance of its estimate (Greenhall's equivalent degrees
of freedom for the noise type that dominates it in the fit, iterated on the model's values
rather than the observed ones, which would pull the fit low). Their intervals come from the
fit's covariance, widened by :data:`OVERLAP_INFLATION` for the correlation between the
overlapping estimates at neighbouring octaves (measured: see docs/noise.md), and by the fit's
chi-square per degree of freedom where it exceeds 1 (a curve the terms do not describe).

Disturbance: the per-sample variance of each axis (about its mean) less the fitted white
noise ``N^2 rate_hz`` is what the base (and the sensor's white-angle and quantization part)
adds per sample; its root is ``rms``. The sinusoids found in the spectrum give the dominant
period and their own rms ``a / sqrt(2)``.

The floor of any bias sigma is the standard error of the sample mean from the spread of block
means of at least one second (:data:`aligner.noisestream.BLOCK_S`); the drift of an axis's mean over the rest is
the slope of those block means (within each rest run), with its standard error and two-sided
p-value.

Cost: an hour at 1 kHz (3.6e6 samples an axis, six axes) takes a few seconds. The
measurement is streamed (:class:`aligner.noisestream.NoiseStream`, which
:func:`aligner.noisestream.measure` feeds a chunk at a time): beside a chunk it keeps a
run's first Welch segment (at most 32 s) and ``log2`` of the run's length for the Allan
variance, which is allantools' overlapping estimator up to ``m = 1024`` samples and its
decimated form beyond (:class:`aligner.allan.AllanStream`; docs/noise.md gives the figures).

The Allan curve and its fit are :mod:`aligner.allan`'s, the spectrum's sinusoids
:mod:`aligner.spectrum`'s, the streamed measurement and the block statistics
:mod:`aligner.noisestream`'s; this module fits an axis with its sinusoids, finds the white
noise alone, and holds an IMU's measurement and its nearest profile. The core does no I/O;
inputs and outputs are SI.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import units as u
from .allan import (CONFIDENCE, OVERLAP_INFLATION, AllanCurve, AllanFit, Runs, checked_rate, checked_series,
                    curve_from_sums, dominant_alpha, fit_allan, octave_sums, z_quantile)
from .errors import BadInputError, NoDataError
from .spectrum import find_sines


def measure_axis(x, rate_hz: float, runs=None, confidence: float = CONFIDENCE) -> tuple[AllanFit, AllanCurve]:
    """Allan curve and fit of one axis: sinusoids from the spectrum, intervals for the noise
    type that dominates each tau in the fit.

    Parameters
    ----------
    x : (N,) samples (rad/s or m/s^2)
    rate_hz : Hz
    runs : ``(starts, stops)`` of the rest runs (default: all of ``x``)
    """
    x = checked_series(x, "x")
    rate_hz = checked_rate(rate_hz)
    r = Runs([0], [len(x)]) if runs is None else Runs(*runs)
    sines, df = find_sines(x, rate_hz, r)
    return fit_axis(octave_sums(x, rate_hz, r), r.lengths, rate_hz, sines, df, confidence)


def fit_axis(sums, run_lengths, rate_hz: float, sines: tuple, df: float,
             confidence: float = CONFIDENCE) -> tuple[AllanFit, AllanCurve]:
    """:func:`measure_axis` from the pooled Allan sums (``octave_sums`` or
    :meth:`AllanStream.sums`) and the sinusoids of the spectrum."""
    span = float(np.max(run_lengths)) / rate_hz
    curve = curve_from_sums(sums, run_lengths, rate_hz, 0, confidence)

    def fit_with(freqs):
        return fit_allan(curve.taus, curve.adev, curve.lo, curve.hi, freqs, rate_hz, confidence, span_s=span)

    fit = fit_with(sines)
    for _ in range(2):
        sines = _refine_sines(fit_with, sines, df)
        fit = fit_with(sines)
        curve = curve_from_sums(sums, run_lengths, rate_hz, dominant_alpha(fit), confidence)
        fit = fit_with(sines)
    return fit, curve


def _refine_sines(fit_with, sines: tuple, df: float) -> tuple:
    """Each sinusoid's frequency moved within its spectral bin to the best fit of the curve
    (the Allan variance of a line near its zeros is sensitive to a fraction of a bin)."""
    from scipy.optimize import minimize_scalar

    freqs = list(sines)
    for j, f0 in enumerate(sines):
        def cost(f, j=j):
            trial = freqs.copy()
            trial[j] = float(f)
            return fit_with(tuple(trial)).chi2_dof

        res = minimize_scalar(cost, bounds=(max(f0 - df, 0.5 * f0), f0 + df), method="bounded",
                              options={"xatol": 1e-4 * df})
        if res.success and res.fun < cost(f0):
            freqs[j] = float(res.x)
    return tuple(freqs)


# ----------------------------------------------------------------------------------------
# the white noise alone, cheaply: what the alignment's Q needs


#: points of the phase :func:`white_noise` works on at most (longer windows are strided)
WHITE_POINTS = 2048
#: a measured white noise is taken (for the filters' Q, for a written profile) when its
#: interval's upper end is within this factor of its lower end (under sway or vibration a
#: short window leaves it wider, and the profile's value stands)
INFORMATIVE_RATIO = 3.0


def pinned_down(value, lo, hi, ratio: float = INFORMATIVE_RATIO) -> np.ndarray:
    """Which measured values their intervals ``[lo, hi]`` pin down (:data:`INFORMATIVE_RATIO`)."""
    value, lo, hi = (np.asarray(x, dtype=float) for x in (value, lo, hi))
    return np.isfinite(value) & (lo > 0) & (hi < ratio * lo)


@dataclass(frozen=True)
class WhiteNoise:
    """White-noise densities of the columns of a series, with their intervals (SI).

    Attributes
    ----------
    density, lo, hi : (k,) ARW rad/sqrt(s) or VRW m/s/sqrt(s), and its interval
    bounded : (k,) the tau^-2 coefficient's square root (unit x s): a base's bounded
        motion (sway, vibration) and white angle noise together
    """

    density: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    bounded: np.ndarray


def white_noise(x, rate_hz: float, confidence: float = CONFIDENCE, min_segments: int = 8) -> WhiteNoise:
    """The white-noise density of each column of ``x`` (N, k), or of the columns of a tuple
    of such arrays side by side (no joined copy is made), from the overlapping Allan
    variance at octave taus fitted as ``q / tau^2 + w / tau`` (the tau^-1 term is the
    sensor's white noise; the tau^-2 term holds a base's bounded motion, which is not).

    The cheap estimator of the alignment path (a 30-s window at 1 kHz in a few ms):
    the phase's second differences at ``m = 1, 2, 4, ...`` samples (as :func:`allan`,
    against which the tests hold it), all columns at once, up to taus that leave
    ``min_segments`` independent spans; weights from the count of independent second
    differences (``(N - 2m) / m``), the interval from the fit's covariance times
    :data:`OVERLAP_INFLATION`. Where the bounded term dominates every tau the interval
    is wide, and a caller should keep its prior value.
    """
    parts = [np.asarray(p, dtype=float) for p in (x if isinstance(x, (tuple, list)) else (x,))]
    if any(p.ndim != 2 or len(p) != len(parts[0]) for p in parts) or len(parts[0]) < 4 * min_segments:
        raise NoDataError("too few samples to measure the white noise")
    rate = checked_rate(rate_hz)
    n = len(parts[0])
    k = sum(p.shape[1] for p in parts)
    tau0 = 1.0 / rate
    # the phase at every `stride`-th sample: the same estimator at taus of `stride`
    # samples and up, overlapping at that stride (the white term is fitted over octaves,
    # so the shortest taus are not needed; a long window costs no more than
    # WHITE_POINTS points beyond one pass of block sums)
    stride = max(1, n // WHITE_POINTS)
    nb = n // stride
    n = nb * stride
    blocks = np.concatenate([p[:n].reshape(nb, stride, p.shape[1]).sum(axis=1) for p in parts], axis=1)
    blocks -= blocks.mean(axis=0)
    ph = np.zeros((nb + 1, k))
    np.cumsum(blocks, axis=0, out=ph[1:])
    ph *= tau0
    ms = []
    m = 1
    while (n + 1 - 2 * m * stride) / (m * stride) >= min_segments:
        ms.append(m)
        m *= 2
    if len(ms) < 3:
        raise NoDataError("too few samples to measure the white noise")
    span = np.array(ms, dtype=float) * stride  # samples
    taus = span * tau0
    avar = np.empty((len(ms), k))
    for i, m in enumerate(ms):
        d = ph[2 * m:] - 2.0 * ph[m:-m] + ph[:-2 * m]
        avar[i] = np.einsum("ij,ij->j", d, d) / (len(d) * 2.0 * taus[i] ** 2)
    dof = np.maximum((n + 1 - 2.0 * span) / span, 1.0)
    A = np.column_stack([taus**-2, taus**-1])
    z = z_quantile(confidence)
    dens, lo, hi, bnd = (np.empty(k) for _ in range(4))
    for j in range(k):
        # the fit is linear in y: made on y over its largest value (a quantized or
        # simulated column can be constant, its variance zero or at round-off, and weights
        # of its inverse would overflow)
        scale = float(np.max(avar[:, j])) if np.all(np.isfinite(avar[:, j])) else np.nan
        if not scale > 0.0:  # nothing measurable (or not finite): no density, no interval
            dens[j] = lo[j] = hi[j] = bnd[j] = 0.0 if scale == 0.0 else np.nan
            continue
        y = avar[:, j] / scale
        model = y.copy()
        for _ in range(2):  # weights from the model, not from the scatter of the observations
            wgt = np.sqrt(dof / 2.0) / np.maximum(model, 1e-300)
            coef, *_ = np.linalg.lstsq(A * wgt[:, None], y * wgt, rcond=None)
            coef = np.maximum(coef, 0.0)
            model = np.maximum(A @ coef, 1e-300)
        Aw = A * wgt[:, None]
        cov = np.linalg.pinv(Aw.T @ Aw)
        r = (y - model) * wgt
        chi = float(r @ r) / max(len(y) - 2, 1)
        sw = OVERLAP_INFLATION * np.sqrt(max(cov[1, 1], 0.0) * max(chi, 1.0))
        w = coef[1]
        dens[j] = np.sqrt(w * scale)
        lo[j] = np.sqrt(max(w - z * sw, 0.0) * scale)
        hi[j] = np.sqrt((w + z * sw) * scale)
        bnd[j] = np.sqrt(coef[0] * scale)
    return WhiteNoise(dens, lo, hi, bnd)


# ----------------------------------------------------------------------------------------
# the measurement of an IMU


@dataclass(frozen=True)
class TriadNoise:
    """The noise of one sensor triad (gyro: rad, s; accelerometer: m, s), per axis (3,).

    Attributes
    ----------
    white, white_lo, white_hi : ARW rad/sqrt(s) or VRW m/s/sqrt(s), with its interval
    bias_instability, bias_instability_lo, bias_instability_hi : rad/s or m/s^2 (B of IEEE 952)
    rrw, rrw_lo, rrw_hi : rad/s/sqrt(s) or m/s^2/sqrt(s)
    quantization, quantization_lo, quantization_hi : rad or m/s (the tau^-2 term: white angle,
        quantization and a base's bounded motion together)
    sample_rms : rad/s or m/s^2, per-sample standard deviation about the mean
    disturbance_rms : rad/s or m/s^2, per-sample spread beyond the fitted white noise:
        ``sqrt(max(0, sample_rms^2 - white^2 rate_hz))``
    sway_rms, sway_period_s : the strongest sinusoid's rms (rad/s or m/s^2) and period (s);
        0 and NaN where the spectrum shows none
    mean, mean_se : the sample mean and its standard error from block means (>= 1 s):
        the floor of any bias sigma
    drift_slope, drift_slope_se, drift_p : slope of the block means over the rest (unit/s),
        its standard error and two-sided p-value (small: the mean drifts)
    fits : the three :class:`AllanFit` (x, y, z)
    curves : the three :class:`AllanCurve`
    """

    white: np.ndarray
    white_lo: np.ndarray
    white_hi: np.ndarray
    bias_instability: np.ndarray
    bias_instability_lo: np.ndarray
    bias_instability_hi: np.ndarray
    rrw: np.ndarray
    rrw_lo: np.ndarray
    rrw_hi: np.ndarray
    quantization: np.ndarray
    quantization_lo: np.ndarray
    quantization_hi: np.ndarray
    sample_rms: np.ndarray
    disturbance_rms: np.ndarray
    sway_rms: np.ndarray
    sway_period_s: np.ndarray
    mean: np.ndarray
    mean_se: np.ndarray
    drift_slope: np.ndarray
    drift_slope_se: np.ndarray
    drift_p: np.ndarray
    fits: tuple = field(repr=False)
    curves: tuple = field(repr=False)


@dataclass(frozen=True)
class NoiseMeasurement:
    """An IMU's noise measured at rest (SI), see the module docstring.

    Attributes
    ----------
    gyro, accel : :class:`TriadNoise`
    rate_hz : Hz, the sample rate
    n_samples : samples used (at rest, in runs of at least :data:`aligner.allan.MIN_RUN_SAMPLES`)
    seconds : s, their duration
    n_runs : contiguous rest runs pooled
    confidence : the confidence of every interval
    block_s : s, the block length of ``mean_se`` and the drift
    """

    gyro: TriadNoise
    accel: TriadNoise
    rate_hz: float
    n_samples: int
    seconds: float
    n_runs: int
    confidence: float
    block_s: float

    @property
    def gyro_arw(self) -> np.ndarray:
        """(3,) rad/sqrt(s)."""
        return self.gyro.white

    @property
    def gyro_arw_interval(self) -> np.ndarray:
        """(3, 2) rad/sqrt(s)."""
        return np.column_stack([self.gyro.white_lo, self.gyro.white_hi])

    @property
    def accel_vrw(self) -> np.ndarray:
        """(3,) m/s/sqrt(s)."""
        return self.accel.white

    @property
    def accel_vrw_interval(self) -> np.ndarray:
        """(3, 2) m/s/sqrt(s)."""
        return np.column_stack([self.accel.white_lo, self.accel.white_hi])


def triad_noise(fits, curves, rate_hz: float, sample_rms: np.ndarray, mean: np.ndarray, blk: dict) -> TriadNoise:
    col = lambda attr, k: np.array([getattr(f, attr)[k] for f in fits])  # noqa: E731
    white = col("white", 0)
    dist = np.sqrt(np.maximum(sample_rms**2 - white**2 * rate_hz, 0.0))
    sway_rms = np.zeros(3)
    sway_period = np.full(3, np.nan)
    for i, f in enumerate(fits):
        if f.sines:
            fz, rms = max(f.sines, key=lambda s: s[1])
            if rms > 0:
                sway_rms[i], sway_period[i] = rms, 1.0 / fz
    return TriadNoise(
        white=white, white_lo=col("white", 1), white_hi=col("white", 2),
        bias_instability=col("bias_instability", 0), bias_instability_lo=col("bias_instability", 1),
        bias_instability_hi=col("bias_instability", 2),
        rrw=col("rrw", 0), rrw_lo=col("rrw", 1), rrw_hi=col("rrw", 2),
        quantization=col("quantization", 0), quantization_lo=col("quantization", 1),
        quantization_hi=col("quantization", 2),
        sample_rms=sample_rms, disturbance_rms=dist, sway_rms=sway_rms, sway_period_s=sway_period,
        mean=mean, mean_se=blk["se"], drift_slope=blk["slope"], drift_slope_se=blk["slope_se"],
        drift_p=blk["slope_p"], fits=tuple(fits), curves=tuple(curves),
    )


# ----------------------------------------------------------------------------------------
# reporting


def _list(x) -> list:
    return [None if not np.isfinite(v) else float(v) for v in np.asarray(x, dtype=float)]


def as_dict(m: NoiseMeasurement, profile=None) -> dict:
    """The ``noise`` block of a result (datasheet units, see docs/noise.md).

    Parameters
    ----------
    m : the measurement
    profile : :class:`aligner.sensor.SensorModel` to show beside it (optional)

    Returns
    -------
    dict with ``gyro_arw_deg_rth`` and ``accel_vrw_ug_rthz`` [x, y, z], their ``_interval``
    ([[lo, hi], ...]), ``profile`` (the same two keys from the profile, or None) and
    ``disturbance``: per axis ``gyro_rms_dps`` / ``accel_rms_mg`` (per-sample spread beyond
    the white noise), ``gyro_sway_rms_dps`` / ``accel_sway_rms_mg`` and ``*_sway_period_s``
    (the strongest sinusoid; null where none), and ``samples``, ``seconds``, ``confidence``.
    """
    g, a = m.gyro, m.accel
    out = {
        "gyro_arw_deg_rth": _list(g.white / u.ARW_DEG_RTH),
        "accel_vrw_ug_rthz": _list(a.white / u.VRW_UG_RTHZ),
        "gyro_arw_deg_rth_interval": [list(r) for r in zip(_list(g.white_lo / u.ARW_DEG_RTH), _list(g.white_hi / u.ARW_DEG_RTH))],
        "accel_vrw_ug_rthz_interval": [list(r) for r in zip(_list(a.white_lo / u.VRW_UG_RTHZ), _list(a.white_hi / u.VRW_UG_RTHZ))],
        "profile": None,
        "disturbance": {
            "gyro_rms_dps": _list(g.disturbance_rms / u.DPS),
            "accel_rms_mg": _list(a.disturbance_rms / u.MG),
            "gyro_sway_rms_dps": _list(g.sway_rms / u.DPS),
            "accel_sway_rms_mg": _list(a.sway_rms / u.MG),
            "gyro_sway_period_s": _list(g.sway_period_s),
            "accel_sway_period_s": _list(a.sway_period_s),
        },
        "gyro_mean_se_dph": _list(g.mean_se / u.DPH),
        "accel_mean_se_ug": _list(a.mean_se / u.UG),
        "samples": m.n_samples,
        "seconds": m.seconds,
        "confidence": m.confidence,
    }
    if profile is not None:
        out["profile"] = {
            "name": profile.name,
            "gyro_arw_deg_rth": [profile.arw / u.ARW_DEG_RTH] * 3,
            "accel_vrw_ug_rthz": [profile.vrw / u.VRW_UG_RTHZ] * 3,
        }
    return out


def profile_distance(m: NoiseMeasurement, profile) -> float:
    """Distance of a measurement from a profile: :func:`white_distance` of its per-axis
    ARW and VRW."""
    return white_distance(m.gyro.white, m.accel.white, profile)


def white_distance(arw, vrw, profile) -> float:
    """Distance of measured white noises (gyro ARW and accelerometer VRW per axis, SI;
    NaN or 0 where not measured) from a profile's: rms of their natural-log ratios (0:
    identical; 1: a factor e on average). An axis whose white noise is zero (a curve bent
    by an on-board filter) says nothing about the grade and is left out; inf when every
    axis is."""
    r = np.concatenate([np.asarray(arw, float) / profile.arw, np.asarray(vrw, float) / profile.vrw])
    r = r[np.isfinite(r) & (r > 0)]
    if not r.size:
        return float("inf")
    return float(np.sqrt(np.mean(np.log(r) ** 2)))


def closest_profile(m: NoiseMeasurement, profiles):
    """The profile whose white noise is closest to the measurement's (:func:`profile_distance`).

    Parameters
    ----------
    m : the measurement
    profiles : iterable of :class:`aligner.sensor.SensorModel` (or a mapping name -> model)

    Returns
    -------
    ``(profile, distance)``
    """
    items = list(profiles.values()) if isinstance(profiles, dict) else list(profiles)
    if not items:
        raise BadInputError("no sensor profiles to compare with")
    d = [profile_distance(m, p) for p in items]
    i = int(np.argmin(d))
    return items[i], d[i]
