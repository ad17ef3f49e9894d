"""Recorded logs as IMU sample sources: MAVLink telemetry logs (``.tlog``) and PX4 ULog.

A reader returns a :class:`LogData`: one :class:`aligner.imu.ImuBatch` per IMU stream in
the log (SI, body FRD, the log's own timestamps), what else the log says about the
vehicle (armed, autopilot), and the autopilot's own attitude where it has one.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aligner.errors import BadInputError, NoDataError
from aligner.imu import ImuBatch

from .decode import IMU_MESSAGES, PREFERENCE, StreamKey, decode, quantization


@dataclass
class LogData:
    source: str
    streams: dict = field(default_factory=dict)  # StreamKey -> ImuBatch
    armed_at: list = field(default_factory=list)  # vehicle times (s) at which it was seen armed
    disarmed_seen: bool = False
    autopilot: str | None = None
    attitude: tuple | None = None  # (t (N,), roll, pitch, yaw rad) from the autopilot, if logged
    warnings: list = field(default_factory=list)
    corrupt: int = 0

    def pick(self, message: str | None = None, sysid: int | None = None) -> tuple[StreamKey, ImuBatch]:
        """The stream to align: the user's choice, else the best message available
        (HIGHRES_IMU over the int16 ones), then the one with most samples."""
        keys = [k for k in self.streams if (message is None or k.message == message) and (sysid is None or k.sysid == sysid)]
        if not keys:
            have = ", ".join(str(k) for k in self.streams) or "none"
            want = " ".join(x for x in (message or "", f"from system {sysid}" if sysid is not None else "") if x)
            raise NoDataError(f"{self.source}: no IMU stream {want or ''} in the log (streams: {have})".replace("  ", " "))
        k = min(keys, key=lambda k: (PREFERENCE.get(k.message, 0), -len(self.streams[k])))
        return k, self.streams[k]


def _check_file(path) -> Path:
    p = Path(path)
    if not p.exists():
        raise BadInputError(f"{p}: no such file")
    if p.is_dir():
        raise BadInputError(f"{p}: is a directory, not a log file")
    if not os.access(p, os.R_OK):
        raise BadInputError(f"{p}: not readable")
    if p.stat().st_size == 0:
        raise NoDataError(f"{p}: the file is empty")
    return p


def _monotonic(t, arrays, source, warnings):
    """Keep the longest run of strictly increasing timestamps (a reboot restarts the
    clock; repeated stamps are dropped), saying what was dropped."""
    if len(t) < 2:
        return t, arrays
    d = np.diff(t)
    dup = np.concatenate([[False], d == 0])
    if dup.any():
        warnings.append(f"{source}: {int(dup.sum())} repeated timestamp(s) dropped")
        keep = ~dup
        t = t[keep]
        arrays = [a[keep] for a in arrays]
        d = np.diff(t)
    breaks = np.flatnonzero(d < 0) + 1
    if len(breaks):
        edges = np.concatenate([[0], breaks, [len(t)]])
        i = int(np.argmax(np.diff(edges)))
        warnings.append(
            f"{source}: the clock went back {len(breaks)} time(s) (reboot?); using the longest run, "
            f"{edges[i + 1] - edges[i]} of {len(t)} samples"
        )
        sl = slice(edges[i], edges[i + 1])
        t = t[sl]
        arrays = [a[sl] for a in arrays]
    return t, arrays


def read_tlog(path) -> LogData:
    """A MAVLink telemetry log: 8-byte big-endian microsecond stamp, then the packet."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    p = _check_file(path)
    out = LogData(source=str(p))
    try:
        conn = mavutil.mavlink_connection(str(p), robust_parsing=True, notimestamps=False)
    except Exception as exc:  # pymavlink raises plain exceptions for unreadable files
        raise BadInputError(f"{p}: not a MAVLink telemetry log ({exc})") from None
    rows: dict = {}
    arm_log_t: list = []
    bad = 0
    while True:
        try:
            msg = conn.recv_match(type=list(IMU_MESSAGES) + ["HEARTBEAT", "BAD_DATA", "ATTITUDE"])
        except Exception:
            bad += 1
            if bad > 100000:
                break
            continue
        if msg is None:
            break
        name = msg.get_type()
        if name == "BAD_DATA":
            bad += 1
            continue
        if name == "HEARTBEAT":
            if msg.type == 6 or msg.autopilot == 8:  # a GCS, or MAV_AUTOPILOT_INVALID
                continue
            out.autopilot = {3: "ardupilot", 12: "px4"}.get(msg.autopilot, str(msg.autopilot))
            if msg.base_mode & 128:  # MAV_MODE_FLAG_SAFETY_ARMED
                arm_log_t.append(getattr(msg, "_timestamp", 0.0))
            else:
                out.disarmed_seen = True
            continue
        if name == "ATTITUDE":
            continue
        d = decode(msg)
        if d is None:
            continue
        key, t, w, a, m = d
        rows.setdefault(key, []).append((t, w, a, m, getattr(msg, "_timestamp", 0.0)))
    out.corrupt = bad
    conn.close()
    for key, r in rows.items():
        t = np.array([x[0] for x in r])
        arrs = [np.array([x[i] for x in r]) for i in (1, 2, 3)]
        log_t = np.array([x[4] for x in r])
        t, (*arrs, log_t) = _monotonic(t, arrs + [log_t], f"{p.name} {key}", out.warnings)
        if arm_log_t and not out.armed_at and len(t) > 1:
            # arming seen in log time: the vehicle time of the IMU stream at that moment
            out.armed_at = list(np.interp(arm_log_t, log_t, t))
        la, lg = quantization(key.message)
        out.streams[key] = ImuBatch(t, arrs[0], arrs[1], arrs[2], la, lg, {"stream": str(key)})
    if not out.streams and bad and not rows:
        raise BadInputError(f"{p}: no MAVLink frame could be decoded ({bad} corrupt): not a telemetry log?")
    return out


