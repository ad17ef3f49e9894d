"""End to end: the emulated vehicle (sim.vehicle) and the live aligner in one event loop,
over real loopback links (UDP, TCP either way round, a pseudo-terminal serial pair), both
autopilot flavours, faster than real time. The results must meet the core's accuracy
tests (tests/aligner/test_accuracy.py, tests/drivers/test_replay_sim.py), and what the
vehicle received must be the JSON result.

Matrix: each transport x flavour once, each scenario at least once:

    udp          px4        two-position   (600 s scenario, 40x)
    udp          ardupilot  mems-scaled    (RAW_IMU asked for: int16)
    tcp          px4        paper          (aligner the server; reference attitude)
    tcp-reverse  ardupilot  self-tactical  (vehicle the server)
    pty          px4        mems-scaled    (SCALED_IMU boot stream and asked for)
    pty          ardupilot  two-position

then the faults, each with its documented behaviour.
"""

import math

import numpy as np
import pytest

from aligner.service.config import load_convergence
from aligner.record import STATUS_EXIT
from aligner.service.session import SessionOptions
from drivers.publish import PHASES
from sim.vehicle import VehicleOptions

from ._harness import check_vehicle_got_the_result, run_pair

pytestmark = pytest.mark.slow

Z_BIAS = 3.5  # as the core's paper test: 3.5 sigma per value


def _report(out, what=""):
    e = out.euler_error_deg() if out.doc["attitude"] else [math.nan] * 3
    sig = out.doc["attitude"]["sigma_deg"] if out.doc["attitude"] else None
    print(f"\n[{out.transport}/{out.vehicle.options.flavor}] {out.vehicle.scenario.name} {what}: {out.doc['status']} "
          f"heading error {e[2]:.4f} deg, sigma {sig}, wall {out.wall_s:.1f} s, "
          f"vehicle {out.vehicle.time_s:.0f} s; input {out.doc['input']}")


def _common(out, flavor, message="HIGHRES_IMU", clean=True):
    """What every good run shows: aligned, exit 0, the phases in order, the stream asked for
    and accepted, the autopilot named, the vehicle holding the result."""
    doc = out.doc
    assert doc["status"] == "aligned", doc["message"]
    assert out.code == 0
    phases = [e["phase"] for e in out.events if e["event"] == "phase"]
    order = [PHASES.index(p) for p in phases]
    assert order == sorted(order), phases
    assert {"waiting_for_imu", "waiting_for_rest", "coarse", "fine", "result"} <= set(phases), phases
    first = out.requests()[0]
    assert first["kind"] == "COMMAND_LONG" and first["message"] == message, first
    assert first["interval_us"] == pytest.approx(1e4) and first["result"] == "ACCEPTED"
    inp = doc["input"]
    assert inp["message"] == message and inp["autopilot"] == {"px4": "PX4", "ardupilot": "ArduPilot"}[flavor]
    assert inp["source"] == out.live.opts.connect
    if clean:
        # a stream transport loses nothing; UDP on loopback may lose a datagram under load
        assert inp["corrupt"] == 0
        assert inp["dropped"] == 0 if out.transport != "udp" else inp["dropped"] <= 0.01 * inp["samples"]
        # by the vehicle's clock: 100 Hz as asked; ardupilot sends nothing before it is asked,
        # px4 its 50 Hz boot stream until the request (its first HEARTBEAT after the link is up)
        if flavor == "ardupilot":
            assert inp["rate_hz"] == pytest.approx(100.0, rel=0.005), inp
        else:
            assert 95.0 <= inp["rate_hz"] <= 100.5, inp
    hb = [f for _, n, f in out.vehicle.received if n == "HEARTBEAT"]
    assert hb and all(f["type"] == 18 and f["autopilot"] == 8 for f in hb)  # onboard controller, never a GCS
    # CALIBRATING while aligning, at 1 Hz throughout (the publish loop lives as long as the run)
    assert any(f["system_status"] == 2 for f in hb)
    assert len(hb) >= int(out.wall_s) - 1, (len(hb), out.wall_s)
    att = [t for t, n, _ in out.vehicle.received if n == "ATTITUDE_QUATERNION_COV"]
    assert len(att) >= 2, att  # the running estimate as well as the result
    assert not {"ODOMETRY", "ATT_POS_MOCAP", "VISION_POSITION_ESTIMATE"} & set(out.summary["counts"])
    check_vehicle_got_the_result(out)


