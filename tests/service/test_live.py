"""``aligner run`` against a small MAVLink peer over real loopback UDP."""

import asyncio
import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from aligner.attitude import euler_to_dcm, quat_to_dcm
from aligner.record import AlignmentRecord
from aligner.service.config import load_convergence
from aligner.service.live import LiveAligner, LiveObserver, RunOptions, exit_code
from aligner.service.result import result_document
from aligner.service.session import SessionOptions
from drivers.publish import PHASES
from sim.scenario import load_scenario, simulate

from ._peer import Peer, free_port

pytestmark = pytest.mark.slow


def _site(r):
    return r.truth.site


async def _align(batch, r, speed=20.0, daemon=False, stop_on=None, stop_reason="SIGTERM", results=None, observer=None,
                 **opts):
    """Align ``batch`` sent by a Peer; stop once ``results`` results are in, or once
    ``stop_on(events)`` holds (both bounded: 60 s), else at the end of the data."""
    port = free_port()
    events = []
    sc_sensor = load_scenario("mems")
    live = LiveAligner(
        RunOptions(connect=f"udpin:127.0.0.1:{port}", session=SessionOptions(coarse_s=10.0, **opts), daemon=daemon,
                   timeout_s=3.0),
        _site(r), sc_sensor.sensor_model(), load_convergence("industrial-mems"), on_event=events.append,
        observer=observer)
    peer = Peer(batch, port, speed=speed)
    run = asyncio.create_task(live.run())
    ptask = asyncio.create_task(peer.run())
    if results is not None:  # stop once that many results are in (bounded: 60 s)
        t_end = time.monotonic() + 60.0
        while len(live.results) < results and time.monotonic() < t_end and not run.done():
            await asyncio.sleep(0.05)
        live.stop(stop_reason)
    elif stop_on is not None:
        t_end = time.monotonic() + 60.0
        while not stop_on(events) and time.monotonic() < t_end and not run.done():
            await asyncio.sleep(0.05)
        live.stop(stop_reason)
    doc = await asyncio.wait_for(run, 60)
    ptask.cancel()
    await asyncio.gather(ptask, return_exceptions=True)
    return doc, live, peer, events


class _Seen(LiveObserver):
    """An observer that counts what it is shown; ``take``: it keeps the batches."""

    def __init__(self, take=False):
        self.take, self.n_msg, self.n_imu, self.batches, self.feeds = take, 0, 0, [], []

    def message(self, t_arr, msg):
        self.n_msg += 1
        self.n_imu += msg.get_type() == "HIGHRES_IMU"

    def frames(self, name, times, rec):
        self.n_msg += len(times)
        self.n_imu += len(times) if name == "HIGHRES_IMU" else 0

    def batch(self, batch):
        self.batches.append(len(batch))
        return self.take

    def fed(self, batch, doc, cpu_s):
        self.feeds.append((len(batch), doc is not None, cpu_s))


def test_an_observer_sees_the_messages_the_batches_and_each_feed():
    """LiveObserver, the hook instead of a subclass: every message and IMU frame block
    the ingest takes, every batch of the chosen stream and each feed of the session; a
    batch the observer takes is counted and never reaches the estimator."""
    r = simulate("mems", 0, duration_s=80.0)
    seen = _Seen()
    doc, live, _, _ = asyncio.run(_align(r.imu, r, observer=seen))
    assert doc["status"] == "aligned", doc["message"]
    assert seen.n_msg == live.ingested and 0 < sum(seen.batches) <= seen.n_imu
    assert sum(seen.batches) == live.input_info["samples"]
    assert 0 < sum(n for n, _, _ in seen.feeds) <= sum(seen.batches)
    assert [d for _, d, _ in seen.feeds].count(True) <= 1 and all(c >= 0.0 for _, _, c in seen.feeds)
    taker = _Seen(take=True)
    doc, live, _, _ = asyncio.run(_align(r.imu[:2000], r, observer=taker))
    assert taker.feeds == [] and live.session is None and doc["status"] == "link_lost"  # (the data ended, unaligned)
    assert 0 < sum(taker.batches) == live.input_info["samples"] <= taker.n_imu


