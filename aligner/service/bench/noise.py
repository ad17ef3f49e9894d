"""The ``noise`` section: ``aligner noise`` on a long static log, each log format in a
fresh interpreter, its wall time and peak resident size (the child's ``VmHWM``)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .host import ROOT, child_env
from .plan import Plan

#: Hz, the rate of the static log
RATE_HZ = 1000.0
#: the white noise of the log: the tactical profile's (rad/sqrt(s), m/s/sqrt(s))
ARW_RAD_RTS = np.deg2rad(0.005) / 60.0
VRW_MPS_RTS = 10e-6 * 9.80665


def static_batch(duration_s: float, rate_hz: float = RATE_HZ, seed: int = 5):
    """A synthetic static record: a constant rate (Earth rate's order) and specific force
    (level, gravity) with the tactical profile's white noise, ``duration_s`` at ``rate_hz``."""
    from aligner.imu import ImuBatch

    n = int(round(duration_s * rate_hz))
    rng = np.random.default_rng(seed)
    t = np.arange(1, n + 1) / rate_hz
    gyro = rng.standard_normal((n, 3))
    gyro *= ARW_RAD_RTS * np.sqrt(rate_hz)
    gyro += [6.0e-5, 0.0, -4.1e-5]
    accel = rng.standard_normal((n, 3))
    accel *= VRW_MPS_RTS * np.sqrt(rate_hz)
    accel += [0.0, 0.0, -9.79]
    return ImuBatch(t, gyro, accel)


#: the child: ``aligner noise ARGV`` in this interpreter, then its peak resident size
#: (``VmHWM``: of this process's memory since its exec; ``ru_maxrss`` of a child counts
#: the parent's memory at the fork) written to the file named by the first argument
_CHILD = """
import sys
from aligner.service.cli import main
out, argv = sys.argv[1], sys.argv[2:]
try:
    rc = main(["noise", *argv])
finally:
    with open("/proc/self/status") as fh:
        hwm = next((ln.split()[1] for ln in fh if ln.startswith("VmHWM:")), "nan")
    with open(out, "w") as fh:
        fh.write(hwm)
sys.exit(rc)
"""


def _run_child(args: list, tmp: Path, timeout_s: float) -> dict:
    """``aligner noise ARGS`` in a fresh interpreter: exit code, wall s, peak RSS MB, stderr's tail."""
    hwm = tmp / "hwm"
    t0 = time.perf_counter()
    try:
        pr = subprocess.run([sys.executable, "-c", _CHILD, str(hwm), *args], cwd=str(ROOT), env=child_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=timeout_s)
        rc, err = pr.returncode, pr.stderr.decode(errors="replace").strip()
    except subprocess.TimeoutExpired:
        rc, err = None, f"timed out after {timeout_s:g} s"
    wall = time.perf_counter() - t0
    try:
        peak = float(hwm.read_text()) / 1024.0
    except (OSError, ValueError):
        peak = float("nan")
    return {"rc": rc, "wall_s": wall, "peak_rss_mb": peak, "stderr": err[-400:]}


#: s, the short log whose peak is the baseline of the slope (the interpreter and its imports)
BASELINE_S = 30.0


def bench_noise(plan: Plan, tmp: Path, say=print) -> dict:
    """``aligner noise`` over a tlog and a DataFlash log of ``plan.noise_s`` s at 1 kHz, and
    of :data:`BASELINE_S` s for the slope: MB of peak RSS per million samples."""
    from sim.dataflash import write_dataflash
    from sim.tlog import write_tlog

    sizes = sorted({BASELINE_S, float(plan.noise_s)})
    out = {"imu_rate_hz": RATE_HZ, "duration_s": plan.noise_s, "samples": int(round(plan.noise_s * RATE_HZ)),
           "run": (f"aligner noise FILE --sensor tactical --json OUT in a fresh interpreter, a synthetic static record "
                   f"({' and '.join(f'{d:g}' for d in sizes)} s at {RATE_HZ:g} Hz, constant rate and specific force, "
                   "the tactical profile's white noise); peak RSS is the child's VmHWM, its slope is between the "
                   "two lengths"), "formats": {}}
    for dur in sizes:
        batch = static_batch(dur)
        n = len(batch)
        files = {"tlog": tmp / "static.tlog", "dataflash": tmp / "static.bin"}
        write_tlog(files["tlog"], batch, "HIGHRES_IMU")
        write_dataflash(files["dataflash"], batch, mag=False)
        del batch
        for fmt_name, path in files.items():
            js = tmp / f"{fmt_name}.json"
            r = _run_child([str(path), "--sensor", "tactical", "--json", str(js)], tmp, timeout_s=60.0 + dur / 5.0)
            row = {"samples": n, "file_mb": path.stat().st_size / 1e6, "wall_s": r["wall_s"],
                   "peak_rss_mb": r["peak_rss_mb"], "rc": r["rc"]}
            if r["rc"] == 0 and js.exists():
                doc = json.loads(js.read_text())
                row["rest_s"] = doc["rest"]["seconds"]
                row["arw_deg_rth"] = [doc["gyro"][k]["arw_deg_rth"]["value"] for k in "xyz"]
            else:
                row["error"] = r["stderr"]
            path.unlink()
            by = out["formats"].setdefault(fmt_name, {"runs": []})
            by["runs"].append(row)
            say(f"noise: {fmt_name} {row['file_mb']:.0f} MB, {n / 1e6:.2f} M samples: {row['wall_s']:.1f} s, peak RSS "
                f"{row['peak_rss_mb']:.0f} MB")
    for by in out["formats"].values():
        a, b = by["runs"][0], by["runs"][-1]
        by.update({k: b[k] for k in ("file_mb", "wall_s", "peak_rss_mb", "rc")})
        by["peak_rss_mb_per_million_samples"] = ((b["peak_rss_mb"] - a["peak_rss_mb"]) / ((b["samples"] - a["samples"]) / 1e6)
                                                 if b["samples"] > a["samples"] else None)
    return out