def _biases_within(out, z=Z_BIAS):
    ea, sa, eg, sg = out.bias_errors()
    for name, e, s in (("accel", ea, sa), ("gyro", eg, sg)):
        ok = np.isfinite(e)
        assert np.all(np.abs(e[ok]) <= z * s[ok]), (name, e, s)


# ----------------------------------------------------------------------------- scenarios


def _two_position(out):
    doc = out.doc
    e = out.euler_error_deg()
    sig = np.array(doc["attitude"]["sigma_deg"])
    assert doc["attitude"]["heading_source"] == "gyrocompass"
    assert sig[2] < 0.5 and abs(e[2]) <= 3 * sig[2], (e, sig)
    assert np.all(np.abs(e[:2]) <= 3 * sig[:2] + 1e-3), (e, sig)
    assert abs(doc["attitude"]["yaw_deg"] - 225.0) < 1.0  # the attitude after the 180 deg turn
    assert all(doc["accel_bias"]["observable"]) and all(v is not None for v in doc["accel_bias"]["value_ug"])
    assert doc["gyro_bias"]["observable"][0] and doc["gyro_bias"]["observable"][1]
    _biases_within(out, 3.0)
    assert any("changed orientation" in w for w in doc["warnings"]), doc["warnings"]
    assert doc["input"]["fine_s"] > 300.0  # the result needed the second orientation


def _mems_scaled(out, message):
    doc = out.doc
    assert doc["input"]["message"] == message and doc["input"]["stream"].startswith(message)
    assert doc["attitude"]["heading_source"] == "magnetometer"
    assert any("cannot see Earth rate" in w for w in doc["warnings"])
    assert abs(out.euler_error_deg()[2]) < 1.5  # WMM declination, calibrated compass
    assert all(doc["gyro_bias"]["observable"])
    _biases_within(out)
    assert out.summary["counts"].get("COMMAND_LONG", 0) >= 1


def test_udp_px4_two_position():
    out = run_pair("two-position", transport="udp", flavor="px4", speed=40.0, duration_s=420.0,
                   session=SessionOptions(coarse_s=30.0), limit_s=60.0)
    _report(out)
    _common(out, "px4")
    _two_position(out)


def test_pty_ardupilot_two_position():
    out = run_pair("two-position", transport="pty", flavor="ardupilot", speed=40.0, duration_s=420.0,
                   session=SessionOptions(coarse_s=30.0), limit_s=60.0)
    _report(out)
    _common(out, "ardupilot")
    _two_position(out)
    assert out.vehicle.streams == {"HIGHRES_IMU": 100.0}  # ardupilot streams only what it was asked for


def test_udp_ardupilot_mems_scaled_raw_imu():
    out = run_pair("mems-scaled", transport="udp", flavor="ardupilot", speed=20.0, duration_s=70.0,
                   session=SessionOptions(coarse_s=10.0), message="RAW_IMU")
    _report(out)
    _common(out, "ardupilot", message="RAW_IMU")
    _mems_scaled(out, "RAW_IMU")


def test_pty_px4_mems_scaled_scaled_imu():
    out = run_pair("mems-scaled", transport="pty", flavor="px4", speed=20.0, duration_s=70.0, boot_message="SCALED_IMU",
                   session=SessionOptions(coarse_s=10.0), message="SCALED_IMU")
    _report(out)
    _common(out, "px4", message="SCALED_IMU")
    _mems_scaled(out, "SCALED_IMU")


def test_tcp_px4_paper_with_reference_attitude():
    out = run_pair("paper", transport="tcp", flavor="px4", speed=30.0, duration_s=150.0,
                   session=SessionOptions(coarse_s=20.0), reference=True, measured_gravity=True)
    _report(out)
    _common(out, "px4")
    doc = out.doc
    assert doc["attitude"]["heading_source"] == "reference" and "reference" in doc["aiding"]
    e = out.euler_error_deg()
    assert np.all(np.abs(e) < 1e-3), e  # the reference is the truth, to 1e-5 deg
    assert all(doc["accel_bias"]["observable"]) and all(doc["gyro_bias"]["observable"])
    _biases_within(out)
    # at the noise limit of the data used: VRW / sqrt(T), ARW / sqrt(T)
    T = doc["input"]["aligned_s"]
    lim_a = 10.0 / math.sqrt(T)  # micro-g (VRW 10 micro-g/sqrt(Hz))
    lim_g = 0.005 * 60.0 / math.sqrt(T)  # deg/h (ARW 0.005 deg/sqrt(h) = 0.3 deg/h/sqrt(Hz))
    ea, sa, eg, sg = out.bias_errors()
    assert np.all((0.5 * lim_a <= sa) & (sa <= 2.0 * lim_a)), (sa, lim_a)
    assert np.all((0.5 * lim_g <= sg) & (sg <= 2.0 * lim_g)), (sg, lim_g)


