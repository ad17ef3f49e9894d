"""What ``aligner noise`` measures a stream with as it comes, without keeping its samples:
a :class:`Lane` per profile (its rest detector and :class:`aligner.noisestream.NoiseStream`),
fed by a :class:`LaneFeed`; the result is a :class:`MeasuredInput`. A live link
(:mod:`aligner.service.noise_live`) and a long telemetry log
(:func:`aligner.service.noise_input.stream_tlog`) are measured so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .noise_input import CHUNK_S, chunk_samples, rest_detector


class Lane:
    """One profile's rest detector on a stream and the measurement of what it calls
    rest (:class:`aligner.noisestream.NoiseStream`): a sample waits only until the verdict of
    its window is final (:attr:`aligner.motion.RestDetector.final_until`), so the verdicts
    are those :func:`rest_mask` gives on the whole recording at the same rate."""

    def __init__(self, sensor, rate_hz: float):
        from ..noisestream import NoiseStream

        self.sensor = sensor
        self.det = rest_detector(sensor, rate_hz)
        self.stream = NoiseStream(rate_hz)
        self.pending: list = []  # (t, gyro, accel) fed to the detector, verdicts not final yet
        self.rest_samples = 0  # samples called rest

    def feed(self, t, g, a, usable=None):
        """Samples in order; ``usable`` (bool, default all): those the measurement may take
        when at rest (the others go to the detector only, for its verdicts' windows)."""
        self.det.feed(t, g, a)
        self.pending.append((t, g, a, np.ones(len(t), bool) if usable is None else usable))
        self._flush(self.det.final_until)

    def finish(self):
        """The last samples: verdicts as they stand (the last, incomplete window's: not rest)."""
        self._flush(math.inf)

    def _flush(self, until: float):
        while self.pending:
            t, g, a, u = self.pending[0]
            k = int(np.searchsorted(t, until + 1e-9, side="right"))  # (rest_at's tolerance)
            if k == 0:
                break
            rest = self.det.rest_at(t[:k]) & u[:k]
            self.stream.feed(t[:k], g[:k], a[:k], rest)
            self.rest_samples += int(rest.sum())
            if k < len(t):
                self.pending[0] = (t[k:], g[k:], a[k:], u[k:])
                break
            self.pending.pop(0)
        if self.pending:
            self.det.forget_before(float(self.pending[0][0][0]))


@dataclass
class MeasuredInput:
    """A stream measured as it came (:class:`Lane`, one per profile whose rest detector may
    be asked for): the attributes of :class:`~aligner.service.noise_input.NoiseInput` that the
    document needs, no samples."""

    source: str
    stream: str
    message: str
    notes: list
    samples: int
    rate_hz: float
    duration_s: float
    lanes: dict  # profile name -> Lane


class LaneFeed:
    """Samples to a :class:`Lane` per profile in ``sensors``: the first :data:`CHUNK_S` s
    are kept to find the sample rate (their median step); from then on the samples go,
    :func:`chunk_samples` at a time as :func:`~aligner.service.noise_input.rest_mask` feeds
    them, and what is kept does not grow with the stream."""

    def __init__(self, sensors: dict):
        self.sensors = dict(sensors)
        self.lanes: dict | None = None  # name -> Lane, once the rate is known
        self.rate_hz = float("nan")
        self.samples = 0
        self.t_first = self.t_last = None
        self._warm: list = []  # (t, gyro, accel, usable) of the first CHUNK_S s
        self._group: list = []  # samples not yet fed to the lanes (fewer than a chunk)
        self._ngroup = 0

    def take(self, t, g, a, usable=None):
        """Samples in order; ``usable`` as :meth:`Lane.feed`'s."""
        u = np.ones(len(t), bool) if usable is None else np.asarray(usable, bool)
        self.samples += len(t)
        self.t_first = float(t[0]) if self.t_first is None else self.t_first
        self.t_last = float(t[-1])
        if self.lanes is not None:
            self._to_lanes(t, g, a, u)
            return
        self._warm.append((t, g, a, u))
        if self.t_last - self.t_first >= CHUNK_S:
            self._start()

    def _start(self):
        from ..noisestream import median_step

        self.rate_hz = 1.0 / median_step(np.concatenate([p[0] for p in self._warm]))
        self.lanes = {name: Lane(s, self.rate_hz) for name, s in self.sensors.items()}
        warm, self._warm = self._warm, []
        for part in warm:
            self._to_lanes(*part)

    def _to_lanes(self, t, g, a, u):
        self._group.append((t, g, a, u))
        self._ngroup += len(t)
        step = chunk_samples(self.rate_hz)
        while self._ngroup >= step:
            tt, gg, aa, uu = (np.concatenate([p[i] for p in self._group]) for i in range(4))
            for lane in self.lanes.values():
                lane.feed(tt[:step], gg[:step], aa[:step], uu[:step])
            self._group = [(tt[step:], gg[step:], aa[step:], uu[step:])]
            self._ngroup = len(tt) - step

    def finish(self):
        """Feed what is left (call once, after the link stopped)."""
        if self.samples < 2:
            return
        if self.lanes is None:
            self._start()
        if self._ngroup:
            tt, gg, aa, uu = (np.concatenate([p[i] for p in self._group]) for i in range(4))
            for lane in self.lanes.values():
                lane.feed(tt, gg, aa, uu)
            self._group, self._ngroup = [], 0
        for lane in self.lanes.values():
            lane.finish()
