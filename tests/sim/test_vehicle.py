"""The emulated autopilot over real loopback sockets: rates, clock, requests, faults,
recording, the offline log and the command line. Every test ends by itself in seconds."""

import os

os.environ.setdefault("MAVLINK20", "1")

import asyncio  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import signal  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from aligner import units as u  # noqa: E402
from aligner.errors import ConfigError  # noqa: E402
from drivers import publish  # noqa: E402
from drivers.decode import StreamAssembler, decode  # noqa: E402
from drivers.links import MavLink, mavlink2 as mv  # noqa: E402
from drivers.logs import read_log  # noqa: E402
from drivers.request import request_data_stream, request_stream, set_message_interval  # noqa: E402
from sim.operator import Operator  # noqa: E402
from sim.scenario import simulate  # noqa: E402
from sim.vehicle import Vehicle, VehicleOptions, imu_message, write_log  # noqa: E402
from sim.vehicle_cli import build_parser, main  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def _port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


class Peer:
    """The ground side: a MavLink link (udpin by default) and everything it received."""

    def __init__(self, url):
        self.link = MavLink(url, source_system=255, source_component=190)
        self.got = []  # (arrival monotonic, message)
        self._task = None

    async def open(self):
        await self.link.open()

        async def rx():
            async for t, m in self.link.messages():
                self.got.append((t, m))

        self._task = asyncio.create_task(rx())
        return self

    async def close(self):
        await asyncio.sleep(0.05)
        await self.link.close()
        await asyncio.wait_for(self._task, 1.0)

    def of(self, name):
        return [(t, m) for t, m in self.got if m.get_type() == name]

    async def wait_for(self, name, timeout=3.0, pred=lambda m: True):
        deadline = time.monotonic() + timeout
        n0 = 0
        while time.monotonic() < deadline:
            for t, m in self.got[n0:]:
                if m.get_type() == name and pred(m):
                    return m
            n0 = len(self.got)
            await asyncio.sleep(0.005)
        raise AssertionError(f"no {name} within {timeout} s")


async def _pair(opts, script=None, timeout=8.0, vehicle_listens=False):
    """Run a vehicle against a Peer; ``script(peer, vehicle)`` runs alongside."""
    port = _port()
    if vehicle_listens:
        peer_url, veh_url = f"udpout:127.0.0.1:{port}", f"udpin:127.0.0.1:{port}"
    else:
        peer_url, veh_url = f"udpin:127.0.0.1:{port}", f"udpout:127.0.0.1:{port}"
    peer = await Peer(peer_url).open()
    v = Vehicle(veh_url, opts)
    vt = asyncio.create_task(v.run())
    w0 = time.monotonic()
    try:
        if script is not None:
            await asyncio.wait_for(script(peer, v), timeout)
        await asyncio.wait_for(vt, timeout)
    finally:
        v.stop()
        await asyncio.wait_for(asyncio.gather(vt, return_exceptions=True), 2.0)
        await peer.close()
    return v, peer, time.monotonic() - w0


def _times(msgs):
    """Vehicle timestamps (s) of IMU messages."""
    return np.array([decode(m)[1] for _, m in msgs])


def _block_means(sim, idx, prev):
    """Means of the simulator's samples prev+1..idx (inclusive), per message."""
    b = sim.imu
    g = np.array([b.gyro[p + 1:i + 1].mean(axis=0) for p, i in zip(prev, idx)])
    a = np.array([b.accel[p + 1:i + 1].mean(axis=0) for p, i in zip(prev, idx)])
    m = None if b.mag is None else np.array([b.mag[p + 1:i + 1].mean(axis=0) for p, i in zip(prev, idx)])
    return g, a, m


#: arrival stamps come from the kernel's real-time clock moved onto the monotonic one; the
#: move can put a stamp up to a thread switch early
_STAMP_S = 0.01


# --------------------------------------------------------------------------- px4, rates, clock


