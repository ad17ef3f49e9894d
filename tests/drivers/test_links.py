"""Links over real loopback sockets and a pseudo-terminal, with real pymavlink encoding."""

import asyncio
import hashlib
import os
import socket
import time

import numpy as np
import pytest

from aligner import units as u
from aligner.errors import ConfigError
from drivers.decode import decode
from drivers.links import LoopbackLink, MavLink, load_key, mavlink2, parse_url

KEY = bytes(range(32))

#: a datagram's stamp is the kernel's real-time receive time moved onto the monotonic
#: clock; the move can put it up to a thread switch early
_STAMP_S = 0.01


def _free_port(kind=socket.SOCK_DGRAM):
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _imu_messages():
    """One of each IMU message with known values (a level vehicle, small rates)."""
    return [
        mavlink2.MAVLink_highres_imu_message(1_000_000, 0.01, -0.02, -9.80, 1e-3, -2e-3, 3e-3, 0.2, 0.01, 0.4,
                                             1013.0, 0.0, 0.0, 25.0, 0b111111111, 0),
        mavlink2.MAVLink_scaled_imu_message(1000, 10, -20, -1000, 1, -2, 3, 200, 10, 400, 2500),
        mavlink2.MAVLink_scaled_imu2_message(1000, 10, -20, -1000, 1, -2, 3, 200, 10, 400, 2500),
        mavlink2.MAVLink_scaled_imu3_message(1000, 10, -20, -1000, 1, -2, 3, 200, 10, 400, 2500),
        mavlink2.MAVLink_raw_imu_message(1_000_000, 10, -20, -1000, 1, -2, 3, 200, 10, 400, 0, 2500),
    ]


def _encoder(key=None, sysid=1, compid=1, age_s=0.0):
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = int((time.time() - 1420070400 - age_s) * 1e5)  # 10 us since 2015
    return mav


async def _collect(link, n, timeout=5.0):
    out = []

    async def run():
        async for t, m in link.messages():
            out.append((t, m))
            if len(out) >= n:
                return

    try:
        await asyncio.wait_for(run(), timeout)
    except asyncio.TimeoutError:
        pass
    return out


def _check_scaling(msgs):
    got = {m.get_type(): decode(m) for _, m in msgs}
    assert set(got) == {"HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU"}
    for name, (key, t, w, a, mag) in got.items():
        if name == "HIGHRES_IMU":
            assert np.allclose(a, [0.01, -0.02, -9.80], atol=1e-6) and np.allclose(w, [1e-3, -2e-3, 3e-3], atol=1e-9)
            assert np.allclose(mag, [0.2e-4, 0.01e-4, 0.4e-4], atol=1e-12) and t == pytest.approx(1.0)
        else:
            assert np.allclose(a, np.array([10, -20, -1000]) * u.MG)  # milli-g -> m/s^2
            assert np.allclose(w, np.array([1, -2, 3]) * 1e-3)  # milli-rad/s -> rad/s
            assert np.allclose(mag, np.array([200, 10, 400]) * u.MGAUSS_T)
            assert t == pytest.approx(1.0)
        assert key.sysid == 1 and key.compid == 1
    assert got["SCALED_IMU2"][0].instance == 1 and got["SCALED_IMU3"][0].instance == 2


def test_udp_every_imu_message_with_its_scaling():
    async def main():
        port = _free_port()
        link = await MavLink(f"udpin:127.0.0.1:{port}").open()
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        enc = _encoder()
        for m in _imu_messages():
            tx.sendto(m.pack(enc), ("127.0.0.1", port))
        msgs = await _collect(link, 5)
        # replies go back to the last sender
        link.send(mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 3, 3))
        tx.settimeout(2.0)
        reply = tx.recv(300)
        tx.close()
        await link.close()
        return msgs, reply

    msgs, reply = asyncio.run(main())
    _check_scaling(msgs)
    assert all(t > 0 for t, _ in msgs)  # arrival stamped with the monotonic clock
    parsed = _encoder().parse_buffer(reply)
    assert parsed[0].get_type() == "HEARTBEAT" and parsed[0].get_srcComponent() == 191


