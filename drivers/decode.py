"""IMU messages -> SI samples in the body FRD frame.

What autopilots really send (and what the estimate means on a vehicle):
- ArduPilot's ``RAW_IMU`` carries the same milli-g and milli-rad/s as ``SCALED_IMU`` and is
  already offset-corrected (the MAVLink spec calls it raw; ArduPilot fills it scaled);
  ``HIGHRES_IMU`` only on request.
- PX4's ``HIGHRES_IMU`` (float SI) has its EKF's bias estimate subtracted.
So the biases we estimate on a vehicle are the residual biases on top of the autopilot's
own calibration.

The int16 messages quantize to 1 milli-g (9.8e-3 m/s^2) and 1 milli-rad/s (206 deg/h,
17 times Earth rate): the step is attached to the batch so the noise model accounts for
it (``LSB^2 / 12`` per sample).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .imu_messages import BY_NAME, NAMES

#: the MAVLink IMU messages (drivers.imu_messages: the registry)
IMU_MESSAGES = NAMES
#: the IMU streams of the other log formats: PX4 ULog's topic, ArduPilot DataFlash's message
LOG_STREAMS = ("sensor_combined", "IMU")
#: what ``--message`` may name
INPUT_STREAMS = IMU_MESSAGES + LOG_STREAMS
#: the default pick: float SI first, then the int16 messages
PREFERENCE = {name: i for i, name in enumerate(IMU_MESSAGES)}
_HIGHRES_MAG = BY_NAME["HIGHRES_IMU"].mag_lsb  # tesla per gauss
#: one unit of the int16 messages' accelerometer and gyro fields (m/s^2, rad/s)
INT16_ACCEL_LSB, INT16_GYRO_LSB = BY_NAME["SCALED_IMU"].accel_lsb, BY_NAME["SCALED_IMU"].gyro_lsb
_HR_ACC = 0b000000111
_HR_GYRO = 0b000111000
_HR_MAG = 0b111000000


class StreamKey(NamedTuple):
    """One IMU stream: (system, component, message, IMU instance). (A named tuple: it is
    hashed for every live message.)"""

    sysid: int
    compid: int
    message: str
    instance: int

    def __str__(self) -> str:
        return f"{self.message}[{self.instance}] from {self.sysid}/{self.compid}"


_NAN3 = (math.nan, math.nan, math.nan)


def decode_fields(msg):
    """:func:`decode` with plain float tuples instead of arrays (the per-message path)."""
    name = msg.get_type()
    if name not in PREFERENCE:
        return None
    sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
    if name == "HIGHRES_IMU":
        upd = getattr(msg, "fields_updated", 0xFFFF)
        if not (upd & _HR_ACC) or not (upd & _HR_GYRO):
            return None
        M = _HIGHRES_MAG
        mag = (msg.xmag * M, msg.ymag * M, msg.zmag * M) if upd & _HR_MAG else _NAN3
        key = StreamKey(sysid, compid, name, int(getattr(msg, "id", 0) or 0))
        return (key, msg.time_usec * 1e-6, (float(msg.xgyro), float(msg.ygyro), float(msg.zgyro)),
                (float(msg.xacc), float(msg.yacc), float(msg.zacc)), mag)
    spec = BY_NAME[name]
    t = getattr(msg, spec.time_field) * spec.time_scale
    inst = int(getattr(msg, "id", 0) or 0) if spec.instance is None else spec.instance
    key = StreamKey(sysid, compid, name, inst)
    G, A, M = spec.gyro_lsb, spec.accel_lsb, spec.mag_lsb
    return (key, t, (msg.xgyro * G, msg.ygyro * G, msg.zgyro * G), (msg.xacc * A, msg.yacc * A, msg.zacc * A),
            (msg.xmag * M, msg.ymag * M, msg.zmag * M))


def stream_code(sysid, compid, instance) -> np.ndarray:
    """One integer per sender and IMU instance (each below 256), vectorized: a stream's
    key in one 1-D array (a row-wise unique of (N, 3) sorts far slower)."""
    return (np.asarray(sysid, np.int64) << 16) | (np.asarray(compid, np.int64) << 8) | np.asarray(instance, np.int64)


def decode_records(name: str, rec: np.ndarray):
    """:func:`decode_fields` vectorized over a structured array of one IMU message's
    payloads (``drivers.tlogscan.DTYPES``): ``(t, gyro, accel, mag, instance, use)``, SI
    float arrays with the values the per-message path gives (the same float32 and int16
    fields, converted the same way); ``use`` is False for a HIGHRES_IMU without
    accelerometer or gyro fields (which that path ignores)."""
    f = lambda *n: np.column_stack([rec[x].astype(float) for x in n])  # noqa: E731
    w, acc, mag = f("xgyro", "ygyro", "zgyro"), f("xacc", "yacc", "zacc"), f("xmag", "ymag", "zmag")
    if name == "HIGHRES_IMU":
        upd = rec["fields_updated"].astype(np.int64)
        use = ((upd & _HR_ACC) != 0) & ((upd & _HR_GYRO) != 0)
        mag = np.where(((upd & _HR_MAG) != 0)[:, None], mag * _HIGHRES_MAG, np.nan)
        return rec["time_usec"] * 1e-6, w, acc, mag, rec["id"].astype(np.int64), use
    spec = BY_NAME[name]
    use = np.ones(len(rec), bool)
    w, acc, mag = w * spec.gyro_lsb, acc * spec.accel_lsb, mag * spec.mag_lsb
    inst = rec["id"].astype(np.int64) if spec.instance is None else np.full(len(rec), spec.instance, np.int64)
    return rec[spec.time_field] * spec.time_scale, w, acc, mag, inst, use


def decode(msg):
    """Decode one pymavlink IMU message.

    Returns ``(StreamKey, t_s, gyro (3,), accel (3,), mag (3,))`` in SI (rad/s, m/s^2,
    tesla; mag NaN where absent), with the vehicle's own timestamp in seconds, or None
    for other messages and for HIGHRES_IMU without accelerometer and gyro fields.
    """
    d = decode_fields(msg)
    if d is None:
        return None
    key, t, w, a, m = d
    return key, t, np.array(w, float), np.array(a, float), np.array(m, float)


INT16_SATURATED = 32767  # counts: a reading at the end of the int16 range is clipped
_GYRO_SAT = (INT16_SATURATED - 0.5) * INT16_GYRO_LSB  # the same limits in SI, per sample (StreamAssembler)
_ACCEL_SAT = (INT16_SATURATED - 0.5) * INT16_ACCEL_LSB


def screen(message: str, t, gyro, accel) -> tuple[np.ndarray, int, int]:
    """Which samples can be used: ``(keep mask, non-finite count, saturated count)``.

    A sample with NaN or Inf in its time, gyro or accelerometer is dropped, and so is an
    int16 sample at the end of its range (+-32.767 g or rad/s: the true value is beyond
    it, and a mean over a clipped interval is wrong). Vectorized over any number of rows.
    """
    t = np.atleast_1d(np.asarray(t, float))
    g = np.atleast_2d(np.asarray(gyro, float))
    a = np.atleast_2d(np.asarray(accel, float))
    finite = np.isfinite(t) & np.isfinite(g).all(axis=1) & np.isfinite(a).all(axis=1)
    sat = np.zeros(len(t), bool)
    if message in BY_NAME and BY_NAME[message].int16:
        with np.errstate(invalid="ignore"):
            sat = ((np.abs(g) / INT16_GYRO_LSB >= INT16_SATURATED - 0.5).any(axis=1)
                   | (np.abs(a) / INT16_ACCEL_LSB >= INT16_SATURATED - 0.5).any(axis=1)) & finite
    keep = finite & ~sat
    return keep, int((~finite).sum()), int(sat.sum())


def screen_note(where: str, n_nonfinite: int, n_saturated: int, n_total: int) -> list[str]:
    """The warnings that go with :func:`screen`'s counts."""
    out = []
    if n_nonfinite:
        out.append(f"{where}: {n_nonfinite} of {n_total} samples had NaN or Inf values and were dropped")
    if n_saturated:
        out.append(f"{where}: {n_saturated} of {n_total} samples were at the int16 limit (beyond 32.767 g or "
                   "rad/s: violent motion or a sensor fault) and were dropped")
    return out