def test_live_alignment_over_udp_phases_messages_and_result():
    r = simulate("mems", 0, duration_s=80.0)
    doc, live, peer, events = asyncio.run(_align(r.imu, r))
    assert doc["status"] == "aligned", doc["message"]
    assert exit_code(doc, live) == 0
    # the stream was asked for: SET_MESSAGE_INTERVAL for HIGHRES_IMU (id 105), 100 Hz
    assert peer.requests and peer.requests[0] == (105, pytest.approx(1e4))
    phases = [e["phase"] for e in events if e["event"] == "phase"]
    order = [PHASES.index(p) for p in phases]
    assert order == sorted(order) and {"waiting_for_imu", "waiting_for_rest", "coarse", "fine", "result"} <= set(phases)
    # what the vehicle got: our heartbeat, the attitude matching the JSON, the biases, the text
    hb = [m for m in peer.of("HEARTBEAT") if m.get_srcComponent() == 191]
    assert hb and hb[0].type == 18 and hb[0].autopilot == 8 and hb[0].get_srcSystem() == 1
    assert hb[0].system_status == 2 or any(m.system_status == 2 for m in hb)  # CALIBRATING while aligning
    att = peer.of("ATTITUDE_QUATERNION_COV")[-1]
    a = doc["attitude"]
    C = euler_to_dcm(*np.deg2rad([a["roll_deg"], a["pitch_deg"], a["yaw_deg"]]))
    assert np.allclose(quat_to_dcm(np.array(att.q)), C, atol=1e-5)
    assert math.sqrt(att.covariance[0]) == pytest.approx(math.radians(a["sigma_deg"][0]), rel=1e-4)
    vec = {m.name: m for m in peer.of("DEBUG_VECT")}
    assert {"ACCBIAS", "GYRBIAS", "ACCSIG", "GYRSIG"} <= set(vec)
    gz = doc["gyro_bias"]["value_dph"][2] * 4.84813681109536e-06
    assert vec["GYRBIAS"].z == pytest.approx(gz, rel=1e-4)
    assert math.isnan(vec["ACCBIAS"].x)  # unobservable at one orientation: NaN, not a number
    texts = " ".join(m.text for m in peer.of("STATUSTEXT"))
    assert "ALN fine alignment" in texts and "ALN aligned" in texts
    assert not {"ODOMETRY", "ATT_POS_MOCAP", "VISION_POSITION_ESTIMATE"} & {m.get_type() for m in peer.received}
    # accuracy of the live result as the core's: magnetic heading, level within its sigma
    e = np.rad2deg(r.truth.euler_rad[-1])
    assert abs((a["yaw_deg"] - e[2] + 180) % 360 - 180) < 1.5
    assert abs(a["roll_deg"] - e[0]) < 3 * a["sigma_deg"][0]


def test_a_peer_at_20x_real_time_aligns_from_its_own_timestamps():
    r = simulate("mems", 3, duration_s=80.0)
    doc, live, peer, events = asyncio.run(_align(r.imu, r, speed=25.0))
    assert doc["status"] == "aligned", doc["message"]
    assert doc["input"]["duration_s"] > 25.0  # vehicle seconds, not the few wall seconds it took
    assert doc["input"]["rate_hz"] == pytest.approx(r.imu.rate_hz, rel=0.01)  # the vehicle's clock, not ours


