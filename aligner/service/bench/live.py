"""The ``live`` section: a LiveAligner on UDP loopback fed at 1 kHz by a sender in another
process, several at once (``vehicles``), and the floor under them: a bare reader that only
reads each datagram. The sender and the reader are the standard-library programs
``sender.py`` and ``floor.py`` beside this module, run as scripts in their own
interpreters."""

from __future__ import annotations

import asyncio
import json
import sys
import time
from pathlib import Path

from .host import cpu_s, free_port
from .inputs import frames_file
from .plan import Plan
from .report import fmt
from .stats import live_summary

#: the sender: frames from a frames file to UDP ports at a rate, one datagram per message
SENDER = Path(__file__).with_name("sender.py")
#: the bare reader of :func:`bench_live_floor`
FLOOR = Path(__file__).with_name("floor.py")


def bench_live_floor(frames_path: Path, rate_hz: float, duration_s: float) -> dict:
    """The bare reader (:data:`FLOOR`) against the same sender as the live run, three
    times: with the kernel's arrival stamps (its latency, and the CPU of a reader that
    stamps as the link does), with plain reads (the CPU alone), and with plain reads in
    rounds of :data:`FLOOR_ROUND_S` (fewer wakes, as late as the target allows)."""
    res = _floor_run(frames_path, rate_hz, duration_s, "stamp")
    plain = _floor_run(frames_path, rate_hz, duration_s, "plain")
    res["cpu_percent_unstamped"] = plain["cpu_percent"]
    res["read_unstamped"] = plain["read"]
    rounds = _floor_run(frames_path, rate_hz, duration_s, "plain", FLOOR_ROUND_S)
    res["cpu_percent_rounds"] = rounds["cpu_percent"]
    res["read_rounds"] = rounds["read"]
    res["round_s"] = FLOOR_ROUND_S
    res["rate_hz"], res["duration_s"] = rate_hz, duration_s
    res["method"] = ("a fresh interpreter (standard library only) that polls the socket and reads each datagram as it "
                     "arrives, and does nothing else: the CPU floor under a service that hands each sample on within "
                     "milliseconds (the live run's sender, same rate); cpu_percent with the kernel's arrival stamps "
                     "read (recvmsg, as the link reads, and what the latency is measured from), "
                     "cpu_percent_unstamped with plain reads (recv_into), cpu_percent_rounds with plain reads of "
                     "what gathered in rounds round_s apart")
    return res


#: s, the floor's third reader: plain reads in rounds this far apart, the longest that
#: could still meet a 2-ms p99 (a sample waits up to a round, then is decoded and used)
FLOOR_ROUND_S = 0.0015


def _floor_run(frames_path: Path, rate_hz: float, duration_s: float, mode: str, round_s: float = 0.0) -> dict:
    import subprocess

    port = free_port()
    child = subprocess.Popen([sys.executable, "-S", str(FLOOR), str(port), repr(duration_s + 20.0), mode,
                              repr(round_s)], stdout=subprocess.PIPE, text=True)
    try:
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("the bare reader did not start")
        sender = subprocess.run([sys.executable, "-S", str(SENDER), str(frames_path), str(port), repr(rate_hz),
                                 repr(duration_s)], capture_output=True, text=True, timeout=duration_s + 30.0)
        out, _ = child.communicate(timeout=30.0)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    res = json.loads(out.strip().splitlines()[-1])
    res["sent"] = json.loads(sender.stdout.strip().splitlines()[-1])["sent_per_port"]
    return res


async def _live_async(n, rate_hz, duration_s, coarse_s, frames_path, site, sensor, conv, estimate_every_s=None,
                      warmup_s=1.0):
    from ..live import RunOptions
    from ..session import SessionOptions
    from .timed_live import TimedLive

    ports = [free_port() for _ in range(n)]
    extra = {} if estimate_every_s is None else {"estimate_every_s": estimate_every_s}
    lives = [TimedLive(RunOptions(connect=f"udpin:127.0.0.1:{p}", imu_rate_hz=rate_hz, send=True, timeout_s=10.0,
                                  session=SessionOptions(coarse_s=coarse_s, early_stop=False), **extra), site, sensor, conv)
             for p in ports]
    tasks = [asyncio.create_task(lv.run()) for lv in lives]
    t_open = time.monotonic()
    while any(lv.link is None or not lv.link.is_open for lv in lives):
        if time.monotonic() - t_open > 10 or any(t.done() for t in tasks):
            raise RuntimeError("the live aligner did not open its link")
        await asyncio.sleep(0.01)
    c0, w0 = cpu_s(), time.monotonic()
    f0 = sum(lv._bench_feed_cpu for lv in lives)
    proc = await asyncio.create_subprocess_exec(sys.executable, str(SENDER), str(frames_path),
                                                ",".join(map(str, ports)), repr(rate_hz), repr(duration_s),
                                                stdout=asyncio.subprocess.PIPE)
    out, _ = await proc.communicate()
    sender = json.loads(out.decode().strip().splitlines()[-1])
    await asyncio.sleep(max(0.3, 2 * lives[0].opts.estimate_every_s + 0.1))  # the last batch into the estimator
    cpu, wall = cpu_s() - c0, time.monotonic() - w0
    feed_cpu = sum(lv._bench_feed_cpu for lv in lives) - f0
    per = []
    for lv in lives:
        lat, unfed = lv.latencies(warmup_s)
        per.append({"latencies": lat, "unfed": unfed, "arrived": len(lv._bench_arrivals), "dropped": lv._dropped(),
                    "rate_hz": lv.input_info.get("rate_hz"), "phase": lv.phase,
                    "estimate_every_s": lv.opts.estimate_every_s})
    for lv in lives:
        lv.stop("quit")
    await asyncio.gather(*tasks, return_exceptions=True)
    return {"per": per, "cpu_s": cpu, "feed_cpu_s": feed_cpu, "wall_s": wall, "sender": sender}


