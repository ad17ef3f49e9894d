"""The ``memory`` section: the resident size of a fresh interpreter running a LiveAligner
over the emulated vehicle faster than real time."""

from __future__ import annotations

import asyncio
import json
import math
import sys
import time

from .host import ROOT, child_env, free_port, link_open, rss_mb, watch_child
from .plan import Plan, plan_for
from .report import fmt


async def _memory_async(plan: Plan, site, sensor, conv):
    from ..live import RunOptions
    from ..session import SessionOptions
    from .timed_live import TimedLive

    port = free_port()
    dur = plan.memory_emulated_s
    live = TimedLive(RunOptions(connect=f"udpin:127.0.0.1:{port}", imu_rate_hz=100.0, send=True,
                                timeout_s=max(10.0, 120.0 / plan.memory_speed),
                                session=SessionOptions(early_stop=False, fine_s=2 * dur)),
                     site, sensor, conv, record_arrivals=False)
    task = asyncio.create_task(live.run())
    await link_open(live, task)
    rss_before = rss_mb()
    env = child_env()
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "sim.vehicle", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", "self-tactical",
        "--speed", repr(plan.memory_speed), "--duration-s", repr(dur), "--flavor", "ardupilot", "--message",
        "HIGHRES_IMU", cwd=str(ROOT), env=env, stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.PIPE)
    series = []
    w0 = time.monotonic()

    def sample():
        fed = (live._bench_fed_us or 0) * 1e-6
        arrived = (live._bench_last_us or 0) * 1e-6
        series.append((time.monotonic() - w0, fed, arrived, rss_mb()))

    await watch_child(proc, task, sample)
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

    from ..config import load_convergence

    plan = plan_for(quick)
    sc = load_scenario("self-tactical")
    res = asyncio.run(_memory_async(plan, sc.site.site, sc.sensor_model(), load_convergence("tactical")))
    print(json.dumps(res))


def bench_memory(plan: Plan, say=print) -> dict:
    """In a fresh interpreter, so that nothing the other sections allocated is counted
    (or reused) there."""
    import subprocess

    env = child_env()
    code = f"from aligner.service.bench.memory import memory_child; memory_child({plan.name == 'quick'})"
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
        f"hours at {plan.memory_speed:g}x (dropped {out['dropped']}; the estimator at most {fmt(out['max_lag_s'], '.1f')} "
        f"vehicle s behind; Session.feed {fmt(fm[0], '.2f')} -> {fmt(fm[1], '.2f')} ms CPU per vehicle s)")
    return out
