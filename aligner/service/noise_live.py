"""``aligner noise --connect``: a live link's samples measured as they come.

:func:`record_live` runs a :class:`aligner.service.live.LiveAligner` (its link, stream choice
and request, watchdog and signals; no alignment) with :class:`_Recorder` as its observer,
which sends nothing but the heartbeat and the stream request, and keeps ``--duration``
seconds of the vehicle's clock. The samples are not kept: each profile's rest detector and
its :class:`aligner.noisestream.NoiseStream` (a :class:`~aligner.service.noise_lanes.Lane`,
fed by the recorder as a :class:`~aligner.service.noise_lanes.LaneFeed`) take them as
:func:`aligner.service.noise_input.rest_mask` takes a file's, so the figures are those of the
whole recording, and what is held does not grow with it. The result is a
:class:`~aligner.service.noise_lanes.MeasuredInput`.
"""

from __future__ import annotations

import asyncio
import math

import numpy as np

from ..errors import BadInputError, LinkError, NoDataError
from .live import LiveAligner, LiveObserver, RunOptions
from .noise_input import Progress
from .noise_lanes import LaneFeed, MeasuredInput

#: what the recorder of a live link sends: its heartbeat and the stream request
_RECORDER_SENDS = frozenset({"HEARTBEAT", "COMMAND_LONG", "REQUEST_DATA_STREAM"})


class _Recorder(LiveObserver, LaneFeed):
    """The observer of a :class:`~aligner.service.live.LiveAligner` that measures the chosen
    stream's samples (the LiveAligner's link, stream choice and request, its watchdog and
    signals; no alignment) until ``duration_s`` of the vehicle's clock have arrived. A
    reboot's samples follow the earlier ones after a gap (the clock restarts), so the
    measurement keeps them as a separate run. The samples go to a lane per profile in
    ``sensors`` (:class:`~aligner.service.noise_lanes.LaneFeed`)."""

    def __init__(self, duration_s, sensors: dict, on_progress=None):
        LaneFeed.__init__(self, sensors)
        self.duration_s = float(duration_s)
        self.on_progress = on_progress or (lambda s: None)
        self.live = None  # the LiveAligner, stopped once the duration is recorded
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
        self.take(np.array(t, dtype=float), np.array(g, dtype=float), np.array(a, dtype=float))
        self.span_s = self._before + float(t[-1]) - self._seg_first
        self.on_progress(min(self.span_s, self.duration_s))
        if self.span_s >= self.duration_s:
            self.live.stop("duration")
        return True

def record_live(url, duration_s, sensor, message=None, sysid=None, imu_rate_hz=100.0, timeout_s=5.0,
                send=True, progress: Progress | None = None, candidates: dict | None = None) -> MeasuredInput:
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
    return MeasuredInput(url, str(live.key), live.key.message, notes, rec.samples, rec.rate_hz,
                     rec.t_last - rec.t_first + 1.0 / rec.rate_hz, rec.lanes)
