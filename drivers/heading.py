"""Opt-in: the aligned true heading handed to the autopilot's compass calibration.

``MAV_CMD_FIXED_MAG_CAL_YAW`` (42006, "magnetometer calibration based on provided known
yaw", which ArduPilot and PX4 implement): param1 the vehicle's true heading (deg), param2
the compass mask (0: all), param3 and param4 latitude and longitude (deg) for the
autopilot's field model. The autopilot sets its compass offsets so that its compass then
reads that heading.

Sent only for an ``aligned`` result whose heading came from the gyrocompass or a
reference attitude (never from the compass, which would be calibrated against itself;
``gyrocompass+magnetometer`` is refused too), whose heading sigma is under the threshold,
while the vehicle is still at rest; confirmed by the autopilot's COMMAND_ACK.
"""

from __future__ import annotations

import asyncio

from .links import mavlink2 as mv

MAV_CMD_FIXED_MAG_CAL_YAW = 42006
#: the heading sources a compass may be calibrated from
SOURCES = ("gyrocompass", "reference")
#: deg, the default largest heading sigma that is handed on
MAX_SIGMA_DEG = 1.0

_RESULTS = {v: k[len("MAV_RESULT_"):] for k, v in vars(mv).items() if k.startswith("MAV_RESULT_") and isinstance(v, int)
            and not k.endswith("_ENUM_END")}


class HeadingError(Exception):
    """The heading is not handed on (the message says why)."""


def heading_plan(doc: dict, max_sigma_deg: float = MAX_SIGMA_DEG, moving: bool = False) -> dict:
    """What would be sent for the result ``doc``: ``{yaw_deg, sigma_deg, lat_deg,
    lon_deg}``; :class:`HeadingError` with the reason when nothing may be."""
    if doc.get("status") != "aligned":
        raise HeadingError(f"the result is {doc.get('status')}, not aligned: no heading is sent")
    att = doc.get("attitude") or {}
    src, yaw = att.get("heading_source"), att.get("yaw_deg")
    if yaw is None:
        raise HeadingError("the result has no heading: nothing is sent")
    if src not in SOURCES:
        raise HeadingError(f"the heading came from {src}, not the gyrocompass or a reference: the compass is not "
                           "calibrated against itself")
    sig = (att.get("sigma_deg") or [None] * 3)[2]
    if sig is None or not sig <= max_sigma_deg:
        raise HeadingError(f"the heading sigma {sig} deg is above the {max_sigma_deg:g} deg allowed for the compass "
                           "calibration: nothing is sent")
    if moving:
        raise HeadingError("the vehicle is moving: the heading is sent only while it rests where it was aligned")
    site = doc.get("site") or {}
    return {"yaw_deg": float(yaw), "sigma_deg": float(sig), "lat_deg": float(site.get("lat_deg", 0.0)),
            "lon_deg": float(site.get("lon_deg", 0.0))}


def command(target_system: int, target_component: int, plan: dict):
    """The COMMAND_LONG for ``plan``."""
    return mv.MAVLink_command_long_message(target_system, target_component, MAV_CMD_FIXED_MAG_CAL_YAW, 0,
                                           plan["yaw_deg"], 0, plan["lat_deg"], plan["lon_deg"], 0, 0, 0)


class AckWaiter:
    """COMMAND_ACKs for one command: feed every COMMAND_ACK to :meth:`on_message`."""

    def __init__(self, command_id: int, source=None):
        self.command_id = command_id
        self.source = source  # (sysid, compid) expected, or None
        self._fut: asyncio.Future | None = None

    def on_message(self, msg) -> bool:
        """True when ``msg`` was the awaited ACK."""
        if msg.get_type() != "COMMAND_ACK" or msg.command != self.command_id:
            return False
        if self.source is not None and (msg.get_srcSystem(), msg.get_srcComponent()) != tuple(self.source):
            return False
        if msg.result == mv.MAV_RESULT_IN_PROGRESS:
            return True  # the final answer follows
        if self._fut is not None and not self._fut.done():
            self._fut.set_result(int(msg.result))
        return True

    async def send_and_wait(self, send, make, timeout_s=1.5, retries=2) -> int:
        """Send ``make()`` until an ACK's result comes (at most ``retries`` + 1 times)."""
        for _ in range(retries + 1):
            self._fut = asyncio.get_running_loop().create_future()
            send(make())
            try:
                return await asyncio.wait_for(self._fut, timeout_s)
            except asyncio.TimeoutError:
                continue
            finally:
                self._fut = None
        raise HeadingError(f"no COMMAND_ACK for MAV_CMD_FIXED_MAG_CAL_YAW after {retries + 1} tries")


async def write_heading(send, waiter: AckWaiter, target, doc: dict, max_sigma_deg=MAX_SIGMA_DEG, moving=False,
                        dry_run=False) -> dict:
    """Plan, and (unless ``dry_run``) send and confirm. The report for the result's
    ``heading_write``: the plan, ``result`` (the ACK's, e.g. ``ACCEPTED``), ``dry_run``."""
    plan = heading_plan(doc, max_sigma_deg, moving)
    report = {"command": MAV_CMD_FIXED_MAG_CAL_YAW, "target": list(target), **plan, "dry_run": dry_run,
              "result": None}
    if dry_run:
        return report
    try:
        result = await waiter.send_and_wait(send, lambda: command(target[0], target[1], plan))
    except HeadingError as exc:
        report["error"] = str(exc)
        return report
    report["result"] = _RESULTS.get(result, str(result))
    if result != mv.MAV_RESULT_ACCEPTED:
        report["error"] = (f"the autopilot answered {report['result']} to MAV_CMD_FIXED_MAG_CAL_YAW: its compass is "
                           "not calibrated")
    return report
