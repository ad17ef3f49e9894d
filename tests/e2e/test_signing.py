"""MAVLink 2 signing end to end: a vehicle that signs with the aligner's key aligns in
signed-only mode; an unsigned or wrongly keyed vehicle is refused, counted, and named."""

import asyncio

import pytest

from aligner.service.config import load_convergence
from aligner.service.live import LiveAligner, RunOptions, exit_code
from aligner.service.session import SessionOptions
from sim.scenario import load_scenario
from sim.vehicle import Vehicle, VehicleOptions

from ._harness import free_port

pytestmark = pytest.mark.slow

KEY = bytes(range(32))


@pytest.mark.parametrize("vehicle_key, aligned", [(KEY, True), (None, False), (bytes(32), False)],
                         ids=["signed", "unsigned", "wrong-key"])
def test_signed_only(vehicle_key, aligned):
    async def scene():
        port = free_port()
        sc = load_scenario("mems")
        v = Vehicle(f"udpout:127.0.0.1:{port}", VehicleOptions("mems", seed=7, speed=20.0, duration_s=60.0,
                                                                key=vehicle_key))
        live = LiveAligner(RunOptions(connect=f"udpin:127.0.0.1:{port}", session=SessionOptions(coarse_s=10.0),
                                      timeout_s=2.0, key=KEY, signed_only=True),
                           sc.site.site, sc.sensor_model(), load_convergence(sc.sensor))
        vtask = asyncio.create_task(v.run())
        doc = await asyncio.wait_for(live.run(), 60)
        v.stop()
        await asyncio.gather(vtask, return_exceptions=True)
        return doc, live, v

    doc, live, v = asyncio.run(scene())
    if aligned:
        assert doc["status"] == "aligned" and live.link.stats.signing_refused == 0
        # the vehicle got our stream requests (that they are signed: tests/drivers/test_links.py)
        assert v.received.requests
    else:
        assert doc["status"] == "link_lost" and exit_code(doc, live) == 6
        assert live.link.stats.signing_refused > 100 and "refused for their signature" in doc["message"]
