"""The ``replay`` section: a 1-kHz HIGHRES_IMU tlog decoded by pymavlink alone and aligned
end to end by :func:`aligner.service.replay.replay`."""

from __future__ import annotations

import os
import time
import warnings
from pathlib import Path

from .inputs import scenario_1khz, split_tlog
from .plan import Plan


def bench_replay(plan: Plan, tmp: Path, say=print) -> dict:
    from drivers.links import mavlink2
    from sim.scenario import simulate
    from sim.tlog import write_tlog

    from ..replay import ReplayOptions, replay

    sc = scenario_1khz(plan.replay_s)
    r = simulate(sc, 1)
    path = tmp / "bench.tlog"
    write_tlog(path, r.imu, "HIGHRES_IMU")
    raw = path.read_bytes()
    frames = split_tlog(raw)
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
