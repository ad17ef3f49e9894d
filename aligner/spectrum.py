"""The spectrum of a rest series and the sinusoids that stand out of it: a swaying base.

Welch's averaged periodogram (Hann segments of at most 32 s at half overlap, each less its
mean and trend), its floor a running median, and the lines above that floor at a false-alarm
probability over the whole spectrum (:func:`find_sines`). :mod:`aligner.noise` fits the
Allan curve with these frequencies; :class:`aligner.noisestream.NoiseStream` sums the
periodograms of a run a segment at a time (:func:`periodogram_sum`, :func:`density_of_sum`) and finds
the lines of the longest run (:func:`spectral_lines`). Inputs and outputs are SI.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from .allan import Runs

#: at most this many sinusoids are taken from the spectrum of one axis
MAX_SINUSOIDS = 2
#: false-alarm probability of calling a spectral line a sinusoid, over the whole spectrum
LINE_FALSE_ALARM = 1e-3


def find_sines(x: np.ndarray, rate_hz: float, runs: Runs | None = None, max_lines: int = MAX_SINUSOIDS) -> tuple:
    """Frequencies (Hz) of sinusoids that stand out of one series' spectrum, and the bin width.

    Welch periodogram over segments of up to 32 s (of the longest run), the floor a running
    median; a line is a bin whose power exceeds the floor by the chi-square quantile of
    :data:`LINE_FALSE_ALARM` over all bins. The frequency is refined by a parabola through the
    log power of the peak and its neighbours.
    """
    if runs is None:
        runs = Runs([0], [len(x)])
    j = int(np.argmax(runs.lengths))
    seg = x[runs.starts[j]:runs.stops[j]]
    nper = welch_segment(len(seg), rate_hz)
    if nper < 64:
        return (), 0.0
    f, p, nseg = _welch(seg, rate_hz, nper)
    return spectral_lines(f, p, nseg, rate_hz, max_lines)


def welch_segment(n: int, rate_hz: float) -> int:
    """Samples a Welch segment of a run of ``n`` samples: a power of two, at most 32 s."""
    return int(min(2 ** math.floor(math.log2(max(n, 1))), welch_segment_max(rate_hz)))


def welch_segment_max(rate_hz: float) -> int:
    return int(2 ** math.ceil(math.log2(32.0 * rate_hz)))


def spectral_lines(f: np.ndarray, p: np.ndarray, nseg: int, rate_hz: float, max_lines: int = MAX_SINUSOIDS) -> tuple:
    """:func:`find_sines` on a Welch periodogram ``(f, p)`` of ``nseg`` segments."""
    from scipy.special import chdtri

    k = 2 * nseg  # about 2 dof per segment (Hann, half overlap)
    # the floor's mean from its running median (a bin's power is chi-square with k dof)
    floor = _running_median(p, 31) / (chdtri(k, 0.5) / k)
    thresh = chdtri(k, LINE_FALSE_ALARM / len(p)) / k
    ratio = p / np.maximum(floor, 1e-300)
    ratio[:2] = 0.0  # DC and the first bin belong to the bias, not to a sway
    ratio[f > 0.45 * rate_hz] = 0.0
    out = []
    for _ in range(max_lines):
        i = int(np.argmax(ratio))
        if ratio[i] <= thresh:
            break
        if 0 < i < len(p) - 1 and p[i - 1] > 0 and p[i + 1] > 0:
            a, b, cc = np.log(p[i - 1]), np.log(p[i]), np.log(p[i + 1])
            d = 0.5 * (a - cc) / (a - 2 * b + cc) if (a - 2 * b + cc) != 0 else 0.0
            fi = f[i] + float(np.clip(d, -0.5, 0.5)) * (f[1] - f[0])
        else:
            fi = f[i]
        out.append(float(fi))
        # a strong line's window leakage stands out of the floor far from it: the next line
        # must lie more than a fifth of this one's frequency (and 8 bins) away
        ratio[np.abs(f - fi) < max(8.0 * (f[1] - f[0]), 0.2 * fi)] = 0.0
    return tuple(out), float(f[1] - f[0])


def _welch(x: np.ndarray, rate_hz: float, nper: int, chunk: int = 32) -> tuple[np.ndarray, np.ndarray, int]:
    """Welch's averaged periodogram: Hann segments of ``nper`` at half overlap, each less its
    mean and trend; segments are transformed ``chunk`` at a time to bound the memory.

    Returns ``(f_hz, psd, segments)``, ``psd`` one-sided (unit^2/Hz).
    """
    step = nper // 2
    nseg = (len(x) - nper) // step + 1
    segs = np.lib.stride_tricks.sliding_window_view(x, nper)[::step][:nseg]
    acc = periodogram_sum(segs, nper, chunk)
    return np.fft.rfftfreq(nper, 1.0 / rate_hz), density_of_sum(acc, rate_hz, nper, nseg), nseg


def periodogram_sum(segs: np.ndarray, nper: int, chunk: int = 32) -> np.ndarray:
    """(nper // 2 + 1,) the sum of the squared magnitudes of the Hann-windowed transforms of
    ``segs`` (S, nper), each less its mean and trend, ``chunk`` segments at a time."""
    win, tt, tt2 = _segment_basis(nper)
    acc = np.zeros(nper // 2 + 1)
    for i in range(0, len(segs), chunk):
        blk = segs[i:i + chunk]
        blk = blk - blk.mean(axis=1, keepdims=True)
        blk = blk - np.outer(np.einsum("ij,j->i", blk, tt) / tt2, tt)  # (not BLAS: its threads stall a busy machine)
        acc += (np.abs(np.fft.rfft(blk * win, axis=1)) ** 2).sum(axis=0)
    return acc


@functools.lru_cache(maxsize=4)
def _segment_basis(nper: int) -> tuple[np.ndarray, np.ndarray, float]:
    """The periodic Hann window of a segment, its centred sample index and that index's square sum."""
    win = np.hanning(nper + 1)[:-1]
    tt = np.arange(nper) - (nper - 1) / 2.0
    return win, tt, float(tt @ tt)


def density_of_sum(acc: np.ndarray, rate_hz: float, nper: int, nseg: int) -> np.ndarray:
    """The one-sided density (unit^2/Hz) of :func:`periodogram_sum`' sum over ``nseg`` segments."""
    win = _segment_basis(nper)[0]
    psd = acc * (1.0 / (rate_hz * (win**2).sum())) / nseg
    psd[1:-1] *= 2.0
    return psd


def _running_median(p: np.ndarray, size: int) -> np.ndarray:
    """Running median over ``size`` bins (edges padded with the end values)."""
    h = size // 2
    if len(p) <= size:
        return np.full_like(p, np.median(p))
    q = np.concatenate([np.full(h, p[0]), p, np.full(h, p[-1])])
    return np.median(np.lib.stride_tricks.sliding_window_view(q, size), axis=1)
