"""The overlapping Allan variance of a series and its fit by the power-law terms and the
base's sinusoids (the model of :mod:`aligner.noise`, which measures an IMU with it).

:func:`allan` and :func:`allan_curve` give the deviation at octave-spaced averaging times
with Greenhall's equivalent degrees of freedom for its interval (over rest runs, so that
no average spans a gap); :class:`AllanStream` gives the same sums fed a chunk at a time,
strided beyond ``m = ALLAN_RESOLUTION`` so that it keeps ``log2`` of the run (what
:func:`aligner.noisestream.measure` uses); :func:`fit_allan` fits ``3 Q^2 / tau^2 + N^2 / tau +
(2 ln 2 / pi) B^2 + K^2 tau / 3 + sum_j a_j^2 g(f_j, tau)`` by non-negative least squares
weighted by each point's variance, with intervals from the fit's covariance widened by
:data:`OVERLAP_INFLATION`. Inputs and outputs are SI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import BadInputError, NoDataError

#: the confidence of every interval this module reports (two-sided)
CONFIDENCE = 0.95
#: variance inflation of the fitted coefficients for the correlation of the overlapping
#: Allan estimates at neighbouring octaves (the plain weighted-least-squares covariance
#: treats them as independent); measured over simulated white, random-walk and flicker
#: noise so that the intervals hold their confidence (tests/aligner/test_noise.py)
OVERLAP_INFLATION = 2.0
#: fewest samples a rest run needs to enter the measurement
MIN_RUN_SAMPLES = 16

TERMS = ("angle", "white", "flicker", "rrw")  # the power-law terms, in the order of AllanFit.coef
_LN2 = 2.0 * math.log(2.0) / math.pi  # AVAR of the flicker floor per B^2
_ALPHA = {"angle": 2, "white": 0, "flicker": -1, "rrw": -2}  # S(f) ~ f^alpha of the phase


def z_quantile(confidence: float = CONFIDENCE) -> float:
    from scipy.special import ndtri

    return float(ndtri(0.5 + confidence / 2.0))


def _edf(alpha: int, m: int, n_phase: int) -> float:
    """Greenhall's equivalent degrees of freedom of the overlapping Allan variance."""
    from allantools import ci

    try:
        edf = float(ci.edf_greenhall(alpha=alpha, d=2, m=int(m), N=int(n_phase), overlapping=True, modified=False))
    except (NotImplementedError, AssertionError, ZeroDivisionError, ValueError):
        edf = float("nan")
    if not (np.isfinite(edf) and edf > 0):
        # the plain count of independent second differences
        edf = max(1.0, (n_phase - 2 * m) / m)
    return edf


@dataclass(frozen=True)
class AllanCurve:
    """Overlapping Allan deviation of one series at octave taus, with what its interval needs.

    Attributes
    ----------
    taus : (K,) s
    adev : (K,) Allan deviation, the series' unit (rad/s or m/s^2)
    lo, hi : (K,) the :data:`CONFIDENCE` interval of ``adev``
    m : (K,) int, averaging factors (samples per tau)
    n_diff : (K,) int, second differences averaged (pooled over runs)
    edf : (K,) equivalent degrees of freedom of each Allan variance
    rate_hz : Hz
    """

    taus: np.ndarray
    adev: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    m: np.ndarray
    n_diff: np.ndarray
    edf: np.ndarray
    rate_hz: float


#: samples a step of :func:`_oadev_sums`'s second differences (bounds its temporaries)
_SUM_BLOCK = 1 << 16


