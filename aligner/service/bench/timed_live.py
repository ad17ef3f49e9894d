"""The live aligner the ``live`` and ``memory`` sections run: arrival stamps and estimator
batches recorded from outside the service's code, by its observer hook."""

from __future__ import annotations

import time

import numpy as np

from ..live import LiveAligner, LiveObserver


class _Timing(LiveObserver):
    """What :class:`TimedLive` records: each HIGHRES_IMU sample's arrival stamp and the
    end and thread CPU of each session feed."""

    def __init__(self, live):
        self.live = live

    def message(self, t_arr, msg):
        if msg.get_type() == "HIGHRES_IMU":
            lv = self.live
            lv._bench_last_us = msg.time_usec
            if lv._bench_record:
                lv._bench_arrivals.append((msg.time_usec, t_arr))

    def frames(self, name, times, rec):
        if name == "HIGHRES_IMU":
            lv = self.live
            us = rec["time_usec"].tolist()
            lv._bench_last_us = us[-1]
            if lv._bench_record:
                lv._bench_arrivals.extend(zip(us, times))

    def fed(self, batch, doc, cpu_s):
        lv = self.live
        lv._bench_feed_cpu += cpu_s
        if len(batch):
            u1 = int(round(batch.t[-1] * 1e6))
            lv._bench_batches.append((int(round(batch.t[0] * 1e6)), u1, time.monotonic(), cpu_s))
            lv._bench_fed_us = u1


class TimedLive(LiveAligner):
    """A LiveAligner whose observer records each HIGHRES_IMU sample's arrival stamp (the
    link's ``time.monotonic()``) and when the ``Session.feed`` of each batch returned."""

    def __init__(self, *a, record_arrivals=True, **k):
        self._bench_record = record_arrivals  # off for long runs (the list would grow with the stream)
        self._bench_arrivals: list = []  # (time_usec, t_arrival)
        self._bench_batches: list = []  # (first time_usec, last time_usec, t_done, thread CPU s)
        self._bench_last_us = None  # the latest HIGHRES_IMU time_usec that arrived
        self._bench_fed_us = None  # ... and that the estimator has used
        self._bench_feed_cpu = 0.0  # thread CPU seconds inside Session.feed (the estimator thread)
        super().__init__(*a, observer=_Timing(self), **k)

    def latencies(self, warmup_s=1.0):
        """Arrival -> estimator latencies (s) of the fed samples after the warm-up,
        and how many arrived samples were never fed."""
        if not self._bench_arrivals:
            return np.zeros(0), 0
        a = np.array(self._bench_arrivals, dtype=float)
        order = np.argsort(a[:, 0], kind="stable")
        us, ta = a[order, 0], a[order, 1]
        done = np.full(len(us), np.nan)
        for u0, u1, td, _ in self._bench_batches:
            i0, i1 = np.searchsorted(us, [u0, u1 + 0.5])
            done[i0:i1] = np.where(np.isnan(done[i0:i1]), td, done[i0:i1])
        fed = np.isfinite(done)
        keep = fed & (ta >= ta.min() + warmup_s)
        return done[keep] - ta[keep], int((~fed).sum())