def test_tcp_server_and_client_reconnecting():
    async def main():
        port = _free_port(socket.SOCK_STREAM)
        client = await MavLink(f"tcp:127.0.0.1:{port}", source_system=1, source_component=1).open()
        await asyncio.sleep(0.3)  # the client retries with backoff until the server is up
        server = await MavLink(f"tcpin:127.0.0.1:{port}").open()
        for _ in range(100):
            if client.is_open:
                break
            await asyncio.sleep(0.05)
        for m in _imu_messages():
            client.send(m)
        msgs = await _collect(server, 5)
        await client.close()
        await server.close()
        return msgs

    _check_scaling(asyncio.run(main()))


def test_serial_over_a_pseudo_terminal():
    async def main():
        master, slave = os.openpty()
        link = await MavLink(f"{os.ttyname(slave)},115200").open()
        for _ in range(100):  # until pyserial has the port open (and in raw mode)
            if link.is_open:
                break
            await asyncio.sleep(0.02)
        await asyncio.sleep(0.05)
        enc = _encoder()
        data = b"".join(m.pack(enc) for m in _imu_messages())
        os.write(master, b"\x00\x01 line noise " + data)  # junk before the frames is skipped
        msgs = await _collect(link, 5)
        await link.close()
        os.close(master)
        os.close(slave)
        return msgs, link.stats

    msgs, stats = asyncio.run(main())
    _check_scaling(msgs)


@pytest.mark.slow
def test_serial_stream_at_1khz_is_read_in_pauses_and_loses_nothing():
    """Between reads of a serial device the link pauses (bytes gather in the kernel, one
    wake per pause instead of one per frame): a 1 kHz stream of 2000 frames over a
    pseudo-terminal must still arrive whole, in order, and in fewer reads than frames."""
    import threading
    import tty

    async def main():
        master, slave = os.openpty()
        tty.setraw(slave)
        link = await MavLink(f"{os.ttyname(slave)},921600", read_batch_s=0.01).open()
        for _ in range(100):
            if link.is_open:
                break
            await asyncio.sleep(0.02)
        got = []
        link.sink = lambda t, m: got.append(m.time_usec)
        enc = _encoder()
        frames = [_hr(k).pack(enc) for k in range(2000)]

        def write():
            t0 = time.perf_counter()
            for k, fr in enumerate(frames):
                d = t0 + k * 1e-3 - time.perf_counter()
                if d > 0:
                    time.sleep(d)
                os.write(master, fr)

        th = threading.Thread(target=write)
        th.start()
        while th.is_alive():
            await asyncio.sleep(0.05)
        t_end = time.monotonic() + 3.0
        while len(got) < len(frames) and time.monotonic() < t_end:
            await asyncio.sleep(0.02)
        await link.close()
        os.close(master)
        os.close(slave)
        return got, link.stats.reads

    got, reads = asyncio.run(main())
    assert got == [1000 * k for k in range(2000)]
    assert reads < 1000  # (2000 frames over 2 s in 10-ms pauses: about 200 reads)


@pytest.mark.slow
def test_tcp_stream_at_1khz_is_read_in_pauses_and_loses_nothing():
    """The same over TCP, from a sender that makes a segment of every frame (TCP_NODELAY):
    the link pauses reading after each segment it takes, and 2000 frames at 1 kHz still
    arrive whole and in order, in fewer reads than frames."""
    import threading

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    enc = _encoder()
    frames = [_hr(k).pack(enc) for k in range(2000)]

    def serve():
        c, _ = srv.accept()
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        t0 = time.perf_counter()
        for k, fr in enumerate(frames):
            d = t0 + k * 1e-3 - time.perf_counter()
            if d > 0:
                time.sleep(d)
            c.sendall(fr)
        time.sleep(0.5)
        c.close()

    async def main():
        th = threading.Thread(target=serve)
        th.start()
        link = await MavLink(f"tcp:127.0.0.1:{port}", read_batch_s=0.01).open()
        got = []
        link.sink = lambda t, m: got.append(m.time_usec)
        while th.is_alive():
            await asyncio.sleep(0.05)
        await link.close()
        srv.close()
        return got, link.stats.reads

    got, reads = asyncio.run(main())
    assert got == [1000 * k for k in range(2000)]
    assert reads < 1000  # (about 200 reads in 10-ms pauses)


