"""The simulated inputs of the timed sections: ``self-tactical`` at 1 kHz, a tlog's frames,
and the frames file the live section's sender reads."""

from __future__ import annotations

import struct
from dataclasses import replace
from pathlib import Path


def scenario_1khz(duration_s: float, rate_hz: float = 1000.0):
    from sim.scenario import load_scenario

    return replace(load_scenario("self-tactical"), rate_hz=float(rate_hz), duration_s=float(duration_s))


def split_tlog(data: bytes):
    """A tlog's records -> [(msgid, frame bytes)] (the 8-byte timestamps dropped)."""
    from drivers.tlogscan import walk_records

    w = walk_records(data)
    if w is None:
        raise ValueError("not a clean MAVLink telemetry log")
    return [(int(m), data[a:a + n]) for a, m, n in zip(*(x.tolist() for x in w))]


def frames_file(path: Path, rate_hz: float, duration_s: float, seed: int = 3) -> dict:
    """Simulated HIGHRES_IMU (and 1-Hz HEARTBEAT) frames for the sender: records of
    kind (1 IMU, 0 other), uint16 length, frame."""
    from sim.scenario import simulate
    from sim.tlog import write_tlog

    sc = scenario_1khz(duration_s, rate_hz)
    r = simulate(sc, seed)
    tl = path.with_suffix(".tlog")
    write_tlog(tl, r.imu, "HIGHRES_IMU")
    frames = split_tlog(tl.read_bytes())
    tl.unlink()
    path.write_bytes(b"".join(struct.pack("<BH", 1 if mid == 105 else 0, len(f)) + f for mid, f in frames))
    return {"scenario": sc, "truth": r.truth, "imu": sum(1 for mid, _ in frames if mid == 105)}