@pytest.mark.parametrize("reason, code", [("SIGTERM", 143), ("quit", 130)])
def test_sigterm_or_q_in_fine_alignment_writes_a_partial_result(reason, code):
    r = simulate("mems", 1, duration_s=200.0)
    def fine_with_an_attitude(events):
        return any(e["event"] == "status" and e["phase"] == "fine" and e["attitude"] for e in events)

    doc, live, peer, events = asyncio.run(_align(r.imu, r, speed=10.0, stop_on=fine_with_an_attitude,
                                                 stop_reason=reason, early_stop=False))
    assert doc["interrupted"] == reason and exit_code(doc, live) == code
    # its own status, never "aligned": a few seconds of fine alignment, sigmas above target
    assert doc["status"] == "interrupted" and f"interrupted by {reason} after" in doc["message"]
    assert doc["attitude"] is not None and "the estimate so far is attached" in doc["message"]
    level = max(doc["attitude"]["sigma_deg"][:2])
    assert level > load_convergence("industrial-mems").level_sigma_deg and "not converged yet" in doc["message"]
    assert any(e["event"] == "phase" and e["phase"] == "fine" for e in events)  # it was in fine alignment
    texts = " ".join(m.text for m in peer.of("STATUSTEXT"))
    assert f"stopped by {reason}" in texts


def test_daemon_rest_turn_rest_gives_two_results():
    sc = load_scenario("mems")
    r = simulate(sc, 2, duration_s=200.0)
    b = r.imu
    # rest, a 90-deg turn at 70 s (3 s at 30 deg/s), rest again: the gyro sees the turn
    from aligner.imu import ImuBatch

    g = b.gyro.copy()
    turn = (b.t > b.t[0] + 70.0) & (b.t <= b.t[0] + 73.0)
    g[turn, 2] += np.deg2rad(30.0)
    batch = ImuBatch(b.t, g, b.accel, b.mag, b.accel_lsb, b.gyro_lsb)
    # (12x: at 25x a host loaded by the rest of the suite drops datagrams by the thousand, and the
    # second rest then ends in link_lost, correctly, but not what this test is about)
    doc, live, peer, events = asyncio.run(_align(batch, r, speed=12.0, daemon=True, results=2, fine_s=30.0))
    assert len(live.results) == 2, [d.message for d in live.results]
    first, second = (result_document(d) for d in live.results)
    assert first["status"] == "aligned" and second["status"] == "aligned"
    assert second["input"]["aligned_s"] > 0 and any("moved after result 1" in w for w in second["warnings"])
    assert any(e["event"] == "motion" for e in events)
    # one status line a second: the 1 Hz one, not again with each NAMED_VALUE_FLOAT (two
    # identical lines a second, the samples between them none); every vehicle time
    # rounded as the status's own
    st = [e for e in events if e["event"] == "status" and e["samples"] > 0]
    same = sum(a == b for a, b in zip(st, st[1:]))
    assert len(st) >= 6 and same < len(st) / 4, (same, len(st))
    assert all(e["t_vehicle"] is None or e["t_vehicle"] == round(e["t_vehicle"], 3) for e in events
               if e["event"] in ("phase", "status", "guidance")), [e for e in events if e["event"] == "phase"]


