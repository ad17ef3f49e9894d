"""Reader for the BROAD benchmark's MATLAB files (Laidig et al., CC BY 4.0).

BROAD ("Berlin Robust Orientation Estimation Assessment Dataset") records a consumer
IMU (myon aktos-t, 2000/7 = 285.714 Hz) together with optical motion-capture truth.
Each trial is a MATLAB file that :func:`scipy.io.loadmat` reads, with

``imu_gyr`` (N, 3) rad/s, ``imu_acc`` (N, 3) m/s^2, ``imu_mag`` (N, 3) micro-tesla
    in the IMU's own frame ``B``: right-handed, z up (a resting level IMU reads
    ``imu_acc ~ [0, 0, +9.8]``).
``opt_quat`` (N, 4)
    truth unit quaternion ``[w, x, y, z]`` (scalar first), NaN rows where the cameras
    lost the markers. It rotates IMU-frame vectors into the optical reference frame
    ``R``: ``v_R = C_B_R(q) @ v_B``. ``R`` is ENU-like (x east, y north, z up); its
    heading is the one BROAD gives it, which in this trial puts the measured magnetic
    field's horizontal part along +y (so "north" is about magnetic north, not true north).
``sampling_rate`` (1, 1) Hz; ``movement`` (N, 1) flags of the motion phase.

Frame conversions (all done here, at the reader, so that the rest is plain aligner data)
---------------------------------------------------------------------------------------
IMU frame ``B`` (z up) -> body FRD ``b``: a 180 deg rotation about x,
    ``v_b = T v_B`` with ``T = diag(1, -1, -1)``, i.e. ``(x, y, z) -> (x, -y, -z)``.
    ``T`` is a proper rotation (det +1), so no handedness flips. The resting specific
    force ``[0, 0, +9.8]`` becomes ``[0, 0, -9.8]`` as the aligner expects. Gyro and
    magnetometer components go through the same ``T``.
Reference ``R`` (ENU, z up) -> navigation NED ``n``: swap x and y, negate z,
    ``v_n = P v_R`` with ``P = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]`` (det +1).
Truth attitude
    ``C_b_n = P @ C_B_R(q) @ T.T`` (``T.T = T``), then roll/pitch/yaw by
    :func:`aligner.attitude.dcm_to_euler` (``C_b_n = Rz(yaw) Ry(pitch) Rx(roll)``).
    Check: ``q = 1`` (IMU level, its x axis east) gives roll = pitch = 0, yaw = +90 deg.

Timestamps are ``t_k = (k + 1) / rate`` (the file has none; each sample is taken as the
mean over the interval that ends at ``t_k``, as :class:`aligner.imu.ImuBatch` defines).

:func:`load_broad` gives the whole trial (IMU and truth); :func:`read_broad` gives the
IMU as a :class:`drivers.logs.LogData`, the form ``aligner replay`` reads.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aligner import units as u
from aligner.attitude import dcm_to_euler, quat_to_dcm
from aligner.earth import Site
from aligner.errors import BadInputError
from aligner.imu import ImuBatch

REQUIRED_KEYS = ("imu_gyr", "imu_acc", "imu_mag", "opt_quat", "sampling_rate")

#: IMU frame (z up) -> body FRD: 180 deg about x.
T_IMU_TO_FRD = np.diag([1.0, -1.0, -1.0])
#: ENU-like optical reference (z up) -> NED.
P_ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

#: BROAD was recorded in Berlin. Only the latitude matters for alignment; longitude is
#: Berlin's, the height is not given by the dataset (0 m, a hint only).
BERLIN_LAT_DEG = 52.5
BERLIN_LON_DEG = 13.4


@dataclass(frozen=True, eq=False)
class BroadRecording:
    """One BROAD trial in the aligner's conventions.

    Attributes
    ----------
    imu : :class:`aligner.imu.ImuBatch`, SI, body FRD; ``mag`` in tesla, FRD
    truth_euler_rad : (N, 3) roll, pitch, yaw (rad) of body FRD relative to NED from the
        optical truth; NaN rows where the truth has gaps. Yaw is relative to the optical
        reference's "north" (about magnetic north in BROAD).
    truth_C_b_n : (N, 3, 3) the same truth as ``C_b_n`` (NaN where absent)
    moving : (N,) bool, BROAD's ``movement`` flags (all False if the file has none)
    rate_hz : the file's ``sampling_rate``
    site : :class:`aligner.earth.Site`, a hint: Berlin, latitude 52.5 deg
    path : the file read
    """

    imu: ImuBatch
    truth_euler_rad: np.ndarray
    truth_C_b_n: np.ndarray
    moving: np.ndarray
    rate_hz: float
    site: Site
    path: Path

    def __len__(self) -> int:
        return len(self.imu)


def _bad(path: Path, what: str) -> BadInputError:
    return BadInputError(f"BROAD file {path}: {what}")


def _array(mat: dict, key: str, cols: int, path: Path) -> np.ndarray:
    a = np.asarray(mat[key], dtype=float)
    if a.ndim != 2 or a.shape[1] != cols:
        raise _bad(path, f"'{key}' has shape {a.shape}, expected (N, {cols})")
    return a


def load_broad(path) -> BroadRecording:
    """Read a BROAD ``.mat`` trial and convert it to body FRD / NED (see the module doc).

    Raises
    ------
    BadInputError
        the file is missing or unreadable, lacks one of :data:`REQUIRED_KEYS`, or holds
        arrays of the wrong shape or a bad sampling rate.
    """
    import scipy.io

    path = Path(path)
    if not path.is_file():
        raise _bad(path, "no such file, give the path of a BROAD trial (.mat)")
    try:
        mat = scipy.io.loadmat(str(path))
    except Exception as exc:  # scipy raises ValueError, TypeError, OSError ... on non-MAT input
        why = "".join(ch if ch.isprintable() else "?" for ch in str(exc))[:120] or type(exc).__name__
        raise _bad(path, f"not a readable MATLAB file ({why}); a truncated download?") from None
    missing = [k for k in REQUIRED_KEYS if k not in mat]
    if missing:
        raise _bad(path, f"missing BROAD key(s) {', '.join(missing)}, is this a BROAD trial?")

    gyr = _array(mat, "imu_gyr", 3, path)
    acc = _array(mat, "imu_acc", 3, path)
    mag_ut = _array(mat, "imu_mag", 3, path)
    quat = _array(mat, "opt_quat", 4, path)
    n = len(acc)
    for key, arr in (("imu_gyr", gyr), ("imu_acc", acc)):
        if not np.isfinite(arr).any():
            raise _bad(path, f"'{key}' holds no finite value")
    if not (len(gyr) == len(mag_ut) == len(quat) == n) or n == 0:
        raise _bad(
            path,
            f"arrays disagree in length or are empty (gyr {len(gyr)}, acc {n}, mag {len(mag_ut)}, quat {len(quat)})",
        )
    rate_arr = np.asarray(mat["sampling_rate"], dtype=float).reshape(-1)
    rate = float(rate_arr[0]) if rate_arr.size == 1 else float("nan")
    if not (np.isfinite(rate) and rate > 0):
        raise _bad(path, f"sampling_rate {mat['sampling_rate']!r} is not one positive number")

    T = T_IMU_TO_FRD
    t = np.arange(1, n + 1) / rate
    imu = ImuBatch(
        t,
        gyr @ T.T,
        acc @ T.T,
        (mag_ut * u.UT_T) @ T.T,
        meta={"source": "BROAD", "file": str(path), "imu_frame": "z-up, converted to FRD by Rx(180)"},
    )

    ok = np.all(np.isfinite(quat), axis=1)
    C_b_n = np.full((n, 3, 3), np.nan)
    if ok.any():
        C_B_R = quat_to_dcm(quat[ok])  # normalises; rotates IMU vectors into the reference
        C_b_n[ok] = P_ENU_TO_NED @ C_B_R @ T.T
    euler = np.full((n, 3), np.nan)
    if ok.any():
        euler[ok] = np.column_stack(dcm_to_euler(C_b_n[ok]))

    if "movement" in mat and np.asarray(mat["movement"]).size == n:
        moving = np.asarray(mat["movement"]).reshape(-1).astype(bool)
    else:
        moving = np.zeros(n, dtype=bool)

    return BroadRecording(
        imu=imu,
        truth_euler_rad=euler,
        truth_C_b_n=C_b_n,
        moving=moving,
        rate_hz=rate,
        site=Site(BERLIN_LAT_DEG, BERLIN_LON_DEG, 0.0),
        path=path,
    )


def read_broad(path):
    """A BROAD trial as a replayable log: one stream ``BROAD[0]`` (body FRD, SI, mag in
    tesla, the file's rate), no autopilot, no arming; the optical truth stays in
    :func:`load_broad` (its heading is in the lab's frame, not an autopilot's estimate).

    Returns
    -------
    :class:`drivers.logs.LogData`

    Raises
    ------
    BadInputError
        as :func:`load_broad`.
    """
    from .decode import StreamKey
    from .logs import LogData

    rec = load_broad(path)
    out = LogData(source=str(rec.path))
    key = StreamKey(1, 1, "BROAD", 0)
    b = rec.imu
    out.streams[key] = ImuBatch(b.t, b.gyro, b.accel, b.mag, 0.0, 0.0, {**b.meta, "stream": str(key)})
    return out