@pytest.mark.parametrize("sender_key,age_s,accepted", [(KEY, 0.0, True), (None, 0.0, False), (bytes(32), 0.0, False),
                                                       (KEY, 3600.0, False)], ids=["signed", "unsigned", "wrong-key", "replayed"])
@pytest.mark.parametrize("mode", ["signed_only", "default", "allow_unsigned"])
def test_signed_only_mode(sender_key, age_s, accepted, mode):
    """With a key, wrongly signed and replayed frames are refused whatever the mode;
    unsigned ones only with allow_unsigned."""
    if mode == "allow_unsigned" and sender_key is None:
        accepted = True
    kw = {"signed_only": True} if mode == "signed_only" else {"allow_unsigned": True} if mode == "allow_unsigned" else {}

    async def main():
        port = _free_port()
        link = await MavLink(f"udpin:127.0.0.1:{port}", key=KEY, **kw).open()
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        enc = _encoder(sender_key, age_s=age_s)
        for m in _imu_messages():
            tx.sendto(m.pack(enc), ("127.0.0.1", port))
        msgs = await _collect(link, 5, timeout=1.0)
        tx.close()
        await link.close()
        return msgs, link

    msgs, link = asyncio.run(main())
    if accepted:
        assert len(msgs) == 5
    else:
        assert msgs == []
        assert link.stats.signing_refused == 5 and link.stats.corrupt == 0


def test_loopback_links_on_one_channel_hear_each_other_through_framing_and_signing():
    """The in-memory link: what one link sends reaches the other links open on its
    channel, packed and signed by pymavlink and checked as a socket's input is; a link
    with another key refuses and counts it, a link on another channel hears nothing."""
    async def main():
        tx = await LoopbackLink("signed", source_system=1, source_component=1, key=KEY).open()
        rx = await LoopbackLink("signed", key=KEY).open()
        wrong = await LoopbackLink("signed", key=bytes(32)).open()
        elsewhere = await LoopbackLink("another").open()
        for m in _imu_messages():
            tx.send(m)
        msgs = await _collect(rx, 5)
        await asyncio.sleep(0)
        heard = wrong.queued(), elsewhere.queued(), tx.queued()
        for link in (tx, rx, wrong, elsewhere):
            await link.close()
        return msgs, heard, wrong.stats

    msgs, heard, wrong = asyncio.run(main())
    _check_scaling(msgs)
    assert heard == (0, 0, 0)
    assert wrong.signing_refused == 5 and wrong.corrupt == 0


def test_outgoing_messages_are_signed():
    link = MavLink("udpout:127.0.0.1:9", key=KEY)
    buf = mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 3, 3).pack(link.mav)
    assert buf[2] & 0x01  # MAVLINK_IFLAG_SIGNED
    rx = _encoder()
    rx.signing.secret_key = KEY
    rx.signing.allow_unsigned_callback = lambda mav, msgid: False
    assert rx.parse_buffer(buf)[0].get_type() == "HEARTBEAT"


def test_key_file_permissions_and_formats(tmp_path):
    p = tmp_path / "key"
    p.write_text("correct horse battery staple\n")
    os.chmod(p, 0o644)
    with pytest.raises(ConfigError, match="chmod 600"):
        load_key(p)
    os.chmod(p, 0o600)
    # a passphrase, as MAVProxy's `signing setup`: SHA-256 of it, whatever its length
    assert load_key(p) == hashlib.sha256(b"correct horse battery staple").digest()
    for phrase in ("x" * 32, "a" * 64, KEY.hex()):  # 32 printable characters or 64 hex digits: still a passphrase
        p.write_text(phrase + "\n")
        assert load_key(p) == hashlib.sha256(phrase.encode()).digest()
    p.write_text("hex:" + KEY.hex() + "\n")
    assert load_key(p) == KEY
    raw = b" " + bytes(range(1, 31)) + b"\n"  # raw, though it starts and ends with whitespace
    p.write_bytes(raw)
    assert load_key(p) == raw
    for bad in (b"hex:1234", b"   \n", bytes(range(200, 240))):
        p.write_bytes(bad)
        with pytest.raises(ConfigError):
            load_key(p)


