"""``aligner noise --connect``: a live link's samples measured as they come.

:func:`record_live` runs a :class:`aligner.service.live.LiveAligner` (its link, stream choice
and request, watchdog and signals; no alignment) with :class:`_Recorder` as its observer,
which sends nothing but the heartbeat and the stream request, and keeps ``--duration``
seconds of the vehicle's clock. The samples are not kept: each profile's rest detector and
its :class:`aligner.noisestream.NoiseStream` (a :class:`_Lane`) take them as
:func:`aligner.service.noise_input.rest_mask` takes a file's, so the figures are those of the
whole recording, and what is held does not grow with it. The result is a :class:`LiveInput`.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass

import numpy as np

from ..errors import BadInputError, LinkError, NoDataError
from .live import LiveAligner, LiveObserver, RunOptions
from .noise_input import CHUNK_S, Progress, chunk_samples, rest_detector

#: what the recorder of a live link sends: its heartbeat and the stream request
_RECORDER_SENDS = frozenset({"HEARTBEAT", "COMMAND_LONG", "REQUEST_DATA_STREAM"})


class _Lane:
    """One profile's rest detector on a live stream and the measurement of what it calls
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

    def feed(self, t, g, a):
        self.det.feed(t, g, a)
        self.pending.append((t, g, a))
        self._flush(self.det.final_until)

    def finish(self):
        """The last samples: verdicts as they stand (the last, incomplete window's: not rest)."""
        self._flush(math.inf)

    def _flush(self, until: float):
        while self.pending:
            t, g, a = self.pending[0]
            k = int(np.searchsorted(t, until + 1e-9, side="right"))  # (rest_at's tolerance)
            if k == 0:
                break
            rest = self.det.rest_at(t[:k])
            self.stream.feed(t[:k], g[:k], a[:k], rest)
            self.rest_samples += int(rest.sum())
            if k < len(t):
                self.pending[0] = (t[k:], g[k:], a[k:])
                break
            self.pending.pop(0)
        if self.pending:
            self.det.forget_before(float(self.pending[0][0][0]))


@dataclass
class LiveInput:
    """What a live link gave, measured as it came (:class:`_Lane`, one per profile whose
    rest detector may be asked for): the attributes of :class:`~aligner.service.noise_input.NoiseInput` that the
    document needs, no samples."""

    source: str
    stream: str
    message: str
    notes: list
    samples: int
    rate_hz: float
    duration_s: float
    lanes: dict  # profile name -> _Lane