@pytest.mark.parametrize("speed", [10, 20])
def test_px4_streams_highres_at_50hz_on_the_vehicle_clock(speed):
    dur = 2.0 * speed  # two wall seconds
    opts = VehicleOptions("paper", seed=3, speed=speed, duration_s=dur, sysid=7, compid=1)
    v, peer, _ = asyncio.run(_pair(opts))

    imu = peer.of("HIGHRES_IMU")
    n = int(round(dur * 50))
    assert len(imu) == n == v.sent["HIGHRES_IMU"]
    tu = np.array([m.time_usec for _, m in imu])
    np.testing.assert_array_equal(np.diff(tu), 20000)  # 50 Hz on the vehicle clock, no jitter in the stamps
    assert tu[0] == 20000 and tu[-1] == int(dur * 1e6)
    # vehicle time runs `speed` times the wall clock: no message leaves before its time
    # (the allowance is the kernel-to-monotonic stamp conversion, not a scheduling window)
    arr = np.array([t for t, _ in imu])
    assert np.all(arr >= v._t0 + tu * 1e-6 / speed - _STAMP_S)
    assert v.time_s >= dur and v.ended  # it ran to the scenario's end, then stopped
    # heartbeats at 1 Hz of vehicle time, as a disarmed PX4 quadrotor
    hb = peer.of("HEARTBEAT")
    assert len(hb) == v.sent["HEARTBEAT"] == int(dur) + 1
    m = hb[0][1]
    assert (m.type, m.autopilot, m.base_mode, m.system_status) == (
        mv.MAV_TYPE_QUADROTOR, mv.MAV_AUTOPILOT_PX4, 0, mv.MAV_STATE_STANDBY)
    assert {m.get_srcSystem() for _, m in imu} == {7}
    # each message is the mean of the two 100 Hz samples of its interval
    sim = simulate("paper", 3, duration_s=dur)
    idx = np.rint(tu * 1e-6 * 100).astype(int) - 1
    g, a, _ = _block_means(sim, idx, idx - 2)
    got_g = np.array([[m.xgyro, m.ygyro, m.zgyro] for _, m in imu])
    got_a = np.array([[m.xacc, m.yacc, m.zacc] for _, m in imu])
    np.testing.assert_allclose(got_g, g, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(got_a, a, rtol=1e-6, atol=1e-9)
    assert not np.allclose(got_g, sim.imu.gyro[idx], rtol=1e-6, atol=1e-12)  # averaged, not sub-sampled


def test_vehicle_listening_answers_the_peer_that_spoke():
    async def script(peer, v):
        await asyncio.sleep(0.2)
        assert peer.got == []  # udpin: nobody to send to yet
        assert v.sent == {}
        peer.link.send(publish.heartbeat(False))
        await peer.wait_for("HIGHRES_IMU")

    opts = VehicleOptions("paper", speed=10, duration_s=10)
    v, peer, _ = asyncio.run(_pair(opts, script, vehicle_listens=True))
    assert len(peer.of("HIGHRES_IMU")) == v.sent["HIGHRES_IMU"] > 300
    assert v.received.summary()["counts"]["HEARTBEAT"] == 1


# --------------------------------------------------------------------------- ardupilot, requests


def test_ardupilot_is_quiet_until_set_message_interval():
    acks = {}

    async def script(peer, v):
        await peer.wait_for("HEARTBEAT")
        await asyncio.sleep(0.4)  # 4 s of vehicle time
        assert {m.get_type() for _, m in peer.got} == {"HEARTBEAT"}
        assert v.sent.keys() == {"HEARTBEAT"}

        async def ask(msg, ack_pred=lambda m: True):
            n0 = len(peer.of("COMMAND_ACK"))
            peer.link.send(msg)
            for _ in range(300):
                if len(peer.of("COMMAND_ACK")) > n0:
                    return peer.of("COMMAND_ACK")[n0][1]
                await asyncio.sleep(0.005)
            raise AssertionError("no COMMAND_ACK")

        acks["raw"] = await ask(set_message_interval(1, 1, "RAW_IMU", 20))
        await asyncio.sleep(1.0)  # 10 s of vehicle time at 20 Hz
        acks["imu2"] = await ask(set_message_interval(1, 1, "SCALED_IMU2", 20))
        acks["attitude"] = await ask(mv.MAVLink_command_long_message(1, 1, mv.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                                     mv.MAVLINK_MSG_ID_ATTITUDE, 1e5, 0, 0, 0, 0, 0))
        acks["bad_interval"] = await ask(mv.MAVLink_command_long_message(1, 1, mv.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                                         27, -5, 0, 0, 0, 0, 0))
        acks["other"] = await ask(mv.MAVLink_command_long_message(1, 1, mv.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                                  1, 0, 0, 0, 0, 0, 0))
        peer.link.send(set_message_interval(9, 1, "HIGHRES_IMU", 50))  # another system's: no answer, no stream
        acks["off"] = await ask(mv.MAVLink_command_long_message(1, 1, mv.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                                27, -1, 0, 0, 0, 0, 0))
        await asyncio.sleep(0.3)

    opts = VehicleOptions("paper", speed=10, flavor="ardupilot", duration_s=25)
    v, peer, _ = asyncio.run(_pair(opts, script))

    assert acks["raw"].command == mv.MAV_CMD_SET_MESSAGE_INTERVAL and acks["raw"].result == mv.MAV_RESULT_ACCEPTED
    assert acks["raw"].target_system == 255 and acks["raw"].target_component == 190
    assert acks["imu2"].result == mv.MAV_RESULT_UNSUPPORTED
    assert acks["attitude"].result == mv.MAV_RESULT_UNSUPPORTED
    assert acks["bad_interval"].result == mv.MAV_RESULT_DENIED
    assert acks["other"].result == mv.MAV_RESULT_UNSUPPORTED and acks["other"].command == mv.MAV_CMD_COMPONENT_ARM_DISARM
    assert acks["off"].result == mv.MAV_RESULT_ACCEPTED
    raw = peer.of("RAW_IMU")
    assert not peer.of("HIGHRES_IMU") and not peer.of("SCALED_IMU")
    tu = np.array([m.time_usec for _, m in raw])
    np.testing.assert_array_equal(np.diff(tu), 50000)  # 20 Hz
    assert tu[0] > 4.0e6  # nothing before the request
    # in arrival order (one socket keeps the order): the stream comes after the ACK that
    # turned it on and ends before the ACK of the -1 that stopped it
    at = {id(m): i for i, (_, m) in enumerate(peer.got)}
    assert at[id(acks["raw"])] < at[id(raw[0][1])] and at[id(raw[-1][1])] < at[id(acks["off"])]
    span = (tu[-1] - tu[0]) * 1e-6
    assert span > 9.5 and len(raw) == round(span * 20) + 1  # the 1-s sleep between is 10 s of vehicle time
    hb = peer.of("HEARTBEAT")[0][1]
    assert hb.autopilot == mv.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.base_mode == 0
    kinds = [(r["kind"], r.get("message"), r["result"]) for r in v.received.summary()["requests"]]
    assert ("COMMAND_LONG", "RAW_IMU", "ACCEPTED") in kinds and ("COMMAND_LONG", "SCALED_IMU2", "UNSUPPORTED") in kinds
    assert len(kinds) == 6  # the one for system 9 is recorded as received but is no request of ours
    assert v.received.summary()["counts"]["COMMAND_LONG"] == 7


def test_request_data_stream_turns_on_raw_imu_on_ardupilot_only():
    async def script(peer, v):
        await peer.wait_for("HEARTBEAT")
        peer.link.send(request_data_stream(1, 1, 10))
        await peer.wait_for("RAW_IMU")
        await asyncio.sleep(0.8)
        peer.link.send(mv.MAVLink_request_data_stream_message(1, 1, mv.MAV_DATA_STREAM_ALL, 10, 0))  # stop
        await asyncio.sleep(0.3)
        n = len(peer.of("RAW_IMU"))
        await asyncio.sleep(0.3)
        assert len(peer.of("RAW_IMU")) == n

    opts = VehicleOptions("paper", speed=10, flavor="ardupilot", duration_s=16)
    v, peer, _ = asyncio.run(_pair(opts, script))
    tu = np.array([m.time_usec for _, m in peer.of("RAW_IMU")])
    np.testing.assert_array_equal(np.diff(tu), 100000)  # 10 Hz
    assert len(tu) > 6
    assert [r["result"] for r in v.received.requests] == ["STARTED", "STOPPED"]

    async def px4(peer, v):
        await peer.wait_for("HEARTBEAT")
        peer.link.send(request_data_stream(1, 1, 10))
        await asyncio.sleep(0.3)

    v, peer, _ = asyncio.run(_pair(VehicleOptions("paper", speed=10, duration_s=5), px4))
    assert not peer.of("RAW_IMU") and peer.of("HIGHRES_IMU")
    assert v.received.requests[0]["result"].startswith("IGNORED")


def test_request_stream_of_the_drivers_against_both_flavours():
    """drivers.request: ACCEPTED on ardupilot; on px4 RAW_IMU is refused, so it falls back."""

    async def run(flavor):
        port = _port()
        link = await MavLink(f"udpin:127.0.0.1:{port}", 255, 190).open()
        v = Vehicle(f"udpout:127.0.0.1:{port}", VehicleOptions("paper", speed=10, flavor=flavor, duration_s=6))
        vt = asyncio.create_task(v.run())
        try:
            await link.get(timeout=2.0)  # the first heartbeat: the peer is known
            how = await request_stream(link, 1, 1, "RAW_IMU", 25, timeout=0.5)
            await asyncio.sleep(0.1)
        finally:
            v.stop()
            await vt
            await link.close()
        return how, v

    how, v = asyncio.run(run("ardupilot"))
    assert how == "set_message_interval" and v.streams == {"RAW_IMU": 25.0}
    how, v = asyncio.run(run("px4"))
    assert how == "request_data_stream" and v.streams == {"HIGHRES_IMU": 50.0}
    assert [r["result"] for r in v.received.requests] == ["UNSUPPORTED", "IGNORED (px4 has no data streams)"]


def test_decoded_int16_samples_equal_the_simulator_to_the_quantization():
    """RAW_IMU at 30 Hz and SCALED_IMU at 50 Hz from a 400 Hz scenario with a magnetometer:
    each message is the mean over its interval, to half an int16 count."""

    async def script(peer, v):
        await peer.wait_for("HEARTBEAT")
        peer.link.send(set_message_interval(1, 1, "RAW_IMU", 30))
        peer.link.send(set_message_interval(1, 1, "SCALED_IMU", 50))
        peer.link.send(set_message_interval(1, 1, "HIGHRES_IMU", 1000))  # capped at the scenario's 400 Hz

    opts = VehicleOptions("mems", seed=5, speed=10, flavor="ardupilot", duration_s=8)
    v, peer, _ = asyncio.run(_pair(opts, script))
    sim = simulate("mems", 5, duration_s=8)
    assert v.streams == pytest.approx({"RAW_IMU": 30.0, "SCALED_IMU": 50.0, "HIGHRES_IMU": 400.0})  # float32 us
    for name, rate in (("RAW_IMU", 30), ("SCALED_IMU", 50), ("HIGHRES_IMU", 400)):
        msgs = peer.of(name)
        dec = [decode(m) for _, m in msgs]
        t = np.array([d[1] for d in dec])
        idx = np.rint(t * 400).astype(int) - 1
        assert np.all(np.abs(t - sim.imu.t[idx]) < 6e-4)  # on the scenario's sample grid (ms for SCALED_IMU)
        assert np.mean(np.diff(t)) == pytest.approx(1 / rate, rel=0.01)
        assert len(msgs) > 100
        ok = np.flatnonzero(np.diff(t) < 1.6 / rate) + 1  # pairs of consecutive messages (none lost between)
        assert len(ok) >= 0.98 * (len(t) - 1)
        g, a, m = _block_means(sim, idx[ok], idx[ok - 1])
        got_g = np.array([dec[k][2] for k in ok])
        got_a = np.array([dec[k][3] for k in ok])
        got_m = np.array([dec[k][4] for k in ok])
        if name == "HIGHRES_IMU":
            np.testing.assert_array_equal(idx[ok] - idx[ok - 1], 1)  # every sample
            np.testing.assert_allclose(got_g, g, rtol=1e-6, atol=1e-12)
            np.testing.assert_allclose(got_m, m, rtol=1e-6, atol=1e-15)
            continue
        assert np.max(np.abs(got_a - a)) <= u.MG / 2 + 1e-12
        assert np.max(np.abs(got_g - g)) <= u.MRAD_S / 2 + 1e-12
        assert np.max(np.abs(got_m - m)) <= u.MGAUSS_T / 2 + 1e-15
        # really the means: the sample at the timestamp alone is further off somewhere
        assert np.max(np.abs(got_a - sim.imu.accel[idx[ok]])) > u.MG


def test_imu_message_uses_the_tlog_scaling():
    m = imu_message("RAW_IMU", 1.5, [1e-3, -2.4e-3, 0.0], [0.0, 0.0, -9.80665], [2e-5, 0.0, 4e-5])
    assert (m.time_usec, m.xgyro, m.ygyro, m.zacc, m.xmag, m.zmag) == (1500000, 1, -2, -1000, 200, 400)
    m = imu_message("SCALED_IMU", 1.5, [0.0] * 3, [0.0, 0.0, -1e9], None)
    assert m.time_boot_ms == 1500 and m.zacc == -32768 and m.xmag == 0  # clipped, no mag
    m = imu_message("HIGHRES_IMU", 0.25, [0.1, 0.2, 0.3], [1, 2, 3], [1e-5, 2e-5, 3e-5])
    assert m.time_usec == 250000 and m.fields_updated == 0x1FF and m.zmag == pytest.approx(0.3)
    assert imu_message("HIGHRES_IMU", 0.25, [0.0] * 3, [0.0] * 3, None).fields_updated == 0x3F


# --------------------------------------------------------------------------- faults


def _imu_run(**faults):
    opts = VehicleOptions("paper", seed=11, speed=20, duration_s=20, **faults)
    return asyncio.run(_pair(opts))


def test_drop_fault():
    v, peer, _ = _imu_run(drop=0.3)
    tu = np.array([m.time_usec for _, m in peer.of("HIGHRES_IMU")])
    dropped = v.faults["dropped"]
    assert 200 < dropped < 400  # of 1000
    assert len(tu) == v.sent["HIGHRES_IMU"] == 1000 - dropped
    gaps = np.diff(tu)
    assert np.all(gaps % 20000 == 0) and gaps.max() >= 40000
    assert (gaps // 20000 - 1).sum() + (tu[0] // 20000 - 1) + (1000 - tu[-1] // 20000) == dropped
    assert v.faults["duplicated"] == v.faults["corrupted"] == 0


def test_duplicate_fault():
    v, peer, _ = _imu_run(duplicate=0.25)
    msgs = peer.of("HIGHRES_IMU")
    dup = v.faults["duplicated"]
    assert 150 < dup < 350
    assert len(msgs) == v.sent["HIGHRES_IMU"] == 1000 + dup
    tu = np.array([m.time_usec for _, m in msgs])
    assert np.sum(np.diff(tu) == 0) == dup and len(set(tu.tolist())) == 1000
    seqs = [m.get_seq() for _, m in msgs]
    assert sum(a == b for a, b in zip(seqs, seqs[1:])) == dup  # the same frame, same sequence number
    sa = StreamAssembler()
    for _, m in msgs:
        sa.add(m)
    assert sum(sa.dropped.values()) == dup  # what the live pipeline sees


def test_corrupt_fault():
    v, peer, _ = _imu_run(corrupt=0.2)
    bad = v.faults["corrupted"]
    assert 120 < bad < 280
    good = peer.of("HIGHRES_IMU")
    assert v.sent["HIGHRES_IMU"] == 1000
    assert 1000 - 3 * bad <= len(good) <= 1000 - bad  # a damaged length can swallow a neighbour
    assert peer.link.stats.corrupt >= bad // 2
    tu = np.array([m.time_usec for _, m in good])
    assert np.all(np.diff(tu) > 0) and np.all(tu % 20000 == 0)  # what passes the CRC is intact
    assert len(peer.of("HEARTBEAT")) >= 19  # heartbeats are not damaged (at most swallowed)


def test_faults_are_reproducible_from_the_seed():
    def counts(seed):
        v = Vehicle("udpout:127.0.0.1:9", VehicleOptions("paper", seed=seed, duration_s=5, drop=0.2, duplicate=0.2,
                                                         corrupt=0.2))
        v._can_send = lambda: False  # no link: only the draws
        v._advance(5.0)
        return v.faults

    assert counts(1) == counts(1) and counts(1) != counts(2)


def test_pause_is_a_silence_of_the_right_vehicle_length():
    v, peer, _ = asyncio.run(_pair(VehicleOptions("paper", speed=10, duration_s=10, pause_at=3.0, pause_s=2.5)))
    imu = peer.of("HIGHRES_IMU")
    tu = np.array([m.time_usec for _, m in imu]) * 1e-6
    gaps = np.diff(tu)
    k = int(np.argmax(gaps))
    assert tu[k] == pytest.approx(2.98) and tu[k + 1] == pytest.approx(5.5)  # silent over [3, 5.5)
    assert np.sum(gaps > 0.021) == 1
    assert v.faults["paused_s"] == pytest.approx(2.5) and v.faults["silenced"] == 125
    assert len(imu) == 500 - 125
    hb = peer.of("HEARTBEAT")
    assert len(hb) == 11 - 3  # not at 3, 4, 5 s
    # no message at all meanwhile, and the first after it leaves at 5.5 s of vehicle time
    order = [(m.get_type(), getattr(m, "time_usec", None)) for _, m in peer.got]
    i = order.index(("HIGHRES_IMU", 2_980_000))
    assert order[i + 1] == ("HIGHRES_IMU", 5_500_000)
    assert peer.got[i + 1][0] >= v._t0 + 5.5 / 10 - _STAMP_S


def test_px4_reboot_makes_the_timestamps_go_back_to_near_zero():
    v, peer, _ = asyncio.run(_pair(VehicleOptions("paper", speed=10, duration_s=8, reboot_at=5.0)))
    imu = peer.of("HIGHRES_IMU")
    tu = np.array([m.time_usec for _, m in imu])
    back = np.flatnonzero(np.diff(tu) < 0)
    assert len(back) == 1
    k = back[0]
    assert tu[k] == 5_000_000 and tu[k + 1] == 20000  # the new boot clock starts at 0
    assert tu[-1] == 3_000_000 and len(tu) == 400
    assert v.faults["reboots"] == 1
    sa = StreamAssembler()
    for _, m in imu:
        sa.add(m)
    assert sum(sa.reboots.values()) == 1
    assert [m.get_seq() for _, m in peer.got][-1] < 200  # the sequence restarted too
    assert len(peer.of("HEARTBEAT")) == 9  # the heartbeat went on


def test_ardupilot_reboot_forgets_the_streams():
    state = {}

    async def script(peer, v):
        await peer.wait_for("HEARTBEAT")
        peer.link.send(set_message_interval(1, 1, "RAW_IMU", 20))
        while v.faults["reboots"] == 0:
            await asyncio.sleep(0.005)
        n = len(peer.of("RAW_IMU"))
        await asyncio.sleep(0.15)
        # on the new boot clock (small time_usec) nothing comes until asked again; what
        # arrives meanwhile was in flight from before the reboot
        state["quiet"] = sum(1 for _, m in peer.of("RAW_IMU")[n:] if m.time_usec < 3_000_000)
        peer.link.send(set_message_interval(1, 1, "RAW_IMU", 20))  # the aligner asks again

    v, peer, _ = asyncio.run(_pair(VehicleOptions("paper", speed=10, flavor="ardupilot", duration_s=8,
                                                  reboot_at=4.0), script))
    assert state["quiet"] == 0
    tu = np.array([m.time_usec for _, m in peer.of("RAW_IMU")]) * 1e-6
    k = np.flatnonzero(np.diff(tu) < 0)
    assert len(k) == 1 and tu[k[0]] == pytest.approx(4.0, abs=0.06)
    assert 1.0 < tu[k[0] + 1] < 2.5  # the re-asked stream on the new clock
    assert tu[-1] == pytest.approx(4.0, abs=0.06)


def test_loop_keeps_heartbeating_until_stopped():
    state = {}

    async def script(peer, v):
        await asyncio.sleep(0.5)  # the 1 s scenario ends after 0.1 s of wall time
        state["ended"] = v.ended
        state["hb"] = len(peer.of("HEARTBEAT"))
        state["imu"] = len(peer.of("HIGHRES_IMU"))
        await asyncio.sleep(0.3)
        state["hb2"] = len(peer.of("HEARTBEAT"))
        state["imu2"] = len(peer.of("HIGHRES_IMU"))
        v.stop()

    v, peer, _ = asyncio.run(_pair(VehicleOptions("paper", speed=10, duration_s=1, loop=True), script))
    assert state["ended"] and state["imu"] == state["imu2"] == 50
    assert state["hb2"] - state["hb"] >= 2  # 1 Hz of vehicle time = 10/s of wall time
    assert not v.interrupted and v.time_s > 7
    assert len(peer.of("HEARTBEAT")) <= state["hb2"] + 1  # stopped: at most the one in flight


def test_stop_before_the_end_is_an_interruption():
    async def script(peer, v):
        await asyncio.sleep(0.2)
        v.stop()

    v, peer, _ = asyncio.run(_pair(VehicleOptions("paper", speed=10, duration_s=600), script))
    assert v.interrupted and not v.ended and 0.0 < v.time_s < 600.0
    assert 0 < v.sent["HIGHRES_IMU"] <= 50 * v.time_s  # never ahead of its clock


# --------------------------------------------------------------------------- recording


def test_recording_of_what_the_aligner_sends(tmp_path):
    text = ("ALN aligned: roll 2.00 pitch -1.50 deg, no heading (the gyros cannot resolve the Earth rate), "
            "2 of 3 accelerometer biases observable")  # 3 chunks of 50
    from aligner.attitude import euler_to_dcm
    from aligner.observability import AxisReport, Estimate
    from aligner.record import AlignmentRecord

    r, p = np.deg2rad([2.0, -1.5])
    est = Estimate(phase="done", C_b_n=euler_to_dcm(r, p, 0.3), euler=(r, p, None),
                   euler_sigma=np.deg2rad([0.01, 0.01, np.inf]),
                   accel_bias=(AxisReport(10 * u.UG, u.UG, True), AxisReport(None, np.inf, False),
                               AxisReport(-30 * u.UG, 2 * u.UG, True)),
                   gyro_bias=(AxisReport(0.1 * u.DPH, 0.01 * u.DPH, True), AxisReport(0.2 * u.DPH, 0.01 * u.DPH, True),
                              AxisReport(None, np.inf, False)))
    doc = AlignmentRecord("aligned", "", "proposed", estimate=est)

    async def script(peer, v):
        await peer.wait_for("HEARTBEAT")
        for m in [publish.heartbeat(True), publish.attitude_cov(doc, 123)] + publish.bias_vectors(doc, 123):
            peer.link.send(m)
        for m in publish.statustext(text, mv.MAV_SEVERITY_NOTICE, msg_id=7) + publish.statustext("short", 6):
            peer.link.send(m)
        peer.link.send(mv.MAVLink_named_value_float_message(1, b"ALN_PROG", 0.5))
        await asyncio.sleep(0.2)

    v, peer, _ = asyncio.run(_pair(VehicleOptions("paper", speed=10, duration_s=4), script))
    s = v.received.summary()
    assert s["counts"] == {"HEARTBEAT": 1, "ATTITUDE_QUATERNION_COV": 1, "DEBUG_VECT": 4, "STATUSTEXT": 4,
                           "NAMED_VALUE_FLOAT": 1}
    att = s["attitude_quaternion_cov"]
    assert att["time_usec"] == 123 and att["q"][0] == pytest.approx(0.99976, abs=1e-4)
    assert math.isnan(att["covariance"][8])  # no heading
    assert set(s["debug_vect"]) == {"ACCBIAS", "GYRBIAS", "ACCSIG", "GYRSIG"}
    assert s["debug_vect"]["ACCBIAS"]["x"] == pytest.approx(10 * u.UG, rel=1e-6)
    assert math.isnan(s["debug_vect"]["ACCBIAS"]["y"])
    assert [x["text"] for x in s["statustext"]] == [text, "short"]
    assert s["named_value_float"]["ALN_PROG"]["value"] == 0.5
    ts = [t for t, _, _ in v.received]
    assert all(0 < t < 4.5 for t in ts) and ts == sorted(ts)  # vehicle time of arrival

    p = tmp_path / "rec.json"
    v.received.save_json(p)
    raw = p.read_text()
    assert "NaN" not in raw
    d = json.loads(raw)
    assert d["schema"] == "aligner.sim.received/1" and len(d["messages"]) == 11
    assert d["summary"]["statustext"][0]["text"] == text
    assert d["summary"]["debug_vect"]["ACCBIAS"]["y"] is None


def test_commands_during_the_pause_are_recorded_not_acted_upon():
    async def script(peer, v):
        await peer.wait_for("HEARTBEAT")
        while v.time_s < 2.2:
            await asyncio.sleep(0.005)
        peer.link.send(set_message_interval(1, 1, "RAW_IMU", 20))
        await asyncio.sleep(0.1)

    opts = VehicleOptions("paper", speed=10, flavor="ardupilot", duration_s=5, pause_at=2.0, pause_s=2.0)
    v, peer, _ = asyncio.run(_pair(opts, script))
    assert not peer.of("COMMAND_ACK") and not peer.of("RAW_IMU")
    assert v.received.requests[0]["result"] == "IGNORED (paused)"


# --------------------------------------------------------------------------- offline log


@pytest.mark.parametrize("flavor,message,expect", [("px4", None, "HIGHRES_IMU"), ("ardupilot", None, "RAW_IMU"),
                                                    ("ardupilot", "SCALED_IMU", "SCALED_IMU")])
def test_write_log_reads_back(tmp_path, flavor, message, expect):
    p = tmp_path / "v.tlog"
    stats = write_log(VehicleOptions("mems", seed=2, flavor=flavor, message=message, duration_s=5, sysid=3), p)
    assert stats["imu"] == 2000 and stats["message"] == expect and stats["heartbeat"] == 6
    log = read_log(p)
    assert log.autopilot == {"px4": "PX4", "ardupilot": "ArduPilot"}[flavor] and log.corrupt == 0 and log.disarmed_seen
    key, b = log.pick()
    assert key.message == expect and key.sysid == 3 and len(b) == 2000
    sim = simulate("mems", 2, duration_s=5)
    np.testing.assert_allclose(b.t, sim.imu.t, atol=6e-4)
    tol = 1e-6 if expect == "HIGHRES_IMU" else u.MG / 2 + 1e-12
    assert np.max(np.abs(b.accel - sim.imu.accel)) <= max(tol, 1e-5)


# --------------------------------------------------------------------------- options and command line


def test_options_refuse_bad_values():
    for kw in ({"drop": 1.5}, {"corrupt": -0.1}, {"duplicate": float("nan")}, {"flavor": "inav"},
               {"flavor": "px4", "message": "RAW_IMU"}, {"speed": 0}, {"sysid": 0}, {"pause_at": 3.0},
               {"pause_s": 2.0}, {"reboot_at": -1.0}, {"duration_s": 0}):
        with pytest.raises(ConfigError):
            VehicleOptions("paper", **kw)
    with pytest.raises(ConfigError, match="not before the end"):
        Vehicle("udpout:127.0.0.1:9", VehicleOptions("paper", duration_s=5, reboot_at=6.0))
    with pytest.raises(ConfigError, match="unknown scenario"):
        Vehicle("udpout:127.0.0.1:9", VehicleOptions("no-such-scenario"))


@pytest.mark.parametrize("argv,needle", [
    (["--scenario", "no-such-scenario", "--out", "X"], "unknown scenario"),
    (["--scenario", "paper", "--drop", "1.5", "--out", "X"], "probability"),
    (["--scenario", "paper", "--connect", "bogus:1"], "connection string"),
    (["--scenario", "paper", "--connect", "udpout:127.0.0.1:99999"], "port"),
    (["--scenario", "paper"], "--connect"),
    (["--scenario", "paper", "--flavor", "px4", "--message", "RAW_IMU", "--out", "X"], "RAW_IMU"),
    (["--scenario", "paper", "--seed", "x", "--out", "X"], "--seed"),
    (["--scenario", "paper", "--pause-at", "3", "--out", "X"], "pause_s"),
    (["--out", "X"], "--scenario"),
    (["--scenario", "paper", "--drop", "0.1", "--reboot-at", "3", "--out", "X"], "--drop, --reboot-at act on a live link"),
    (["--scenario", "paper", "--flavor", "inav", "--out", "X"], "--flavor"),
    (["--scenario", "paper", "--obey-turn", "--out", "X"], "--obey-turn act on a live link"),
])
def test_main_bad_arguments_exit_4_with_one_sentence(tmp_path, capsys, argv, needle):
    argv = [str(tmp_path / "x.tlog") if a == "X" else a for a in argv]
    assert main(argv) == 4
    out, err = capsys.readouterr()
    assert err.startswith("aligner sim: ") and err.count("\n") == 1 and needle in err
    assert "Traceback" not in err and out == ""
    assert not (tmp_path / "x.tlog").exists()


def test_main_writes_the_log(tmp_path, capsys):
    p = tmp_path / "o.tlog"
    assert main(["--scenario", "paper", "--duration-s", "3", "--flavor", "ardupilot", "--out", str(p)]) == 0
    assert "300 RAW_IMU" in capsys.readouterr().out
    assert len(read_log(p).pick()[1]) == 300


def test_main_runs_on_a_link_and_records(tmp_path, capsys):
    port = _port()
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", port))
    rx.setblocking(False)
    rec, out_tlog = tmp_path / "r.json", tmp_path / "sent.tlog"
    try:
        code = main(["--connect", f"udpout:127.0.0.1:{port}", "--scenario", "paper", "--duration-s", "4",
                     "--speed", "20", "--drop", "0.1", "--record", str(rec), "--out", str(out_tlog)])
        got = []
        while True:
            try:
                got.append(rx.recv(65536))
            except BlockingIOError:
                break
    finally:
        rx.close()
    assert code == 0
    out = capsys.readouterr().out
    assert "HIGHRES_IMU" in out and "dropped" in out
    mav = mv.MAVLink(None)
    msgs = [m for d in got for m in (mav.parse_buffer(d) or [])]
    n_imu = sum(m.get_type() == "HIGHRES_IMU" for m in msgs)
    assert 150 < n_imu < 200  # 200 less the drops
    assert json.loads(rec.read_text())["messages"] == []
    key, b = read_log(out_tlog).pick()  # what was sent, as a tlog
    assert len(b) == n_imu


def test_build_parser_defaults():
    a = build_parser().parse_args(["--scenario", "paper"])
    assert (a.flavor, a.speed, a.seed, a.connect, a.drop) == ("px4", 1.0, 0, None, 0.0)


def test_sigint_stops_cleanly():
    port = _port()
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", port))
    rx.settimeout(10.0)
    code = ("import sys; from sim.vehicle_cli import main; "
            f"sys.exit(main(['--connect', 'udpout:127.0.0.1:{port}', '--scenario', 'paper', '--speed', '5']))")
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        rx.recv(65536)  # it is running
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
    finally:
        rx.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "(interrupted)" in out and "HIGHRES_IMU" in out


def test_main_port_in_use_is_bad_input_in_one_sentence(capsys):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    try:
        code = main(["--connect", f"udpin:127.0.0.1:{s.getsockname()[1]}", "--scenario", "paper", "--speed", "50"])
    finally:
        s.close()
    err = capsys.readouterr().err
    assert code == 4 and err.startswith("aligner sim: cannot listen on udpin:") and "in use" in err and err.count("\n") == 1


# --------------------------------------------------------------------------- the operator (obey_turn)


def _instruction():
    return publish.guidance_statustext({"state": "turn", "message": "turn the vehicle about 90 deg and leave it "
                                                                    "still (heading sigma 13.7 deg)"}, 11)


def test_obey_turn_turns_90_deg_after_the_instruction_on_a_consistent_stream():
    told = {}

    async def script(peer, v):
        await peer.wait_for("HIGHRES_IMU")
        await asyncio.sleep(0.25)  # 5 s of vehicle time at rest first
        peer.link.send(mv.MAVLink_statustext_message(6, b"ALN fine alignment", 0, 0))  # not an instruction
        told["t"] = v.time_s
        for m in _instruction():
            peer.link.send(m)
        await asyncio.sleep(0.3)
        for m in _instruction():  # again, while the turn is under way: not a second turn
            peer.link.send(m)

    opts = VehicleOptions("self-tactical", speed=20, duration_s=40.0, obey_turn=True)
    plain = simulate("self-tactical", 0, duration_s=40.0)
    v, peer, _ = asyncio.run(_pair(opts, script))
    assert len(v.turns) == 1, v.turns
    turn = v.turns[0]
    assert "refused" not in turn and turn["prefix_identical"], turn
    assert told["t"] <= turn["heard_s"] and turn["start_s"] == pytest.approx(turn["heard_s"] + Operator.REACTION_S)
    assert turn["sent_before"] <= turn["prefix_samples"]
    assert v.report()["turns"] == v.turns

    msgs = peer.of("HIGHRES_IMU")
    t = _times(msgs)
    gyro = np.array([[m.xgyro, m.ygyro, m.zgyro] for _, m in msgs])
    # the stream before the turn is the simulation without it, message by message
    idx = np.searchsorted(plain.imu.t, t - 1e-7)
    prev = np.concatenate([[-1], idx[:-1]])
    g0, _, _ = _block_means(plain, idx, prev)
    before = t <= turn["start_s"]
    assert before.sum() > 100 and np.allclose(gyro[before], g0[before], rtol=0, atol=1e-6)
    assert np.all(np.abs(gyro[t < turn["heard_s"]]).max(axis=1) < math.radians(0.05))  # still until told
    # then a 90 deg turn about the (near) vertical body z axis, and a rest
    dt = np.diff(np.concatenate([[0.0], t]))
    turned = math.degrees(np.sum(gyro[:, 2] * dt))
    assert turned == pytest.approx(90.0, abs=0.5)
    after = t > turn["end_s"] + 0.1
    assert after.sum() > 100 and np.abs(gyro[after]).max() < math.radians(0.05)
    yaw = np.rad2deg(v.sim.truth.euler_rad[:, 2])
    assert yaw[-1] - yaw[0] == pytest.approx(90.0, abs=1e-9)
    assert v.sim.truth.motion_intervals == [(turn["start_s"], turn["end_s"])]


def test_obey_turn_refuses_when_the_scenario_is_nearly_over():
    async def script(peer, v):
        await peer.wait_for("HIGHRES_IMU")
        await asyncio.sleep(0.2)
        for m in _instruction():
            peer.link.send(m)
        await asyncio.sleep(0.2)

    v, _, _ = asyncio.run(_pair(VehicleOptions("self-tactical", speed=20, duration_s=12.0, obey_turn=True), script))
    assert len(v.turns) == 1 and "scenario ends at 12 s" in v.turns[0]["refused"], v.turns
    assert v.sim.truth.motion_intervals == []


def test_without_obey_turn_the_instruction_is_only_recorded():
    async def script(peer, v):
        await peer.wait_for("HIGHRES_IMU")
        for m in _instruction():
            peer.link.send(m)
        await asyncio.sleep(0.2)

    v, _, _ = asyncio.run(_pair(VehicleOptions("self-tactical", speed=20, duration_s=20.0), script))
    assert v.turns == [] and v.sim.truth.motion_intervals == []
    assert v.received.statustexts()[0]["text"].startswith(publish.TURN_TEXT)
