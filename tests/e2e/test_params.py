"""Opt-in gyro offset writes against the emulated vehicle: read, write the current value
plus the residual, confirm by the echo; a second alignment then sees a residual near zero."""

import asyncio

import numpy as np
import pytest

from aligner.service.config import load_convergence
from aligner.service.live import LiveAligner, RunOptions
from aligner.service.session import SessionOptions
from sim.scenario import load_scenario
from sim.vehicle import Vehicle, VehicleOptions

from ._harness import free_port

pytestmark = pytest.mark.slow


async def _align(vehicle, port, **opts):
    sc = load_scenario("mems")
    live = LiveAligner(RunOptions(connect=f"udpin:127.0.0.1:{port}", session=SessionOptions(coarse_s=10.0),
                                  timeout_s=5.0, **opts), sc.site.site, sc.sensor_model(), load_convergence(sc.sensor))
    return await asyncio.wait_for(live.run(), 60)


@pytest.mark.parametrize("flavor", ["ardupilot", "px4"])
def test_write_params_then_a_second_alignment_sees_no_residual(flavor):
    async def scene():
        port = free_port()
        v = Vehicle(f"udpout:127.0.0.1:{port}", VehicleOptions("mems", seed=5, speed=20.0, flavor=flavor, loop=True))
        vtask = asyncio.create_task(v.run())
        first = await _align(v, port, write_params=True)
        second = await _align(v, port)  # the same vehicle, still streaming
        v.stop()
        await asyncio.gather(vtask, return_exceptions=True)
        return first, second, v

    first, second, v = asyncio.run(scene())
    assert first["status"] == "aligned" and second["status"] == "aligned", (first["message"], second["message"])
    rep = first["params"]
    names = [w["name"] for w in rep["written"]]
    gb1 = np.array(first["gyro_bias"]["value_dph"], float)
    assert len(names) == int(np.sum(first["gyro_bias"]["observable"])) >= 1
    for w in rep["written"]:
        assert v.params[w["name"]] == pytest.approx(w["value"], rel=1e-6)  # the vehicle holds what was confirmed
    assert set(n for _, n, _ in v.param_writes) == set(names)  # and nothing else was written
    # the residual after the write: near zero, within a few sigma (before: the simulator's bias)
    gb2 = np.array(second["gyro_bias"]["value_dph"], float)
    sig2 = np.array(second["gyro_bias"]["sigma_dph"], float)
    obs = np.array(second["gyro_bias"]["observable"])
    assert np.all(np.abs(gb2[obs]) < 4 * sig2[obs] + 1.0)
    assert np.max(np.abs(gb1[obs])) > 20 * np.max(np.abs(gb2[obs]))
    if flavor == "ardupilot":
        assert any("INS_GYR_CAL" in w for w in first["warnings"])


def test_dry_run_reads_and_shows_but_writes_nothing():
    async def scene():
        port = free_port()
        v = Vehicle(f"udpout:127.0.0.1:{port}", VehicleOptions("mems", seed=6, speed=20.0, flavor="px4", loop=True))
        vtask = asyncio.create_task(v.run())
        doc = await _align(v, port, write_params=True, dry_run=True)
        v.stop()
        await asyncio.gather(vtask, return_exceptions=True)
        return doc, v

    doc, v = asyncio.run(scene())
    assert doc["params"]["dry_run"] and doc["params"]["plan"] and doc["params"]["written"] == []
    assert v.param_writes == [] and all(x == 0.0 for x in v.params.values())
