"""``aligner bench``: speed and accuracy, measured and saved.

Sections (each timed in this process, on this machine, in the same run):

``core``
    The estimation core alone: :func:`aligner.fine.align` fed in 1-s batches
    (``chunk_s=1``, as the live service feeds it), ``finalize`` included, on
    ``self-tactical`` simulated at 1 kHz with the filter at 10 Hz; the time of the align
    call only (not the simulation), best of a few repeats.
``replay``
    A HIGHRES_IMU tlog (:func:`sim.tlog.write_tlog`, 1 kHz) decoded by pymavlink alone
    (``MAVLink.parse_buffer`` over the file's frames in 64 KiB chunks, the faster of
    pymavlink's two paths; ``mavutil.mavlink_connection(...).recv_match`` is timed too,
    for reference) and aligned end to end by :func:`aligner.service.replay.replay`
    (``early_stop=False``), all messages of the file counted.
``live``
    A :class:`~aligner.service.live.LiveAligner` on ``udpin`` loopback fed HIGHRES_IMU at
    1 kHz, one datagram per message, by a sender in a subprocess (so the CPU of this
    process is the aligner's). Latency: from the link's arrival stamp of a datagram
    (``time.monotonic()`` in ``MavLink._feed``) to the return of the ``Session.feed`` call
    of the batch holding it, recorded from outside by :class:`_TimedLive`. The first
    second (the stream choice waits 0.5 s) is left out. ``vehicles``: several
    LiveAligners in this process at once, each on its own port, with their drops.
``memory``
    Resident size (``VmRSS``) of this process running a LiveAligner over the emulated
    vehicle (:mod:`sim.vehicle`, in a subprocess) faster than real time, filtering the
    whole stream (no early stop).
``accuracy``
    Both methods on the scenarios of ``config/scenarios``, biases drawn from the sensor
    prior for each seed and a reference attitude's error from its stated sigma (so that
    NEES tests the filter, not the prior; gravity given as
    measured: tests/aligner/test_consistency.py), streamed in 1-s batches: the runs, limits,
    error draws and NEES of :mod:`sim.accuracy`, which the accuracy tests share.
    ``rms_over_limit`` per state = RMS error over seeds / RMS of the limit of method.md
    section 9: biases ``VRW/sqrt(T)``, ``ARW/sqrt(T)``; tilt ``VRW/(g sqrt(T))`` and,
    while the horizontal accelerometer biases are unobservable (one orientation),
    root-sum-square with the single-position error ``Da_h/g``; gyrocompass heading
    ``ARW/(W cos L sqrt(T))`` and, in one orientation, root-sum-square with
    ``Dg_E/(W cos L) - tan L Da_E/g`` (tests/aligner/_runs.py), and for the biases the
    same attitude error carried into the body axes (``-C^T [g x] eps``, ``C^T [w_ie x]
    eps``: what leaks into the flagged-observable axes at a tilt; a compass heading
    carries the tilt's share, a reference attitude its drawn error); ``T`` the
    scenario's duration; white noise with the quantization in (``LSB^2/12``); across a
    turn, the Cramer-Rao bound of eq. 23 over the true rest segments with the gyro noise
    through each motion (:func:`sim.accuracy.orientations_bound`); null where section 9 gives no
    limit (an unobservable bias, a magnetic or reference heading).
    ``rms_over_noise_limit``: the same against the noise terms alone; ``rms_over_sigma``: RMS of error / reported sigma per state; ``seeds_beyond_10_sigma``.
    ``nees``: mean over seeds of ``e^T P^-1 e`` over the states the report flags
    observable, with the 95% chi-square interval of that mean.
    ``converge_s``: median over seeds of the first time (from the first sample) the
    streamed heading sigma is within 2x of its final value (the end of the data when only
    the final second pass gets there).

``--quick`` is a smoke run of a few seconds (the test suite runs it; no timing is
asserted anywhere).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import platform
import resource
import socket
import statistics
import struct
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .config import shipped_dir

SCHEMA = "aligner.bench/1"
METHODS = ("proposed", "conventional")
ROOT = Path(__file__).resolve().parents[2]
TARGETS = {
    "core_proposed_samples_per_s": 1_000_000,
    "core_conventional_samples_per_s": 500_000,
    "replay_over_decode": 0.80,
    "live_latency_ms_p99": 2.0,
    "live_cpu_percent": 5.0,
    "vehicles": 10,
    "vehicles_rate_hz": 400.0,
    "memory_growth_mb": 5.0,
    "rms_over_limit": 1.2,
}
STATES = ("eps_n", "eps_e", "eps_d", "accel_x", "accel_y", "accel_z", "gyro_x", "gyro_y", "gyro_z")


@dataclass(frozen=True)
class Plan:
    """How much of each section to run (``quick`` or ``full``)."""

    name: str
    core_s: float  # s of 1-kHz data for the core
    core_repeats: int
    replay_s: float  # s of 1-kHz tlog
    replay_coarse_s: float
    live_s: float  # s of 1-kHz streaming
    live_coarse_s: float
    live_variant_s: float  # s of the 2-ms-estimator variant (0: not run)
    vehicles: int
    vehicles_rate_hz: float
    vehicles_s: float
    memory_emulated_s: float
    memory_speed: float
    memory_start_s: float  # vehicle s after which the "start" RSS is read (warm-up done)
    scenarios: tuple | None  # None: all of config/scenarios
    seeds: int
    accuracy_duration_s: float | None  # None: the scenario's
    paper: bool
    workers: int
    soak_emulated_s: float = 3600.0  # vehicle s of the soak (daemon, turns every soak_period_s, faults on)
    soak_speed: float = 50.0
    soak_period_s: float = 300.0
    soak_fine_s: float = 90.0  # fine alignment per rest (the daemon's --fine-s)
    soak_pause_after_s: float = 40.0  # the 3-s pause, this far into the second rest
    profile: bool = False  # profile the core (cProfile) and keep its top functions
    live_warmup_s: float = 1.0  # s at the start of each live run left out of the latencies
    live_floor_s: float = 10.0  # s of the bare reader at 1 kHz (bench_live_floor)


def plan_for(quick: bool, seeds: int | None = None) -> Plan:
    if quick:
        # a smoke run: every section once, each as short as still exercises it (two rests
        # of the soak with 30-s fine alignments, 90 vehicle s of memory)
        return Plan("quick", core_s=45.0, core_repeats=1, replay_s=5.0, replay_coarse_s=2.0, live_s=0.8,
                    live_coarse_s=0.5, live_variant_s=0.0, vehicles=2, vehicles_rate_hz=100.0, vehicles_s=0.8, memory_emulated_s=90.0,
                    memory_speed=60.0, memory_start_s=30.0, scenarios=("self-tactical",), seeds=seeds or 2,
                    accuracy_duration_s=60.0, paper=False, workers=1, soak_emulated_s=200.0, soak_speed=60.0,
                    soak_period_s=100.0, soak_fine_s=30.0, soak_pause_after_s=10.0,
                    live_warmup_s=0.3, live_floor_s=0.3)
    return Plan("full", core_s=300.0, core_repeats=3, replay_s=120.0, replay_coarse_s=30.0, live_s=30.0,
                live_coarse_s=5.0, live_variant_s=10.0, vehicles=10, vehicles_rate_hz=400.0, vehicles_s=30.0, memory_emulated_s=3600.0,
                memory_speed=50.0, memory_start_s=120.0, scenarios=None, seeds=seeds or 50,
                accuracy_duration_s=None, paper=True, workers=max(1, os.cpu_count() or 1),
                profile=True)


# --------------------------------------------------------------------------- helpers


def _child_env() -> dict:
    """The environment for a child interpreter that imports this checkout."""
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


async def _link_open(live, task) -> None:
    """Wait until a LiveAligner's link is open (a UDP listener is then bound)."""
    while live.link is None or live.link._transport is None:
        if task.done():
            raise RuntimeError("the live aligner did not open its link")
        await asyncio.sleep(0.01)


def _rss_mb() -> float:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) / 1024.0  # (peak, where /proc is missing)


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _r(x, nd=4):
    """JSON-able, rounded, None for NaN/inf."""
    if x is None:
        return None
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    x = float(x)
    if not math.isfinite(x):
        return None
    if x == 0:
        return 0.0
    return round(x, max(nd, nd - int(math.floor(math.log10(abs(x)))) - 1) if abs(x) < 1 else nd)


def _clean(o):
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items() if not str(k).startswith("_")}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (float, np.floating, np.integer, np.bool_)):
        return _r(o, 6) if isinstance(o, (float, np.floating)) else _r(o)
    return o


def machine_info() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    import pymavlink

    from .. import __version__

    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__,
            "pymavlink": getattr(pymavlink, "__version__", None), "platform": platform.platform(),
            "aligner": __version__}


def _scenario_1khz(duration_s: float, rate_hz: float = 1000.0):
    from sim.scenario import load_scenario

    return replace(load_scenario("self-tactical"), rate_hz=float(rate_hz), duration_s=float(duration_s))


# --------------------------------------------------------------------------- core


