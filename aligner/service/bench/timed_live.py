"""The live aligner the ``live`` and ``memory`` sections run: arrival stamps and estimator
batches recorded from outside the service's code."""

from __future__ import annotations

import time

import numpy as np

from ..live import LiveAligner


class TimedLive(LiveAligner):
    """A LiveAligner that records, from outside the service's code, each HIGHRES_IMU
    sample's arrival stamp (the link's ``time.monotonic()``) and when the
    ``Session.feed`` of each batch returned."""

    def __init__(self, *a, record_arrivals=True, **k):
        self._bench_record = record_arrivals  # off for long runs (the list would grow with the stream)
        self._bench_arrivals: list = []  # (time_usec, t_arrival)
        self._bench_batches: list = []  # (first time_usec, last time_usec, t_done, thread CPU s)
        self._bench_last_us = None  # the latest HIGHRES_IMU time_usec that arrived
        self._bench_fed_us = None  # ... and that the estimator has used
        self._bench_session = None
        self._bench_feed_cpu = 0.0  # thread CPU seconds inside Session.feed (the estimator thread)
        super().__init__(*a, **k)

    def _on_message(self, t_arr, msg):
        if msg.get_type() == "HIGHRES_IMU":
            self._bench_last_us = msg.time_usec
            if self._bench_record:
                self._bench_arrivals.append((msg.time_usec, t_arr))
        super()._on_message(t_arr, msg)

    def _on_frames(self, name, sysid, compid, times, rec, frames):
        # (a block that goes message by message is recorded in _on_message)
        done = super()._on_frames(name, sysid, compid, times, rec, frames)
        if done and name == "HIGHRES_IMU":
            us = rec["time_usec"].tolist()
            self._bench_last_us = us[-1]
            if self._bench_record:
                self._bench_arrivals.extend(zip(us, times))
        return done

    @property
    def session(self):
        return self._bench_session

    @session.setter
    def session(self, s):
        if s is not None:
            orig, rec = s.feed, self._bench_batches

            def feed(batch):
                c0 = time.thread_time()
                doc = orig(batch)
                cpu = time.thread_time() - c0
                self._bench_feed_cpu += cpu
                if len(batch):
                    u1 = int(round(batch.t[-1] * 1e6))
                    rec.append((int(round(batch.t[0] * 1e6)), u1, time.monotonic(), cpu))
                    self._bench_fed_us = u1
                return doc

            s.feed = feed
        self._bench_session = s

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