def test_tcp_reverse_ardupilot_self_tactical():
    out = run_pair("self-tactical", transport="tcp-reverse", flavor="ardupilot", speed=20.0, duration_s=130.0,
                   session=SessionOptions(coarse_s=20.0, fine_s=90.0))
    _report(out)
    _common(out, "ardupilot")
    doc = out.doc
    e = out.euler_error_deg()
    assert doc["attitude"]["heading_source"] == "gyrocompass"
    assert abs(e[2]) == pytest.approx(10.5, abs=1.1), e  # the single-position limit, Dg_E / (W cos L)
    assert doc["attitude"]["sigma_deg"][2] > abs(e[2])  # and its sigma covers it
    assert doc["accel_bias"]["value_ug"][:2] == [None, None] and doc["gyro_bias"]["value_dph"][:2] == [None, None]
    assert doc["accel_bias"]["observable"][:2] == [False, False] and doc["gyro_bias"]["observable"][:2] == [False, False]
    assert doc["observability"]["unobservable_combinations"] == 3
    dv = out.summary["debug_vect"]
    assert math.isnan(dv["ACCBIAS"]["x"]) and math.isnan(dv["ACCBIAS"]["y"]) and math.isfinite(dv["ACCBIAS"]["z"])
    assert math.isnan(dv["GYRBIAS"]["x"]) and math.isnan(dv["GYRBIAS"]["y"]) and math.isfinite(dv["GYRBIAS"]["z"])
    assert doc["input"]["fine_s"] == pytest.approx(90.0, abs=0.05)  # gyrocompassing runs to the fine limit, to the sample
    _biases_within(out)


# ----------------------------------------------------------------------------- faults

MEMS = dict(speed=20.0, duration_s=80.0, session=SessionOptions(coarse_s=10.0))


def _mems_ok(out):
    assert out.doc["status"] == "aligned", out.doc["message"]
    assert out.code == 0
    assert out.doc["attitude"]["heading_source"] == "magnetometer"
    assert abs(out.euler_error_deg()[2]) < 1.5
    _biases_within(out)
    check_vehicle_got_the_result(out)


def test_drop_and_duplicate_are_counted_and_harmless():
    # over TCP: nothing else is lost, so the counts are the faults'
    out = run_pair("mems", transport="tcp", flavor="px4", vehicle_kw=dict(drop=0.05, duplicate=0.05), **MEMS)
    _report(out, "drop 5 %, duplicate 5 %")
    _mems_ok(out)
    f, inp = out.vehicle.faults, out.doc["input"]
    assert f["dropped"] > 0 and f["duplicated"] > 0
    # the repeats are dropped and counted (up to the result: the vehicle went on a little)
    assert 0.5 * f["duplicated"] <= inp["dropped"] <= f["duplicated"], (inp, f)
    # the lost ones are simply not there: 100 Hz asked for, about 95 Hz in the data (a little
    # less: the px4 boot rate of 50 Hz until the request, a vehicle second after the connect)
    assert 88.0 <= inp["rate_hz"] <= 97.5, inp
    assert inp["corrupt"] == 0
    # and counted: each drop is a missing sample (a drop next to the 50 -> 100 Hz switch may
    # hide in the rate change), each duplicate a repeated one
    assert 0.8 * f["dropped"] <= inp["missing"] <= f["dropped"] + 2, (inp, f)
    assert inp["repeated"] == inp["dropped"], inp


def test_corrupt_frames_are_skipped_and_counted():
    # over the serial pair: line noise is what a serial link has
    out = run_pair("mems", transport="pty", flavor="ardupilot", vehicle_kw=dict(corrupt=0.05), **MEMS)
    _report(out, "corrupt 5 %")
    _mems_ok(out)
    f, inp = out.vehicle.faults, out.doc["input"]
    assert f["corrupted"] > 0
    assert 0 < inp["corrupt"] <= 3 * f["corrupted"], (inp, f)
    assert inp["rate_hz"] < 99.0  # the refused frames are missing from the data
    assert inp["dropped"] == 0
    assert 0.5 * inp["corrupt"] <= inp["missing"] <= 2 * f["corrupted"], (inp, f)  # and counted as missing samples