def quantization(message: str) -> tuple[float, float]:
    """(accel LSB m/s^2, gyro LSB rad/s) of a message type (0 for floats)."""
    return (0.0, 0.0) if message in BY_NAME and not BY_NAME[message].int16 else (INT16_ACCEL_LSB, INT16_GYRO_LSB)


class StreamAssembler:
    """Live messages -> per-stream :class:`aligner.imu.ImuBatch` chunks.

    One stream per (system, component, message, IMU instance). The vehicle's timestamp is
    unwrapped (``time_boot_ms`` is uint32 milliseconds and wraps after 49.7 days); a
    timestamp that goes back by more than ``reboot_s`` is a reboot (the stream's
    ``reboots`` count goes up and its samples restart); a repeated or slightly backwards
    stamp is dropped and counted.
    """

    WRAP_MS = 2**32 * 1e-3  # s

    def __init__(self, reboot_s: float = 1.0):
        self.reboot_s = reboot_s
        self._rows: dict = {}
        self._last: dict = {}
        self._offset: dict = {}
        self.reboots: dict = {}
        self.dropped: dict = {}
        self.counts: dict = {}
        self.nonfinite: dict = {}  # samples with NaN/Inf, dropped
        self.saturated: dict = {}  # int16 samples at the end of their range, dropped
        self.repeated: dict = {}  # samples with the previous one's timestamp (a duplicate), dropped (in ``dropped`` too)
        self.missing: dict = {}  # samples that never came: timestamp steps of n nominal periods count n - 1
        self._dt_nom: dict = {}

    def add(self, msg) -> StreamKey | None:
        d = decode_fields(msg)
        if d is None:
            return None
        return self._add_row(*d)

    def add_block(self, key: StreamKey, t, w, a, m) -> StreamKey:
        """:meth:`add` for consecutive samples of one stream at once, arrays as
        :func:`decode_records` gives them: the same outcome as adding them one by one.
        A block of finite, unclipped samples whose times go on increasing from the
        stream's last is appended whole; any other block goes row by row."""
        n = len(t)
        if n == 0:
            return key
        clean = bool(np.isfinite(t).all() and np.isfinite(w).all() and np.isfinite(a).all())
        if clean and key.message != "HIGHRES_IMU":
            clean = not (bool((np.abs(w) >= _GYRO_SAT).any()) or bool((np.abs(a) >= _ACCEL_SAT).any()))
        last = self._last.get(key)
        if clean:
            t_u = t + self._offset.get(key, 0.0)
            clean = (last is None or t_u[0] > last) and bool((t_u[1:] > t_u[:-1]).all())
        if not clean:
            for row in zip(t.tolist(), map(tuple, w.tolist()), map(tuple, a.tolist()), map(tuple, m.tolist())):
                self._add_row(key, *row)
            return key
        steps = (t_u[1:] - t_u[:-1]).tolist()
        self._count_missing(key, steps if last is None else [float(t_u[0]) - last] + steps)
        self._last[key] = float(t_u[-1])
        self._rows.setdefault(key, []).extend(zip(t_u.tolist(), w.tolist(), a.tolist(), m.tolist()))
        self.counts[key] = self.counts.get(key, 0) + n
        return key

    def _add_row(self, key: StreamKey, t: float, w, a, m) -> StreamKey:
        fin = math.isfinite
        if not (fin(t) and fin(w[0]) and fin(w[1]) and fin(w[2]) and fin(a[0]) and fin(a[1]) and fin(a[2])):
            self.nonfinite[key] = self.nonfinite.get(key, 0) + 1
            return key
        if key.message != "HIGHRES_IMU" and (max(abs(w[0]), abs(w[1]), abs(w[2])) >= _GYRO_SAT
                                             or max(abs(a[0]), abs(a[1]), abs(a[2])) >= _ACCEL_SAT):
            self.saturated[key] = self.saturated.get(key, 0) + 1
            return key
        off = self._offset.get(key, 0.0)
        last = self._last.get(key)
        t_u = t + off
        if last is not None and t_u <= last:
            if key.message not in ("HIGHRES_IMU", "RAW_IMU") and last - t_u > self.WRAP_MS / 2:
                off += self.WRAP_MS  # time_boot_ms wrapped
                self._offset[key] = off
                t_u = t + off
            elif last - t_u > self.reboot_s:
                self.reboots[key] = self.reboots.get(key, 0) + 1
                self._rows[key] = []
                self._offset[key] = 0.0
                t_u = t
            else:
                self.dropped[key] = self.dropped.get(key, 0) + 1
                if t_u == last:
                    self.repeated[key] = self.repeated.get(key, 0) + 1
                return key
        elif last is not None:
            self._count_missing(key, (t_u - last,))
        self._last[key] = t_u
        self._rows.setdefault(key, []).append((t_u, w, a, m))
        self.counts[key] = self.counts.get(key, 0) + 1
        return key

    #: steps in a row below 3/4 of the nominal period that make them the new period (a
    #: rate change); fewer are out-of-cadence frames, not a new rate
    SHORT_RUN = 3

    def _count_missing(self, key, steps) -> None:
        """Timestamp steps (s, in order) -> the missing count. The nominal period follows
        the steps near it (an average of them); :attr:`SHORT_RUN` steps in a row below 3/4
        of it restart it (a faster stream), fewer are an out-of-cadence frame and the step
        after it; a step of about n periods means n - 1 samples missing."""
        nom, run, run_sum = self._dt_nom.get(key, (None, 0, 0.0))
        miss = 0
        for dt in steps:
            if nom is None:
                nom = dt
            elif dt < 0.75 * nom:
                run, run_sum = run + 1, run_sum + dt
                if run >= self.SHORT_RUN:
                    nom, run, run_sum = run_sum / run, 0, 0.0
                continue
            elif dt < 1.5 * nom:
                nom = nom + 0.02 * (dt - nom)
            else:
                miss += int(round(dt / nom)) - 1
            run, run_sum = 0, 0.0
        if nom is not None:
            self._dt_nom[key] = (nom, run, run_sum)
        if miss:
            self.missing[key] = self.missing.get(key, 0) + miss

    def best(self, message: str | None = None, sysid: int | None = None) -> StreamKey | None:
        keys = [k for k in self.counts if (message is None or k.message == message) and (sysid is None or k.sysid == sysid)]
        if not keys:
            return None
        return min(keys, key=lambda k: (PREFERENCE.get(k.message, 0), -self.counts[k]))

    def take(self, key: StreamKey):
        """The samples collected for ``key`` since the last call, as an ImuBatch (or None)."""
        from aligner.imu import ImuBatch

        rows = self._rows.get(key) or []
        if not rows:
            return None
        self._rows[key] = []
        la, lg = quantization(key.message)
        return ImuBatch(np.array([r[0] for r in rows]), np.array([r[1] for r in rows]), np.array([r[2] for r in rows]),
                        np.array([r[3] for r in rows]), la, lg, {"stream": str(key)})
