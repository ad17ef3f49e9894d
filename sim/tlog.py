"""MAVLink telemetry-log (``.tlog``) writer for simulated IMU data.

A tlog is what MAVProxy / pymavlink write: for every message an 8-byte big-endian
unsigned timestamp (microseconds since the Unix epoch, the time the ground station
received it) followed by the packed MAVLink packet. ``pymavlink.mavutil.mavlink_connection(path)``
reads it back (``msg._timestamp`` is the header time in seconds); set the environment
variable ``MAVLINK20=1`` before importing :mod:`pymavlink.mavutil` so it parses
MAVLink 2 packets.

Messages (body FRD, specific force: a level resting IMU reads z ~ -9.8 m/s^2 / -1000 mG):

``HIGHRES_IMU`` (105)
    ``time_usec`` = vehicle time since boot (us), accel m/s^2, gyro rad/s, mag gauss as
    float32; ``fields_updated`` = 0x3F (acc, gyro) | 0x1C0 (mag, when the row has one);
    ``id`` = IMU index.
``SCALED_IMU`` (26)
    ``time_boot_ms`` (ms), int16 milli-g (g = 9.80665), milli-rad/s, milli-gauss.
``RAW_IMU`` (27)
    ``time_usec`` (us), with ArduPilot's scaling, identical to SCALED_IMU: int16
    milli-g, milli-rad/s, milli-gauss.

int16 values are rounded to the nearest count and clipped at [-32768, 32767] (ArduPilot
itself truncates toward zero when it casts; a batch already on the 1-LSB grid, as the
simulator's ``SCALED_IMU`` scenarios produce, is written exactly either way).
A ``HEARTBEAT`` (by default autopilot ArduPilot, standby; any other as ``heartbeat``) is
interleaved at ``heartbeat_hz``, the first before the first IMU sample, in the one sequence
of the sender.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np

from aligner import units as u
from aligner.imu import ImuBatch
from drivers.imu_messages import FIRST_IMU

#: the messages the writer encodes: those of the first IMU (drivers.imu_messages)
MESSAGES = FIRST_IMU
HIGHRES_ACC_GYRO = 0x3F
HIGHRES_MAG = 0x1C0
TESLA_PER_GAUSS = u.GAUSS_T

TLOG_STAMP = struct.Struct(">Q")
#: samples encoded and written at a time
CHUNK = 65536


class _Sink:
    """File-like object for :class:`pymavlink` (never written to: packets are packed)."""

    def write(self, _b):  # pragma: no cover - not used
        pass


def int16_clipped(x: np.ndarray) -> np.ndarray:
    """Round to the nearest integer and clip to int16; NaN -> 0."""
    x = np.where(np.isfinite(x), x, 0.0)
    return np.clip(np.rint(x), -32768, 32767).astype(np.int64)


def write_tlog(
    path: str | Path,
    batch: ImuBatch,
    message: str = "HIGHRES_IMU",
    sysid: int = 1,
    compid: int = 1,
    t0_unix: float = 1.7e9,
    mavlink2: bool = True,
    *,
    heartbeat_hz: float = 1.0,
    heartbeat=None,
    imu_id: int = 0,
) -> dict:
    """Write an :class:`aligner.imu.ImuBatch` as a MAVLink telemetry log.

    Parameters
    ----------
    path : output file (overwritten)
    batch : N samples; ``batch.t`` (s) is the vehicle's time since boot, gyro rad/s,
        accel m/s^2, mag tesla (or None: mag fields 0 and not flagged as updated)
    message : ``HIGHRES_IMU``, ``SCALED_IMU`` or ``RAW_IMU``
    sysid, compid : MAVLink source system and component
    t0_unix : s, Unix time of the vehicle's boot: the tlog timestamp of sample k is
        ``t0_unix + t_k``
    mavlink2 : MAVLink 2 framing (else MAVLink 1, which drops HIGHRES_IMU's ``id``)
    heartbeat_hz : Hz, rate of the interleaved HEARTBEAT (0: none)
    heartbeat : the HEARTBEAT message interleaved (pymavlink); None: ArduPilot's, standby
    imu_id : the ``id`` field of HIGHRES_IMU / RAW_IMU

    Returns
    -------
    dict with ``imu`` and ``heartbeat`` (messages written) and ``bytes``

    Raises
    ------
    ValueError
        unknown message, or a timestamp that does not fit its field
    """
    from pymavlink.dialects.v20 import common as mavlink

    if message not in MESSAGES:
        raise ValueError(f"message must be one of {', '.join(MESSAGES)}, got {message!r}")
    n = len(batch)
    t = np.asarray(batch.t, dtype=float)
    if n and (t[0] < 0 or not np.all(np.isfinite(t))):
        raise ValueError("batch.t must be finite and >= 0 (time since boot)")
    mav = mavlink.MAVLink(_Sink(), srcSystem=int(sysid), srcComponent=int(compid))
    force1 = not mavlink2

    # IMU fields, vectorized, then to Python scalars once
    has_mag = np.zeros(n, dtype=bool)
    mag = np.zeros((n, 3))
    if batch.mag is not None:
        has_mag = np.all(np.isfinite(batch.mag), axis=1)
        mag = np.where(has_mag[:, None], batch.mag, 0.0)
    if message == "HIGHRES_IMU":
        time_f = np.rint(t * 1e6).astype(np.int64)
        flags = np.where(has_mag, HIGHRES_ACC_GYRO | HIGHRES_MAG, HIGHRES_ACC_GYRO)
        cols = np.column_stack([batch.accel, batch.gyro, mag / TESLA_PER_GAUSS])
        cls = mavlink.MAVLink_highres_imu_message

        def make(r, tk):
            return cls(tk, r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], 0.0, 0.0, 0.0, 0.0, r[9], imu_id)

    else:
        if message == "SCALED_IMU":
            time_f = np.rint(t * 1e3).astype(np.int64)
            if n and time_f[-1] > 0xFFFFFFFF:
                raise ValueError("time_boot_ms overflows uint32")
        else:
            time_f = np.rint(t * 1e6).astype(np.int64)
        cols = np.column_stack(
            [int16_clipped(batch.accel / u.MG), int16_clipped(batch.gyro / u.MRAD_S), int16_clipped(mag / u.MGAUSS_T)]
        )
        if message == "SCALED_IMU":
            cls = mavlink.MAVLink_scaled_imu_message

            def make(r, tk):
                return cls(tk, r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], 0)

        else:
            cls = mavlink.MAVLink_raw_imu_message

            def make(r, tk):
                return cls(tk, r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], imu_id, 0)

    stamp = np.rint((t0_unix + t) * 1e6).astype(np.int64)

    # heartbeat schedule: from floor(t0) every 1/heartbeat_hz up to the last sample
    hb_times: list[float] = []
    if heartbeat_hz > 0 and n:
        start = math.floor(t[0] * heartbeat_hz) / heartbeat_hz
        m = int(math.floor((t[-1] - start) * heartbeat_hz)) + 1
        hb_times = (start + np.arange(m) / heartbeat_hz).tolist()
    hb = heartbeat if heartbeat is not None else mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR,
        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        0,
        mavlink.MAV_STATE_STANDBY,
        3,
    )

    hb_i = 0
    n_hb = len(hb_times)
    size = 0
    with Path(path).open("wb") as fh:
        # CHUNK samples at a time: what is held as Python objects is one chunk's rows and frames
        for i in range(0, n, CHUNK):
            j = min(n, i + CHUNK)
            out: list[bytes] = []
            rows = cols[i:j].tolist()
            if message == "HIGHRES_IMU":
                for r, f in zip(rows, flags[i:j].tolist()):
                    r.append(f)
            for tk, sk, fk, r in zip(t[i:j].tolist(), stamp[i:j].tolist(), time_f[i:j].tolist(), rows):
                while hb_i < n_hb and hb_times[hb_i] <= tk:
                    out.append(TLOG_STAMP.pack(int(round((t0_unix + hb_times[hb_i]) * 1e6))))
                    out.append(hb.pack(mav, force_mavlink1=force1))
                    mav.seq = (mav.seq + 1) % 256
                    hb_i += 1
                out.append(TLOG_STAMP.pack(sk))
                out.append(make(r, fk).pack(mav, force_mavlink1=force1))
                mav.seq = (mav.seq + 1) % 256
            data = b"".join(out)
            fh.write(data)
            size += len(data)
    return {"imu": n, "heartbeat": hb_i, "bytes": size}
