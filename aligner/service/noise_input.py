"""What ``aligner noise`` measures: a log's IMU samples, the rest detector's verdict on them, the progress bar.

:func:`load_file` reads a log (:func:`drivers.logs.read_log`, without the magnetometer) into a
:class:`NoiseInput`, leaving out the samples from the first arming on and a BROAD trial's own
movement flags; :func:`rest_mask` is the verdict of the alignment's rest detector
(:class:`aligner.motion.RestDetector`, built from a sensor profile as
:class:`aligner.fine.Aligner` builds it), fed :data:`CHUNK_S` at a time. A long telemetry
log is instead read a chunk at a time, its samples never all held: :func:`open_tlog`
surveys it and :func:`measure_tlog` feeds the same samples to the lanes of
:mod:`aligner.service.noise_lanes`, as a live link's are. :class:`Progress` is the rich
progress bar of the long steps, shown only on a terminal.
"""

from __future__ import annotations

import functools
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import AlignerError, BadInputError, NoDataError

#: a progress bar is shown (on a terminal) while reading a file of at least this many bytes
#: (a tlog's as it is read)
LONG_BYTES = 20_000_000
#: s of samples fed to the rest detector at a time
CHUNK_S = 10.0


# ----------------------------------------------------------------------------------------
# input


@dataclass
class NoiseInput:
    """IMU samples and which of them are at rest.

    Attributes
    ----------
    t : (N,) s, increasing
    gyro : (N, 3) rad/s, FRD body
    accel : (N, 3) m/s^2, FRD body
    usable : (N,) bool, the samples not excluded before the rest detector (armed, a
        trial's own movement flags)
    source : the file or the link
    stream : the IMU stream (``str`` of a :class:`drivers.decode.StreamKey`)
    message : its message name
    notes : what was left out and why
    """

    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    usable: np.ndarray
    source: str
    stream: str
    message: str
    notes: list = field(default_factory=list)

    @functools.cached_property
    def rate_hz(self) -> float:
        """Hz, of the median step (found once: each look at the steps is an array of N)."""
        from ..noisestream import median_step

        return 1.0 / median_step(self.t) if len(self.t) > 1 else float("nan")

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0] + 1.0 / self.rate_hz) if len(self.t) > 1 else 0.0

    @property
    def samples(self) -> int:
        return int(len(self.t))


class Progress:
    """A rich progress bar on stderr, shown only when stderr is a terminal and the work
    is long (:meth:`enable`); otherwise every call is a no-op."""

    def __init__(self, allowed: bool = True):
        self.allowed = bool(allowed) and sys.stderr.isatty()
        self.bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.enable(False)

    def enable(self, yes: bool):
        """Show (``yes``: long work ahead) or stop showing."""
        if yes and self.allowed and self.bar is None:
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self.bar = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                                TimeElapsedColumn(), console=Console(stderr=True), transient=True)
            self.bar.start()
        elif not yes and self.bar is not None:
            self.bar.stop()
            self.bar = None

    def task(self, what: str, total: float | None):
        """A task; returns ``advance(to=None)``: ``to`` the amount done so far, None: all."""
        if self.bar is None:
            return lambda to=None: None
        bar = self.bar
        tid = bar.add_task(what, total=total)

        def advance(to=None):
            if to is None:
                bar.update(tid, total=1.0 if total is None else total, completed=1.0 if total is None else total)
            else:
                bar.update(tid, completed=to)

        return advance


def rest_mask(t, gyro, accel, sensor, progress=None, rate_hz: float | None = None) -> np.ndarray:
    """The rest detector's verdict for each sample.

    Parameters
    ----------
    t : (N,) s; gyro : (N, 3) rad/s; accel : (N, 3) m/s^2
    sensor : :class:`aligner.sensor.SensorModel`, whose thresholds and white noise build
        the detector (as :class:`aligner.fine.Aligner` does)
    progress : called with the samples done so far
    rate_hz : Hz, the sample rate (default: of the median step)

    Returns
    -------
    (N,) bool, True where the window containing the sample was judged at rest
    """
    from ..noisestream import median_step

    n = len(t)
    if n < 2:
        return np.zeros(n, dtype=bool)
    rate = float(rate_hz) if rate_hz else 1.0 / median_step(t)
    det = rest_detector(sensor, rate)
    step = chunk_samples(rate)
    for i in range(0, n, step):
        det.feed(t[i:i + step], gyro[i:i + step], accel[i:i + step])
        if progress is not None:
            progress(min(n, i + step))
    # the samples of the last, incomplete window have no verdict: not rest (the verdicts
    # read a chunk at a time: the window index of every sample at once was 8 B a sample)
    out = np.empty(n, dtype=bool)
    for i in range(0, n, step):
        out[i:i + step] = det.rest_at(t[i:i + step])
    return out


def rest_detector(sensor, rate_hz: float):
    """The rest detector of a profile at a sample rate (as :class:`aligner.fine.Aligner` builds it)."""
    from ..motion import RestDetector

    return RestDetector(window=sensor.rest_window, max_rotation=sensor.rest_max_rotation,
                        max_accel_change=sensor.rest_max_accel_change, gyro_sigma=sensor.gyro_sample_sigma(rate_hz),
                        accel_sigma=sensor.accel_sample_sigma(rate_hz))


