"""An IMU's noise measured as its samples come: :class:`NoiseStream` and what it keeps.

:class:`NoiseStream` takes the samples a chunk at a time and keeps, per rest run and pooled
over them, what the measurement of :mod:`aligner.noise` needs: the Allan sums
(:class:`aligner.allan.AllanStream`), the per-sample spread, the block means of at least
:data:`BLOCK_S` (the standard error of the mean and the drift, pooled with Chan, Golub and
LeVeque's update) and the Welch periodogram of each run (:mod:`aligner.spectrum`), so that
what it keeps does not grow with the samples; its result is the fit of each axis
(:func:`aligner.noise._fit_axis`) as a :class:`aligner.noise.NoiseMeasurement`.
:func:`measure` is the stream fed a whole record. The core does no I/O; inputs and outputs
are SI.
"""

from __future__ import annotations

import math

import numpy as np

from .allan import ALLAN_RESOLUTION, CONFIDENCE, MIN_RUN_SAMPLES, AllanStream, checked_rate
from .errors import BadInputError, NoDataError
from .noise import NoiseMeasurement, fit_axis, triad_noise
from .spectrum import density_of_sum, periodogram_sum, spectral_lines, welch_segment, welch_segment_max

#: s, the shortest block whose means give the standard error of the sample mean
BLOCK_S = 1.0


# ----------------------------------------------------------------------------------------
# block means: the floor of a bias sigma and the drift of the mean


class _Moments:
    """Count, means and centred sums of squares (and, with times, products) of ``y`` (k,)
    over batches, merged a batch at a time (Chan, Golub and LeVeque's pairwise update)."""

    def __init__(self, k: int):
        self.n = 0
        self.mt = 0.0
        self.my = np.zeros(k)
        self.ctt = 0.0
        self.cty = np.zeros(k)
        self.cyy = np.zeros(k)

    def add(self, y: np.ndarray, t: np.ndarray | None = None):
        """``y`` (b, k); ``t`` (b,) or None (no products)."""
        nb = len(y)
        if nb == 0:
            return
        my = y.mean(axis=0)
        yc = y - my
        cyy = np.einsum("ij,ij->j", yc, yc)
        n = self.n + nb
        f = self.n * nb / n
        dy = my - self.my
        if t is not None:
            mt = float(t.mean())
            tc = t - mt
            dt = mt - self.mt
            self.ctt += float(tc @ tc) + dt * dt * f
            self.cty += tc @ yc + dt * dy * f
            self.mt += dt * nb / n
        self.cyy += cyy + dy * dy * f
        self.my = self.my + dy * nb / n
        self.n = n


def _block_result(all_blocks: _Moments, stt: float, sty: np.ndarray, syy: np.ndarray, nblk: int, nruns: int,
                  block_s: float) -> dict:
    """Standard error of the mean from the block means (all runs), the slope of the block
    means within runs (each run its own intercept: the pooled centred sums), its standard
    error and two-sided p-value."""
    from scipy.special import stdtr

    k = len(sty)
    nan = np.full(k, np.nan)
    if nblk == 0:
        return {"se": nan, "slope": nan, "slope_se": nan, "slope_p": nan, "blocks": 0, "block_s": block_s}
    se = np.sqrt(all_blocks.cyy / (nblk - 1)) / math.sqrt(nblk) if nblk > 1 else nan
    dof = nblk - nruns - 1
    if stt <= 0 or dof < 1:
        return {"se": se, "slope": nan, "slope_se": nan, "slope_p": nan, "blocks": nblk, "block_s": block_s}
    slope = sty / stt
    s2 = np.maximum(syy - slope * sty, 0.0) / dof
    slope_se = np.sqrt(s2 / stt)
    tstat = np.abs(slope) / np.maximum(slope_se, 1e-300)
    p = 2.0 * (1.0 - stdtr(dof, tstat))
    return {"se": se, "slope": slope, "slope_se": slope_se, "slope_p": p, "blocks": nblk, "block_s": block_s}


# ----------------------------------------------------------------------------------------
# the stream


#: samples :func:`measure` hands :class:`NoiseStream` at a time
CHUNK = 65536