def test_a_restart_while_a_step_runs_leaves_the_old_alignment_behind():
    # the restart (the dashboard's r, a ground station's command) lands on the event loop
    # while the estimator's worker runs the first step of a batch that holds several: the
    # steps left must not feed the alignment it left behind (they fed None: "internal
    # error in the estimate_loop task"), and what that step gave is not a result
    r = simulate("mems", 2, duration_s=150.0)

    class RestartMidBatch(LiveObserver):
        live = loop = released = None
        armed = done = False

        def batch(self, batch):
            self.loop = asyncio.get_running_loop()
            s = self.live.session
            self.armed = (not self.done and s is not None and s.phase == "fine"
                          and len(batch) >= 2 * batch.rate_hz)  # (several one-second steps)
            return False

        def fed(self, batch, rec, cpu_s):
            if self.armed:
                self.armed, self.done = False, True
                self.loop.call_soon_threadsafe(self.live.restart)  # before the step's own hand-back
                self.loop.call_soon_threadsafe(self.released.set)

    async def go():
        port = free_port()
        events = []
        obs = RestartMidBatch()
        live = LiveAligner(RunOptions(connect=f"udpin:127.0.0.1:{port}", session=SessionOptions(coarse_s=10.0),
                                      timeout_s=3.0, estimate_every_s=0.3),
                           _site(r), load_scenario("mems").sensor_model(), load_convergence("industrial-mems"),
                           on_event=events.append, observer=obs)
        obs.live = live
        # the vehicle's data after 30 s wait for the restart: a loaded host's estimator may
        # hold everything sent so far in one backlog, which the restart leaves behind, and
        # the new alignment still needs data of its own
        released = asyncio.Event()
        obs.released = released
        peer = Peer(r.imu, port, speed=25.0, hold_at_s=30.0, release=released)
        run = asyncio.create_task(live.run())
        ptask = asyncio.create_task(peer.run())
        doc = await asyncio.wait_for(run, 60)
        ptask.cancel()
        await asyncio.gather(ptask, return_exceptions=True)
        return doc, live, obs

    doc, live, obs = asyncio.run(go())
    assert obs.done, "no batch of several steps came in fine alignment"
    assert doc["status"] == "aligned", (doc["message"], doc["warnings"], doc["input"])
    assert "alignment restarted by the operator" in doc["warnings"]
    assert len(live.results) == 1  # the new alignment's, not the abandoned one's


def test_run_without_a_vehicle_is_link_lost_with_a_clear_sentence(tmp_path):
    port = free_port()
    out = tmp_path / "r.json"
    pr = subprocess.run([sys.executable, "-m", "aligner", "run", "--connect", f"udpin:127.0.0.1:{port}", "--lat", "47",
                         "--timeout-s", "1", "--headless", "--json", str(out)], capture_output=True, text=True, timeout=60)
    assert pr.returncode == 6, pr.stderr
    doc = json.loads(out.read_text())
    assert doc["status"] == "link_lost" and "no IMU data" in doc["message"] and "Traceback" not in pr.stderr
    # why no stream was asked for: the request waits for the vehicle's heartbeat
    assert "no HEARTBEAT either; no stream asked for yet: that waits for the vehicle's HEARTBEAT" in doc["message"]
    lines = [json.loads(x) for x in pr.stdout.splitlines()]
    assert lines[-1]["event"] == "result" and lines[-1]["result"]["status"] == "link_lost"