def bench_core(plan: Plan, say=print) -> dict:
    from ..fine import AlignConfig, Aiding, align
    from sim.scenario import simulate

    sc = _scenario_1khz(plan.core_s)
    r = simulate(sc, 0)
    n = len(r.imu)
    site, sensor, aid = r.truth.site, sc.sensor_model(), Aiding(zupt=True, position=True)
    out = {}
    rate = AlignConfig().filter_rate_hz  # the product's filter rate

    def timed(cfg, repeats):  # the best of the repeats, in 1-s batches
        best, cpu_ratio = math.inf, None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for _ in range(repeats):
                c0, t0 = _cpu_s(), time.perf_counter()
                est = align(r.imu, site, sensor, cfg, aid, chunk_s=1.0)
                dt = time.perf_counter() - t0
                if dt < best:
                    best, cpu_ratio = dt, (_cpu_s() - c0) / dt
        return best, cpu_ratio, est

    for method in METHODS:
        cfg = AlignConfig(method=method, filter_rate_hz=rate)
        best, cpu_ratio, est = timed(cfg, plan.core_repeats)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            align(r.imu, site, sensor, cfg, aid)
            whole = time.perf_counter() - t0
        out[method] = {"samples_per_s": n / best, "imu_rate_hz": sc.rate_hz, "filter_rate_hz": cfg.filter_rate_hz,
                       "samples": n, "seconds": best, "repeats": plan.core_repeats,
                       "samples_per_s_one_call": n / whole, "cpu_per_wall": cpu_ratio,
                       "heading_source": est.heading_source}
        if rate != 10.0:
            # the earlier default, for comparison with figures measured at it
            b10, _, _ = timed(AlignConfig(method=method, filter_rate_hz=10.0), plan.core_repeats)
            out[method]["samples_per_s_filter_10hz"] = n / b10
        if plan.profile:
            out[method]["profile"] = _profile(lambda: align(r.imu, site, sensor, cfg, aid, chunk_s=1.0))
        at10 = out[method].get("samples_per_s_filter_10hz")
        say(f"core {method}: {n / best:,.0f} samples/s ({n} samples at {sc.rate_hz:g} Hz, filter {rate:g} Hz, "
            f"1-s batches; {n / whole:,.0f}/s in one call" + (f"; {at10:,.0f}/s with a 10 Hz filter" if at10 else "") + ")")
    return {"scenario": "self-tactical", "feed": "aligner.fine.align(chunk_s=1.0), finalize included", **out}


def _profile(fn, top=10) -> dict:
    """cProfile of one call: the functions with the most own time, and the share of the
    filter steps (``Aligner._run``) and of the Kalman corrections."""
    import cProfile
    import pstats

    pr = cProfile.Profile()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pr.enable()
        fn()
        pr.disable()
    st = pstats.Stats(pr)
    total = st.total_tt
    rows = []
    cum = {}
    for (file, line, func), (cc, nc, tt, ct, _) in st.stats.items():
        name = f"{Path(file).name}:{line}({func})" if line else func
        rows.append((tt, ct, nc, name))
        cum[func] = max(cum.get(func, 0.0), ct)
    rows.sort(reverse=True)
    return {"total_s_profiled": total,
            "top_own_time": [{"function": nm, "calls": nc, "own_s": tt, "cum_s": ct, "own_share": tt / total}
                             for tt, ct, nc, nm in rows[:top]],
            "share_fine_filter_steps": cum.get("_run", 0.0) / total, "share_kalman_correct": cum.get("correct", 0.0) / total,
            "share_preintegrate": cum.get("preintegrate", 0.0) / total, "share_coarse": cum.get("_do_coarse", 0.0) / total}


# --------------------------------------------------------------------------- tlog frames


def _split_tlog(data: bytes):
    """A tlog's records -> [(msgid, frame bytes)] (the 8-byte timestamps dropped)."""
    from drivers.tlogscan import walk_records

    w = walk_records(data)
    if w is None:
        raise ValueError("not a clean MAVLink telemetry log")
    return [(int(m), data[a:a + n]) for a, m, n in zip(*(x.tolist() for x in w))]


def _frames_file(path: Path, rate_hz: float, duration_s: float, seed: int = 3) -> dict:
    """Simulated HIGHRES_IMU (and 1-Hz HEARTBEAT) frames for the sender: records of
    kind (1 IMU, 0 other), uint16 length, frame."""
    from sim.scenario import simulate
    from sim.tlog import write_tlog

    sc = _scenario_1khz(duration_s, rate_hz)
    r = simulate(sc, seed)
    tl = path.with_suffix(".tlog")
    write_tlog(tl, r.imu, "HIGHRES_IMU")
    frames = _split_tlog(tl.read_bytes())
    tl.unlink()
    path.write_bytes(b"".join(struct.pack("<BH", 1 if mid == 105 else 0, len(f)) + f for mid, f in frames))
    return {"scenario": sc, "truth": r.truth, "imu": sum(1 for mid, _ in frames if mid == 105)}


# --------------------------------------------------------------------------- replay


def bench_replay(plan: Plan, tmp: Path, say=print) -> dict:
    from drivers.links import mavlink2
    from sim.scenario import simulate
    from sim.tlog import write_tlog

    from .replay import ReplayOptions, replay

    sc = _scenario_1khz(plan.replay_s)
    r = simulate(sc, 1)
    path = tmp / "bench.tlog"
    write_tlog(path, r.imu, "HIGHRES_IMU")
    raw = path.read_bytes()
    frames = _split_tlog(raw)
    stream = b"".join(f for _, f in frames)
    n_msgs = len(frames)

    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    got = 0
    t0 = time.perf_counter()
    for i in range(0, len(stream), 65536):
        for m in mav.parse_buffer(stream[i:i + 65536]) or ():
            if m.get_type() != "BAD_DATA":
                got += 1
    dt_decode = time.perf_counter() - t0

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), robust_parsing=True, notimestamps=False)
    got2 = 0
    t0 = time.perf_counter()
    while conn.recv_match() is not None:
        got2 += 1
    dt_recv = time.perf_counter() - t0
    conn.close()

    opts = ReplayOptions(early_stop=False, coarse_s=plan.replay_coarse_s)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        doc = replay(path, r.truth.site, sc.sensor_model(), opts)
        dt_replay = time.perf_counter() - t0
    out = {
        "file": {"messages": n_msgs, "highres_imu": len(r.imu), "rate_hz": sc.rate_hz, "duration_s": sc.duration_s,
                 "bytes": len(raw)},
        "msgs_per_s": n_msgs / dt_replay,
        "decode_only_msgs_per_s": got / dt_decode,
        "decode_only_method": "pymavlink MAVLink.parse_buffer over the file's frames (timestamps stripped before "
                              "timing), 64 KiB chunks, robust parsing",
        "decode_recv_match_msgs_per_s": got2 / dt_recv,
        "replay_over_decode": (n_msgs / dt_replay) / (got / dt_decode),
        "seconds": {"decode": dt_decode, "recv_match": dt_recv, "replay": dt_replay},
        "status": doc.get("status"),
        "early_stop": False,
        "coarse_s": plan.replay_coarse_s,
    }
    say(f"replay: {out['msgs_per_s']:,.0f} msgs/s end to end; pymavlink parse_buffer {out['decode_only_msgs_per_s']:,.0f}"
        f"/s, recv_match {out['decode_recv_match_msgs_per_s']:,.0f}/s ({n_msgs} messages, status {doc.get('status')})")
    return out


# --------------------------------------------------------------------------- live


_SENDER = r"""
import json, socket, struct, sys, time
path, ports, rate, duration = sys.argv[1], [int(p) for p in sys.argv[2].split(",")], float(sys.argv[3]), float(sys.argv[4])
blob = open(path, "rb").read()
frames, i = [], 0
while i < len(blob):
    kind, n = struct.unpack_from("<BH", blob, i)
    frames.append((kind == 1, blob[i + 3:i + 3 + n]))
    i += 3 + n
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
dests = [("127.0.0.1", p) for p in ports]
period = 1.0 / rate
sent = k = 0
late = 0.0
t0 = time.perf_counter() + 0.02
for imu, buf in frames:
    if imu:
        if k * period >= duration:
            break
        due = t0 + k * period
        d = due - time.perf_counter()
        if d > 0:
            time.sleep(d)
        else:
            late = max(late, -d)
        k += 1
    for a in dests:
        try:
            s.sendto(buf, a)
        except OSError:
            pass
    sent += imu
print(json.dumps({"sent_per_port": sent, "ports": len(ports), "wall_s": time.perf_counter() - t0, "max_late_s": late}))
"""


