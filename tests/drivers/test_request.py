"""Asking for the IMU stream, against a small MAVLink peer over loopback UDP."""

import asyncio
import socket
import threading

import pytest

from drivers.links import MavLink, mavlink2 as mv
from drivers.request import RateMeter, request_stream


def _peer(port, answer, got, stop):
    """A vehicle: receives our requests, answers SET_MESSAGE_INTERVAL with ``answer``
    (None: silence), records what it received. Bounded by ``stop`` and a timeout."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.settimeout(0.1)
    mav = mv.MAVLink(None, 1, 1)
    s.sendto(mv.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3).pack(mav), ("127.0.0.1", port))
    for _ in range(100):
        if stop.is_set():
            break
        try:
            data, addr = s.recvfrom(2048)
        except socket.timeout:
            continue
        for m in mav.parse_buffer(data) or []:
            got.append(m)
            if m.get_type() == "COMMAND_LONG" and answer is not None:
                s.sendto(mv.MAVLink_command_ack_message(m.command, answer).pack(mav), addr)
    s.close()


def _free_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


@pytest.mark.parametrize("answer,expected", [(mv.MAV_RESULT_ACCEPTED, "set_message_interval"),
                                             (mv.MAV_RESULT_UNSUPPORTED, "request_data_stream"),
                                             (None, "request_data_stream")])
def test_request_with_ack_and_fallback(answer, expected):
    got, stop = [], threading.Event()

    async def main():
        port = _free_port()
        link = await MavLink(f"udpin:127.0.0.1:{port}").open()
        th = threading.Thread(target=_peer, args=(port, answer, got, stop), daemon=True)
        th.start()
        for _ in range(100):  # the peer's heartbeat tells us where it is
            if link.can_send:
                break
            await asyncio.sleep(0.02)
        how = await request_stream(link, 1, 1, "HIGHRES_IMU", 250.0, timeout=0.3, retries=1)
        await asyncio.sleep(0.2)
        stop.set()
        th.join(5)
        await link.close()
        return how

    assert asyncio.run(main()) == expected
    cmds = [m for m in got if m.get_type() == "COMMAND_LONG"]
    assert cmds and cmds[0].command == mv.MAV_CMD_SET_MESSAGE_INTERVAL
    assert cmds[0].param1 == mv.MAVLINK_MSG_ID_HIGHRES_IMU and cmds[0].param2 == pytest.approx(4000.0)
    rds = [m for m in got if m.get_type() == "REQUEST_DATA_STREAM"]
    assert bool(rds) == (expected == "request_data_stream")
    if rds:
        assert rds[0].req_stream_id == mv.MAV_DATA_STREAM_RAW_SENSORS and rds[0].start_stop == 1


def test_rate_meter():
    m = RateMeter(2.0)
    for k in range(1000):
        m.add(k * 0.004)
    assert m.rate_hz == pytest.approx(250.0, rel=1e-6)
