"""IMU value types: the core's only input.

An :class:`ImuBatch` holds N consecutive samples in SI units, body FRD. Each sample is
the *mean* rate and specific force over the interval that ends at its timestamp (what
a real IMU's output filter delivers, and what MAVLink's HIGHRES_IMU carries), so
``gyro[k] * dt[k]`` is the angle increment and ``accel[k] * dt[k]`` the velocity
increment of interval k.
"""

from __future__ import annotations

import math

from dataclasses import dataclass, field

import numpy as np

from .errors import BadInputError


@dataclass(frozen=True, eq=False)
class ImuBatch:
    """Consecutive IMU samples.

    Attributes
    ----------
    t : (N,) s, the vehicle's own clock, strictly increasing
    gyro : (N, 3) rad/s, ``w~_ib_b`` in FRD body
    accel : (N, 3) m/s^2, ``f~_b`` in FRD body (a level resting IMU reads ~[0, 0, -9.8])
    mag : (N, 3) tesla or None, body-frame magnetic field (NaN rows where absent)
    accel_lsb : m/s^2, quantization step of the accelerometer (0 for floats)
    gyro_lsb : rad/s, quantization step of the gyro (0 for floats)
    """

    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    mag: np.ndarray | None = None
    accel_lsb: float = 0.0
    gyro_lsb: float = 0.0
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        t = np.asarray(self.t, dtype=float).reshape(-1)
        gyro = np.asarray(self.gyro, dtype=float).reshape(-1, 3)
        accel = np.asarray(self.accel, dtype=float).reshape(-1, 3)
        if not (len(t) == len(gyro) == len(accel)):
            raise BadInputError(
                f"ImuBatch arrays disagree in length: t {len(t)}, gyro {len(gyro)}, accel {len(accel)}"
            )
        mag = None if self.mag is None else np.asarray(self.mag, dtype=float).reshape(-1, 3)
        if mag is not None and len(mag) != len(t):
            raise BadInputError(f"ImuBatch mag has {len(mag)} rows for {len(t)} samples")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "gyro", gyro)
        object.__setattr__(self, "accel", accel)
        object.__setattr__(self, "mag", mag)

    def __len__(self) -> int:
        return len(self.t)

    @classmethod
    def from_increments(cls, t, dtheta, dvel, dt=None, **kw) -> "ImuBatch":
        """From angle increments (rad) and velocity increments (m/s) over each sample
        interval ending at ``t`` (``dt`` defaults to the time differences, the first
        one the median)."""
        t = np.asarray(t, dtype=float).reshape(-1)
        if dt is None:
            d = np.diff(t)
            dt = np.concatenate([[np.median(d) if len(d) else 0.0], d])
        dt = np.asarray(dt, dtype=float).reshape(-1, 1)
        if np.any(dt <= 0):
            raise BadInputError("increment intervals must be positive: timestamps repeat or go back")
        return cls(t, np.asarray(dtheta, float).reshape(-1, 3) / dt, np.asarray(dvel, float).reshape(-1, 3) / dt, **kw)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) > 1 else 0.0

    @property
    def rate_hz(self) -> float:
        """Median sample rate."""
        if len(self.t) < 2:
            return 0.0
        return float(1.0 / np.median(np.diff(self.t)))

    def __getitem__(self, sl) -> "ImuBatch":
        if not isinstance(sl, slice) and not (isinstance(sl, np.ndarray) and sl.dtype == bool):
            raise TypeError("ImuBatch indexes by slice or boolean mask")
        # the parts of a checked batch need no checks again (this runs several times a feed)
        out = object.__new__(ImuBatch)
        for name, value in (("t", self.t[sl]), ("gyro", self.gyro[sl]), ("accel", self.accel[sl]),
                            ("mag", None if self.mag is None else self.mag[sl]), ("accel_lsb", self.accel_lsb),
                            ("gyro_lsb", self.gyro_lsb), ("meta", self.meta)):
            object.__setattr__(out, name, value)
        return out

    def window(self, t0: float, t1: float) -> "ImuBatch":
        """Samples with ``t0 <= t < t1``."""
        i0, i1 = np.searchsorted(self.t, [t0, t1])
        return self[i0:i1]

    @staticmethod
    def concat(batches: list["ImuBatch"]) -> "ImuBatch":
        batches = [b for b in batches if len(b)]
        if not batches:
            return ImuBatch(np.empty(0), np.empty((0, 3)), np.empty((0, 3)))
        mags = [b.mag for b in batches]
        mag = None
        if any(m is not None for m in mags):
            mag = np.concatenate([m if m is not None else np.full((len(b), 3), np.nan) for m, b in zip(mags, batches)])
        return ImuBatch(
            np.concatenate([b.t for b in batches]),
            np.concatenate([b.gyro for b in batches]),
            np.concatenate([b.accel for b in batches]),
            mag,
            batches[0].accel_lsb,
            batches[0].gyro_lsb,
            batches[0].meta,
        )

    def dt(self, dt0: float | None = None) -> np.ndarray:
        """Interval of each sample, (N,) s. The first uses ``dt0`` (default: the median)."""
        d = np.diff(self.t)
        first = dt0 if dt0 is not None else (float(np.median(d)) if len(d) else 0.0)
        return np.concatenate([[first], d])


def validate(batch: ImuBatch, g: float = 9.80665) -> None:
    """Refuse data that cannot be IMU output in SI units, with the likely mistake named.

    Raises
    ------
    BadInputError
    """
    if len(batch) == 0:
        return
    t, w, f = batch.t, batch.gyro, batch.accel
    # the common case in a few passes (this runs on every batch): a NaN or Inf makes the
    # sum non-finite, and when every |f| and |w| is within bounds so are their medians;
    # anything else takes the exact checks below, with their messages
    if not math.isfinite(float(t.sum() + w.sum() + f.sum())):
        for name, arr in (("t", t), ("gyro", w), ("accel", f)):
            if not np.all(np.isfinite(arr)):
                n = int(np.sum(~np.isfinite(arr)))
                raise BadInputError(f"{n} non-finite value(s) (NaN or Inf) in IMU {name}: drop those samples before aligning")
    if len(batch) > 1 and bool((t[1:] <= t[:-1]).any()):
        raise BadInputError("IMU timestamps are not strictly increasing: split the stream at the jump")
    f2 = np.einsum("ij,ij->i", f, f)
    w2 = np.einsum("ij,ij->i", w, w)
    if (0.25 * g * g < float(f2.min()) and float(f2.max()) < 2.25 * g * g) and float(w2.max()) <= 100.0:
        return
    fmag = float(np.median(np.linalg.norm(batch.accel, axis=1)))
    if not 0.5 * g < fmag < 1.5 * g:
        hint = ""
        if 0.5 < fmag < 1.5:
            hint = " (it looks like g units: multiply by 9.80665)"
        elif 500 < fmag < 1500:
            hint = " (it looks like milli-g read as m/s^2: multiply by 0.00980665)"
        elif fmag < 0.05:
            hint = " (it looks like the accelerometer is not connected or scaled to zero)"
        raise BadInputError(
            f"median |specific force| is {fmag:.4g} m/s^2, far from g = {g:.4f} m/s^2{hint}; refusing to align"
        )
    wmag = float(np.median(np.linalg.norm(batch.gyro, axis=1)))
    if wmag > 10.0:
        hint = " (it looks like deg/s or milli-rad/s read as rad/s)" if wmag > 50 else ""
        raise BadInputError(f"median |gyro| is {wmag:.4g} rad/s, impossible for a resting IMU{hint}; refusing to align")