def test_a_pause_shorter_than_the_timeout_is_waited_out():
    # 30 s of vehicle silence at 10x: 3 wall s, longer than rerequest_after_s, shorter than timeout_s (5)
    out = run_pair("mems", transport="udp", flavor="px4", speed=10.0, duration_s=100.0,
                   session=SessionOptions(coarse_s=10.0), vehicle_kw=dict(pause_at=20.0, pause_s=30.0))
    _report(out, "pause 30 s at 20 s")
    assert out.live.opts.timeout_s == 5.0 and 30.0 / 10.0 < out.live.opts.timeout_s
    _mems_ok(out)
    assert out.vehicle.faults["paused_s"] == pytest.approx(30.0) and out.vehicle.faults["silenced"] > 0
    # the aligner asked again while the stream was silent (the vehicle heard it, paused)
    assert any(r["result"] == "IGNORED (paused)" for r in out.requests()), out.requests()
    # and the result holds data from after the pause
    assert out.doc["input"]["duration_s"] > 50.0, out.doc["input"]


def test_a_pause_longer_than_the_timeout_is_link_lost():
    # 100 s of silence at 20x: 5 wall s against a 3 s timeout; the pause starts in fine alignment
    out = run_pair("mems", transport="udp", flavor="ardupilot", speed=20.0, duration_s=200.0,
                   session=SessionOptions(coarse_s=10.0), vehicle_kw=dict(pause_at=18.0, pause_s=100.0),
                   timeout_s=3.0)
    _report(out, "pause 100 s at 18 s, timeout 3 s")
    doc = out.doc
    assert doc["status"] == "link_lost" and out.code == 6
    assert "no data for 3 s" in doc["message"] and "the estimate so far is attached" in doc["message"]
    assert doc["attitude"] is not None and doc["input"]["fine_s"] > 0  # the partial from the fine phase
    assert doc["input"]["duration_s"] == pytest.approx(18.0, abs=0.5)  # the data end where the pause began
    assert out.vehicle.faults["paused_s"] > 0 and out.vehicle.faults["reboots"] == 0
    check_vehicle_got_the_result(out)  # the vehicle heard it even while silent itself


def _reboot_checks(out, reboot_at):
    doc, inp = out.doc, out.doc["input"]
    assert out.vehicle.faults["reboots"] == 1
    assert any("rebooted" in w for w in doc["warnings"]), doc["warnings"]
    assert any(e["event"] == "reboot" for e in out.events)
    _mems_ok(out)
    # the result is from after the reboot: its data start after it and hold only post-reboot samples
    t_end = out.vehicle.time_s
    assert inp["duration_s"] <= t_end - reboot_at, (inp, t_end)
    assert inp["aligned_s"] == pytest.approx(inp["duration_s"], abs=1.0), inp
    assert inp["fine_s"] == pytest.approx(inp["aligned_s"] - 10.0, abs=1.0), inp  # coarse_s 10
    assert inp["samples"] == pytest.approx(inp["duration_s"] * 100.0, rel=0.02), inp
    assert inp["rate_hz"] == pytest.approx(100.0, rel=0.02), inp
    after = [r for r in out.requests() if r["t"] > reboot_at]
    assert after and all(r["result"] == "ACCEPTED" for r in after), out.requests()  # our rate asked for again
    return after


def test_reboot_px4_restarts_the_alignment():
    out = run_pair("mems", transport="udp", flavor="px4", speed=10.0, duration_s=100.0,
                   session=SessionOptions(coarse_s=10.0), vehicle_kw=dict(reboot_at=20.0))
    _report(out, "reboot at 20 s")
    _reboot_checks(out, 20.0)


def test_reboot_ardupilot_the_stream_is_asked_for_again():
    # ardupilot forgets its streams on reboot: silence until the aligner asks again
    out = run_pair("mems", transport="tcp", flavor="ardupilot", speed=10.0, duration_s=120.0,
                   session=SessionOptions(coarse_s=10.0), vehicle_kw=dict(reboot_at=25.0))
    _report(out, "reboot at 25 s")
    after = _reboot_checks(out, 25.0)
    reqs = [r for r in out.requests() if r["kind"] in ("COMMAND_LONG", "REQUEST_DATA_STREAM")]
    assert len(reqs) > 1
    # the data after the reboot began only with the new request (the stream was off till then)
    t_req = after[0]["t"]
    assert t_req > 25.0 + 0.5 * out.live.opts.rerequest_after_s * 10.0  # asked when the silence was noticed
    assert out.doc["input"]["duration_s"] <= out.vehicle.time_s - t_req + 0.5


