"""``aligner monitor`` pointed at a running ``aligner run`` through a loopback UDP relay
shows what the aligner's own JSON says: phase, attitude, biases."""

import asyncio

import pytest

from aligner.service.config import load_convergence
from aligner.service.dashboard import render
from aligner.service.live import LiveAligner, RunOptions
from aligner.service.monitor import Monitor
from aligner.service.session import SessionOptions
from sim.scenario import load_scenario, simulate

from ._peer import Peer, Relay, free_port


async def _scene():
    r = simulate("mems", 4, duration_s=80.0)
    p_relay, p_aligner, p_monitor = free_port(), free_port(), free_port()
    relay = Relay(p_relay, p_aligner, p_monitor)
    await relay.start()
    mon = Monitor(f"udpin:127.0.0.1:{p_monitor}")
    events = []
    mtask = asyncio.create_task(mon.run(until=lambda m: any(a.final_status for a in m.aligners.values()),
                                        duration_s=40))
    live = LiveAligner(RunOptions(connect=f"udpin:127.0.0.1:{p_aligner}", session=SessionOptions(coarse_s=10.0),
                                  timeout_s=3.0), r.truth.site, load_scenario("mems").sensor_model(),
                       load_convergence("industrial-mems"), on_event=events.append)
    # 400 Hz through the Python relay: at 20x (8000 datagrams a second) a loaded host's
    # sockets dropped enough for the alignment to miss the end of the data
    peer = Peer(r.imu, p_relay, speed=10.0)
    run = asyncio.create_task(live.run())
    ptask = asyncio.create_task(peer.run())
    doc = await asyncio.wait_for(run, 60)
    await asyncio.wait_for(mtask, 30)
    ptask.cancel()
    await asyncio.gather(ptask, return_exceptions=True)
    relay.close()
    return doc, mon, [e["phase"] for e in events if e["event"] == "phase"]


def test_monitor_shows_what_the_aligner_published():
    doc, mon, phases = asyncio.run(_scene())
    assert doc["status"] == "aligned", (doc["message"], doc["warnings"], doc["input"], phases)
    assert list(mon.aligners) == [1]
    ra = mon.aligners[1]
    st = ra.status("test")
    seen = st.doc
    assert st.final_status == "aligned" and st.phase == "result"
    # every phase the aligner went through from the first data on reached the monitor, in
    # order, however short (a converged fine phase can last under the 1 Hz status period)
    assert phases[phases.index("coarse"):] == ["coarse", "fine", "result"], phases
    assert ra.phases[-3:] == ["coarse", "fine", "result"], ra.phases
    a, b = doc["attitude"], seen["attitude"]
    for k in ("roll_deg", "pitch_deg", "yaw_deg"):
        assert b[k] == pytest.approx(a[k], abs=2e-4)
    for i in range(3):
        assert b["sigma_deg"][i] == pytest.approx(a["sigma_deg"][i], rel=1e-3)
    assert b["heading_source"] == a["heading_source"] == "magnetometer"
    for key, unit in (("accel_bias", "ug"), ("gyro_bias", "dph")):
        assert seen[key]["observable"] == doc[key]["observable"]
        for x, y in zip(seen[key][f"value_{unit}"], doc[key][f"value_{unit}"]):
            assert (x is None and y is None) or x == pytest.approx(y, rel=1e-4)
    assert doc["message"].startswith(ra.message[:40])
    # and the dashboard draws it
    from rich.console import Console
    import io

    con = Console(record=True, width=80, height=24, file=io.StringIO(), force_terminal=True, color_system=None)
    con.print(render([st]))
    text = con.export_text()
    assert "aligned" in text, text
    from aligner.service.dashboard import with_sigma

    assert with_sigma(a["roll_deg"], a["sigma_deg"][0]) in text, text
    # the aligner's own warnings (STATUSTEXT "ALN ! ...") and its IMU rate (from the
    # vehicle's clock, ALN_IMUHZ), and only the keys the monitor acts on
    assert any("PX4 already calibrates its IMU" in w for w in st.warnings), st.warnings
    assert st.link.imu_rate_hz == pytest.approx(doc["input"]["rate_hz"], rel=1e-3)
    assert f"{doc['input']['rate_hz']:.1f} Hz" in text and "r restart" not in text and "tab/1-9 select" in text
    assert "at rest (0.0 s)" not in text


def test_the_heading_source_goes_out_before_the_result_text():
    """``aligner monitor`` may stop at the result's STATUSTEXT (as the scene above does):
    the result's heading source must have gone out before that text, not only with the
    next 1 Hz status, which may still carry an earlier phase's source (under load the
    monitor above showed ``none`` for a magnetometer heading). Every message goes through
    pymavlink's encoding and decoding."""
    from aligner.fine import Aiding
    from aligner.service.monitor import RemoteAligner
    from aligner.service.session import Session
    from drivers.links import mavlink2

    sc = load_scenario("mems")
    r = simulate(sc, 4, duration_s=80.0)
    s = Session(r.truth.site, sc.sensor_model(),
                Aiding(magnetometer=True, declination=r.truth.declination_rad, mag_hard_iron=tuple(r.truth.hard_iron)),
                SessionOptions(coarse_s=10.0), load_convergence("industrial-mems"))
    doc = None
    for i0 in range(0, len(r.imu), 100):
        doc = s.feed(r.imu[i0:i0 + 100])
        if doc is not None:
            break
    rec = doc or s.finish()
    assert rec.estimate.heading_source == "magnetometer"
    live = LiveAligner(RunOptions(connect=f"udpin:127.0.0.1:{free_port()}"), r.truth.site, sc.sensor_model())
    sent = []
    live._send = sent.append
    live._publish_result(rec)
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    dec = mavlink2.MAVLink(None)
    ra = RemoteAligner(1, 191)
    for m in sent:
        ra.add(dec.decode(bytearray(m.pack(enc))))
        if ra.final_status is not None:
            break  # where a monitor waiting for the result stops
    assert ra.final_status == "aligned"
    assert ra.doc()["attitude"]["heading_source"] == "magnetometer"
