"""``aligner demo``: the emulated vehicle and the live aligner together, over loopback UDP.

The vehicle (:mod:`sim.vehicle`) streams a scenario at ``speed`` times real time from its
own clock; the aligner asks for the stream, aligns from the vehicle's timestamps and
publishes back, with the live dashboard (or JSON lines with ``headless``). The default
scenario, ``two-position`` at 10x, shows every phase: rest, coarse, fine, a 180 deg turn,
the second rest that makes the heading observable, and the result.
"""

from __future__ import annotations

import asyncio
import json
import socket
import sys

from .config import load_convergence
from .live import LiveAligner, RunOptions, _json_default
from .session import SessionOptions


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_demo(scenario="two-position", seed=0, speed=10.0, flavor="px4", method="proposed", headless=False,
             json_out=None, console=None):
    """Run the demo to its result; returns ``(result document, LiveAligner, vehicle report)``."""
    from sim.scenario import load_scenario
    from sim.vehicle import Vehicle, VehicleOptions

    sc = load_scenario(scenario)
    site = sc.site.site
    sensor = sc.sensor_model()
    port = _free_udp_port()
    vehicle = Vehicle(f"udpout:127.0.0.1:{port}", VehicleOptions(scenario, seed=seed, speed=speed, flavor=flavor,
                                                                 loop=True))
    opts = RunOptions(connect=f"udpin:127.0.0.1:{port}", session=SessionOptions(method=method),
                      imu_rate_hz=min(sc.rate_hz, 100.0), timeout_s=max(5.0, 60.0 / speed))

    def emit(ev):
        if headless:
            sys.stdout.write(json.dumps(ev, default=_json_default) + "\n")
            sys.stdout.flush()

    dash = keys = None
    if not headless:
        from .dashboard import Dashboard, KeyReader

        dash, keys = Dashboard(console), KeyReader()

    async def main():
        live = LiveAligner(opts, site, sensor, load_convergence(sc.sensor), on_event=emit)
        if dash is not None:
            def show(st):
                dash.update([st])
                k = keys.read_keys()
                if "q" in k:
                    live.stop("quit")
                if "r" in k:
                    live.restart()

            live.on_status = show
        vtask = asyncio.create_task(vehicle.run())
        try:
            doc = await live.run()
        finally:
            vehicle.stop()
            report = await asyncio.gather(vtask, return_exceptions=True)
        return doc, live, report[0]

    if dash is not None:
        dash.start()
        keys.start()
    try:
        doc, live, report = asyncio.run(main())
    finally:
        if dash is not None:
            keys.stop()
            dash.stop()
    if json_out:
        from pathlib import Path

        Path(json_out).parent.mkdir(parents=True, exist_ok=True)
        Path(json_out).write_text(json.dumps(doc, indent=2, default=_json_default) + "\n")
    return doc, live, report
