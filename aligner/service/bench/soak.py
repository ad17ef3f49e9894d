"""The ``soak`` section: the daemon for an emulated hour with turns, link faults, a pause
and a reboot, in a fresh interpreter."""

from __future__ import annotations

import asyncio
import json
import math
import sys
import time
from pathlib import Path

from ...configfiles import shipped_dir
from .host import ROOT, child_env, free_port, link_open, rss_mb, watch_child
from .plan import Plan, plan_for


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

    from ..config import load_convergence
    from ..live import LiveAligner, RunOptions
    from ..session import SessionOptions

    sc = load_scenario(str(scenario))
    port = free_port()
    events: list = []
    live = LiveAligner(RunOptions(connect=f"udpin:127.0.0.1:{port}", imu_rate_hz=100.0, send=True, daemon=True,
                                  timeout_s=max(10.0, 120.0 / plan.soak_speed),
                                  session=SessionOptions(fine_s=plan.soak_fine_s)),
                       sc.site.site, sc.sensor_model(), load_convergence("tactical"),
                       on_event=lambda ev: events.append(ev.get("event")) if ev.get("event") in ("reboot", "motion") else None)
    task = asyncio.create_task(live.run())
    await link_open(live, task)
    env = child_env()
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

    def sample():
        s = live.session
        series.append((time.monotonic() - w0, None if s is None or s.t_last is None else s.t_last, rss_mb(),
                       len(live.results)))

    await watch_child(proc, task, sample)
    t_end = time.monotonic()
    while time.monotonic() - t_end < 60.0 and not task.done() and live._busy:
        await asyncio.sleep(0.1)
    await asyncio.sleep(0.5)
    series.append((time.monotonic() - w0, None, rss_mb(), len(live.results)))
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
    results = [{"status": str(d.status), "t_end": d.input.get("duration_s"), "fine_s": d.input.get("fine_s"),
                "message": d.message} for d in live.results]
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
    env = child_env()
    code = (f"from aligner.service.bench.soak import soak_child; soak_child({plan.name == 'quick'}, {str(scen)!r}, "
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