class _Recorder(LiveObserver):
    """The observer of a :class:`~aligner.service.live.LiveAligner` that measures the chosen
    stream's samples (the LiveAligner's link, stream choice and request, its watchdog and
    signals; no alignment) until ``duration_s`` of the vehicle's clock have arrived. A
    reboot's samples follow the earlier ones after a gap (the clock restarts), so the
    measurement keeps them as a separate run.

    The first :data:`CHUNK_S` s are kept to find the sample rate (their median step); from
    then on the samples go, :func:`chunk_samples` at a time as :func:`rest_mask` feeds them, to a
    :class:`_Lane` per profile in ``sensors``, and what is kept does not grow with the
    recording."""

    def __init__(self, duration_s, sensors: dict, on_progress=None):
        self.duration_s = float(duration_s)
        self.sensors = dict(sensors)
        self.on_progress = on_progress or (lambda s: None)
        self.live = None  # the LiveAligner, stopped once the duration is recorded
        self.lanes: dict | None = None  # name -> _Lane, once the rate is known
        self.rate_hz = float("nan")
        self.samples = 0
        self.t_first = self.t_last = None
        self._warm: list = []  # (t, gyro, accel) of the first CHUNK_S s
        self._group: list = []  # samples not yet fed to the lanes (fewer than a chunk)
        self._ngroup = 0
        self.span_s = 0.0  # s of the vehicle's clock recorded, over every boot
        self._before = 0.0  # ... before the latest reboot
        self._seg_first = None  # the first time since it
        self._offset = 0.0  # s added to the times after a reboot

    def reboot(self):
        if self.t_last is not None:
            self._offset = self.t_last + 1.0
            self._before = self.span_s
        self._seg_first = None
        return "the vehicle rebooted (its clock went back): the samples after it are a separate rest run"

    def batch(self, batch):
        if self.span_s >= self.duration_s:
            return True  # (recorded: the run is ending)
        t = batch.t + self._offset
        if self.t_last is not None and t[0] <= self.t_last:
            keep = t > self.t_last
            t, g, a = t[keep], batch.gyro[keep], batch.accel[keep]
        else:
            g, a = batch.gyro, batch.accel
        if not len(t):
            return True
        if self._seg_first is None:
            self._seg_first = float(t[0])
        self._take(np.array(t, dtype=float), np.array(g, dtype=float), np.array(a, dtype=float))
        self.span_s = self._before + float(t[-1]) - self._seg_first
        self.on_progress(min(self.span_s, self.duration_s))
        if self.span_s >= self.duration_s:
            self.live.stop("duration")
        return True

    def _take(self, t, g, a):
        self.samples += len(t)
        self.t_first = float(t[0]) if self.t_first is None else self.t_first
        self.t_last = float(t[-1])
        if self.lanes is not None:
            self._to_lanes(t, g, a)
            return
        self._warm.append((t, g, a))
        if self.t_last - self.t_first >= CHUNK_S:
            self._start()

    def _start(self):
        from ..noisestream import median_step

        self.rate_hz = 1.0 / median_step(np.concatenate([p[0] for p in self._warm]))
        self.lanes = {name: _Lane(s, self.rate_hz) for name, s in self.sensors.items()}
        warm, self._warm = self._warm, []
        for part in warm:
            self._to_lanes(*part)

    def _to_lanes(self, t, g, a):
        self._group.append((t, g, a))
        self._ngroup += len(t)
        step = chunk_samples(self.rate_hz)
        while self._ngroup >= step:
            tt, gg, aa = (np.concatenate([p[i] for p in self._group]) for i in range(3))
            for lane in self.lanes.values():
                lane.feed(tt[:step], gg[:step], aa[:step])
            self._group = [(tt[step:], gg[step:], aa[step:])]
            self._ngroup = len(tt) - step

    def finish(self):
        """Feed what is left (call once, after the link stopped)."""
        if self.samples < 2:
            return
        if self.lanes is None:
            self._start()
        if self._ngroup:
            tt, gg, aa = (np.concatenate([p[i] for p in self._group]) for i in range(3))
            for lane in self.lanes.values():
                lane.feed(tt, gg, aa)
            self._group, self._ngroup = [], 0
        for lane in self.lanes.values():
            lane.finish()


def record_live(url, duration_s, sensor, message=None, sysid=None, imu_rate_hz=100.0, timeout_s=5.0,
                send=True, progress: Progress | None = None, candidates: dict | None = None) -> LiveInput:
    """``duration_s`` of the vehicle's clock from a live link, measured as it comes.

    Parameters
    ----------
    sensor : the profile whose rest detector decides (and whose noise the link's stream request uses)
    candidates : name -> profile, the other rest detectors to run beside it (the closest
        profile's is asked for when it is another grade)

    Raises
    ------
    ConfigError : a malformed URL
    LinkError : no IMU data within ``timeout_s``
    """
    from drivers.links import parse_url

    parse_url(url)
    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise BadInputError(f"--duration must be a positive number of seconds, got {duration_s!r}")
    progress = progress or Progress(False)
    progress.enable(True)
    adv = progress.task(f"recording {url}", float(duration_s))
    opts = RunOptions(connect=url, message=message, sysid=sysid, imu_rate_hz=imu_rate_hz, timeout_s=timeout_s,
                      send=send, only_send=_RECORDER_SENDS)
    sensors = {s.name: s for s in (candidates or {}).values()}
    sensors[sensor.name] = sensor
    rec = _Recorder(duration_s, sensors, adv)
    live = rec.live = LiveAligner(opts, None, sensor, observer=rec)
    doc = asyncio.run(live.run())
    progress.enable(False)
    notes = list(live.warnings)
    if not rec.samples:
        status = doc.get("status")
        if live._stop_reason == "link_lost" or status == "link_lost":
            raise LinkError(live._lost_message())
        raise NoDataError(f"no IMU data arrived from {url}" + (f" (stopped by {live._stop_reason})"
                                                                if live._stop_reason else ""))
    if rec.samples < 2:
        raise NoDataError(f"{url}: {live.key} gave {rec.samples} sample, nothing to measure")
    if live._stop_reason != "duration":
        why = {"link_lost": "the link went silent"}.get(live._stop_reason, f"stopped by {live._stop_reason}")
        notes.append(f"{why} after {rec.span_s:.1f} of the {duration_s:g} s asked for: measured on what arrived")
    rec.finish()
    return LiveInput(url, str(live.key), live.key.message, notes, rec.samples, rec.rate_hz,
                     rec.t_last - rec.t_first + 1.0 / rec.rate_hz, rec.lanes)