def read_ulog(path) -> LogData:
    """A PX4 ULog: ``sensor_combined`` (body FRD, SI; each sample the average over its
    integration interval), magnetometer from ``vehicle_magnetometer`` when logged,
    PX4's own attitude from ``vehicle_attitude``, armed state from ``actuator_armed``."""
    from pyulog import ULog

    p = _check_file(path)
    try:
        ul = ULog(str(p), message_name_filter_list=["sensor_combined", "vehicle_magnetometer", "vehicle_attitude", "actuator_armed"])
    except Exception as exc:
        raise BadInputError(f"{p}: not a readable PX4 ULog ({exc})") from None
    out = LogData(source=str(p), autopilot="px4")
    try:
        sc = ul.get_dataset("sensor_combined").data
    except (KeyError, IndexError, ValueError):
        raise NoDataError(f"{p}: the log has no sensor_combined topic (no IMU data)") from None
    t = sc["timestamp"] * 1e-6
    w = np.column_stack([sc[f"gyro_rad[{i}]"] for i in range(3)]).astype(float)
    a = np.column_stack([sc[f"accelerometer_m_s2[{i}]"] for i in range(3)]).astype(float)
    mag = np.full((len(t), 3), np.nan)
    try:
        vm = ul.get_dataset("vehicle_magnetometer").data
        tm = vm["timestamp"] * 1e-6
        field_ga = np.column_stack([vm[f"magnetometer_ga[{i}]"] for i in range(3)])
        idx = np.clip(np.searchsorted(tm, t), 0, len(tm) - 1)
        ok = np.abs(tm[idx] - t) < 0.1
        mag[ok] = field_ga[idx[ok]] * 1e-4
    except (KeyError, IndexError, ValueError):
        if "magnetometer_ga[0]" in sc:
            mag = np.column_stack([sc[f"magnetometer_ga[{i}]"] for i in range(3)]) * 1e-4
    t, (w, a, mag) = _monotonic(t, [w, a, mag], f"{p.name} sensor_combined", out.warnings)
    key = StreamKey(1, 1, "sensor_combined", 0)
    out.streams[key] = ImuBatch(t, w, a, mag, 0.0, 0.0, {"stream": "sensor_combined"})
    try:
        va = ul.get_dataset("vehicle_attitude").data
        q = np.column_stack([va[f"q[{i}]"] for i in range(4)])
        from aligner.attitude import dcm_to_euler, quat_to_dcm

        r, pch, y = dcm_to_euler(quat_to_dcm(q))
        out.attitude = (va["timestamp"] * 1e-6, r, pch, y)
    except (KeyError, IndexError, ValueError):
        pass
    try:
        arm = ul.get_dataset("actuator_armed").data
        out.armed_at = list(arm["timestamp"][arm["armed"] > 0] * 1e-6)
        out.disarmed_seen = bool(np.any(arm["armed"] == 0))
    except (KeyError, IndexError, ValueError):
        pass
    return out


def read_log(path) -> LogData:
    """Any supported log, by its content (ULog magic) or extension."""
    p = _check_file(path)
    with p.open("rb") as fh:
        head = fh.read(8)
    if head[:7] == b"ULog\x01\x12\x35":
        return read_ulog(p)
    if p.suffix.lower() in (".tlog", ".mavlink", ".log", ".raw") or p.suffix == "":
        return read_tlog(p)
    if p.suffix.lower() == ".ulg":
        return read_ulog(p)
    if p.suffix.lower() == ".bin":
        raise BadInputError(f"{p}: ArduPilot DataFlash logs are not read yet; replay the telemetry log (.tlog) instead")
    return read_tlog(p)