#: the least a Python reader pays for the live latency target: a fresh interpreter with
#: nothing but the standard library that waits (``poll``) for the datagrams and reads them
#: (mode "stamp": with the kernel's arrival stamp, as the link's reader does; "plain":
#: without; ``round_s`` > 0: what gathered, once a round) and does nothing else with them
#: (no decoding, no estimator). Its latency is the reader's alone; its CPU is the floor
#: under any service that hands each sample on within the target. It ends 0.2 s after the
#: sender stops, or at the deadline.
_FLOOR = r"""
import json, resource, select, socket, struct, sys, time
port, deadline_s, mode, round_s = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3], float(sys.argv[4])
stamp = mode == "stamp"
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
if stamp:
    s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
s.bind(("127.0.0.1", port))
s.settimeout(0.0)
ts = struct.Struct("@qq")
buf = bytearray(2048)
view = memoryview(buf)
anc = socket.CMSG_SPACE(ts.size)
p = select.poll()
p.register(s.fileno(), select.POLLIN)
print("ready", flush=True)
lat, n, t_first, c_first, t_last, c_last = [], 0, None, None, None, None
end = time.monotonic() + deadline_s
while time.monotonic() < end:
    if round_s and n:
        time.sleep(round_s)  # rounds: what gathered meanwhile is read at once
    if not p.poll(100):
        if t_last is not None and time.monotonic() - t_last > 0.2:
            break  # the sender has stopped
        continue
    try:
        while True:
            if stamp:
                k, ancdata, _, _ = s.recvmsg_into([view], anc)
                now = time.monotonic()
                off = now - time.time()
                for level, kind, data in ancdata:
                    if kind == SO_TIMESTAMPNS and len(data) >= ts.size:
                        sec, nsec = ts.unpack_from(data)
                        lat.append(now - min(now, sec + nsec * 1e-9 + off))
            else:
                s.recv_into(buf)
                now = time.monotonic()
            n += 1
            if t_first is None:
                r = resource.getrusage(resource.RUSAGE_SELF)
                t_first, c_first = now, r.ru_utime + r.ru_stime
            t_last = now
    except BlockingIOError:
        pass
r = resource.getrusage(resource.RUSAGE_SELF)
c_last = r.ru_utime + r.ru_stime
lat.sort()
q = lambda f: 1e3 * lat[min(len(lat) - 1, int(f * len(lat)))] if lat else None
wall = (t_last - t_first) if n > 1 else 0.0
print(json.dumps({"read": n, "wall_s": wall, "cpu_percent": 100.0 * (c_last - c_first) / wall if wall > 0 else None,
                  "latency_ms_p50": q(0.5), "latency_ms_p99": q(0.99)}))
"""