class _Run:
    """What :class:`NoiseStream` keeps of the rest run it is in."""

    def __init__(self):
        self.length = 0
        self.moments = _Moments(6)  # the samples: the per-sample spread about the run's mean
        self.blocks = _Moments(6)  # the block means against their times in the run
        self.block_sum = np.zeros(6)  # the block being filled
        self.block_fill = 0
        self.wbuf: list = []  # samples from the start of the next Welch segment
        self.wlen = 0
        self.wacc = None  # (nper // 2 + 1, 6) sum of the segments' periodograms
        self.nseg = 0


class NoiseStream:
    """:func:`measure` a chunk at a time: what it keeps does not grow with the samples.

    Per rest run and pooled over them: the Allan sums (:class:`aligner.allan.AllanStream`,
    ``2 resolution`` phase points per octave beyond ``resolution``), the count, sum and
    centred sum of squares of each axis, the block means' pooled sums against time (the
    standard error of the mean and the drift), and the Welch periodogram (its segment,
    at most 32 s, and its sum); the spectrum of the longest run is kept for the sinusoids.
    Memory: a run's first Welch segment and a chunk of samples, beside ``log2`` of the run.

    Parameters
    ----------
    rate_hz : Hz, the nominal sample rate (a step beyond 1.5 of its period splits a run)
    confidence : of every interval
    resolution : :class:`aligner.allan.AllanStream`'s (``m`` beyond it is strided)

    Feed :meth:`feed` chunks in time order; :meth:`result` gives the
    :class:`NoiseMeasurement`.
    """

    def __init__(self, rate_hz: float, confidence: float = CONFIDENCE, resolution: int = ALLAN_RESOLUTION):
        self.rate_hz = checked_rate(rate_hz)
        self.confidence = float(confidence)
        self._step = 1.0 / self.rate_hz
        self._b = max(1, int(math.ceil(BLOCK_S * self.rate_hz)))
        self._nper = welch_segment_max(self.rate_hz)
        self._allan = AllanStream(6, resolution)
        self._t_last = None
        self._in = False  # the last sample fed is at rest (in a run, or in one too short yet)
        self._pending: list = []  # a run's first samples while fewer than MIN_RUN_SAMPLES
        self._npending = 0
        self._run: _Run | None = None
        self.n_samples = 0
        self.n_runs = 0
        self._tot = np.zeros(6)
        self._ss = np.zeros(6)
        self._ndof = 0
        self._all_blocks = _Moments(6)
        self._stt, self._sty, self._syy = 0.0, np.zeros(6), np.zeros(6)
        self._nblk = 0
        self._nblk_runs = 0
        self._best = None  # (run length, (f, psd (bins, 6), segments) or None)

    # ------------------------------------------------------------------ feeding

    def feed(self, t, gyro, accel, rest=None):
        """Add samples in time order.

        Parameters
        ----------
        t : (n,) s; gyro : (n, 3) rad/s; accel : (n, 3) m/s^2
        rest : (n,) bool, the samples at rest (default: all); samples with a non-finite
            value are not
        """
        t = np.asarray(t, dtype=float)
        n = t.size
        g = _triad_input(gyro, "gyro", n)
        a = _triad_input(accel, "accel", n)
        if n == 0:
            return
        mask = np.ones(n, dtype=bool) if rest is None else np.array(rest, dtype=bool)
        if mask.shape != (n,):
            raise BadInputError(f"rest must have shape ({n},), got {mask.shape}")
        mask &= np.isfinite(t) & np.all(np.isfinite(g), axis=1) & np.all(np.isfinite(a), axis=1)
        dt = np.diff(t, prepend=np.nan if self._t_last is None else self._t_last)
        fin = np.isfinite(dt)
        if np.any(dt[fin] <= 0):
            raise BadInputError("timestamps must increase: sort the samples or drop the repeated ones")
        gap = fin & (dt > 1.5 * self._step)
        self._t_last = float(t[-1])
        # pieces: runs of rest with no gap inside; the first may continue the run under way
        brk = ~mask | gap
        starts = np.flatnonzero(mask & (np.concatenate(([True], ~mask[:-1])) | gap))
        stops = np.flatnonzero(mask & np.concatenate((brk[1:], [True]))) + 1
        if not (mask[0] and self._in and not gap[0]):
            self._end_run()
        for i0, i1 in zip(starts, stops):
            if i0 > 0 or not self._in or gap[0]:
                self._end_run()
            self._feed_run(np.concatenate([g[i0:i1], a[i0:i1]], axis=1))
            if i1 < n:
                self._end_run()
        self._in = bool(mask[-1])

    def _feed_run(self, x: np.ndarray):
        if self._run is None:
            self._pending.append(x)
            self._npending += len(x)
            if self._npending < MIN_RUN_SAMPLES:
                return
            x = np.concatenate(self._pending)
            self._pending, self._npending = [], 0
            self._run = _Run()
            self._allan.start_run()
        r = self._run
        r.length += len(x)
        self._allan.feed(x)
        r.moments.add(x)
        self._tot += x.sum(axis=0)
        self._feed_blocks(r, x)
        self._feed_welch(r, x)

    def _feed_blocks(self, r: _Run, x: np.ndarray):
        b = self._b
        means = []
        if r.block_fill:
            take = min(b - r.block_fill, len(x))
            r.block_sum += x[:take].sum(axis=0)
            r.block_fill += take
            x = x[take:]
            if r.block_fill == b:
                means.append((r.block_sum / b)[None, :])
                r.block_sum, r.block_fill = np.zeros(6), 0
        nb = len(x) // b
        if nb:
            means.append(x[:nb * b].reshape(nb, b, 6).mean(axis=1))
        tail = x[nb * b:]
        if len(tail):
            r.block_sum = r.block_sum + tail.sum(axis=0)
            r.block_fill += len(tail)
        if means:
            y = np.concatenate(means)
            k0 = r.blocks.n
            tb = (k0 + 0.5 + np.arange(len(y))) * (b / self.rate_hz)  # s since the run's start
            r.blocks.add(y, tb)
            self._all_blocks.add(y)

    def _feed_welch(self, r: _Run, x: np.ndarray):
        r.wbuf.append(x)
        r.wlen += len(x)
        nper = self._nper
        if r.wlen < nper:
            return
        buf = np.concatenate(r.wbuf) if len(r.wbuf) > 1 else r.wbuf[0]
        step = nper // 2
        nseg = (len(buf) - nper) // step + 1
        if r.wacc is None:
            r.wacc = np.zeros((nper // 2 + 1, 6))
        for c in range(6):
            col = np.ascontiguousarray(buf[:nper + (nseg - 1) * step, c])
            segs = np.lib.stride_tricks.sliding_window_view(col, nper)[::step][:nseg]
            r.wacc[:, c] += periodogram_sum(segs, nper)
        r.nseg += nseg
        rest = buf[nseg * step:].copy()
        r.wbuf, r.wlen = [rest], len(rest)

    def _end_run(self):
        self._pending, self._npending = [], 0
        r, self._run = self._run, None
        self._in = False
        if r is None:
            return
        self._allan.end_run()
        self.n_runs += 1
        self.n_samples += r.length
        self._ss += r.moments.cyy
        self._ndof += r.length - 1
        if r.blocks.n:
            self._stt += r.blocks.ctt
            self._sty += r.blocks.cty
            self._syy += r.blocks.cyy
            self._nblk += r.blocks.n
            self._nblk_runs += 1
        if self._best is None or r.length > self._best[0]:
            self._best = (r.length, self._spectrum(r))

    def _spectrum(self, r: _Run):
        """(f, psd (bins, 6), segments) of a finished run, or None (too short)."""
        if r.wacc is not None:
            nper, nseg, acc = self._nper, r.nseg, r.wacc
        else:  # shorter than a full segment: the run is all in the buffer
            nper = welch_segment(r.length, self.rate_hz)
            if nper < 64:
                return None
            buf = np.concatenate(r.wbuf)
            step = nper // 2
            nseg = (len(buf) - nper) // step + 1
            acc = np.column_stack([periodogram_sum(np.lib.stride_tricks.sliding_window_view(
                np.ascontiguousarray(buf[:, c]), nper)[::step][:nseg], nper) for c in range(6)])
        psd = np.column_stack([density_of_sum(acc[:, c], self.rate_hz, nper, nseg) for c in range(6)])
        return np.fft.rfftfreq(nper, 1.0 / self.rate_hz), psd, nseg

    # ------------------------------------------------------------------ the measurement

    def result(self) -> NoiseMeasurement:
        """The measurement of what was fed (ends the run under way).

        Raises
        ------
        NoDataError : no rest run of at least :data:`MIN_RUN_SAMPLES` samples
        """
        self._end_run()
        if self.n_runs == 0:
            raise NoDataError(f"no rest of at least {MIN_RUN_SAMPLES} consecutive samples to measure the noise on")
        rate = self.rate_hz
        ms, total_s, total_n, strides = self._allan.sums()
        lengths = np.array(self._allan.run_lengths)
        spec = self._best[1]
        fits, curves = [], []
        for c in range(6):
            sines, df = spectral_lines(spec[0], spec[1][:, c], spec[2], rate) if spec is not None else ((), 0.0)
            f, cv = fit_axis((ms, total_s[:, c], total_n, strides), lengths, rate, sines, df, self.confidence)
            fits.append(f)
            curves.append(cv)
        sample_rms = np.sqrt(self._ss / max(self._ndof, 1))
        mean = self._tot / float(self.n_samples)
        blk = _block_result(self._all_blocks, self._stt, self._sty, self._syy, self._nblk, self._nblk_runs,
                            self._b / rate)
        part = lambda d, sl: {k: (v[sl] if isinstance(v, np.ndarray) else v) for k, v in d.items()}  # noqa: E731
        g_t = triad_noise(fits[:3], curves[:3], rate, sample_rms[:3], mean[:3], part(blk, slice(0, 3)))
        a_t = triad_noise(fits[3:], curves[3:], rate, sample_rms[3:], mean[3:], part(blk, slice(3, 6)))
        return NoiseMeasurement(
            gyro=g_t, accel=a_t, rate_hz=rate, n_samples=self.n_samples, seconds=self.n_samples / rate,
            n_runs=self.n_runs, confidence=self.confidence, block_s=self._b / rate,
        )


def _triad_input(a, name: str, n: int) -> np.ndarray:
    x = np.asarray(a, dtype=float)
    if x.ndim != 2 or x.shape[1] != 3:
        raise BadInputError(f"{name} must have shape (N, 3), got {x.shape}")
    if len(x) != n:
        raise BadInputError(f"{name} has {len(x)} samples but t has {n}")
    return x


def median_step(t, check: bool = False) -> float:
    """s, the median of the finite steps of ``t`` (N,), NaN for fewer than two samples;
    one array of the steps is made (the median is taken in place).

    Raises
    ------
    BadInputError : with ``check``, a step that is not positive
    """
    dt = np.diff(np.asarray(t, dtype=float))
    if not np.all(np.isfinite(dt)):
        dt = dt[np.isfinite(dt)]
    if check and np.any(dt <= 0):
        raise BadInputError("timestamps must increase: sort the samples or drop the repeated ones")
    return float(np.median(dt, overwrite_input=True)) if dt.size else float("nan")


def measure(t, gyro, accel, rest_mask=None, confidence: float = CONFIDENCE) -> NoiseMeasurement:
    """Measure an IMU's noise over its rest (:class:`NoiseStream` fed :data:`CHUNK`
    samples at a time at the median step's rate: the memory beyond the inputs does not
    grow with them).

    Parameters
    ----------
    t : (N,) s, sample timestamps (increasing); a gap of more than 1.5 nominal steps splits a run
    gyro : (N, 3) rad/s, body rate samples
    accel : (N, 3) m/s^2, specific-force samples
    rest_mask : (N,) bool, the samples at rest (default: all)
    confidence : of every interval

    Returns
    -------
    NoiseMeasurement

    Raises
    ------
    BadInputError : shapes, NaN, timestamps not increasing
    NoDataError : no rest run of at least :data:`MIN_RUN_SAMPLES` samples
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise BadInputError(f"t must be a series of at least 2 timestamps, got shape {t.shape}")
    n = t.size
    g = _triad_input(gyro, "gyro", n)
    a = _triad_input(accel, "accel", n)
    if rest_mask is not None and np.shape(rest_mask) != (n,):
        raise BadInputError(f"rest_mask must have shape ({n},), got {np.shape(rest_mask)}")
    stream = NoiseStream(1.0 / median_step(t, check=True), confidence)
    for i in range(0, n, CHUNK):
        stream.feed(t[i:i + CHUNK], g[i:i + CHUNK], a[i:i + CHUNK],
                    None if rest_mask is None else np.asarray(rest_mask[i:i + CHUNK], dtype=bool))
    return stream.result()
