"""Reader for x-io Technologies' sensor CSV (the format of the Fusion library's examples).

One header line, then one row a sample::

    Time (s), Gyroscope X..Z (deg/s), Accelerometer X..Z (g)[, Magnetometer X..Z (uT)]

in the sensor's own frame: right-handed, z up when the sensor lies flat (a resting level
sensor reads accelerometer ``[0, 0, +1] g``; the gyroscope and magnetometer share the
axes). The magnetometer columns are optional.

Frame and units (converted here, so the rest is plain aligner data)
--------------------------------------------------------------------
Sensor frame (z up) -> body FRD: a 180 deg rotation about x, ``(x, y, z) -> (x, -y, -z)``
(a proper rotation, as for BROAD). deg/s -> rad/s, g -> m/s^2 (``G0 = 9.80665``), uT ->
tesla. The time column is the sample's time (each sample taken as the mean over the
interval that ends there, as :class:`aligner.imu.ImuBatch` defines).
"""

from __future__ import annotations

import io

import numpy as np

from aligner import units as u
from aligner.errors import BadInputError, NoDataError
from aligner.imu import ImuBatch

#: sensor frame (z up) -> body FRD: 180 deg about x
T_SENSOR_TO_FRD = np.diag([1.0, -1.0, -1.0])
_HEAD_WORDS = ("time", "gyroscope", "accelerometer")


def looks_like_xio(head: bytes) -> bool:
    """Whether the first bytes of a file are an x-io sensor CSV header."""
    first = head.split(b"\n", 1)[0].decode("utf-8", errors="replace").lower()
    return all(w in first for w in _HEAD_WORDS)


def read_xio_csv(path):
    """An x-io sensor CSV as a replayable log: one stream ``XIO_CSV[0]`` (body FRD, SI,
    mag in tesla or None), no autopilot, no arming.

    A last row cut short (a truncated file) is dropped with a warning; any other row
    that is not 7 or 10 numbers makes the file unreadable.

    Returns
    -------
    :class:`drivers.logs.LogData`

    Raises
    ------
    BadInputError
        not an x-io CSV (no header naming time, gyroscope and accelerometer), or a row
        that is not numbers.
    NoDataError
        a header and no sample.
    """
    from .decode import StreamKey
    from .logs import LogData, check_file, longest_increasing_run

    p = check_file(path)
    raw = p.read_bytes()
    if not looks_like_xio(raw[:4096]):
        raise BadInputError(f"{p}: not an x-io sensor CSV (its first line should name Time, Gyroscope and Accelerometer)")
    text = raw.decode("utf-8", errors="replace")
    header, _, body = text.partition("\n")
    cols = header.count(",") + 1
    if cols not in (7, 10):
        raise BadInputError(f"{p}: an x-io CSV has 7 or 10 columns (time, gyroscope, accelerometer[, magnetometer]), "
                            f"this header has {cols}")
    lines = [ln for ln in body.splitlines() if ln.strip()]
    out = LogData(source=str(p))
    if lines and lines[-1].count(",") + 1 != cols:
        lines.pop()
        out.warnings.append(f"{p.name}: the last row is cut short (truncated file?); read the rows before it")
    if not lines:
        raise NoDataError(f"{p}: the file has a header and no sample")
    short = [i for i, ln in enumerate(lines) if ln.count(",") + 1 != cols]
    if short:
        raise BadInputError(f"{p}: row {short[0] + 2} has {lines[short[0]].count(',') + 1} columns where the header has {cols}")
    try:
        a = np.loadtxt(io.StringIO("\n".join(lines)), delimiter=",", dtype=float, ndmin=2)
    except ValueError as exc:
        why = "".join(ch if ch.isprintable() else "?" for ch in str(exc))[:100]
        raise BadInputError(f"{p}: a row is not numbers ({why})") from None
    T = T_SENSOR_TO_FRD
    t = a[:, 0]
    w = (a[:, 1:4] * u.DPS) @ T.T
    f = (a[:, 4:7] * u.G0) @ T.T
    mag = (a[:, 7:10] * u.UT_T) @ T.T if cols == 10 else None
    arrays = [w, f] + ([mag] if mag is not None else [])
    t, arrays = longest_increasing_run(t, arrays, f"{p.name}", out.warnings)
    key = StreamKey(1, 1, "XIO_CSV", 0)
    out.streams[key] = ImuBatch(t, arrays[0], arrays[1], arrays[2] if mag is not None else None, 0.0, 0.0,
                                {"stream": str(key), "source": "x-io CSV",
                                 "imu_frame": "z-up, converted to FRD by Rx(180)"})
    return out