def bench_live_floor(frames_path: Path, rate_hz: float, duration_s: float) -> dict:
    """The bare reader (:data:`_FLOOR`) against the same sender as the live run, three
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

    port = _free_port()
    child = subprocess.Popen([sys.executable, "-S", "-c", _FLOOR, str(port), repr(duration_s + 20.0), mode,
                              repr(round_s)], stdout=subprocess.PIPE, text=True)
    try:
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("the bare reader did not start")
        sender = subprocess.run([sys.executable, "-S", "-c", _SENDER, str(frames_path), str(port), repr(rate_hz),
                                 repr(duration_s)], capture_output=True, text=True, timeout=duration_s + 30.0)
        out, _ = child.communicate(timeout=30.0)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    res = json.loads(out.strip().splitlines()[-1])
    res["sent"] = json.loads(sender.stdout.strip().splitlines()[-1])["sent_per_port"]
    return res


def _timed_live_class():
    from .live import LiveAligner

    class _TimedLive(LiveAligner):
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

    return _TimedLive


async def _live_async(n, rate_hz, duration_s, coarse_s, frames_path, site, sensor, conv, estimate_every_s=None,
                      warmup_s=1.0):
    from .live import RunOptions
    from .session import SessionOptions

    cls = _timed_live_class()
    ports = [_free_port() for _ in range(n)]
    extra = {} if estimate_every_s is None else {"estimate_every_s": estimate_every_s}
    lives = [cls(RunOptions(connect=f"udpin:127.0.0.1:{p}", imu_rate_hz=rate_hz, send=True, timeout_s=10.0,
                            session=SessionOptions(coarse_s=coarse_s, early_stop=False), **extra), site, sensor, conv)
             for p in ports]
    tasks = [asyncio.create_task(lv.run()) for lv in lives]
    t_open = time.monotonic()
    while any(lv.link is None or lv.link._transport is None for lv in lives):
        if time.monotonic() - t_open > 10 or any(t.done() for t in tasks):
            raise RuntimeError("the live aligner did not open its link")
        await asyncio.sleep(0.01)
    c0, w0 = _cpu_s(), time.monotonic()
    f0 = sum(lv._bench_feed_cpu for lv in lives)
    proc = await asyncio.create_subprocess_exec(sys.executable, "-c", _SENDER, str(frames_path),
                                                ",".join(map(str, ports)), repr(rate_hz), repr(duration_s),
                                                stdout=asyncio.subprocess.PIPE)
    out, _ = await proc.communicate()
    sender = json.loads(out.decode().strip().splitlines()[-1])
    await asyncio.sleep(max(0.3, 2 * lives[0].opts.estimate_every_s + 0.1))  # the last batch into the estimator
    cpu, wall = _cpu_s() - c0, time.monotonic() - w0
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


def _live_summary(res, n, rate_hz, duration_s):
    lat = np.concatenate([p["latencies"] for p in res["per"]]) * 1e3
    sent = res["sender"]["sent_per_port"]
    rates = [p["rate_hz"] for p in res["per"] if p["rate_hz"]]
    return {
        "count": n,
        "rate_hz": float(np.mean(rates)) if rates else None,
        "requested_rate_hz": rate_hz,
        "duration_s": duration_s,
        "latency_ms_p50": float(np.percentile(lat, 50)) if len(lat) else None,
        "latency_ms_p99": float(np.percentile(lat, 99)) if len(lat) else None,
        "latency_ms_max": float(lat.max()) if len(lat) else None,
        "latency_samples": int(len(lat)),
        "cpu_percent": 100.0 * res["cpu_s"] / res["wall_s"],
        "cpu_percent_estimator": 100.0 * res["feed_cpu_s"] / res["wall_s"],
        "dropped": int(sum(p["dropped"] for p in res["per"])),
        "missing": int(sum(max(0, sent - p["arrived"]) for p in res["per"])),
        "sent": int(sent * n),
        "unfed": int(sum(p["unfed"] for p in res["per"])),
        "phase_at_end": sorted({p["phase"] for p in res["per"]}),
        "estimate_every_s": res["per"][0]["estimate_every_s"],
        "sender_max_late_ms": 1e3 * res["sender"]["max_late_s"],
    }


def bench_live(plan: Plan, tmp: Path, say=print) -> dict:
    from .config import load_convergence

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
            frames[(rate, dur)] = (fp, _frames_file(fp, rate, dur + 2.0))
        fp, fr = frames[(rate, dur)]
        res = asyncio.run(_live_async(n, rate, dur, plan.live_coarse_s, fp, fr["truth"].site,
                                      fr["scenario"].sensor_model(), conv, every, plan.live_warmup_s))
        runs[label] = s = _live_summary(res, n, rate, dur)
        say(f"live {label}: {n} x {rate:g} Hz for {dur:g} s, estimator every {s['estimate_every_s']:g} s: latency p50 "
            f"{_fmt(s['latency_ms_p50'], '.2f')} ms, p99 {_fmt(s['latency_ms_p99'], '.2f')} ms, CPU "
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
            _frames_file(fp, 1000.0, plan.live_floor_s + 2.0)
        out["floor"] = fl = bench_live_floor(fp, 1000.0, plan.live_floor_s)
        say(f"live floor: a bare Python reader of each datagram at 1 kHz ({fl['read']} read in "
            f"{fl['wall_s']:.1f} s): latency p50 {_fmt(fl['latency_ms_p50'], '.3f')} ms, p99 "
            f"{_fmt(fl['latency_ms_p99'], '.3f')} ms, CPU {_fmt(fl['cpu_percent'], '.1f')}% of a core "
            f"({_fmt(fl['cpu_percent_unstamped'], '.1f')}% without the arrival stamps, "
            f"{_fmt(fl['cpu_percent_rounds'], '.1f')}% reading in {1e3 * fl['round_s']:g}-ms rounds) before any "
            f"decoding or estimating")
    if "estimate_every_2ms" in runs:
        v = runs["estimate_every_2ms"]
        out["variants"] = {"estimate_every_s=0.002": {k: v[k] for k in ("duration_s", "latency_ms_p50", "latency_ms_p99",
                                                                         "latency_ms_max", "cpu_percent",
                                                                         "cpu_percent_estimator", "dropped", "missing")}}
    return out


# --------------------------------------------------------------------------- memory


async def _memory_async(plan: Plan, site, sensor, conv):
    from .live import RunOptions
    from .session import SessionOptions

    port = _free_port()
    dur = plan.memory_emulated_s
    live = _timed_live_class()(RunOptions(connect=f"udpin:127.0.0.1:{port}", imu_rate_hz=100.0, send=True,
                                          timeout_s=max(10.0, 120.0 / plan.memory_speed),
                                          session=SessionOptions(early_stop=False, fine_s=2 * dur)),
                               site, sensor, conv, record_arrivals=False)
    task = asyncio.create_task(live.run())
    await _link_open(live, task)
    rss_before = _rss_mb()
    env = _child_env()
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "sim.vehicle", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", "self-tactical",
        "--speed", repr(plan.memory_speed), "--duration-s", repr(dur), "--flavor", "ardupilot", "--message",
        "HIGHRES_IMU", cwd=str(ROOT), env=env, stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.PIPE)
    series = []
    w0 = time.monotonic()

    def sample():
        fed = (live._bench_fed_us or 0) * 1e-6
        arrived = (live._bench_last_us or 0) * 1e-6
        series.append((time.monotonic() - w0, fed, arrived, _rss_mb()))

    while True:
        try:
            await asyncio.wait_for(proc.wait(), 0.5)
            break
        except asyncio.TimeoutError:
            pass
        if task.done():
            break
        sample()
    t_end = time.monotonic()
    lag_at_end = ((live._bench_last_us or 0) - (live._bench_fed_us or 0)) * 1e-6
    while (time.monotonic() - t_end < 120.0 and not task.done() and live._bench_last_us is not None
           and (live._bench_fed_us or 0) < live._bench_last_us - 1.5e6):
        await asyncio.sleep(0.25)  # the estimator catches up with what arrived
    await asyncio.sleep(0.3)
    sample()
    dropped = live._dropped()
    if proc.returncode is None:
        proc.terminate()
    await proc.wait()
    err = (await proc.stderr.read()).decode(errors="replace").strip()
    batches = live._bench_batches
    live.stop("quit")
    await asyncio.gather(task, return_exceptions=True)
    batches = [b for b in batches if b[0] * 1e-6 >= plan.memory_start_s]  # fine alignment, warmed up
    k = max(1, len(batches) // 10)
    feed_ms = [1e3 * sum(b[3] for b in part) / max(sum(b[1] - b[0] for b in part) * 1e-6, 1e-9)
               for part in (batches[:k], batches[-k:])] if batches else [None, None]
    return {"series": series, "rss_before": rss_before, "dropped": dropped, "samples": live.input_info["samples"],
            "vehicle_rc": proc.returncode, "vehicle_stderr": err[-500:], "phase": live.phase,
            "lag_at_vehicle_end_s": lag_at_end, "catch_up_s": time.monotonic() - t_end,
            "feed_cpu_ms_per_vehicle_s": feed_ms}


def memory_child(quick: bool) -> None:
    """The memory run in this (fresh) interpreter; prints its raw result as JSON."""
    from sim.scenario import load_scenario

    from .config import load_convergence

    plan = plan_for(quick)
    sc = load_scenario("self-tactical")
    res = asyncio.run(_memory_async(plan, sc.site.site, sc.sensor_model(), load_convergence("tactical")))
    print(json.dumps(res))


def bench_memory(plan: Plan, say=print) -> dict:
    """In a fresh interpreter, so that nothing the other sections allocated is counted
    (or reused) there."""
    import subprocess

    env = _child_env()
    code = f"from aligner.service.bench import memory_child; memory_child({plan.name == 'quick'})"
    pr = subprocess.run([sys.executable, "-c", code], cwd=str(ROOT), env=env, capture_output=True, text=True,
                        timeout=max(120.0, 4 * plan.memory_emulated_s / plan.memory_speed + 60.0))
    if pr.returncode != 0:
        raise RuntimeError(f"the memory run failed: {pr.stderr.strip()[-800:]}")
    res = json.loads(pr.stdout.strip().splitlines()[-1])
    s = res["series"]  # (wall s, fed vehicle s, arrived vehicle s, RSS MB)
    t0 = 0.0  # vehicle time since boot
    start = next((x for x in s if x[1] - t0 >= plan.memory_start_s), s[0] if s else (0, 0, 0, math.nan))
    end = s[-1] if s else (0, 0, 0, math.nan)
    fm = res["feed_cpu_ms_per_vehicle_s"]
    out = {
        "rss_mb_start": start[3],
        "rss_mb_end": end[3],
        "rss_mb_growth": end[3] - start[3],
        "rss_mb_before": res["rss_before"],
        "rss_mb_max": max(x[3] for x in s) if s else None,
        "emulated_hours": (end[1] - t0) / 3600.0,
        "emulated_s": end[1] - t0,
        "start_at_vehicle_s": start[1] - t0,
        "speed": plan.memory_speed,
        "imu_rate_hz": 100.0,
        "samples": res["samples"],
        "dropped": res["dropped"],
        "wall_s": end[0],
        "lag_at_vehicle_end_s": res["lag_at_vehicle_end_s"],
        "max_lag_s": max((x[2] - x[1] for x in s if x[1] > 0), default=None),
        "feed_cpu_ms_per_vehicle_s_first_tenth": fm[0],  # of the run after the start reading
        "feed_cpu_ms_per_vehicle_s_last_tenth": fm[1],
        "run": (f"a fresh interpreter: sim.vehicle (ardupilot flavour, HIGHRES_IMU on request at 100 Hz, self-tactical) "
                f"in a subprocess at {plan.memory_speed:g}x for {plan.memory_emulated_s:g} vehicle s; a LiveAligner "
                f"filtering the whole stream (early_stop off); RSS read every 0.5 s wall, start = the first reading "
                f"after {plan.memory_start_s:g} vehicle s fed; at the end the estimator is let catch up with what "
                f"arrived"),
        "series": [[round(w, 2), round(f - t0, 1), round(a - t0, 1), round(m, 2)] for w, f, a, m in s[:: max(1, len(s) // 60)]],
    }
    if res["vehicle_rc"] not in (0, None):
        out["vehicle_error"] = res["vehicle_stderr"]
    say(f"memory: RSS {out['rss_mb_start']:.1f} -> {out['rss_mb_end']:.1f} MB over {out['emulated_hours']:.3f} emulated "
        f"hours at {plan.memory_speed:g}x (dropped {out['dropped']}; the estimator at most {_fmt(out['max_lag_s'], '.1f')} "
        f"vehicle s behind; Session.feed {_fmt(fm[0], '.2f')} -> {_fmt(fm[1], '.2f')} ms CPU per vehicle s)")
    return out


# --------------------------------------------------------------------------- soak

SOAK_FAULTS = {"drop": 0.002, "duplicate": 0.002, "corrupt": 0.002}


def _soak_schedule(plan: Plan):
    """Turn times (vehicle s), the pause and the reboot (each a few s into a rest, with time
    left for a whole alignment after it), and the rest segments that must give a result."""
    P, dur = plan.soak_period_s, plan.soak_emulated_s
    turns = [P * k for k in range(1, int(dur // P) + 1) if P * k + 11.0 < dur]
    edges = [0.0] + [t + 10.5 for t in turns]
    ends = turns + [dur]
    segs = list(zip(edges, ends))
    pause_at = segs[min(1, len(segs) - 1)][0] + plan.soak_pause_after_s  # in the second rest's coarse or fine phase
    # (after a reboot an ArduPilot forgets the stream: the aligner asks again after 1.5 s of
    # wall-clock silence, 75 vehicle s at 50x)
    reboot_at = segs[len(segs) // 2][0] + 2.0 if len(segs) > 2 else None
    return turns, segs, pause_at, reboot_at


def _soak_scenario(path: Path, plan: Plan, turns) -> Path:
    base = (shipped_dir() / "scenarios" / "self-tactical.toml").read_text()  # the shipped file's text, edited
    base = base.replace('name = "self-tactical"', 'name = "soak"').replace(
        "duration_s = 600.0", f"duration_s = {plan.soak_emulated_s!r}")
    for k, t in enumerate(turns):
        base += (f"\n[[motion]]\nkind = \"yaw_turn\"\nstart_s = {t!r}\nangle_deg = {90.0 if k % 2 == 0 else -90.0}\n"
                 f"rate_deg_s = 9.0\nramp_s = 0.5\n")
    path.write_text(base)
    return path


async def _soak_async(plan: Plan, scenario: Path, pause_at, reboot_at):
    from sim.scenario import load_scenario

    from .config import load_convergence
    from .live import LiveAligner, RunOptions
    from .session import SessionOptions

    sc = load_scenario(str(scenario))
    port = _free_port()
    events: list = []
    live = LiveAligner(RunOptions(connect=f"udpin:127.0.0.1:{port}", imu_rate_hz=100.0, send=True, daemon=True,
                                  timeout_s=max(10.0, 120.0 / plan.soak_speed),
                                  session=SessionOptions(fine_s=plan.soak_fine_s)),
                       sc.site.site, sc.sensor_model(), load_convergence("tactical"),
                       on_event=lambda ev: events.append(ev.get("event")) if ev.get("event") in ("reboot", "motion") else None)
    task = asyncio.create_task(live.run())
    await _link_open(live, task)
    env = _child_env()
    args = [sys.executable, "-m", "sim.vehicle", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", str(scenario),
            "--speed", repr(plan.soak_speed), "--flavor", "ardupilot", "--message", "HIGHRES_IMU", "--seed", "5",
            "--pause-at", repr(pause_at), "--pause-s", "3"]
    for k, v in SOAK_FAULTS.items():
        args += [f"--{k}", repr(v)]
    if reboot_at is not None:
        args += ["--reboot-at", repr(reboot_at)]
    proc = await asyncio.create_subprocess_exec(*args, cwd=str(ROOT), env=env, stdout=asyncio.subprocess.PIPE,
                                                stderr=asyncio.subprocess.PIPE)
    series = []
    w0 = time.monotonic()
    while True:
        try:
            await asyncio.wait_for(proc.wait(), 0.5)
            break
        except asyncio.TimeoutError:
            pass
        if task.done():
            break
        s = live.session
        series.append((time.monotonic() - w0, None if s is None or s.t_last is None else s.t_last, _rss_mb(),
                       len(live.results)))
    t_end = time.monotonic()
    while time.monotonic() - t_end < 60.0 and not task.done() and live._busy:
        await asyncio.sleep(0.1)
    await asyncio.sleep(0.5)
    series.append((time.monotonic() - w0, None, _rss_mb(), len(live.results)))
    if proc.returncode is None:
        proc.terminate()
    await proc.wait()
    out = (await proc.stdout.read()).decode(errors="replace")
    err = (await proc.stderr.read()).decode(errors="replace").strip()
    a = live.assembler
    key = live.key
    counts = {"dropped": live._dropped(), "corrupt": live._corrupt(),
              "missing": int(a.missing.get(key, 0)), "repeated": int(a.repeated.get(key, 0)),
              "reboots": int(a.reboots.get(key, 0)), "reboot_events": events.count("reboot"),
              "motion_events": events.count("motion"), "samples": int(a.counts.get(key, 0)),
              "kernel_dropped": int(live.kernel_dropped), "queue_dropped": int(live.link.dropped if live.link else 0)}
    results = [{"status": d.get("status"), "t_end": (d.get("input") or {}).get("duration_s"),
                "fine_s": (d.get("input") or {}).get("fine_s"), "message": d.get("message")} for d in live.results]
    live.stop("quit")
    await asyncio.gather(task, return_exceptions=True)
    return {"series": series, "counts": counts, "results": results, "vehicle_faults": _vehicle_faults(out),
            "vehicle_stdout": out[-1500:],
            "vehicle_rc": proc.returncode, "vehicle_stderr": err[-500:]}


def soak_child(quick: bool, scenario: str, pause_at: float, reboot_at) -> None:
    plan = plan_for(quick)
    res = asyncio.run(_soak_async(plan, Path(scenario), pause_at, reboot_at))
    print(json.dumps(res))


def _vehicle_faults(stdout: str) -> dict | None:
    import re

    m = re.search(r"faults: dropped (\d+), duplicated (\d+), corrupted (\d+), paused ([\d.]+) s, reboots (\d+)", stdout)
    if not m:
        return None
    return {"dropped": int(m[1]), "duplicated": int(m[2]), "corrupted": int(m[3]), "paused_s": float(m[4]),
            "reboots": int(m[5])}


def bench_soak(plan: Plan, tmp: Path, say=print) -> dict:
    """The daemon for an emulated hour (fresh interpreter): a 90-degree turn every
    ``soak_period_s``, drops, duplicates and corrupted frames, a 3-s link pause and a
    reboot. Checks: one result per rest, every fault counted, memory flat."""
    import subprocess

    turns, segs, pause_at, reboot_at = _soak_schedule(plan)
    scen = _soak_scenario(tmp / "soak.toml", plan, turns)
    env = _child_env()
    code = (f"from aligner.service.bench import soak_child; soak_child({plan.name == 'quick'}, {str(scen)!r}, "
            f"{pause_at!r}, {reboot_at!r})")
    pr = subprocess.run([sys.executable, "-c", code], cwd=str(ROOT), env=env, capture_output=True, text=True,
                        timeout=max(120.0, 4 * plan.soak_emulated_s / plan.soak_speed + 90.0))
    if pr.returncode != 0:
        raise RuntimeError(f"the soak run failed: {pr.stderr.strip()[-800:]}")
    res = json.loads(pr.stdout.strip().splitlines()[-1])
    vf = res["vehicle_faults"] or {}
    c = res["counts"]
    s = res["series"]
    # warm-up: the first result (every allocation of a whole alignment has happened once)
    first = next((x for x in s if x[3] >= 1), None)
    rss0, rss1 = (first[2] if first else math.nan), (s[-1][2] if s else math.nan)
    need = sum(1 for a, b in segs if b - a >= 30.0 + plan.soak_fine_s + 15.0)
    rate = 100.0
    # what the vehicle did not send or damaged, its pause, and what the host lost (also counted)
    expect_missing = (vf.get("dropped", 0) + vf.get("corrupted", 0) + vf.get("paused_s", 0.0) * rate
                      + c["kernel_dropped"] + c["queue_dropped"])
    checks = {
        "one_result_per_rest": len(res["results"]) == need,
        # (a duplicate of a frame whose first copy was corrupted arrives as the original)
        "duplicates_counted": vf.get("duplicated", 0) - 2 - 0.02 * vf.get("duplicated", 0) <= c["repeated"]
        <= vf.get("duplicated", 0),
        "corrupt_counted": 0 < c["corrupt"] <= 2 * vf.get("corrupted", 0) if vf.get("corrupted") else c["corrupt"] == 0,
        "missing_counted": abs(c["missing"] - expect_missing) <= 3 + 0.02 * expect_missing,
        "reboot_counted": c["reboots"] == vf.get("reboots") == (1 if reboot_at is not None else 0),
        "memory_flat_5mb": abs(rss1 - rss0) <= 5.0,
    }
    out = {
        "emulated_s": plan.soak_emulated_s, "speed": plan.soak_speed, "turns": len(turns), "rests": len(segs),
        "results_expected": need, "results": len(res["results"]),
        "statuses": {k: sum(1 for r in res["results"] if r["status"] == k) for k in {r["status"] for r in res["results"]}},
        "vehicle_faults": vf, "aligner_counts": c, "expected_missing": expect_missing,
        "rss_mb_after_first_result": rss0, "rss_mb_end": rss1, "rss_mb_growth": rss1 - rss0,
        "checks": checks, "all_ok": all(checks.values()),
        "run": (f"sim.vehicle ardupilot HIGHRES_IMU 100 Hz, self-tactical with a 90-deg turn every "
                f"{plan.soak_period_s:g} s, drop/duplicate/corrupt {SOAK_FAULTS['drop']:g} each, a 3-s pause at "
                f"{pause_at:g} s, reboot at {reboot_at} s, {plan.soak_speed:g}x; aligner run --daemon, fine "
                f"{plan.soak_fine_s:g} s per alignment"),
        "result_list": res["results"],
        "series": [[round(w, 1), None if t is None else round(t, 1), round(m, 2), n] for w, t, m, n in s[:: max(1, len(s) // 60)]],
    }
    if res["vehicle_rc"] not in (0, None):
        out["vehicle_error"] = res["vehicle_stderr"]
    say(f"soak: {out['results']}/{need} results over {plan.soak_emulated_s / 3600:.2f} emulated h at {plan.soak_speed:g}x "
        f"({out['statuses']}); faults sent {vf} -> counted {c}; RSS {rss0:.1f} -> {rss1:.1f} MB; "
        f"{'all checks passed' if out['all_ok'] else 'FAILED: ' + ', '.join(k for k, v in checks.items() if not v)}")
    return out


# --------------------------------------------------------------------------- accuracy


def _summarize_accuracy(runs: list) -> dict:
    from sim.accuracy import nees_interval

    out = {}
    for r in runs:
        out.setdefault(r["scenario"], {}).setdefault(r["method"], []).append(r)
    doc = {}
    for name, by_m in out.items():
        doc[name] = {}
        for method, rs in by_m.items():
            rs = sorted(rs, key=lambda r: r["seed"])
            ratio, ratio_noise, ratio_sigma = {}, {}, {}
            for i, st in enumerate(STATES):
                for key, dst in (("limit", ratio), ("noise_limit", ratio_noise), ("sigma", ratio_sigma)):
                    pairs = [(r["err"][i], r[key][i]) for r in rs if r[key] is not None and r[key][i] is not None
                             and math.isfinite(r["err"][i]) and r[key][i] > 0]
                    if key == "sigma":
                        dst[st] = math.sqrt(np.mean([(e / sg) ** 2 for e, sg in pairs])) if pairs else None
                    else:
                        dst[st] = (math.sqrt(np.mean([e * e for e, _ in pairs]))
                                   / math.sqrt(np.mean([lm * lm for _, lm in pairs]))) if pairs else None
            zmax = [max((abs(e) / sg for e, sg in zip(r["err"], r["sigma"] or []) if math.isfinite(e) and sg > 0),
                        default=0.0) for r in rs]
            ns = [r for r in rs if r["nees"] is not None]
            nees = float(np.mean([r["nees"] for r in ns])) if ns else None
            dof = sum(r["dof"] for r in ns)
            lo, hi = nees_interval(dof, len(ns)) if ns else (None, None)
            conv = [r["converge_s"] for r in rs if r["converge_s"] is not None]
            he = [r["heading_err"] for r in rs if r["heading_err"] is not None]
            hs = [r["heading_sigma"] for r in rs if r["heading_sigma"] is not None]
            hz = [(r["heading_err"], r["heading_sigma"]) for r in rs
                  if r["heading_err"] is not None and r["heading_sigma"] and r["heading_sigma"] > 0]
            doc[name][method] = {
                "rms_over_limit": ratio,
                "rms_over_noise_limit": ratio_noise,
                "rms_over_sigma": ratio_sigma,
                "seeds_beyond_10_sigma": sum(z > 10 for z in zmax),
                "nees": nees,
                "nees_dof_per_seed": (dof / len(ns)) if ns else None,
                "nees_interval_95": [float(lo), float(hi)] if ns else None,
                "nees_inside": bool(lo <= nees <= hi) if ns else None,
                "converge_s": statistics.median(conv) if conv else None,
                "heading_source": statistics.mode(r["heading_source"] for r in rs),
                "heading_error_deg_rms": math.degrees(math.sqrt(np.mean(np.square(he)))) if he else None,
                "heading_sigma_deg_mean": math.degrees(float(np.mean(hs))) if hs else None,
                "heading_max_abs_z": max(abs(e) / s for e, s in hz) if hz else None,
                # the printed heading's own test (in one orientation it is not in ``nees``):
                # mean z^2 over the seeds that printed one, with its 95% chi-square interval
                "heading_nees": float(np.mean([(e / s) ** 2 for e, s in hz])) if hz else None,
                "heading_nees_interval_95": ([float(x) for x in nees_interval(len(hz), len(hz))]
                                             if hz else None),
                "heading_withheld": (sum(r["heading_err"] is None for r in rs)
                                     if any(r["heading_source"] == "gyrocompass" for r in rs) else 0),
                "seeds": len(rs),
                "duration_s": rs[0]["duration_s"],
                "rate_hz": rs[0]["rate_hz"],
                "_hist0": rs[0]["hist"],
                "_trace0": rs[0].get("trace"),  # seed 0: [t, err x9, sigma x9] per reading
                "_nees_per_seed": [(r["seed"], r["nees"], r["dof"]) for r in rs],
            }
    return doc


def bench_accuracy(plan: Plan, say=print) -> dict:
    from sim.accuracy import accuracy_run
    from sim.scenario import scenario_names

    names = list(plan.scenarios or scenario_names())
    jobs = [(n, m, s) for n in names for m in METHODS for s in range(plan.seeds)]
    runs = []
    t0 = time.perf_counter()
    left = {n: len(METHODS) * plan.seeds for n in names}

    def done(r):
        runs.append(r)
        left[r["scenario"]] -= 1
        if left[r["scenario"]] == 0:
            s = _summarize_accuracy([x for x in runs if x["scenario"] == r["scenario"]])[r["scenario"]]
            parts = []
            for m in METHODS:
                v = s[m]
                worst = max((x for x in v["rms_over_limit"].values() if x is not None), default=None)
                parts.append(f"{m}: worst rms/limit {worst if worst is None else round(worst, 2)}, NEES "
                             f"{v['nees'] if v['nees'] is None else round(v['nees'], 2)} (95% "
                             f"{[round(float(x), 2) for x in v['nees_interval_95']] if v['nees_interval_95'] else None}), "
                             f"converged {v['converge_s']} s")
            say(f"accuracy {r['scenario']} ({plan.seeds} seeds, {time.perf_counter() - t0:.0f} s): " + "; ".join(parts))

    if plan.workers > 1:
        import concurrent.futures
        import multiprocessing

        with concurrent.futures.ProcessPoolExecutor(plan.workers, mp_context=multiprocessing.get_context("spawn")) as ex:
            futs = [ex.submit(accuracy_run, n, m, s, plan.accuracy_duration_s, 5.0, s == 0) for n, m, s in jobs]
            for f in concurrent.futures.as_completed(futs):
                done(f.result())
    else:
        for n, m, s in jobs:
            done(accuracy_run(n, m, s, plan.accuracy_duration_s, 5.0, s == 0))
    doc = _summarize_accuracy(runs)
    return {k: doc[k] for k in names}


def bench_paper(say=print) -> dict:
    """The paper scenario (its fixed biases, seed 0, gravity as measured) beside Tables 2 and 3."""
    from ..earth import Site
    from ..fine import AlignConfig, align
    from sim.accuracy import aiding_for
    from sim.scenario import load_scenario, simulate

    from .result import PAPER_TABLES, PAPER_TRUTH, estimate_dict

    sc = load_scenario("paper")
    r = simulate(sc, 0)
    s = r.truth.site.as_dict()
    site = Site(s["lat_deg"], s["lon_deg"], s["alt_m"], gravity_m_s2=s["gravity_m_s2"])
    ours = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for m in METHODS:
            d = estimate_dict(align(r.imu, site, sc.sensor_model(), AlignConfig(method=m), aiding_for(sc, r.truth)))
            ours[m] = {"accel_bias_ug": d["accel_bias"]["value_ug"], "accel_sigma_ug": d["accel_bias"]["sigma_ug"],
                       "gyro_bias_dph": d["gyro_bias"]["value_dph"], "gyro_sigma_dph": d["gyro_bias"]["sigma_dph"]}
    from .. import units as u

    truth = {"accel_bias_ug": (r.truth.accel_bias[-1] / u.UG).tolist(), "gyro_bias_dph": (r.truth.gyro_bias[-1] / u.DPH).tolist()}
    say("paper: scenario 'paper' seed 0 aligned with both methods beside the paper's Tables 2 and 3")
    return {"seed": 0, "truth": truth, "paper_truth": PAPER_TRUTH, "paper": PAPER_TABLES, "ours": ours}


# --------------------------------------------------------------------------- output


def _fmt(x, spec=",.0f", none="-"):
    return none if x is None else format(x, spec)


def targets_rows(doc) -> list:
    """(what, measured, target, met) rows."""
    rows = []
    c, rp, lv, mm = doc.get("core"), doc.get("replay"), doc.get("live"), doc.get("memory")
    if c:
        for m, key in (("proposed", "core_proposed_samples_per_s"), ("conventional", "core_conventional_samples_per_s")):
            v = c[m]["samples_per_s"]
            rows.append((f"core {m}, samples/s (1 kHz, filter {c[m]['filter_rate_hz']:g} Hz)", _fmt(v), f">= {TARGETS[key]:,}",
                         v >= TARGETS[key]))
    if rp:
        v = rp["replay_over_decode"]
        rows.append(("replay / pymavlink parse_buffer decode", f"{v:.0%} ({_fmt(rp['msgs_per_s'])} vs "
                     f"{_fmt(rp['decode_only_msgs_per_s'])} msgs/s)", ">= 80%", v >= TARGETS["replay_over_decode"]))
    if lv:
        p99 = lv["latency_ms_p99"]
        rows.append(("live 1 kHz latency p99, ms", _fmt(p99, ".2f"), "<= 2", p99 is not None and p99 <= 2.0))
        rows.append(("live 1 kHz CPU, % of a core", _fmt(lv["cpu_percent"], ".1f"), "<= 5", lv["cpu_percent"] <= 5.0))
        fl = lv.get("floor")
        if fl and fl.get("cpu_percent") is not None:
            # not a target: what the latency target costs at the least (met only if it is under the CPU's)
            rows.append(("  floor: a bare reader at 1 kHz, p99 ms; CPU %",
                         f"{_fmt(fl['latency_ms_p99'], '.2f')}; {fl['cpu_percent']:.1f} "
                         f"({_fmt(fl['cpu_percent_unstamped'], '.1f')} unstamped, "
                         f"{_fmt(fl['cpu_percent_rounds'], '.1f')} in {1e3 * fl['round_s']:g}-ms rounds)",
                         "(what p99 <= 2 costs)", None))
        vh = lv["vehicles"]
        full = vh["count"] >= TARGETS["vehicles"] and vh["requested_rate_hz"] >= TARGETS["vehicles_rate_hz"]
        rows.append((f"{vh['count']} vehicles x {vh['requested_rate_hz']:g} Hz, drops (+ missing)",
                     f"{vh['dropped']} (+{vh['missing']})", "0 at 10 x 400 Hz",
                     (vh["dropped"] + vh["missing"] == 0) if full else None))
    if mm:
        g = mm["rss_mb_growth"]
        rows.append((f"memory growth over {mm['emulated_hours']:.2f} emulated h at {mm['speed']:g}x, MB",
                     _fmt(g, "+.1f"), "within 5 MB over 1 h", (abs(g) <= 5.0) if mm["emulated_hours"] >= 0.99 else None))
    sk = doc.get("soak")
    if sk:
        bad = [k for k, v in sk["checks"].items() if not v]
        rows.append((f"soak {sk['emulated_s'] / 3600:.2f} h at {sk['speed']:g}x with faults: results; RSS growth, MB",
                     f"{sk['results']}/{sk['results_expected']}; {_fmt(sk['rss_mb_growth'], '+.1f')}",
                     "all; every fault counted; within 5 MB", not bad if sk["emulated_s"] >= 3599 else None))
    acc = doc.get("accuracy") or {}
    for name, by_m in acc.items():
        for m, v in by_m.items():
            vals = [x for x in v["rms_over_limit"].values() if x is not None]
            worst = max(vals) if vals else None
            ok_nees = v["nees_inside"]
            rows.append((f"accuracy {name} {m}: worst rms/limit; NEES", f"{_fmt(worst, '.2f')}; {_fmt(v['nees'], '.2f')}",
                         "<= 1.2; inside 95%", (worst is None or worst <= 1.2) and ok_nees is not False))
    return rows


def _print_tables(doc, con):
    from rich.table import Table

    t = Table(title=f"aligner bench ({doc['plan']}) on {doc['machine']['cpu']}, {doc['machine']['cores']} cores")
    for col in ("measured", "value", "target", "met"):
        t.add_column(col, justify="left" if col == "measured" else "right")
    for what, val, tgt, ok in targets_rows(doc):
        t.add_row(what, val, tgt, "-" if ok is None else ("[green]yes[/]" if ok else "[red]no[/]"))
    con.print(t)
    acc = doc.get("accuracy") or {}
    if acc:
        a = Table(title="accuracy: RMS error / method.md section 9 limit per state; NEES (95% interval); converge_s")
        a.add_column("scenario / method")
        for st in STATES:
            a.add_column(st, justify="right")
        a.add_column("NEES", justify="right")
        a.add_column("conv. s", justify="right")
        for name, by_m in acc.items():
            for m, v in by_m.items():
                iv = v["nees_interval_95"]
                a.add_row(f"{name} / {m}", *[_fmt(v["rms_over_limit"][s], ".2f") for s in STATES],
                          "-" if v["nees"] is None else f"{v['nees']:.2f} [{iv[0]:.1f}, {iv[1]:.1f}]",
                          _fmt(v["converge_s"], ".0f"))
        con.print(a)


def write_report(doc: dict, out_dir) -> Path:
    """A Markdown report (PNG plots when matplotlib is importable)."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    m = doc["machine"]
    L = [f"# aligner bench ({doc['plan']})", "",
         f"{doc['created']}; {m['cpu']}, {m['cores']} cores; Python {m['python']}, numpy {m['numpy']}, "
         f"pymavlink {m['pymavlink']}; aligner {m['aligner']}. Command: `{doc['command']}`; {doc['elapsed_s']:.0f} s.", "",
         "## Against the targets of issue 6", "", "| measured | value | target | met |", "|---|---:|---:|:---:|"]
    for what, val, tgt, ok in targets_rows(doc):
        L.append(f"| {what} | {val} | {tgt} | {'-' if ok is None else ('yes' if ok else '**no**')} |")
    c = doc.get("core")
    if c:
        L += ["", "## Throughput", "", f"Core: {c['feed']}, scenario {c['scenario']} at 1 kHz, filter at "
              f"{c[METHODS[0]]['filter_rate_hz']:g} Hz.", "",
              "| method | samples/s (1-s batches) | samples/s (one call) | samples/s, 10 Hz filter | samples | CPU/wall |",
              "|---|---:|---:|---:|---:|---:|"]
        for mth in METHODS:
            v = c[mth]
            L.append(f"| {mth} | {v['samples_per_s']:,.0f} | {v['samples_per_s_one_call']:,.0f} | "
                     f"{_fmt(v.get('samples_per_s_filter_10hz'))} | {v['samples']} | {_fmt(v['cpu_per_wall'], '.2f')} |")
    rp = doc.get("replay")
    if rp:
        L += ["", f"Replay of a {rp['file']['duration_s']:g}-s 1-kHz HIGHRES_IMU tlog ({rp['file']['messages']} messages): "
              f"end to end {rp['msgs_per_s']:,.0f} msgs/s; pymavlink `parse_buffer` {rp['decode_only_msgs_per_s']:,.0f}/s; "
              f"`mavutil` `recv_match` {rp['decode_recv_match_msgs_per_s']:,.0f}/s; result status {rp['status']}."]
    lv = doc.get("live")
    if lv:
        vh = lv["vehicles"]
        L += ["", "## Live", "", lv["method"] + ".", "",
              "| run | rate Hz | p50 ms | p99 ms | CPU % | dropped | missing |", "|---|---:|---:|---:|---:|---:|---:|",
              f"| 1 x 1000 Hz, {lv['duration_s']:g} s | {_fmt(lv['rate_hz'], '.1f')} | {_fmt(lv['latency_ms_p50'], '.2f')} | "
              f"{_fmt(lv['latency_ms_p99'], '.2f')} | {lv['cpu_percent']:.1f} | {lv['dropped']} | {lv['missing']} |",
              f"| {vh['count']} x {vh['requested_rate_hz']:g} Hz, {vh['duration_s']:g} s | {_fmt(vh['rate_hz'], '.1f')} | "
              f"{_fmt(vh['latency_ms_p50'], '.2f')} | {_fmt(vh['latency_ms_p99'], '.2f')} | {vh['cpu_percent']:.1f} | "
              f"{vh['dropped']} | {vh['missing']} |"]
        for name, v in (lv.get("variants") or {}).items():
            L.append(f"| variant {name}, 1 x 1000 Hz, {v['duration_s']:g} s | | {_fmt(v['latency_ms_p50'], '.2f')} | "
                     f"{_fmt(v['latency_ms_p99'], '.2f')} | {v['cpu_percent']:.1f} | {v['dropped']} | {v['missing']} |")
        L += ["", f"Of the CPU, {lv['cpu_percent_estimator']:.1f}% of a core is spent inside `Session.feed` (the estimator "
              "thread) at 1 kHz; the rest is the event loop (datagrams, parsing, decoding, publishing).",
              f"The service hands samples to the estimator every {lv['estimate_every_s']:g} s "
              "(`RunOptions.estimate_every_s`), which bounds the latency from below."]
        fl = lv.get("floor")
        if fl:
            L += ["", f"The floor: {fl['method']}. Over {fl['duration_s']:g} s it read {fl['read']} datagrams at "
                  f"p50 {_fmt(fl['latency_ms_p50'], '.3f')} ms, p99 {_fmt(fl['latency_ms_p99'], '.3f')} ms, for "
                  f"{_fmt(fl['cpu_percent'], '.1f')}% of a core ({_fmt(fl['cpu_percent_unstamped'], '.1f')}% with "
                  f"plain reads, which cannot tell the latency; {_fmt(fl['cpu_percent_rounds'], '.1f')}% reading what "
                  f"gathered every {1e3 * fl['round_s']:g} ms, the longest round that could still meet the latency "
                  "target). A service that meets the 2-ms target wakes at least that often, so this is what it spends "
                  "before decoding a message or using a sample; the CPU target is 5%."]
    mm = doc.get("memory")
    if mm:
        L += ["", "## Memory", "", mm["run"] + ".", "",
              f"RSS {mm['rss_mb_start']:.1f} MB at {mm['start_at_vehicle_s']:.0f} vehicle s, {mm['rss_mb_end']:.1f} MB at "
              f"{mm['emulated_s']:.0f} vehicle s ({mm['emulated_hours']:.3f} h; growth {mm['rss_mb_growth']:+.1f} MB, "
              f"peak {mm['rss_mb_max']:.1f} MB, {mm['dropped']} dropped). The estimator was at most "
              f"{_fmt(mm['max_lag_s'], '.1f')} vehicle s behind what had arrived (a backlog waits in memory); "
              f"`Session.feed` took {_fmt(mm['feed_cpu_ms_per_vehicle_s_first_tenth'], '.2f')} ms CPU per vehicle second "
              f"in the first tenth of the run and {_fmt(mm['feed_cpu_ms_per_vehicle_s_last_tenth'], '.2f')} ms in the "
              "last."]
    acc = doc.get("accuracy") or {}
    if acc:
        L += ["", "## Accuracy", "", doc.get("accuracy_note", ""), "",
              "| scenario | method | " + " | ".join(STATES) + " | NEES [95%] | conv. s | heading err deg (RMS) | "
              "sigma deg | max z | heading z^2 [95%] (withheld) |", "|---|---|" + "---:|" * (len(STATES) + 6)]
        for name, by_m in acc.items():
            for mth, v in by_m.items():
                iv = v["nees_interval_95"]
                nees = "-" if v["nees"] is None else f"{v['nees']:.2f} [{iv[0]:.2f}, {iv[1]:.2f}]"
                L.append(f"| {name} | {mth} | " + " | ".join(_fmt(v["rms_over_limit"][s], ".2f") for s in STATES)
                         + f" | {nees} | {_fmt(v['converge_s'], '.0f')} | {_fmt(v['heading_error_deg_rms'], '.3f')} | "
                         f"{_fmt(v['heading_sigma_deg_mean'], '.3f')} | {_fmt(v['heading_max_abs_z'], '.2f')} | "
                         + ("-" if v.get("heading_nees") is None else
                            f"{v['heading_nees']:.2f} [{v['heading_nees_interval_95'][0]:.2f}, "
                            f"{v['heading_nees_interval_95'][1]:.2f}] ({v.get('heading_withheld', 0)})") + " |")
    if acc:
        for key, what in (("rms_over_noise_limit", "RMS error / the noise limit alone (section 9, no single-position term)"),
                          ("rms_over_sigma", "RMS of error / reported sigma (1 when the sigmas are honest)")):
            L += ["", f"{what}:", "", "| scenario | method | " + " | ".join(STATES) + " | seeds beyond 10 sigma |",
                  "|---|---|" + "---:|" * (len(STATES) + 1)]
            for name, by_m in acc.items():
                for mth, v in by_m.items():
                    L.append(f"| {name} | {mth} | " + " | ".join(_fmt(v[key][s], ".2f") for s in STATES)
                             + f" | {v['seeds_beyond_10_sigma']} of {v['seeds']} |")
    pp = doc.get("paper")
    if pp:
        L += ["", "## The paper's Tables 2 and 3 beside ours (scenario `paper`, seed 0)", "",
              "| bias | truth | paper conv. (T2) | paper prop. (T3) | ours conventional | ours proposed |",
              "|---|---:|---:|---:|---:|---:|"]
        for key, unit, sig, nd in (("accel_bias_ug", "µg", "accel_sigma_ug", 1), ("gyro_bias_dph", "deg/h", "gyro_sigma_dph", 4)):
            for i, ax in enumerate("xyz"):
                ours = [f"{_fmt(pp['ours'][mth][key][i], f'.{nd}f')} ± {_fmt(pp['ours'][mth][sig][i], f'.{nd}f')}"
                        for mth in ("conventional", "proposed")]
                L.append(f"| {key.split('_')[0]} {ax} ({unit}) | {pp['truth'][key][i]:.{nd}f} | "
                         f"{pp['paper']['conventional'][key][i]:.{nd}f} | {pp['paper']['proposed'][key][i]:.{nd}f} | "
                         + " | ".join(ours) + " |")
    plots = _plots(doc, d)
    L += ["", "## Plots", ""]
    if plots is None:
        L.append("matplotlib is not installed (an optional extra): no plots; the tables above hold the figures.")
    else:
        plots, failed = plots
        L += [f"![{p.stem}]({p.name})" for p in plots] or ["(nothing to plot)"]
        if failed:
            L += ["", f"The plots after these stopped on an error (the figures are in the tables above): {failed}"]
    path = d / "bench.md"
    path.write_text("\n".join(L) + "\n")
    return path


