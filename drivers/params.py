"""Opt-in parameter writes: the estimated gyro offsets, after a converged result only.

What an autopilot streams is already corrected by its own offsets, so the bias the
aligner estimates is a *residual*; the offset to write is the current parameter plus the
residual (both autopilots subtract the offset from the raw reading):

- ArduPilot ``INS_GYROFFS_X/Y/Z`` (rad/s). ArduPilot recalibrates the gyros at every
  boot unless ``INS_GYR_CAL = 0``, which would overwrite what was written: we warn.
- PX4 ``CAL_GYRO0_XOFF/YOFF/ZOFF`` (rad/s).

The offsets are in the sensor's own axes while the estimate is in the vehicle body
axes: the write is refused unless the board orientation is the identity
(``AHRS_ORIENTATION = 0``, ``SENS_BOARD_ROT = 0``), read first. Every value is read with
PARAM_REQUEST_READ, written with PARAM_SET and confirmed by its PARAM_VALUE echo, with
retries on timeout. Nothing else is ever written.
"""

from __future__ import annotations

import asyncio
import math

from aligner import units as u

from .links import mavlink2 as mv

GYRO_OFFSETS = {
    "ArduPilot": ("INS_GYROFFS_X", "INS_GYROFFS_Y", "INS_GYROFFS_Z"),
    "PX4": ("CAL_GYRO0_XOFF", "CAL_GYRO0_YOFF", "CAL_GYRO0_ZOFF"),
}
BOARD_ROTATION = {"ArduPilot": "AHRS_ORIENTATION", "PX4": "SENS_BOARD_ROT"}
ALLOWED = {n for names in GYRO_OFFSETS.values() for n in names}  # the only names we ever write


class ParamError(Exception):
    """A parameter could not be read, written or confirmed (the message says which)."""


def _name(msg) -> str:
    n = msg.param_id
    if isinstance(n, bytes):
        n = n.decode(errors="replace")
    return n.rstrip("\x00")


class ParamClient:
    """Read and write parameters over a link. Feed every received message to
    :meth:`on_message`; ``send`` sends a pymavlink message."""

    def __init__(self, send, target_system, target_component, timeout_s=1.0, retries=3):
        self.send = send
        self.target = (target_system, target_component)
        self.timeout_s, self.retries = timeout_s, retries
        self._waiting: dict[str, asyncio.Future] = {}
        self.log: list[str] = []

    def on_message(self, msg):
        if msg.get_type() != "PARAM_VALUE":
            return
        fut = self._waiting.get(_name(msg))
        if fut is not None and not fut.done():
            fut.set_result(float(msg.param_value))

    async def _ask(self, name, make):
        for attempt in range(self.retries + 1):
            fut = asyncio.get_running_loop().create_future()
            self._waiting[name] = fut
            self.send(make())
            try:
                return await asyncio.wait_for(fut, self.timeout_s)
            except asyncio.TimeoutError:
                self.log.append(f"{name}: no answer within {self.timeout_s:g} s (try {attempt + 1})")
            finally:
                self._waiting.pop(name, None)
        raise ParamError(f"{name}: no PARAM_VALUE after {self.retries + 1} tries")

    async def read(self, name) -> float:
        ts, tc = self.target
        return await self._ask(name, lambda: mv.MAVLink_param_request_read_message(ts, tc, name.encode(), -1))

    async def write(self, name, value) -> float:
        """Write and confirm by the echo; returns the value the vehicle reports."""
        if name not in ALLOWED:
            raise ParamError(f"refusing to write {name}: only the gyro offsets are ever written")
        ts, tc = self.target
        got = await self._ask(name, lambda: mv.MAVLink_param_set_message(ts, tc, name.encode(), float(value),
                                                                         mv.MAV_PARAM_TYPE_REAL32))
        if not math.isclose(got, value, rel_tol=1e-5, abs_tol=1e-9):
            raise ParamError(f"{name}: wrote {value:.6g}, the vehicle reports {got:.6g}")
        return got


def plan(doc: dict, autopilot: str, current: dict) -> list[tuple[str, float, float]]:
    """``(name, current, new)`` for each observable gyro axis of a converged result."""
    names = GYRO_OFFSETS.get(autopilot)
    if names is None:
        raise ParamError(f"no gyro offset parameters known for {autopilot!r} (ArduPilot or PX4)")
    if doc.get("status") != "aligned":
        raise ParamError(f"the result is {doc.get('status')}, not aligned: nothing is written")
    gb = doc["gyro_bias"]
    out = []
    for i, name in enumerate(names):
        v = gb["value_dph"][i]
        if v is None or not gb["observable"][i]:
            continue
        out.append((name, current[name], current[name] + v * u.DPH))
    return out


async def write_gyro_offsets(client: ParamClient, doc: dict, autopilot: str, dry_run=False) -> dict:
    """Read, plan, (unless ``dry_run``) write and confirm. Returns a report with the plan,
    what was written and the warnings."""
    rot_name = BOARD_ROTATION.get(autopilot)
    if rot_name is None:
        raise ParamError(f"no gyro offset parameters known for {autopilot!r} (ArduPilot or PX4)")
    rot = await client.read(rot_name)
    if rot != 0:
        raise ParamError(f"{rot_name} = {rot:g}: the board is rotated, and the offsets are in the sensor's axes, "
                         "not the body's; not writing")
    current = {n: await client.read(n) for n in GYRO_OFFSETS[autopilot]}
    steps = plan(doc, autopilot, current)
    report = {"autopilot": autopilot, "plan": [{"name": n, "current": c, "new": v} for n, c, v in steps],
              "written": [], "warnings": [], "dry_run": dry_run}
    if autopilot == "ArduPilot":
        try:
            if await client.read("INS_GYR_CAL") != 0:
                report["warnings"].append("INS_GYR_CAL is not 0: ArduPilot recalibrates the gyros at the next boot "
                                          "and overwrites these offsets")
        except ParamError:
            pass
    if not dry_run:
        for n, _, v in steps:
            report["written"].append({"name": n, "value": await client.write(n, v)})
    return report