def chunk_samples(rate_hz: float) -> int:
    """Samples fed to the rest detector at a time (:data:`CHUNK_S`)."""
    return max(1, int(round(CHUNK_S * rate_hz)))


def _read(path, progress=None):
    """``drivers.logs.read_log`` without the magnetometer (the measurement needs only the
    IMU), any failure of a reader one sentence; ``progress(fraction)`` as a tlog is read."""
    import struct

    from drivers.logs import read_log

    try:
        return read_log(path, progress=progress, mag=False)
    except AlignerError:
        raise
    except (OSError, ValueError, KeyError, IndexError, EOFError, struct.error, TypeError) as exc:
        raise BadInputError(f"{path}: not a log the aligner can read ({type(exc).__name__}: {exc})") from None


def load_file(path, message=None, sysid=None, progress: Progress | None = None) -> NoiseInput:
    """A log's IMU stream and the samples that may be at rest (see the module docstring).

    Raises
    ------
    BadInputError : not a readable log
    NoDataError : no IMU stream, or too few samples
    """
    progress = progress or Progress(False)
    p = Path(path)
    big = p.is_file() and p.stat().st_size >= LONG_BYTES
    progress.enable(big)
    done = progress.task(f"reading {p.name}", 1.0)
    log = _read(path, done)
    key, b = log.pick(message, sysid)
    done()
    progress.enable(False)
    notes = list(log.warnings)
    if len(b) < 2:
        raise NoDataError(f"{p}: {key} has {len(b)} sample(s), nothing to measure")
    keep = np.ones(len(b), dtype=bool)
    if log.armed_at:
        t_arm = float(min(log.armed_at))
        keep &= b.t < t_arm
        notes.append(f"armed at {t_arm - b.t[0]:.1f} s into the log: the samples from there on are not used")
    if key.message == "BROAD":
        from drivers.broad import load_broad

        moving = load_broad(p).moving
        if len(moving) == len(b):
            keep &= ~moving
            if moving.any():
                notes.append(f"the trial's own movement flags leave out {moving.mean() * 100:.0f} % of the samples")
    return NoiseInput(b.t, b.gyro, b.accel, keep, str(p), str(key), key.message, notes)


def open_tlog(path, message=None, sysid=None, progress: Progress | None = None):
    """A clean telemetry log's chosen IMU stream, surveyed (:class:`drivers.tlogstream.TlogStream`:
    its chunk index, arming, the streams' counts and clock runs), for :func:`measure_tlog`;
    None for a log the chunked scan does not understand (a damaged one: :func:`load_file`
    reads it). Close it after use.

    Raises
    ------
    BadInputError : not a readable file
    NoDataError : no IMU stream (of ``message``, from ``sysid``)
    """
    from drivers.tlogstream import TlogStream

    progress = progress or Progress(False)
    p = Path(path)
    progress.enable(p.is_file() and p.stat().st_size >= LONG_BYTES)
    done = progress.task(f"scanning {p.name}", 1.0)
    try:
        ts = TlogStream.open(p, lambda f: done(0.5 * f))
        if ts is None:
            return None
        ts.survey(lambda f: done(0.5 + 0.5 * f))
        try:
            ts.pick(message, sysid)
        except NoDataError:
            ts.close()
            raise
        done()
    finally:
        progress.enable(False)
    return ts


def measure_tlog(ts, sensors: dict, progress: Progress | None = None):
    """The chosen stream of a surveyed log (:func:`open_tlog`) measured a chunk at a time,
    its samples never all held: those :func:`load_file` would take (the stream's longest
    clock run, screened, before the first arming) go to a
    :class:`~aligner.service.noise_lanes.Lane` per profile in ``sensors``.

    Raises
    ------
    NoDataError : too few samples
    """
    from .noise_lanes import LaneFeed, MeasuredInput

    progress = progress or Progress(False)
    p, key = ts.path, ts.key
    progress.enable(p.stat().st_size >= LONG_BYTES)
    done = progress.task(f"reading {p.name} ({', '.join(sensors)})", 1.0)
    feed = LaneFeed(sensors)
    t_arm_log = min(ts.arm_log_t) if ts.arm_log_t else None
    n, t_first, t_last, t_arm = 0, None, None, None
    ts.warnings = []
    try:
        for t, w, a, log_t in ts.samples(key, done):
            n += len(t)
            t_first = float(t[0]) if t_first is None else t_first
            t_last = float(t[-1])
            before = None
            if t_arm_log is not None:  # (what follows the arming goes to the rest detector only)
                before = log_t < t_arm_log
                if not before.all() and t_arm is None:
                    t_arm = float(t[np.argmin(before)])
            feed.take(t, w, a, before)
        done()
    finally:
        progress.enable(False)
    if feed.samples < 2:
        raise NoDataError(f"{p}: {key} has {feed.samples} sample(s), nothing to measure")
    feed.finish()
    notes = list(ts.warnings)
    if t_arm is not None:
        notes.append(f"armed at {t_arm - t_first:.1f} s into the log: the samples from there on are not used")
    return MeasuredInput(str(p), str(key), key.message, notes, n, feed.rate_hz, t_last - t_first + 1.0 / feed.rate_hz,
                         feed.lanes)