@pytest.mark.parametrize("bad", ["", "udpin:127.0.0.1", "tcp:host:99999", "bluetooth:x", "/dev/ttyS0,fast"])
def test_bad_connection_strings_name_themselves(bad):
    with pytest.raises(ConfigError):
        parse_url(bad)


def _imu_frames(n, enc=None):
    enc = enc or mavlink2.MAVLink(None, 1, 1)
    out = []
    for k in range(n):
        out.append(mavlink2.MAVLink_highres_imu_message(1000 * k, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x1FF, 0)
                   .pack(enc))
        enc.seq = (enc.seq + 1) % 256
    return out


@pytest.mark.parametrize("chunk", [1, 7, 4096])
def test_a_false_header_in_line_noise_swallows_no_good_frame(chunk):
    """0xFD and a length of 240 in the noise: pymavlink's parser takes the next 250 bytes as
    that frame and drops the good ones in them; the link's framer loses none."""
    frames = _imu_frames(10)
    noise = bytes([0xFD, 0xF0, 0, 0, 0, 1, 1, 105, 0, 0])
    stream = frames[0] + noise + b"".join(frames[1:])
    dec = mavlink2.MAVLink(None)
    dec.robust_parsing = True
    assert len([m for m in dec.parse_buffer(stream) if m.get_type() != "BAD_DATA"]) < 10  # (pymavlink's loss)
    link = LoopbackLink(stream=True)  # a byte stream, never opened: only its input path is used
    for i in range(0, len(stream), chunk):
        link.feed(stream[i:i + chunk])
    got = []
    while link.queued():
        got.append(link.get_nowait()[1])
    assert [m.time_usec for m in got] == [1000 * k for k in range(10)]
    assert link.stats.corrupt == 1 and link.stats.messages == 10


def test_random_bytes_between_frames_and_a_corrupted_frame_lose_only_that_frame():
    rng = np.random.default_rng(3)
    frames = _imu_frames(200)
    bad = bytearray(frames[50])
    bad[20] ^= 0x55  # its CRC fails
    parts = []
    for k, f in enumerate(frames):
        parts.append(bytes(bad) if k == 50 else f)
        if k % 20 == 7:
            parts.append(bytes(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8)))
    link = LoopbackLink(stream=True)
    blob = b"".join(parts)
    for i in range(0, len(blob), 64):
        link.feed(blob[i:i + 64])
    got = []
    while link.queued():
        got.append(link.get_nowait()[1].time_usec)
    assert got == [1000 * k for k in range(200) if k != 50]
    assert 1 <= link.stats.corrupt <= 11  # one per damaged stretch: ten runs of noise and the frame


def test_datagram_ends_a_partial_frame():
    frames = _imu_frames(3)
    link = LoopbackLink()  # datagrams, never opened
    link.feed(frames[0] + frames[1][:20])  # a datagram cut short
    link.feed(frames[2])
    got = [link.get_nowait()[1].time_usec for _ in range(link.queued())]
    assert got == [0, 2000] and link.stats.corrupt == 1


def _hr(k):
    return mavlink2.MAVLink_highres_imu_message(1000 * k, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x1FF, 0)


def test_udp_reader_thread_batches_but_keeps_the_kernel_arrival_time():
    """The reader thread pauses for read_batch_s after a datagram and then reads what
    has gathered; a datagram that waited in the kernel keeps the time it arrived (not
    the time it was read), and the loop gets it at most deliver_s later."""
    async def main():
        port = _free_port()
        link = await MavLink(f"udpin:127.0.0.1:{port}", read_batch_s=0.3, deliver_s=0.05).open()
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        enc = _encoder()
        tx.sendto(_hr(0).pack(enc), ("127.0.0.1", port))  # wakes the reader, which then pauses
        await asyncio.sleep(0.05)
        t_sent = time.monotonic()
        tx.sendto(_hr(1).pack(enc), ("127.0.0.1", port))  # waits in the kernel through the pause
        t_queued = time.monotonic()  # (loopback: in the receiving socket once sendto returns)
        got = await _collect(link, 2, timeout=3.0)
        t_got = time.monotonic()
        tx.close()
        await link.close()
        return got, t_sent, t_queued, t_got

    got, t_sent, t_queued, t_got = asyncio.run(main())
    assert [m.time_usec for _, m in got] == [0, 1000]
    t_arr = got[1][0]
    assert t_got - t_sent > 0.2  # it was read after the pause (a sleep is never short) ...
    assert t_sent - _STAMP_S <= t_arr <= t_queued  # ... and stamped when it arrived