def test_status_with_the_arrivals_of_one_datagram_does_not_kill_the_publish_loop():
    """Found by these runs: the frames of one datagram share an arrival time, and a rate
    window holding only them made RateMeter.rate_hz divide by zero inside status(), which
    ended the publish loop (no HEARTBEAT, no estimate to the vehicle until the result)."""
    from aligner.service.config import load_convergence
    from aligner.service.live import LiveAligner, RunOptions
    from sim.scenario import load_scenario

    sc = load_scenario("mems")
    live = LiveAligner(RunOptions(connect="udpin:127.0.0.1:0"), sc.site.site, sc.sensor_model(),
                       load_convergence(sc.sensor))
    for _ in range(12):
        live.rate.add(5.0)
    assert live.status().link.rate_hz == 0.0
    assert live._status_line()["rate_hz"] == 0.0
    live.rate.add(5.1)
    assert live.status().link.rate_hz == pytest.approx(120.0)
    live._pool.shutdown()


async def _reset_tcp_in_fine(live, vehicle):
    """When the aligner is in fine alignment, the vehicle's end of the TCP connection is
    reset (SO_LINGER 0, then close: the kernel sends RST, not FIN)."""
    import asyncio
    import socket
    import struct
    import time

    deadline = time.monotonic() + 30.0
    while live.phase != "fine" and time.monotonic() < deadline:
        await asyncio.sleep(0.01)
    assert live.phase == "fine", live.phase
    await asyncio.sleep(0.3)  # some way into it
    tr = vehicle.link._transport
    sock = tr.get_extra_info("socket")
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    live._reset_at_fine_s = live.session.fine_elapsed_s
    tr.abort()


def test_tcp_peer_reset_in_fine_alignment_reconnects_and_aligns():
    # the vehicle is the TCP server; the aligner, its client, reconnects after the RST
    out = run_pair("mems", transport="tcp-reverse", flavor="px4", speed=10.0, duration_s=100.0,
                   session=SessionOptions(coarse_s=10.0), during=_reset_tcp_in_fine)
    _report(out, "TCP reset in fine alignment")
    _mems_ok(out)
    assert out.live.link.stats.reconnects >= 2  # the first connection and the one after the reset
    assert out.live._reset_at_fine_s > 0
    # nothing lost that had come: the samples up to the reset are in, the gap is counted as missing
    # (or, if longer than the gap limit, the alignment restarted and says so)
    inp = out.doc["input"]
    restarted = any("restart" in w for w in out.doc["warnings"])
    assert inp["missing"] > 0 or restarted, (inp, out.doc["warnings"])


def test_when_the_emulated_stream_ends_the_live_result_is_replays(tmp_path):
    """A tactical IMU at one orientation never stops early (gyrocompass heading above its
    target): the emulator's 130 s end first. After min_fine_s of fine alignment the end of
    the stream is the end of the data, as for replay of the same data, not a lost link."""
    from aligner.service.replay import ReplayOptions, replay
    from sim.vehicle import write_log

    vopts = dict(flavor="ardupilot", boot_message="HIGHRES_IMU", duration_s=130.0)
    out = run_pair("self-tactical", transport="udp", speed=20.0, timeout_s=2.0, **vopts)
    live = out.doc
    path = tmp_path / "same.tlog"
    write_log(VehicleOptions("self-tactical", flavor="ardupilot", message="HIGHRES_IMU", duration_s=130.0), path)
    sc = out.vehicle.scenario
    rep = replay(path, sc.site.site, sc.sensor_model(), ReplayOptions(), load_convergence(sc.sensor))
    assert rep["status"] in ("aligned", "not_converged"), rep["message"]
    assert live["status"] == rep["status"], (live["message"], rep["message"])
    assert out.code == STATUS_EXIT[rep["status"]]
    assert any("the result is from the data before it" in w for w in live["warnings"])
    # the result phase is announced as for a result during the run (a monitor, the JSON lines)
    assert [e["phase"] for e in out.events if e["event"] == "phase"][-1] == "result"
    # the same data (the live stream starts at the stream request, a fraction of a second
    # in): the attitude agrees to a small part of its sigma
    for i, n in enumerate(("roll", "pitch", "yaw")):
        d = live["attitude"][f"{n}_deg"] - rep["attitude"][f"{n}_deg"]
        assert abs((d + 180) % 360 - 180) < 0.3 * rep["attitude"]["sigma_deg"][i], (n, d)
