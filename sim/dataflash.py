"""ArduPilot DataFlash (``.bin``) log writer for simulated IMU data.

A DataFlash log is a stream of messages, each ``0xA3 0x95``, a one-byte message type,
then the little-endian packed payload. What a type holds is said by an ``FMT`` message
(type 128, format ``BBnNZ``: Type, Length (header included), Name[4], Format[16],
Columns[64]), which describes itself first. ``pymavlink.DFReader.DFReader_binary``
reads the result, as does :func:`drivers.logs.read_dataflash`.

Messages written (body FRD, SI as ArduPilot logs them):

``IMU`` ``QBffffff`` ``TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ``
    vehicle time since boot (us), IMU instance, rad/s, m/s^2 (float32). With
    ``legacy=True`` the older layout: no ``I`` column, instances 1 and 2 named ``IMU2``
    and ``IMU3``.
``MAG`` ``QBfff`` ``TimeUS,I,MagX,MagY,MagZ``
    milligauss (float32; real ArduPilot logs int16 milligauss), one per IMU sample with a
    finite magnetometer row (every ``mag_every``-th of them).
``EV`` ``QB`` ``TimeUS,Id``
    Id 10 (ARMED) at each of ``armed_at``; or, with ``arm_message="ARM"``, the newer
    ``ARM`` ``QBIBB`` ``TimeUS,ArmState,ArmChecks,Forced,Method`` with ArmState 1.

Messages are interleaved in time order (at equal times: IMU, MAG, then arming), as a
vehicle writes them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from aligner import units as u
from aligner.imu import ImuBatch

HEAD = (0xA3, 0x95)
FMT_TYPE = 128
_TYPES = {"FMT": FMT_TYPE, "IMU": 129, "MAG": 130, "EV": 131, "ARM": 132, "IMU2": 133, "IMU3": 134}
_FMT = ("BBnNZ", "Type,Length,Name,Format,Columns")
_LAYOUT = {
    "IMU": ("QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
    "IMU_LEGACY": ("Qffffff", "TimeUS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
    "MAG": ("QBfff", "TimeUS,I,MagX,MagY,MagZ"),
    "EV": ("QB", "TimeUS,Id"),
    "ARM": ("QBIBB", "TimeUS,ArmState,ArmChecks,Forced,Method"),
}
_NP = {"Q": "<u8", "B": "u1", "f": "<f4", "I": "<u4", "n": "S4", "N": "S16", "Z": "S64"}
EV_ARMED = 10
EV_DISARMED = 11


def _dtype(fmt: str, columns: str) -> np.dtype:
    """The packed record dtype of a message: the 3 header bytes, then the columns."""
    cols = columns.split(",")
    return np.dtype([("h1", "u1"), ("h2", "u1"), ("type", "u1")] + [(c, _NP[f]) for c, f in zip(cols, fmt)])


def _records(name: str, layout: str, n: int) -> np.ndarray:
    fmt, cols = _FMT if layout == "FMT" else _LAYOUT[layout]
    rec = np.zeros(n, dtype=_dtype(fmt, cols))
    rec["h1"], rec["h2"], rec["type"] = HEAD[0], HEAD[1], _TYPES[name]
    return rec


def _fmt_record(name: str, layout: str) -> np.ndarray:
    fmt, cols = _FMT if layout == "FMT" else _LAYOUT[layout]
    r = _records("FMT", "FMT", 1)
    r["Type"] = _TYPES[name]
    r["Length"] = _dtype(fmt, cols).itemsize
    r["Name"] = name.encode()
    r["Format"] = fmt.encode()
    r["Columns"] = cols.encode()
    return r


def _time_us(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if len(t) and (not np.all(np.isfinite(t)) or t.min() < 0):
        raise ValueError("times must be finite and >= 0 (vehicle time since boot, s)")
    return np.rint(t * 1e6).astype(np.uint64)


def write_dataflash(
    path: str | Path,
    imu: ImuBatch | list,
    instance: int = 0,
    armed_at=None,
    mag: bool = True,
    *,
    mag_every: int = 1,
    legacy: bool = False,
    arm_message: str = "EV",
) -> dict:
    """Write IMU samples as an ArduPilot DataFlash log.

    Parameters
    ----------
    path : output file (overwritten)
    imu : an :class:`aligner.imu.ImuBatch` (``t`` s since boot, gyro rad/s, accel m/s^2,
        mag tesla or None), or a list of them: one IMU instance each, numbered from
        ``instance``
    instance : the ``I`` of the (first) IMU, and of its ``MAG``
    armed_at : vehicle times (s) at which an arming event is logged (None: never armed)
    mag : write ``MAG`` messages from the batch's magnetometer rows (when it has any)
    mag_every : keep every n-th magnetometer row (a slower compass)
    legacy : older logs' layout: ``IMU``/``IMU2``/``IMU3`` without an ``I`` column
    arm_message : ``EV`` (Id 10) or ``ARM`` (ArmState 1)

    Returns
    -------
    dict with the message counts (``IMU``, ``MAG``, ``EV`` or ``ARM``) and ``bytes``

    Raises
    ------
    ValueError
        a negative or non-finite time, an instance that does not fit, more than three
        instances with ``legacy``, an unknown ``arm_message``
    """
    batches = [imu] if isinstance(imu, ImuBatch) else list(imu)
    if arm_message not in ("EV", "ARM"):
        raise ValueError(f"arm_message must be 'EV' or 'ARM', got {arm_message!r}")
    if not (0 <= instance and instance + len(batches) <= 256):
        raise ValueError(f"IMU instance {instance} does not fit a byte")
    if legacy and instance + len(batches) > 3:
        raise ValueError("legacy logs name at most three IMUs (IMU, IMU2, IMU3)")
    if mag_every < 1:
        raise ValueError(f"mag_every must be >= 1, got {mag_every}")

    parts: list[tuple[np.ndarray, np.ndarray, int]] = []  # (TimeUS, records, order at equal time)
    names_used: list[tuple[str, str]] = []
    counts = {"IMU": 0, "MAG": 0, arm_message: 0}
    for j, b in enumerate(batches):
        inst = instance + j
        if legacy:
            name = "IMU" if inst == 0 else f"IMU{inst + 1}"
            rec = _records(name, "IMU_LEGACY", len(b))
            names_used.append((name, "IMU_LEGACY"))
        else:
            name = "IMU"
            rec = _records(name, "IMU", len(b))
            rec["I"] = inst
            if ("IMU", "IMU") not in names_used:
                names_used.append(("IMU", "IMU"))
        tus = _time_us(b.t)
        rec["TimeUS"] = tus
        for k, ax in enumerate("XYZ"):
            rec[f"Gyr{ax}"] = b.gyro[:, k]
            rec[f"Acc{ax}"] = b.accel[:, k]
        parts.append((tus, rec, 0))
        counts["IMU"] += len(b)
        if mag and b.mag is not None:
            ok = np.flatnonzero(np.all(np.isfinite(b.mag), axis=1))[::mag_every]
            if len(ok):
                m = _records("MAG", "MAG", len(ok))
                m["TimeUS"] = tus[ok]
                m["I"] = inst
                for k, ax in enumerate("XYZ"):
                    m[f"Mag{ax}"] = b.mag[ok, k] / u.MGAUSS_T
                parts.append((tus[ok], m, 1))
                counts["MAG"] += len(ok)
                if ("MAG", "MAG") not in names_used:
                    names_used.append(("MAG", "MAG"))
    if armed_at is not None and len(np.atleast_1d(armed_at)):
        ta = _time_us(np.atleast_1d(armed_at))
        a = _records(arm_message, arm_message, len(ta))
        a["TimeUS"] = ta
        if arm_message == "EV":
            a["Id"] = EV_ARMED
        else:
            a["ArmState"] = 1
        parts.append((ta, a, 2))
        counts[arm_message] = len(ta)
        names_used.append((arm_message, arm_message))

    head = [_fmt_record("FMT", "FMT")] + [_fmt_record(n, lay) for n, lay in names_used]
    head_bytes = b"".join(r.tobytes() for r in head)

    # interleave: sort every record by (time, kind), then scatter the fixed-length rows
    times = np.concatenate([p[0] for p in parts]) if parts else np.empty(0, np.uint64)
    order_key = np.concatenate([np.full(len(p[0]), p[2]) for p in parts]) if parts else np.empty(0, int)
    part_of = np.concatenate([np.full(len(p[0]), i) for i, p in enumerate(parts)]) if parts else np.empty(0, int)
    lens = np.array([p[1].dtype.itemsize for p in parts], dtype=np.int64)
    order = np.lexsort((part_of, order_key, times))
    rec_len = lens[part_of[order]] if parts else np.empty(0, np.int64)
    start = np.concatenate([[0], np.cumsum(rec_len)[:-1]]) if len(rec_len) else rec_len
    body = np.empty(int(rec_len.sum()), dtype=np.uint8)
    pos = np.empty(len(order), dtype=np.int64)
    pos[order] = start  # where each record (in concatenation order) lands
    first = 0
    for p in parts:
        n, L = len(p[0]), p[1].dtype.itemsize
        rows = p[1].view(np.uint8).reshape(n, L)
        body[pos[first:first + n, None] + np.arange(L)] = rows
        first += n
    data = head_bytes + body.tobytes()
    Path(path).write_bytes(data)
    return {**counts, "bytes": len(data)}