def test_udp_drain_hands_over_at_once_and_backlog_counts_what_waits():
    async def main():
        port = _free_port()
        link = await MavLink(f"udpin:127.0.0.1:{port}", deliver_s=5.0, read_batch_s=0.0).open()
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        enc = _encoder()
        for k in range(20):
            tx.sendto(_hr(k).pack(enc), ("127.0.0.1", port))
        t_end = time.monotonic() + 3.0
        while link.backlog() < 20 and time.monotonic() < t_end:
            await asyncio.sleep(0.01)
        waiting = link.queued(), link.backlog()
        n = link.drain()
        after = link.queued(), link.backlog()
        tx.close()
        await link.close()
        return waiting, n, after

    waiting, n, after = asyncio.run(main())
    assert waiting == (0, 20)  # read, not handed over (deliver_s is long)
    assert n == 20 and after == (20, 20)


def test_udp_drain_from_the_kernel_takes_what_the_reader_thread_has_not_read_in_order():
    """drain(kernel=True) reads what waits in the kernel during the reader thread's long
    pause and hands it over at once, after what the thread had read, each datagram with
    its own arrival time; the thread's next round then finds nothing twice."""
    async def main():
        port = _free_port()
        link = await MavLink(f"udpin:127.0.0.1:{port}", read_batch_s=0.6, deliver_s=5.0).open()
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        enc = _encoder()
        tx.sendto(_hr(0).pack(enc), ("127.0.0.1", port))  # the thread reads it, then pauses
        t_end = time.monotonic() + 3.0
        while link.backlog() < 1 and time.monotonic() < t_end:
            await asyncio.sleep(0.005)
        t_sent = []
        for k in (1, 2, 3):
            tx.sendto(_hr(k).pack(enc), ("127.0.0.1", port))
            t_sent.append(time.monotonic())  # (loopback: queued once sendto returns)
            await asyncio.sleep(0.03)
        plain = link.drain()  # what the thread has read only: #0
        n = link.drain(kernel=True)
        got = [link.get_nowait() for _ in range(link.queued())]
        await asyncio.sleep(0.8)  # the thread's next round
        later = link.drain(kernel=True)
        tx.close()
        await link.close()
        return plain, n, got, t_sent, later

    plain, n, got, t_sent, later = asyncio.run(main())
    assert plain == 1 and n == 3 and later == 0
    assert [m.time_usec for _, m in got] == [0, 1000, 2000, 3000]
    # stamped when it arrived: each after the one before was sent, and by its own sendto's
    # return (the three were read in one round, so a read-time stamp would be one time)
    t_arr = [t for t, _ in got[1:]]
    assert t_arr[0] <= t_sent[0] and t_sent[0] < t_arr[1] <= t_sent[1] and t_sent[1] < t_arr[2] <= t_sent[2]


def test_udp_datagrams_that_arrive_as_the_link_closes_are_still_handed_over():
    """close() hands over what the reader thread had read and what still waits in the
    kernel (a thread woken by a datagram as the link closes stops without reading it)."""
    async def main():
        port = _free_port()
        link = await MavLink(f"udpin:127.0.0.1:{port}", read_batch_s=0.2, deliver_s=5.0).open()
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        enc = _encoder()
        await asyncio.sleep(0.05)  # the thread waits for a first datagram
        for k in range(5):
            tx.sendto(_hr(k).pack(enc), ("127.0.0.1", port))
        await link.close()
        tx.close()
        return [link.get_nowait()[1].time_usec for _ in range(link.queued() - 1)]  # (the end sentinel)

    assert asyncio.run(main()) == [1000 * k for k in range(5)]