def _oadev_sums(x: np.ndarray, rate_hz: float, ms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sums of squared second differences of the phase for each ``m`` (allantools' estimator).

    Returns ``(avar * n, n)`` per m, so runs can be pooled. The phase is allantools'
    (``frequency2phase``: the cumulative sum of the series less its mean, times the sample
    interval, from 0; built in place, the same values) and the second differences are
    summed :data:`_SUM_BLOCK` at a time, so the memory beyond ``x`` is the phase alone.
    """
    k = len(ms)
    s = np.zeros(k)
    n = np.zeros(k, dtype=np.int64)
    if len(x) < 3:
        return s, n
    x = np.asarray(x, dtype=float)
    mean = np.mean(x)
    phase = np.empty(len(x) + 1)
    phase[0] = 0.0
    carry = 0.0
    for a in range(0, len(x), _SUM_BLOCK):
        blk = x[a:a + _SUM_BLOCK] - mean
        blk[0] += carry
        np.cumsum(blk, out=phase[1 + a:1 + a + len(blk)])
        carry = phase[a + len(blk)]
    phase[1:] *= 1.0 / float(rate_hz)
    for i, mj in enumerate(ms):
        mj = int(mj)
        if 2 * mj >= len(phase):
            break
        nn = len(phase) - 2 * mj
        acc = 0.0
        for a in range(0, nn, _SUM_BLOCK):
            b = min(nn, a + _SUM_BLOCK)
            v = phase[2 * mj + a:2 * mj + b] - 2 * phase[mj + a:mj + b]
            v += phase[a:b]
            acc += float(np.einsum("i,i->", v, v))  # not BLAS's dot: its threads stall a busy machine
        # allantools' oadev: sqrt(acc / (2 nn)) / m * rate; its square times nn
        s[i] = acc / 2.0 * (float(rate_hz) / mj) ** 2
        n[i] = nn
    return s, n


#: default resolution of :class:`AllanStream`: second differences are taken at every
#: sample up to ``m = ALLAN_RESOLUTION`` and, beyond, at every ``m / ALLAN_RESOLUTION``-th
#: sample (``ALLAN_RESOLUTION`` shifts per averaging time); docs/noise.md measures what it
#: changes
ALLAN_RESOLUTION = 1024


class AllanStream:
    """The sums of :func:`_oadev_sums` for several series at once, fed a chunk at a time in
    memory that grows with ``log2`` of the run, not with the samples.

    Octave ``m = 2^j``: every second difference of the phase (allantools' fully overlapping
    estimator) while ``m <= resolution``; beyond, those that start at a multiple of the
    stride ``s = m / resolution``. That is the fully overlapping estimator of the phase
    decimated by ``s`` at ``k = resolution`` of its steps (its edf is Greenhall's for
    ``k`` and the decimated series' length: :func:`curve_from_sums`). Each stride keeps the last
    ``2 resolution`` decimated phase points (a stride is started from the one below while
    that one still holds the run from its start), so a run of ``L`` samples holds
    at most ``2 resolution (1 + log2(L / resolution))`` points a series.

    Parameters
    ----------
    ncols : series fed side by side (columns of each chunk)
    resolution : a power of two, the shifts per averaging time beyond it

    Use :meth:`start_run`, :meth:`feed` (``(n, ncols)`` chunks of one run, evenly spaced)
    and :meth:`end_run`; :meth:`sums` gives what :func:`_curve` needs.
    """

    def __init__(self, ncols: int, resolution: int = ALLAN_RESOLUTION):
        r = int(resolution)
        if r < 1 or r & (r - 1):
            raise BadInputError(f"resolution must be a power of two, got {resolution!r}")
        self.ncols = int(ncols)
        self.resolution = r
        self.acc: list = []  # per octave j: (ncols,) sum of squared second differences of the raw phase
        self.count: list = []  # per octave j: second differences summed
        self.run_lengths: list = []  # samples of each finished run
        self._len = None  # samples in the current run (None: no run)

    # ------------------------------------------------------------------ a run

    def start_run(self):
        if self._len is not None:
            self.end_run()
        self._len = 0
        self._ref = None  # subtracted before the cumulative sum (second differences do not see it)
        self._carry = np.zeros(self.ncols)
        # stride -> [decimated phase (<= 2 resolution + new, ncols), position of its first point]
        self._bufs = {1: [np.zeros((1, self.ncols)), 0]}

    def end_run(self):
        if self._len is not None and self._len > 0:
            self.run_lengths.append(int(self._len))
        self._len = None
        self._bufs = {}

    def feed(self, x):
        """Add ``(n, ncols)`` consecutive samples to the current run."""
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            x = x[:, None]
        if x.shape[1] != self.ncols:
            raise BadInputError(f"x must have {self.ncols} columns, got shape {x.shape}")
        if self._len is None:
            self.start_run()
        n = len(x)
        if n == 0:
            return
        if self._ref is None:
            self._ref = x.mean(axis=0)
        ph = np.cumsum(x - self._ref, axis=0)
        ph += self._carry
        self._carry = ph[-1].copy()
        p0 = self._len + 1  # position of ph[0] in the run's phase (phase 0 precedes the first sample)
        self._len += n
        R = self.resolution
        s, fresh = 1, None
        while s in self._bufs:
            ext, first = self._bufs[s]
            if s != fresh:  # (a stride seeded in this chunk holds its points already, differences taken)
                new = ph[(-p0) % s::s]
                old = len(ext)
                ext = np.concatenate([ext, new])
                for k in ((1 << j for j in range(R.bit_length())) if s == 1 else (R,)):
                    self._diffs(ext, k, max(2 * k, old), k * s)
            if len(ext) > 2 * R:
                if first == 0 and 2 * s not in self._bufs:
                    # the next stride from this one's points while they still start at the run's start
                    dec = ext[::2].copy()
                    self._diffs(dec, R, 2 * R, 2 * R * s)
                    self._bufs[2 * s] = [dec, 0]
                    fresh = 2 * s
                first += (len(ext) - 2 * R) * s
                ext = ext[-2 * R:].copy()
            self._bufs[s] = [ext, first]
            s *= 2

    def _diffs(self, ext: np.ndarray, k: int, lo: int, m: int):
        """Second differences at lag ``k`` of the points ``ext`` ending at ``lo`` and after,
        into octave ``m``."""
        if lo < len(ext):
            d = ext[lo:] - 2.0 * ext[lo - k:len(ext) - k]
            d += ext[lo - 2 * k:len(ext) - 2 * k]
            j = m.bit_length() - 1
            while len(self.acc) <= j:
                self.acc.append(np.zeros(self.ncols))
                self.count.append(0)
            self.acc[j] += np.einsum("ij,ij->j", d, d)
            self.count[j] += len(d)

    # ------------------------------------------------------------------ results

    def sums(self):
        """``(ms, total_s, total_n, strides)`` as :func:`octave_sums` (plus the stride of each m),
        ``total_s`` (K, ncols)."""
        if self._len is not None:
            raise BadInputError("end the run (end_run) before reading the sums")
        if not self.run_lengths:
            return (np.zeros(0, np.int64), np.zeros((0, self.ncols)), np.zeros(0, np.int64), np.zeros(0, np.int64))
        longest = max(self.run_lengths)
        kmax = max(0, int(math.floor(math.log2(max(1, (longest - 1) // 2)))))
        k = min(kmax + 1, len(self.acc))
        ms = 2 ** np.arange(k, dtype=np.int64)
        total_n = np.array(self.count[:k], dtype=np.int64)
        total_s = np.array(self.acc[:k]).reshape(k, self.ncols) / (2.0 * ms[:, None].astype(float) ** 2)
        strides = np.maximum(1, ms // self.resolution)
        keep = total_n > 1
        return ms[keep], total_s[keep], total_n[keep], strides[keep]


class Runs:
    """Contiguous runs of one series (index slices)."""

    def __init__(self, starts: np.ndarray, stops: np.ndarray):
        self.starts = np.asarray(starts, dtype=np.int64)
        self.stops = np.asarray(stops, dtype=np.int64)

    @property
    def lengths(self) -> np.ndarray:
        return self.stops - self.starts


def octave_sums(x: np.ndarray, rate_hz: float, runs: Runs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Octave averaging factors and the pooled sums of squared second differences."""
    longest = int(runs.lengths.max())
    kmax = max(0, int(math.floor(math.log2(max(1, (longest - 1) // 2)))))
    ms = 2 ** np.arange(kmax + 1, dtype=np.int64)
    total_s = np.zeros(len(ms))
    total_n = np.zeros(len(ms), dtype=np.int64)
    for a, b in zip(runs.starts, runs.stops):
        s, n = _oadev_sums(x[a:b], rate_hz, ms)
        total_s += s
        total_n += n
    keep = total_n > 1
    return ms[keep], total_s[keep], total_n[keep]


def _curve(x: np.ndarray, rate_hz: float, runs: Runs, alpha=0, confidence: float = CONFIDENCE,
           sums=None) -> AllanCurve:
    sums = octave_sums(x, rate_hz, runs) if sums is None else sums
    return curve_from_sums(sums, runs.lengths, rate_hz, alpha, confidence)


def curve_from_sums(sums, run_lengths, rate_hz: float, alpha=0, confidence: float = CONFIDENCE) -> AllanCurve:
    """The curve of pooled sums ``(ms, total_s, total_n[, strides])`` of runs of
    ``run_lengths`` samples: a stride ``s`` (:class:`AllanStream`) is the fully
    overlapping estimator of the phase decimated by ``s`` at ``m / s`` of its steps, so
    its edf is Greenhall's for ``m / s`` and ``L // s + 1`` phase points a run."""
    ms, total_s, total_n = sums[:3]
    strides = sums[3] if len(sums) > 3 else np.ones_like(ms)
    avar = total_s / total_n
    alpha = np.broadcast_to(np.asarray(alpha, dtype=int), ms.shape)
    lengths = [int(L) for L in run_lengths]
    edf = np.array([sum(_edf(int(al), int(mj) // int(sj), L // int(sj) + 1) for L in lengths
                        if L // int(sj) + 1 > 2 * (int(mj) // int(sj)) + 1)
                    for al, mj, sj in zip(alpha, ms, strides)])
    lo, hi = _adev_interval(avar, edf, confidence)
    return AllanCurve(ms / rate_hz, np.sqrt(avar), lo, hi, ms, total_n, edf, float(rate_hz))


def _adev_interval(avar: np.ndarray, edf: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    """Chi-square interval of a deviation (NIST SP 1065 eq. 45, as allantools.confidence_interval)."""
    from scipy.special import chdtri

    p = (1.0 - confidence) / 2.0
    chi_hi = chdtri(edf, p)  # upper quantile
    chi_lo = chdtri(edf, 1.0 - p)
    return np.sqrt(edf * avar / chi_hi), np.sqrt(edf * avar / chi_lo)


def allan(x, rate_hz: float, alpha=0, confidence: float = CONFIDENCE):
    """Overlapping Allan deviation at octave taus with its confidence interval.

    Parameters
    ----------
    x : (N,) rate (rad/s) or specific force (m/s^2) samples, evenly spaced
    rate_hz : Hz, the sample rate
    alpha : int or (K,) ints, the noise type for the interval (phase PSD exponent:
        2 white angle, 0 white rate, -1 flicker, -2 random walk); default white rate
    confidence : two-sided confidence of the interval

    Returns
    -------
    taus : (K,) s
    adev : (K,) unit of ``x``
    lo, hi : (K,) the interval of ``adev`` (chi-square with Greenhall's degrees of freedom)
    """
    x = checked_series(x, "x")
    rate_hz = checked_rate(rate_hz)
    c = _curve(x, rate_hz, Runs([0], [len(x)]), alpha, confidence)
    return c.taus, c.adev, c.lo, c.hi


def allan_curve(x, rate_hz: float, runs=None, alpha=0, confidence: float = CONFIDENCE) -> AllanCurve:
    """:func:`allan` pooled over runs, as an :class:`AllanCurve`.

    Parameters
    ----------
    x : (N,) samples
    rate_hz : Hz
    runs : ``(starts, stops)`` index arrays of contiguous runs (default: all of ``x``)
    """
    x = checked_series(x, "x")
    rate_hz = checked_rate(rate_hz)
    r = Runs([0], [len(x)]) if runs is None else Runs(*runs)
    return _curve(x, rate_hz, r, alpha, confidence)


def checked_series(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise BadInputError(f"{name} must be one series (N,), got shape {a.shape}")
    if a.size < MIN_RUN_SAMPLES:
        raise NoDataError(f"{name} has {a.size} samples; the Allan deviation needs at least {MIN_RUN_SAMPLES}")
    if not np.all(np.isfinite(a)):
        raise BadInputError(f"{name} holds NaN or infinite samples: drop them first")
    return a


def checked_rate(rate_hz) -> float:
    r = float(rate_hz)
    if not (np.isfinite(r) and r > 0):
        raise BadInputError(f"rate_hz must be a positive number, got {rate_hz!r}")
    return r


def sine_kernel(f_hz: float, taus, rate_hz: float) -> np.ndarray:
    """Allan variance per unit squared amplitude of a sampled sinusoid at ``f_hz``.

    ``sin^4(pi f tau) / (m sin(pi f / rate_hz))^2`` with ``m = tau rate_hz`` samples per tau.
    """
    taus = np.asarray(taus, dtype=float)
    m = taus * rate_hz
    return np.sin(np.pi * f_hz * taus) ** 4 / (m * np.sin(np.pi * f_hz / rate_hz)) ** 2


@dataclass(frozen=True)
class AllanFit:
    """The fitted terms of one Allan variance curve (see the module docstring).

    Attributes
    ----------
    taus : (K,) s, the taus fitted
    avar : (K,) observed Allan variance
    coef : (4 + J,) AVAR coefficients ``[3 Q^2, N^2, (2 ln2 / pi) B^2, K^2 / 3, a_1^2, ...]``
    coef_lo, coef_hi : (4 + J,) their :data:`CONFIDENCE` intervals (>= 0)
    sine_hz : (J,) Hz, the sinusoids' frequencies
    rate_hz : Hz
    chi2_dof : weighted residual sum of squares per degree of freedom (1 for a good fit)
    """

    taus: np.ndarray
    avar: np.ndarray
    coef: np.ndarray
    coef_lo: np.ndarray
    coef_hi: np.ndarray
    sine_hz: tuple
    rate_hz: float
    chi2_dof: float

    def design(self, taus) -> np.ndarray:
        return _design(np.asarray(taus, dtype=float), self.sine_hz, self.rate_hz)

    def model(self, taus=None) -> np.ndarray:
        """(K,) the fitted Allan variance at ``taus`` (default: the fitted taus)."""
        return self.design(self.taus if taus is None else taus) @ self.coef

    def term(self, name: str, taus=None) -> np.ndarray:
        """(K,) one term's Allan variance (``angle``, ``white``, ``flicker``, ``rrw``, ``sine``)."""
        A = self.design(self.taus if taus is None else taus)
        if name == "sine":
            return A[:, 4:] @ self.coef[4:]
        j = TERMS.index(name)
        return A[:, j] * self.coef[j]

    def _param(self, j: int, scale: float) -> tuple[float, float, float]:
        f = lambda c: float(np.sqrt(max(c, 0.0) / scale))  # noqa: E731
        return f(self.coef[j]), f(self.coef_lo[j]), f(self.coef_hi[j])

    @property
    def quantization(self) -> tuple[float, float, float]:
        """Q (rad or m/s) with its interval: ``(value, lo, hi)``."""
        return self._param(0, 3.0)

    @property
    def white(self) -> tuple[float, float, float]:
        """N (ARW rad/sqrt(s) or VRW m/s/sqrt(s)) with its interval."""
        return self._param(1, 1.0)

    @property
    def bias_instability(self) -> tuple[float, float, float]:
        """B (rad/s or m/s^2) with its interval."""
        return self._param(2, _LN2)

    @property
    def rrw(self) -> tuple[float, float, float]:
        """K (rad/s/sqrt(s) or m/s^2/sqrt(s)) with its interval."""
        return self._param(3, 1.0 / 3.0)

    @property
    def sines(self) -> tuple[tuple[float, float], ...]:
        """``((f_hz, rms), ...)`` of the fitted sinusoids (rms = amplitude / sqrt(2))."""
        return tuple((float(f), float(np.sqrt(max(c, 0.0) / 2.0))) for f, c in zip(self.sine_hz, self.coef[4:]))


def _design(taus: np.ndarray, sine_hz, rate_hz: float) -> np.ndarray:
    cols = [taus**-2.0, 1.0 / taus, np.ones_like(taus), taus]
    cols += [sine_kernel(f, taus, rate_hz) for f in sine_hz]
    return np.column_stack(cols)


def fit_allan(taus, adev, lo, hi, sine_hz=(), rate_hz: float | None = None, confidence: float = CONFIDENCE,
              iterations: int = 4, span_s: float | None = None) -> AllanFit:
    """Fit the terms of the module docstring to an Allan deviation curve.

    Parameters
    ----------
    taus, adev, lo, hi : (K,) as returned by :func:`allan` (``lo``/``hi`` at ``confidence``)
    sine_hz : Hz, frequencies of sinusoids to fit beside the power-law terms
    rate_hz : Hz, the sample rate (default ``1 / taus[0]``)
    confidence : the confidence of ``lo``/``hi`` and of the returned intervals
    iterations : reweighting passes (weights from the model's variance, not the observed)
    span_s : s, the longest run's duration: a sinusoid's Allan variance is known to about
        ``1 / (pi f span_s)`` of itself (default: exactly)

    Returns
    -------
    AllanFit
    """
    from scipy.optimize import nnls

    taus = np.asarray(taus, dtype=float)
    avar = np.asarray(adev, dtype=float) ** 2
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    if not (taus.shape == avar.shape == lo.shape == hi.shape) or taus.ndim != 1 or taus.size < 2:
        raise BadInputError("taus, adev, lo and hi must be equal-length 1-D arrays of at least 2 points")
    rate_hz = float(1.0 / taus[0]) if rate_hz is None else float(rate_hz)
    z = z_quantile(confidence)
    # relative 1-sigma of each Allan variance from the width of its interval
    rel = np.maximum((hi**2 - lo**2) / (2.0 * z * np.maximum(avar, 1e-300)), 1e-6)
    A = _design(taus, tuple(sine_hz), rate_hz)
    colscale = np.max(np.abs(A), axis=0)
    colscale[colscale == 0] = 1.0
    An = A / colscale
    eps = 0.0 if span_s is None else 1.0 / (np.pi * span_s * np.asarray(sine_hz, dtype=float))

    def sigma(c):
        # a sinusoid is deterministic: its Allan variance is known to its cross term with the
        # noise and to the part of a period the record leaves over, not to its own chi-square
        noise_part = np.maximum(A[:, :4] @ c[:4], 1e-3 * avar)
        sines = A[:, 4:] * c[None, 4:]
        var = rel**2 * (noise_part**2 + 2.0 * noise_part * sines.sum(axis=1)) + ((sines * eps) ** 2).sum(axis=1)
        return np.sqrt(var)

    c = np.zeros(A.shape[1])
    sig = rel * avar
    for _ in range(max(1, iterations)):
        cn, _ = nnls(An / sig[:, None], avar / sig)
        c = cn / colscale
        sig = sigma(c)
    yhat = A @ c
    Aw = An / sig[:, None]
    resid = (avar - yhat) / sig
    dof = max(1, len(taus) - int(np.count_nonzero(c)))
    chi2_dof = float(resid @ resid / dof)
    # a curve the model does not describe (chi-square per dof above 1: a sensor's internal
    # filter, a motion the terms miss) widens the intervals by that factor
    cov_n = np.linalg.pinv(Aw.T @ Aw) * OVERLAP_INFLATION * max(1.0, chi2_dof)
    se = np.sqrt(np.maximum(np.diag(cov_n), 0.0)) / colscale
    c_lo = np.maximum(c - z * se, 0.0)
    c_hi = c + z * se
    return AllanFit(taus, avar, c, c_lo, c_hi, tuple(float(f) for f in sine_hz), rate_hz, chi2_dof)


def dominant_alpha(fit: AllanFit) -> np.ndarray:
    """The noise type (phase PSD exponent) of the power-law term that dominates each tau."""
    parts = fit.design(fit.taus)[:, :4] * fit.coef[None, :4]
    idx = np.argmax(parts, axis=1)
    return np.array([_ALPHA[TERMS[i]] for i in idx])