def test_sigterm_to_the_process_exits_143_with_the_partial_result(tmp_path):
    port = free_port()
    out = tmp_path / "r.json"
    p = subprocess.Popen([sys.executable, "-m", "aligner", "run", "--connect", f"udpin:127.0.0.1:{port}", "--lat", "47",
                          "--timeout-s", "30", "--headless", "--json", str(out)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # wait until it is up (its first status line)
            line = p.stdout.readline()
            if '"event": "status"' in line:
                break
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 143 and "Traceback" not in err
    doc = json.loads(out.read_text())
    assert doc["interrupted"] == "SIGTERM"
    # no vehicle: stopped before a result, so interrupted (its own status), with no estimate
    assert doc["status"] == "interrupted" and doc["attitude"] is None and "no IMU data had arrived" in doc["message"]


def test_a_20_khz_flood_does_not_block_the_reader_and_drops_are_counted():
    """A sender thread floods HIGHRES_IMU at 20 kHz (vehicle clock too) for 2 s while the
    aligner runs its estimator; the reader parses what arrives without waiting on the
    estimator, and every message is either consumed or counted as dropped."""
    import socket as so
    import threading

    from pymavlink.dialects.v20 import common as mv

    async def scene():
        port = free_port()
        r = simulate("mems", 0, duration_s=5.0)
        live = LiveAligner(RunOptions(connect=f"udpin:127.0.0.1:{port}", session=SessionOptions(coarse_s=1.0),
                                      timeout_s=2.0, send=False, queue_size=2000), r.truth.site, load_scenario("mems").sensor_model(),
                           load_convergence("industrial-mems"))
        run = asyncio.create_task(live.run())
        for _ in range(1000):  # until the link's socket is bound (a datagram sent before is refused, uncounted)
            if live.link is not None and live.link.is_open:
                break
            await asyncio.sleep(0.01)
        mav = mv.MAVLink(None, srcSystem=1, srcComponent=1)
        n = 40000
        frames = [mv.MAVLink_highres_imu_message(int(k * 50), 0.01, -0.02, -9.79, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0
                                                 ).pack(mav) for k in range(n)]
        sent = [0]

        def flood():
            s = so.socket(so.AF_INET, so.SOCK_DGRAM)
            t0 = time.perf_counter()
            for k, f in enumerate(frames):
                if k % 20 == 0:
                    while time.perf_counter() - t0 < k / 20000.0:  # 20 kHz, in bursts of 20
                        time.sleep(0.0002)
                s.sendto(f, ("127.0.0.1", port))
                sent[0] += 1
            s.close()

        th = threading.Thread(target=flood)
        th.start()
        while th.is_alive():
            await asyncio.sleep(0.05)
        doc = await asyncio.wait_for(run, 30)  # the stream stops: link_lost after 2 s
        return sent[0], live, doc

    sent, live, doc = asyncio.run(scene())
    st = live.link.stats
    assert sent == 40000
    # the reader took a good share of the datagrams (the rest the kernel dropped, counted
    # below: a Python sender, the aligner, its estimator and the rest of the suite share 2
    # cores here, so the share varies from about 40 to 90 %)
    assert st.messages >= 0.3 * sent
    # nothing went uncounted: what was parsed was consumed or dropped from the bounded
    # queue (at most a queue's worth still waiting at the end); the datagrams the reader
    # thread dropped unread (the event loop that far behind) and those the kernel lost for
    # want of buffer are counted too
    queue_dropped = live.link.dropped - live.link.reader_dropped
    assert st.messages - 2000 <= live.ingested + queue_dropped <= st.messages
    assert live.kernel_dropped == sent - st.messages - live.link.reader_dropped
    assert doc["input"]["dropped"] >= live.link.dropped + live.kernel_dropped and doc["status"] == "link_lost"


def _bad_batch(kind):
    from aligner.imu import ImuBatch

    r = simulate("mems", 0, duration_s=60.0)
    b = r.imu
    a, g = b.accel.copy(), b.gyro.copy()
    if kind == "in_g":
        a = a / 9.80665
    elif kind == "nan":
        g[1000:1020, 1] = np.nan
    return ImuBatch(b.t, g, a, b.mag), r


def test_live_accelerometers_in_g_are_refused_naming_the_mistake():
    batch, r = _bad_batch("in_g")
    doc, live, peer, _ = asyncio.run(_align(batch, r))
    assert doc["status"] == "bad_input" and "looks like g units" in doc["message"] and exit_code(doc, live) == 4
    texts = " ".join(m.text for m in peer.of("STATUSTEXT"))
    assert "ALN bad_input" in texts  # the vehicle is told too


def test_live_nan_samples_are_dropped_counted_and_the_alignment_goes_on():
    batch, r = _bad_batch("nan")
    doc, live, _, _ = asyncio.run(_align(batch, r))
    assert doc["status"] == "aligned"
    assert any("20 of" in w and "NaN or Inf" in w for w in doc["warnings"])


def test_a_serial_device_that_disappears_ends_in_link_lost_without_a_traceback():
    import threading

    from pymavlink.dialects.v20 import common as mv

    master, slave = os.openpty()
    path = os.ttyname(slave)
    r = simulate("mems", 0, duration_s=30.0)
    mav = mv.MAVLink(None, srcSystem=1, srcComponent=1)
    b = r.imu

    def feed():  # 15 s of vehicle time at 10x, then the device goes away
        t0 = time.monotonic()
        for k in range(0, 6000):
            while time.monotonic() - t0 < b.t[k] / 10.0:
                time.sleep(0.002)
            a, g = b.accel[k], b.gyro[k]
            try:
                os.write(master, mv.MAVLink_highres_imu_message(int(b.t[k] * 1e6), *a, *g, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0
                                                                ).pack(mav))
            except OSError:
                return
        os.close(master)

    async def scene():
        sc = load_scenario("mems")
        live = LiveAligner(RunOptions(connect=f"{path},115200", session=SessionOptions(coarse_s=10.0, fine_s=600.0,
                                                                                     early_stop=False),
                                      timeout_s=1.5, send=False), r.truth.site, sc.sensor_model(),
                           load_convergence("industrial-mems"))
        th = threading.Thread(target=feed)
        th.start()
        doc = await asyncio.wait_for(live.run(), 60)
        th.join()
        return doc, live

    doc, live = asyncio.run(scene())
    os.close(slave)
    assert doc["status"] == "link_lost" and "stopped" in doc["message"] and exit_code(doc, live) == 6
    assert doc["attitude"] is not None  # the fine alignment so far is attached


def _imu_datagrams():
    """A stream with everything the ingest path treats specially: HIGHRES_IMU with a
    truncated MAVLink 2 payload (id 0) and as MAVLink 1, a second instance interleaved, a
    sample without gyro fields, NaN, a repeated stamp, a gap, a reboot, a damaged frame,
    two frames in one datagram, a heartbeat, and another vehicle's RAW_IMU (one sample
    clipped at the int16 limit) and SCALED_IMU2."""
    from drivers.links import mavlink2 as mv

    e1 = mv.MAVLink(None, srcSystem=1, srcComponent=1)
    e2 = mv.MAVLink(None, srcSystem=2, srcComponent=1)
    out = []

    def hr(k, us, inst=0, upd=0x1FFF, v1=False, nan=False):
        x = float("nan") if nan else 0.01 * math.sin(k)
        m = mv.MAVLink_highres_imu_message(us, 0.1 + 1e-3 * k, -0.2, -9.8 + x, 1e-3 * k, x, -2e-3, 0.2, 0.01, 0.4,
                                           1000.0, 0.0, 0.0, 20.0 + k, upd, inst)
        return m.pack(e1, force_mavlink1=v1)

    us = 10_000_000
    for k in range(400):
        us += 1000
        if k == 120:
            us += 5000  # five samples missing
        if k == 300:
            us -= 10_000_000  # a reboot: the clock goes back 10 s
        out.append(hr(k, us, v1=(40 <= k < 60), nan=(k == 77), upd=(0x1C7 if k == 88 else 0x1FFF)))
        if 150 <= k < 170:
            out.append(hr(k, us + 300, inst=1))  # a second IMU instance
        if k == 200:
            out.append(out[-1])  # the same sample again (a repeated stamp)
        if k == 210:
            bad = bytearray(hr(k, us + 500))
            bad[20] ^= 0xFF  # a damaged frame
            out.append(bytes(bad))
        if k == 250:
            out.append(mv.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(e1))
        if k == 260:
            out[-1] = out[-1] + hr(k, us + 400)  # two frames in one datagram
        if k % 4 == 0:
            g = 32767 if k == 100 else 5 * (k % 7)
            out.append(mv.MAVLink_raw_imu_message(us, 3, -2, -1000, g, 4, -5, 100, 200, 300, 0, 25).pack(e2))
            out.append(mv.MAVLink_scaled_imu2_message(us // 1000, 3, -2, -1000, 1, 4, -5, 100, 200, 300, 25).pack(e2))
    return out


def test_imu_blocks_and_messages_give_the_same_samples_and_counts():
    """The live ingest takes runs of plain IMU frames as blocks (no message object per
    sample); on a stream full of special cases, over real loopback UDP, it must end with
    exactly the samples and counts of the message-by-message path."""
    from drivers.links import MavLink

    data = _imu_datagrams()
    r = simulate("self-tactical", 0, duration_s=1.0)

    async def main(blocks):
        port = free_port()
        link = await MavLink(f"udpin:127.0.0.1:{port}", deliver_s=5.0, read_batch_s=0.5).open()
        live = LiveAligner(RunOptions(connect=f"udpin:127.0.0.1:{port}"), _site(r), load_scenario("self-tactical").sensor_model())
        link.sink = live._on_message
        if blocks:
            def frames(*block):
                live.block_frames = getattr(live, "block_frames", 0) + len(block[3]) * live._on_frames(*block)
            link.frame_sink = frames
        tx = __import__("socket").socket(__import__("socket").AF_INET, __import__("socket").SOCK_DGRAM)
        n = 0
        for i0 in range(0, len(data), 97):  # bursts, handed over in between
            for d in data[i0:i0 + 97]:
                tx.sendto(d, ("127.0.0.1", port))
            await asyncio.sleep(0.02)
            n += link.drain(kernel=True)
        await asyncio.sleep(0.05)
        n += link.drain(kernel=True)
        tx.close()
        await link.close()
        return live, link, n

    slow, slink, n_slow = asyncio.run(main(False))
    fast, flink, n_fast = asyncio.run(main(True))
    a, b = slow.assembler, fast.assembler
    assert n_slow == n_fast and slow.ingested == fast.ingested > 500
    assert fast.block_frames > 400  # (most samples did go as blocks)
    assert (slink.stats.messages, slink.stats.corrupt, slink.stats.bytes_in) == (
        flink.stats.messages, flink.stats.corrupt, flink.stats.bytes_in)
    assert slink.stats.corrupt == 1
    for name in ("counts", "nonfinite", "saturated", "dropped", "repeated", "missing", "reboots"):
        assert getattr(a, name) == getattr(b, name), name
    assert len(a.counts) == 4 and sum(a.nonfinite.values()) == 1 and sum(a.saturated.values()) == 1
    assert sum(a.reboots.values()) == 3 and sum(a.repeated.values()) == 1  # (both vehicles use the clock that goes back)
    assert sum(a.missing.values()) >= 5  # the five-sample gap at least
    for key in a.counts:
        x, y = a.take(key), b.take(key)
        assert len(x) > 0
        for f in ("t", "gyro", "accel", "mag"):
            np.testing.assert_array_equal(getattr(x, f), getattr(y, f), err_msg=f"{key} {f}")


def test_daemon_sees_a_turn_that_begins_and_ends_within_one_batch():
    """After a result the daemon watches for motion. A backlog (or a vehicle far faster
    than real time on a loaded host) can bring the whole turn and the rest after it in
    one batch: the motion is seen, and the next alignment starts, though the detector is
    at rest again by the batch's end."""
    from aligner.imu import ImuBatch

    r = simulate(load_scenario("mems"), 2, duration_s=60.0)
    b = r.imu
    g = b.gyro.copy()
    g[(b.t > b.t[0] + 20.0) & (b.t <= b.t[0] + 23.0), 2] += np.deg2rad(30.0)  # a 90-deg turn
    events = []
    live = LiveAligner(RunOptions(connect="udpin:127.0.0.1:0", daemon=True, send=False),
                       _site(r), load_scenario("mems").sensor_model(), load_convergence("industrial-mems"),
                       on_event=events.append)
    live.results.append(AlignmentRecord("aligned", "", "proposed"))  # (as after a first result)
    live._watch(ImuBatch(b.t, g, b.accel, b.mag, b.accel_lsb, b.gyro_lsb))
    assert [e["event"] for e in events if e["event"] == "motion"] == ["motion"]
    assert live.session is not None and live.phase == "waiting_for_rest"
    assert any("moved after result 1" in w for w in live.warnings)