def test_udp_reader_drops_and_counts_beyond_the_queue_size():
    async def main():
        port = _free_port()
        link = await MavLink(f"udpin:127.0.0.1:{port}", queue_size=10, deliver_s=5.0, read_batch_s=0.0).open()
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        enc = _encoder()
        for k in range(25):
            tx.sendto(_hr(k).pack(enc), ("127.0.0.1", port))
        t_end = time.monotonic() + 3.0
        while link.backlog() + link.dropped < 25 and time.monotonic() < t_end:
            await asyncio.sleep(0.01)
        link.drain()
        got = [link.get_nowait()[1].time_usec for _ in range(link.queued())]
        tx.close()
        await link.close()
        return got, link.dropped

    got, dropped = asyncio.run(main())
    assert got == [1000 * k for k in range(10)] and dropped == 15  # the oldest kept, the newest counted


def test_udp_close_ends_the_reader_and_frees_the_port_at_once():
    async def main():
        port = _free_port()
        link = await MavLink(f"udpin:127.0.0.1:{port}").open()
        reader = link._reader
        t0 = time.monotonic()
        await link.close()
        dt = time.monotonic() - t0
        again = await MavLink(f"udpin:127.0.0.1:{port}").open()  # the port is free again
        await again.close()
        return reader.is_alive(), dt

    alive, dt = asyncio.run(main())
    assert not alive and dt < 1.0


def test_udpout_to_nobody_keeps_reading_after_icmp_refusals():
    """A connected UDP socket gets ECONNREFUSED on its next read after sending to a port
    nobody listens on; the reader goes on, and a peer that starts later is heard."""
    async def main():
        port = _free_port()
        link = await MavLink(f"udpout:127.0.0.1:{port}").open()
        for _ in range(5):
            link.send(mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 3, 3))
            await asyncio.sleep(0.02)
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        peer.bind(("127.0.0.1", port))
        link.send(mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 3, 3))
        peer.settimeout(2.0)
        _, addr = peer.recvfrom(300)
        peer.sendto(_hr(7).pack(_encoder()), addr)
        got = await _collect(link, 1, timeout=3.0)
        peer.close()
        alive = link._reader.is_alive()
        await link.close()
        return got, alive

    got, alive = asyncio.run(main())
    assert alive and [m.time_usec for _, m in got] == [7000]


def test_end_reaches_a_consumer_even_when_the_queue_is_full():
    async def main():
        link = LoopbackLink(queue_size=3)  # never opened: only the consumer side
        link.deliver([(0.0, k) for k in range(3)])
        link.end()
        got = [item async for item in link.messages()]
        return got, link.dropped

    got, dropped = asyncio.run(main())
    assert got == [(0.0, 1), (0.0, 2)] and dropped == 1


def test_get_times_out_and_then_sees_the_end():
    async def main():
        link = LoopbackLink()
        with pytest.raises(asyncio.TimeoutError):
            await link.get(timeout=0.05)
        link.end()
        return await link.get(timeout=1.0)

    assert asyncio.run(main()) is None


def test_unread_bytes_tells_what_waits_in_the_kernel_during_a_read_pause():
    # the watchdog does not call a link lost while datagrams wait unread in the kernel
    # (a starved process): here the reader thread pauses 0.5 s after a round
    async def main():
        port = _free_port()
        link = await MavLink(f"udpin:127.0.0.1:{port}", deliver_s=5.0, read_batch_s=0.5).open()
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        enc = _encoder()
        frames = [_hr(k).pack(enc) for k in range(4)]
        before = link.unread_bytes()
        tx.sendto(frames[0], ("127.0.0.1", port))
        t_end = time.monotonic() + 3.0
        while link.backlog() < 1 and time.monotonic() < t_end:
            await asyncio.sleep(0.005)
        for f in frames[1:]:
            tx.sendto(f, ("127.0.0.1", port))
        await asyncio.sleep(0.05)
        during = link.unread_bytes(), link.backlog()
        while link.backlog() < 4 and time.monotonic() < t_end:
            await asyncio.sleep(0.01)
        after = link.unread_bytes(), link.backlog()
        tx.close()
        await link.close()
        return before, during, after, len(frames[1])

    before, during, after, size = asyncio.run(main())
    assert before == 0
    assert during == (size, 1)  # the next datagram's size, and only the first one read
    assert after == (0, 4)
