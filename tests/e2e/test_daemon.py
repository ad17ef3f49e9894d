"""``aligner run --daemon`` stays up: started before the vehicle, through the vehicle's
stop and restart (a TCP peer that goes away and comes back with its clock from zero), with
its ``--json`` file checked after each step. Loopback only; every wait is bounded."""

import asyncio
import json
import socket

import pytest

from aligner.service.config import load_convergence
from aligner.service.live import LiveAligner, RunOptions
from aligner.service.session import SessionOptions
from sim.scenario import load_scenario
from sim.vehicle import Vehicle, VehicleOptions

pytestmark = pytest.mark.xdist_group("live")


def _free_tcp_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _until(cond, limit_s=60.0, step_s=0.05):
    """Wait until ``cond()`` (bounded); returns its last value."""
    for _ in range(int(limit_s / step_s)):
        if cond():
            return True
        await asyncio.sleep(step_s)
    return bool(cond())


def _read(path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def test_daemon_waits_survives_a_vehicle_restart_and_keeps_the_best_result(tmp_path):
    out = tmp_path / "result.json"
    port = _free_tcp_port()
    sc = load_scenario("mems")
    steps = {}

    async def scene():
        live = LiveAligner(RunOptions(connect=f"tcp:127.0.0.1:{port}", daemon=True, timeout_s=1.0, json_out=str(out),
                                      session=SessionOptions(coarse_s=10.0, fine_s=40.0)),
                           sc.site.site, sc.sensor_model(), load_convergence(sc.sensor))
        run = asyncio.create_task(live.run())

        def vehicle():
            v = Vehicle(f"tcpin:127.0.0.1:{port}", VehicleOptions("mems", seed=1, speed=20.0, duration_s=600.0,
                                                                  loop=True))
            return v, asyncio.create_task(v.run())

        # 1. no vehicle for longer than the timeout: the daemon waits, writes nothing
        await asyncio.sleep(2.5)
        steps["before"] = (run.done(), out.exists(), live.quiet)
        # 2. the vehicle comes: a result
        v, vt = vehicle()
        await _until(lambda: len(live.results) >= 1 or run.done())
        steps["first"] = _read(out)
        # 3. the vehicle goes away: the daemon stays, the result stays, marked stale
        v.stop()
        await asyncio.wait_for(vt, 10)
        await _until(lambda: (_read(out) or {}).get("stale") or run.done(), 20)
        steps["quiet"] = (run.done(), _read(out))
        # 4. it comes back (its clock from zero): aligned again, the file fresh
        v, vt = vehicle()
        await _until(lambda: len(live.results) >= 2 or run.done())
        steps["second"] = (len(live.results), _read(out))
        # 5. the daemon is stopped: the file keeps the last good result
        live.stop("SIGTERM")
        doc = await asyncio.wait_for(run, 30)
        v.stop()
        await asyncio.wait_for(vt, 10)
        steps["end"] = (doc, _read(out))

    asyncio.run(scene())
    done, exists, quiet = steps["before"]
    assert not done and not exists and quiet  # waited past its timeout, nothing written
    first = steps["first"]
    assert first is not None and first["status"] == "aligned" and first["stale"] is False, first and first["message"]
    done, doc = steps["quiet"]
    assert not done, "the daemon ended when the vehicle went away"
    assert doc["status"] == "aligned" and doc["stale"] is True and doc["attitude"] == first["attitude"]
    n, doc = steps["second"]
    assert n >= 2 and doc["status"] == "aligned" and doc["stale"] is False
    assert doc["attitude"] != first["attitude"]  # a new alignment, of the data after the restart
    assert any("quiet" in w or "rebooted" in w for w in doc["warnings"])
    end, doc = steps["end"]
    assert end["interrupted"] == "SIGTERM"
    assert doc["status"] == "aligned" and doc["attitude"] == steps["second"][1]["attitude"]