def _plots(doc, d: Path):
    """The PNG plots: ``(paths, error)``, the error (a sentence, or None) of the plot that
    stopped them; None without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except Exception:
        return None
    out = []
    acc = doc.get("accuracy") or {}
    try:
        if acc:
            fig, ax = plt.subplots(figsize=(8, 5))
            for name, by_m in acc.items():
                for mth, v in by_m.items():
                    h = v.get("_hist0") or []
                    if h:
                        ax.semilogy([t for t, _ in h], [math.degrees(s) for _, s in h], label=f"{name} {mth}")
            ax.set_xlabel("s from the first sample (seed 0)")
            ax.set_ylabel("heading sigma, deg")
            ax.legend(fontsize=6)
            p = d / "heading_sigma.png"
            fig.savefig(p, dpi=100)
            plt.close(fig)
            out.append(p)
            fig, ax = plt.subplots(figsize=(8, 5))
            for name, by_m in acc.items():
                for mth, v in by_m.items():
                    pts = [(s, n / k) for s, n, k in v.get("_nees_per_seed") or [] if n is not None and k]
                    if pts:
                        ax.plot([s for s, _ in pts], [x for _, x in pts], ".", label=f"{name} {mth}")
            ax.axhline(1.0, color="k", lw=0.5)
            ax.set_xlabel("seed")
            ax.set_ylabel("NEES / dof")
            ax.legend(fontsize=6)
            p = d / "nees.png"
            fig.savefig(p, dpi=100)
            plt.close(fig)
            out.append(p)
            units = [("deg", math.degrees(1.0))] * 3 + [("micro-g", 1e6 / 9.80665)] * 3 + [("deg/h", math.degrees(3600.0))] * 3
            for name, by_m in acc.items():
                for mth, v in by_m.items():
                    tr = v.get("_trace0") or []
                    if not tr:
                        continue
                    fig, axes = plt.subplots(3, 3, figsize=(12, 8), sharex=True)
                    t = [r[0] for r in tr]
                    for i, st in enumerate(STATES):
                        ax = axes[i // 3][i % 3]
                        unit, f = units[i]
                        e = [np.nan if r[1 + i] is None else r[1 + i] * f for r in tr]
                        sg = [3 * r[10 + i] * f for r in tr]
                        ax.plot(t, e, lw=0.8, label="error")
                        ax.plot(t, sg, "k--", lw=0.6, label="+-3 sigma")
                        ax.plot(t, [-x for x in sg], "k--", lw=0.6)
                        late = [x for x in sg[len(sg) // 2:] if math.isfinite(x)]
                        lim = max(max((abs(x) for x in e if math.isfinite(x)), default=0.0), max(late, default=0.0))
                        if lim > 0:
                            ax.set_ylim(-1.3 * lim, 1.3 * lim)
                        ax.set_title(f"{st} ({unit})", fontsize=8)
                        ax.tick_params(labelsize=7)
                    axes[2][1].set_xlabel("s from the first sample (seed 0)")
                    axes[0][0].legend(fontsize=6)
                    fig.suptitle(f"{name}, {mth}: error and +-3 sigma (NaN: not reported, unobservable)", fontsize=9)
                    fig.tight_layout()
                    p = d / f"error_{name}_{mth}.png"
                    fig.savefig(p, dpi=90)
                    plt.close(fig)
                    out.append(p)
    except Exception as exc:  # noqa: BLE001 - a plot must not cost the report, and says why it is missing
        return out, f"{type(exc).__name__}: {exc}"
    return out, None


# --------------------------------------------------------------------------- command


def add_parser(subparsers):
    """Register ``aligner bench`` on an argparse subparsers object."""
    from .exits import add_command

    p = add_command(
        subparsers, "bench", help="measure speed, memory and accuracy on this machine; JSON aligner.bench/1",
        description="Benchmark the core, replay, the live service, memory and accuracy (docs/speed.md, "
                    "docs/accuracy.md).",
        examples=["aligner bench --quick", "aligner bench --only core --json core.json",
                  "aligner bench --only accuracy --scenarios sway,engine --seeds 50 --report report/"])
    p.add_argument("--quick", action="store_true", help="a smoke run of a few seconds (the test suite runs it)")
    p.add_argument("--json", metavar="OUT", help="write the aligner.bench/1 JSON here")
    p.add_argument("--report", metavar="DIR", help="write a Markdown report (and PNG plots with matplotlib) here")
    p.add_argument("--seeds", type=int, metavar="N", help="seeds per scenario and method for the accuracy section "
                                                           "(default 20; --quick 2)")
    p.add_argument("--only", metavar="SECTIONS", help="comma-separated subset of core,replay,live,memory,accuracy,paper")
    p.add_argument("--scenarios", metavar="NAMES", help="comma-separated scenarios for the accuracy section (default: all "
                                                         "of config/scenarios; --quick self-tactical)")
    p.set_defaults(func=cmd_bench)
    return p


SECTIONS = ("core", "replay", "live", "memory", "soak", "accuracy", "paper")


def run_bench(quick=False, seeds=None, only=None, say=print, scenarios=None) -> dict:
    plan = plan_for(quick, seeds)
    if scenarios:
        plan = replace(plan, scenarios=tuple(scenarios))
    want = set(only or SECTIONS)
    t0 = time.perf_counter()
    doc = {"schema": SCHEMA, "plan": plan.name, "command": "aligner bench" + (" --quick" if quick else ""),
           "created": time.strftime("%Y-%m-%d %H:%M:%S %z"),
           "machine": machine_info(), "section_s": {}}

    def timed(name, fn, *a):
        # wall-clock seconds of each section (what a --quick run spends where)
        t = time.perf_counter()
        try:
            return fn(*a)
        finally:
            doc["section_s"][name] = round(time.perf_counter() - t, 2)

    say(f"machine: {doc['machine']['cpu']}, {doc['machine']['cores']} cores, Python {doc['machine']['python']}, "
        f"numpy {doc['machine']['numpy']}")
    with tempfile.TemporaryDirectory(prefix="aligner-bench-") as td:
        tmp = Path(td)
        if "core" in want:
            doc["core"] = timed("core", bench_core, plan, say)
        if "replay" in want:
            doc["replay"] = timed("replay", bench_replay, plan, tmp, say)
        if "live" in want:
            doc["live"] = timed("live", bench_live, plan, tmp, say)
    if "memory" in want:
        doc["memory"] = timed("memory", bench_memory, plan, say)
    if "soak" in want:
        with tempfile.TemporaryDirectory(prefix="aligner-soak-") as td:
            doc["soak"] = timed("soak", bench_soak, plan, Path(td), say)
    if "accuracy" in want:
        doc["accuracy"] = timed("accuracy", bench_accuracy, plan, say)
        doc["accuracy_note"] = (
            f"{plan.seeds} seeds per scenario and method, biases drawn from the sensor prior per seed (and a "
            f"reference attitude's error from its own sigma), gravity as measured, {'durations cut to %g s' % plan.accuracy_duration_s if plan.accuracy_duration_s else 'full durations'}"
            "; rms_over_limit = RMS error / RMS of the method.md section 9 limit (null: no limit there); NEES = mean "
            "over seeds of e^T P^-1 e over the observable states; converge_s = median over seeds of the first time "
            "the heading sigma is within 2x of its final value")
    if "paper" in want and plan.paper:
        doc["paper"] = timed("paper", bench_paper, say)
    doc["elapsed_s"] = time.perf_counter() - t0
    return doc


def cmd_bench(args) -> int:
    from rich.console import Console

    con = Console(width=None if sys.stdout.isatty() else 150)
    only = [s.strip() for s in args.only.split(",") if s.strip()] if getattr(args, "only", None) else None
    if only and set(only) - set(SECTIONS):
        print(f"aligner bench: unknown section(s) {', '.join(sorted(set(only) - set(SECTIONS)))} "
              f"(known: {', '.join(SECTIONS)})", file=sys.stderr)
        return 4
    if getattr(args, "seeds", None) is not None and args.seeds < 1:
        print("aligner bench: --seeds must be at least 1", file=sys.stderr)
        return 4
    scenarios = None
    if getattr(args, "scenarios", None):
        from sim.scenario import scenario_names

        scenarios = [x.strip() for x in args.scenarios.split(",") if x.strip()]
        unknown = sorted(set(scenarios) - set(scenario_names()))
        if unknown or not scenarios:
            what = ", ".join(unknown) if unknown else repr(args.scenarios)
            print(f"aligner bench: unknown scenario(s) {what} (known: {', '.join(scenario_names())})", file=sys.stderr)
            return 4

    def say(msg):
        con.print(msg, markup=False, highlight=False)

    doc = run_bench(quick=args.quick, seeds=args.seeds, only=only, say=say, scenarios=scenarios)
    doc["command"] = "aligner bench" + (" --quick" if args.quick else "") + (f" --seeds {args.seeds}" if args.seeds else "") \
        + (f" --only {args.only}" if only else "") + (f" --scenarios {','.join(scenarios)}" if scenarios else "")
    _print_tables(doc, con)
    if args.json:
        p = Path(args.json)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(_clean(doc), indent=1) + "\n")
        con.print(f"wrote {args.json}")
    if args.report:
        con.print(f"wrote {write_report(doc, args.report)}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="aligner")
    sub = ap.add_subparsers(dest="command", required=True)
    add_parser(sub)
    args = ap.parse_args(["bench", *(sys.argv[1:] if argv is None else argv)])
    return cmd_bench(args)


if __name__ == "__main__":
    sys.exit(main())