def bench_live(plan: Plan, tmp: Path, say=print) -> dict:
    from ..config import load_convergence

    conv = load_convergence("tactical")
    runs = {}
    todo = [("single", 1, 1000.0, plan.live_s, None),
            ("vehicles", plan.vehicles, plan.vehicles_rate_hz, plan.vehicles_s, None)]
    if plan.live_variant_s:
        # not the service's setting: how far the latency comes down with the estimator
        # handed samples every 2 ms instead of every 100 ms
        todo.append(("estimate_every_2ms", 1, 1000.0, plan.live_variant_s, 0.002))
    frames = {}
    for label, n, rate, dur, every in todo:
        if (rate, dur) not in frames:
            fp = tmp / f"frames_{len(frames)}.bin"
            frames[(rate, dur)] = (fp, frames_file(fp, rate, dur + 2.0))
        fp, fr = frames[(rate, dur)]
        res = asyncio.run(_live_async(n, rate, dur, plan.live_coarse_s, fp, fr["truth"].site,
                                      fr["scenario"].sensor_model(), conv, every, plan.live_warmup_s))
        runs[label] = s = live_summary(res, n, rate, dur)
        say(f"live {label}: {n} x {rate:g} Hz for {dur:g} s, estimator every {s['estimate_every_s']:g} s: latency p50 "
            f"{fmt(s['latency_ms_p50'], '.2f')} ms, p99 {fmt(s['latency_ms_p99'], '.2f')} ms, CPU "
            f"{s['cpu_percent']:.1f}% of a core ({s['cpu_percent_estimator']:.1f}% in Session.feed), "
            f"dropped {s['dropped']}, missing {s['missing']}")
    one, many = runs["single"], runs["vehicles"]
    keys = ("count", "rate_hz", "requested_rate_hz", "duration_s", "dropped", "missing", "sent", "cpu_percent",
            "cpu_percent_estimator", "latency_ms_p50", "latency_ms_p99")
    out = {
        "rate_hz": one["rate_hz"], "latency_ms_p50": one["latency_ms_p50"], "latency_ms_p99": one["latency_ms_p99"],
        "latency_ms_max": one["latency_ms_max"], "cpu_percent": one["cpu_percent"],
        "cpu_percent_estimator": one["cpu_percent_estimator"], "dropped": one["dropped"],
        "missing": one["missing"], "duration_s": one["duration_s"], "estimate_every_s": one["estimate_every_s"],
        "latency_samples": one["latency_samples"],
        "vehicles": {k: many[k] for k in keys},
        "method": "LiveAligner on udpin loopback (send on); sender: a subprocess, one datagram per HIGHRES_IMU at the "
                  "rate (1-Hz HEARTBEAT among them); latency = Session.feed return - link arrival stamp (the kernel's "
                  f"receive time of the datagram, SO_TIMESTAMPNS), the first {plan.live_warmup_s:g} s left out; "
                  "CPU = this process's "
                  "user+system time / wall time (the sender is another process); "
                  "cpu_percent_estimator = thread CPU inside Session.feed",
    }
    if plan.live_floor_s:
        fp = frames[(1000.0, plan.live_s)][0]
        if plan.live_floor_s > plan.live_s + 2.0:
            fp = tmp / "frames_floor.bin"
            frames_file(fp, 1000.0, plan.live_floor_s + 2.0)
        out["floor"] = fl = bench_live_floor(fp, 1000.0, plan.live_floor_s)
        say(f"live floor: a bare Python reader of each datagram at 1 kHz ({fl['read']} read in "
            f"{fl['wall_s']:.1f} s): latency p50 {fmt(fl['latency_ms_p50'], '.3f')} ms, p99 "
            f"{fmt(fl['latency_ms_p99'], '.3f')} ms, CPU {fmt(fl['cpu_percent'], '.1f')}% of a core "
            f"({fmt(fl['cpu_percent_unstamped'], '.1f')}% without the arrival stamps, "
            f"{fmt(fl['cpu_percent_rounds'], '.1f')}% reading in {1e3 * fl['round_s']:g}-ms rounds) before any "
            f"decoding or estimating")
    if "estimate_every_2ms" in runs:
        v = runs["estimate_every_2ms"]
        out["variants"] = {"estimate_every_s=0.002": {k: v[k] for k in ("duration_s", "latency_ms_p50", "latency_ms_p99",
                                                                         "latency_ms_max", "cpu_percent",
                                                                         "cpu_percent_estimator", "dropped", "missing")}}
    return out
