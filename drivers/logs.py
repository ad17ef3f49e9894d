"""Recorded logs as IMU sample sources: MAVLink telemetry logs (``.tlog``), PX4 ULog,
ArduPilot DataFlash (``.bin``), BROAD benchmark trials (``.mat``, :mod:`drivers.broad`)
and x-io sensor CSV (``.csv``, :mod:`drivers.xio`).

A reader returns a :class:`LogData`: one :class:`aligner.imu.ImuBatch` per IMU stream in
the log (SI, body FRD, the log's own timestamps), what else the log says about the
vehicle (armed, autopilot), and the autopilot's own attitude where it has one.
"""

from __future__ import annotations

import mmap
import os
from contextlib import contextmanager, redirect_stderr, redirect_stdout
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aligner.errors import BadInputError, NoDataError
from aligner.imu import ImuBatch

from .component import AUTOPILOT_NAMES
from .decode import IMU_MESSAGES, PREFERENCE, StreamKey, decode, quantization, screen, screen_note, stream_code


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
        b = self.streams[k]
        keep, nf, ns = screen(k.message, b.t, b.gyro, b.accel)
        if not keep.all():
            self.warnings += screen_note(str(k), nf, ns, len(b))
            b = b[keep]
        return k, b


def check_file(path) -> Path:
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


def longest_increasing_run(t, arrays, source, warnings):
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


def read_tlog(path, progress=None, mag: bool = True) -> LogData:
    """A MAVLink telemetry log: 8-byte big-endian microsecond stamp, then the packet.

    A clean log is decoded vectorized (:mod:`drivers.tlogscan`, several times pymavlink's
    rate, a chunk at a time); a damaged one by pymavlink's parser, which resynchronizes
    after the damage. Both give the same samples. ``progress(fraction)``: called as the
    vectorized reader goes (not by pymavlink's). ``mag`` False: the batches' ``mag`` is
    None (what needs only the IMU holds a quarter less)."""
    p = check_file(path)
    out = LogData(source=str(p))
    with open(p, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        got = _tlog_fast(mm, out, progress, mag)
    if got is None:
        got = _tlog_slow(p, out)
    streams, arm_log_t = got
    for key in list(streams):
        t, w, a, m, log_t = streams.pop(key)  # each stream's arrays let go as its batch is made
        m = m if mag else None
        t, (w, a, log_t, *m) = longest_increasing_run(t, [w, a, log_t] + ([] if m is None else [m]),
                                                      f"{p.name} {key}", out.warnings)
        m = m[0] if m else None
        if arm_log_t and not out.armed_at and len(t) > 1:
            # arming seen in log time: the vehicle time of the IMU stream at that moment
            out.armed_at = list(np.interp(arm_log_t, log_t, t))
        la, lg = quantization(key.message)
        out.streams[key] = ImuBatch(t, w, a, m, la, lg, {"stream": str(key)})
    return out


def note_heartbeat(out: LogData, mav_type: int, autopilot: int, base_mode: int, log_t: float, arm_log_t: list) -> None:
    """A logged HEARTBEAT: an autopilot's names the vehicle's autopilot in ``out`` and, armed,
    adds ``log_t`` to ``arm_log_t`` (a ground station's and a peripheral's are ignored)."""
    if mav_type == 6 or autopilot == 8:  # a GCS, or MAV_AUTOPILOT_INVALID
        return
    out.autopilot = AUTOPILOT_NAMES.get(autopilot, f"autopilot {autopilot}")
    if base_mode & 128:  # MAV_MODE_FLAG_SAFETY_ARMED
        arm_log_t.append(log_t)
    else:
        out.disarmed_seen = True


def _tlog_fast(buf, out: LogData, progress=None, mag: bool = True):
    """{StreamKey: (t, gyro, accel, mag, log_t)} and the armed log stamps of a clean log,
    else None (as :func:`decode.decode`, message for message).

    Two passes a chunk at a time: :func:`drivers.tlogscan.scan_chunks` walks and checks
    the log and counts its IMU messages, then each chunk's are decoded at once into
    arrays made to size, so what the read holds is the decoded samples and one chunk's
    bytes. ``progress(fraction)`` is called as it goes. ``mag`` False: the magnetometer
    is not kept (None in its place)."""
    from .decode import decode_records
    from .tlogscan import HEARTBEAT_ID, IMU_IDS, NotClean, release_pages, scan_chunks

    n_bytes = len(buf)
    tick = (lambda f: None) if progress is None else progress
    try:
        sc = scan_chunks(buf, done=lambda pos: tick(0.5 * pos / n_bytes))
    except NotClean:
        return None
    arm_log_t: list = []
    fields = ("t", "w", "acc", "mag", "log_t")
    cols: dict = {}  # msgid -> {field: array}, with "code" (sender and instance) and "use"
    fill: dict = {}  # msgid -> samples filled
    first: dict = {}  # (msgid, code) -> first frame's offset: streams in the order they appear, as the slow path
    freed = 0
    for i, (pos, end, st) in enumerate(sc.chunks):
        if HEARTBEAT_ID in st:
            rec, _, _, log_t, _ = sc.unpack(i, HEARTBEAT_ID)
            for ty, ap, bm, lt in zip(rec["type"].tolist(), rec["autopilot"].tolist(), rec["base_mode"].tolist(),
                                      log_t.tolist()):
                note_heartbeat(out, ty, ap, bm, lt, arm_log_t)
        for mid, name in IMU_IDS.items():
            if mid not in st:
                continue
            rec, sysid, compid, log_t, at = sc.unpack(i, mid)
            t, w, acc, m, inst, use = decode_records(name, rec)
            del rec
            code = stream_code(sysid, compid, inst)
            if mid not in cols:
                N = sc.counts[mid]
                cols[mid] = {"t": np.empty(N), "w": np.empty((N, 3)), "acc": np.empty((N, 3)),
                             "mag": np.empty((N, 3)) if mag else None, "log_t": np.empty(N),
                             "code": np.empty(N, np.int32), "use": np.empty(N, bool)}
                fill[mid] = 0
            c, k = cols[mid], fill[mid]
            for f, x in zip(fields + ("code", "use"), (t, w, acc, m, log_t, code, use)):
                if c[f] is not None:
                    c[f][k:k + len(x)] = x
            fill[mid] = k + len(t)
            used = code[use]
            if len(used):
                if bool((used == used[0]).all()):
                    first.setdefault((mid, int(used[0])), int(at[use][0]))
                else:
                    u, i0 = np.unique(used, return_index=True)
                    for cc, j in zip(u.tolist(), i0.tolist()):
                        first.setdefault((mid, cc), int(at[use][j]))
        freed = release_pages(buf, end, freed)
        tick(0.5 + 0.5 * end / n_bytes)
    streams: dict = {}
    for mid, c in cols.items():
        name = IMU_IDS[mid]
        use = c.pop("use")
        every = bool(use.all())
        code = c.pop("code") if every else c.pop("code")[use]
        if not len(code):
            continue
        arr = [None if c[f] is None else c[f] if every else c[f][use] for f in fields]
        c.clear()
        if bool((code == code[0]).all()):  # one stream (the usual log): no mask, no copies
            groups = [(int(code[0]), None)]
        else:
            groups = [(int(cc), code == cc) for cc in np.unique(code).tolist()]
        for cc, m in groups:
            key = StreamKey(cc >> 16, (cc >> 8) & 0xFF, name, cc & 0xFF)
            streams[key] = (first[(mid, cc)], tuple(arr) if m is None else
                            tuple(None if x is None else x[m] for x in arr))
    order = sorted(streams, key=lambda k: streams[k][0])
    return {k: streams[k][1] for k in order}, arm_log_t


def _tlog_slow(p: Path, out: LogData):
    """pymavlink's reader, message by message (any log, damaged or not)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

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
            note_heartbeat(out, msg.type, msg.autopilot, msg.base_mode, getattr(msg, "_timestamp", 0.0), arm_log_t)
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
    if bad and not rows:
        raise BadInputError(f"{p}: no MAVLink frame could be decoded ({bad} corrupt): not a telemetry log?")
    streams = {}
    for key, r in rows.items():
        streams[key] = (np.array([x[0] for x in r]), *(np.array([x[i] for x in r]) for i in (1, 2, 3)),
                        np.array([x[4] for x in r]))
    return streams, arm_log_t


def read_ulog(path) -> LogData:
    """A PX4 ULog: ``sensor_combined`` (body FRD, SI; each sample the average over its
    integration interval), magnetometer from ``vehicle_magnetometer`` when logged,
    PX4's own attitude from ``vehicle_attitude``, armed state from ``actuator_armed``."""
    from pyulog import ULog

    p = check_file(path)
    try:
        ul = ULog(str(p), message_name_filter_list=["sensor_combined", "vehicle_magnetometer", "vehicle_attitude", "actuator_armed"])
    except Exception as exc:
        raise BadInputError(f"{p}: not a readable PX4 ULog ({exc})") from None
    out = LogData(source=str(p), autopilot=AUTOPILOT_NAMES[12])  # (MAV_AUTOPILOT_PX4)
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
    t, (w, a, mag) = longest_increasing_run(t, [w, a, mag], f"{p.name} sensor_combined", out.warnings)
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


# --------------------------------------------------------------------------- ArduPilot DataFlash

DATAFLASH_HEAD = b"\xa3\x95"  # every message starts with these
_DF_FMT_HEAD = b"\xa3\x95\x80"  # a message, of type 128: FMT
_DF_IMU_NAMES = {"IMU": 0, "IMU2": 1, "IMU3": 2}  # older logs: no I column, one name per IMU
_DF_MAG_NAMES = {"MAG": 0, "MAG2": 1, "MAG3": 2}
_DF_EV_ARMED, _DF_EV_DISARMED = 10, 11
# DataFlash format characters -> numpy (little-endian, packed) and their scale to the value
_DF_NP = {"b": "i1", "B": "u1", "M": "u1", "h": "<i2", "H": "<u2", "i": "<i4", "I": "<u4", "q": "<i8",
          "Q": "<u8", "f": "<f4", "d": "<f8", "g": "<f2", "c": "<i2", "C": "<u2", "e": "<i4", "E": "<u4",
          "L": "<i4", "n": "S4", "N": "S16", "Z": "S64", "a": ("<i2", (32,))}
_DF_SCALE = {"c": 0.01, "C": 0.01, "e": 0.01, "E": 0.01, "L": 1e-7}
# what pymavlink's indexer says about every byte it skips (partly from C, straight to fd 2)
_DF_NOISE = ("bad header", "unknown msg type", "Skipped ", "Failed to parse", "bad msg at offset", "out of data",
             "unpack requires", "Failed to transform array", "DFFormat:")


@contextmanager
def _quiet_pymavlink():
    """Hold stdout/stderr (``sys`` and file descriptor 2) while pymavlink indexes a
    DataFlash log, then pass on whatever was written that is not pymavlink's per-byte
    corruption noise."""
    import io
    import sys
    import tempfile

    py = io.StringIO()
    with tempfile.TemporaryFile() as tmp:
        saved = None
        try:
            sys.stderr.flush()
            saved = os.dup(2)
            os.dup2(tmp.fileno(), 2)
        except (OSError, ValueError, AttributeError):  # no fd 2 (embedded, closed): Python level only
            if saved is not None:
                os.close(saved)
            saved = None
        try:
            with redirect_stdout(py), redirect_stderr(py):
                yield
        finally:
            if saved is not None:
                os.dup2(saved, 2)
                os.close(saved)
            tmp.seek(0)
            text = tmp.read().decode(errors="replace") + py.getvalue()
            other = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith(_DF_NOISE)]
            if other:
                sys.stderr.write("\n".join(other) + "\n")


def _df_open(p: Path):
    """pymavlink's binary DataFlash reader (it indexes every message by type). Its clock
    set-up is skipped: it parses the whole log in Python looking for a GPS time, and we
    use the messages' own ``TimeUS``."""
    from pymavlink.DFReader import DFReader_binary

    class _Reader(DFReader_binary):
        def init_clock(self):
            self._rewind(keep_messages=True)
            self.init_clock_usec()

    with _quiet_pymavlink():
        return _Reader(str(p))


def _df_columns(buf, offsets, fmt, want, warnings, source, chunk: int = 65536,
                groups: dict | None = None) -> tuple[dict | None, int]:
    """Columns ``want`` (those the format has) of every complete message of one type,
    vectorized: ``{column: float array}`` and the number of messages cut off by the end
    of the file; ``groups`` (``{name: [column, ...]}``) gathers columns into one
    ``(n, k)`` float array each, under ``name``, when the format has all of them. A
    format whose columns do not fit its length gives None (and a warning).

    Each output is allocated once and filled ``chunk`` messages at a time: what is held
    besides the outputs is one chunk's bytes."""
    cols = list(fmt.columns)
    chars = str(fmt.format)[: len(cols)]
    names, formats, offs, scale = [], [], [], {}
    pos = 0
    for c, ch in zip(cols, chars):
        dt = np.dtype(_DF_NP[ch])
        if c in want and c not in names:
            names.append(c)
            formats.append(dt)
            offs.append(pos)
            if ch in _DF_SCALE:
                scale[c] = _DF_SCALE[ch]
        pos += dt.itemsize
    body = int(fmt.len) - 3
    if pos > body:
        warnings.append(f"{source}: {fmt.name} messages skipped: their format needs {pos} bytes but the FMT gives {body}")
        return None, 0
    if not names:
        return {}, 0
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offs, "itemsize": body})
    o = np.asarray(offsets, dtype=np.int64) + 3
    complete = o + body <= len(buf)
    cut = int(np.sum(~complete))
    if cut:
        o = o[complete]
    n = len(o)
    out, where = {}, {}
    for g, members in (groups or {}).items():
        if all(m in names for m in members):
            out[g] = np.empty((n, len(members)))
            where.update({m: (g, j) for j, m in enumerate(members)})
    for c in names:
        if c not in where:
            out[c] = np.empty(n)
    span = np.arange(body)
    for i in range(0, n, chunk):
        rec = buf[o[i:i + chunk, None] + span].view(dtype).reshape(-1)  # (k, body) bytes, a copy
        for c in names:
            dst = out[where[c][0]][i:i + chunk, where[c][1]] if c in where else out[c][i:i + chunk]
            dst[...] = rec[c]
            if c in scale:
                dst *= scale[c]
    return out, cut


def read_dataflash(path) -> LogData:
    """An ArduPilot DataFlash log (``.bin``), through pymavlink's ``DFReader_binary``.

    ``IMU`` messages (``TimeUS``, instance ``I``; older logs: ``IMU``, ``IMU2``, ``IMU3``
    without ``I``; ``GyrX..Z`` rad/s, ``AccX..Z`` m/s^2, body FRD), one stream per
    instance; the magnetometer from ``MAG`` (milligauss, body frame, offsets applied by
    ArduPilot), from the lowest compass instance logged (ArduPilot's default primary),
    held from the next ``MAG`` sample within 0.1 s of each IMU sample (as
    :func:`read_ulog` does; unhealthy samples dropped); arming from ``EV`` (Id 10 ARMED,
    11 DISARMED) and ``ARM`` (``ArmState``). A message cut off by the end of the file is
    left out; ``corrupt`` counts the runs of bytes that are no message.
    """
    p = check_file(path)
    with p.open("rb") as fh:
        head = fh.read(65536)
    if _DF_FMT_HEAD not in head:
        hint = "; a telemetry log? name it .tlog" if head[:1] == b"\x00" else ""
        raise BadInputError(f"{p}: not an ArduPilot DataFlash log (no FMT message at its start){hint}")
    try:
        df = _df_open(p)  # only its index is used: offsets of every message, by type
    except Exception as exc:  # pymavlink raises plain exceptions for unreadable files
        why = "".join(ch if ch.isprintable() else "?" for ch in str(exc))[:120] or type(exc).__name__
        raise BadInputError(f"{p}: not a readable ArduPilot DataFlash log ({why})") from None
    df.close()
    # its index holds a Python int a message (36 B); as arrays, 8 B
    df.offsets = [np.asarray(o, dtype=np.int64) for o in df.offsets]
    with p.open("rb") as fh:  # our own read-only map, released with the last array on it
        buf = np.frombuffer(mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ), dtype=np.uint8)
    out = LogData(source=str(p), autopilot=AUTOPILOT_NAMES[3])  # (MAV_AUTOPILOT_ARDUPILOTMEGA)
    out.corrupt, tail = _df_corrupt(df, buf)  # (before the samples: its temporaries are of the index's size)
    out.streams, out.armed_at, out.disarmed_seen, cut = _df_decode(df, buf, p, out.warnings)
    if cut or tail:
        out.warnings.append(f"{p.name}: the last message is cut off (truncated file?); read what is complete")
    if out.corrupt:
        out.warnings.append(f"{p.name}: {out.corrupt} run(s) of corrupt bytes skipped")
    return out


def _df_types(df, names):
    """(name, format, offsets) of the message types present, in ``names`` order."""
    got = []
    for name in names:
        mtype = df.name_to_id.get(name)
        if mtype is not None and mtype in df.formats and len(df.offsets[mtype]):
            got.append((name, df.formats[mtype], df.offsets[mtype]))
    return got


def _df_time(c):
    """s, from a column dict's ``TimeUS`` (or ``TimeMS``), scaled in place and taken out of it."""
    for name, scale in (("TimeUS", 1e-6), ("TimeMS", 1e-3)):
        if name in c:
            t = c.pop(name)
            t *= scale
            return t
    return None


def _df_decode(df, buf, p, warnings):
    cut = 0
    # IMU
    rows: dict = {}
    for name, fmt, offs in _df_types(df, _DF_IMU_NAMES):
        want = {"TimeUS", "TimeMS", "I"} | {f"{s}{ax}" for s in ("Gyr", "Acc") for ax in "XYZ"}
        groups = {"gyro": [f"Gyr{ax}" for ax in "XYZ"], "accel": [f"Acc{ax}" for ax in "XYZ"]}
        c, n_cut = _df_columns(buf, offs, fmt, want, warnings, p.name, groups=groups)
        if c is None:
            continue
        cut += n_cut
        t = _df_time(c)
        if t is None or "gyro" not in c or "accel" not in c:
            warnings.append(f"{p.name}: {name} messages without TimeUS, GyrX..Z and AccX..Z skipped")
            continue
        w, a = c.pop("gyro"), c.pop("accel")
        inst = c["I"].astype(int) if "I" in c else np.full(len(t), _DF_IMU_NAMES[name])
        del c
        for i in np.unique(inst):
            k = inst == i
            if int(i) in rows:
                warnings.append(f"{p.name}: IMU instance {int(i)} logged twice ({name}); keeping the longer")
                if rows[int(i)][0].size >= k.sum():
                    continue
            # one instance (the common log): the arrays themselves, not a copy of them
            rows[int(i)] = (t, w, a) if k.all() else (t[k], w[k], a[k])
        del t, w, a
    if not rows:
        if not df.name_to_id:
            raise BadInputError(f"{p}: no DataFlash message format could be read: not an ArduPilot .bin log?")
        have = ", ".join(sorted(n for n in df.name_to_id if n != "FMT")[:12]) or "none"
        why = f"; {warnings[-1]}" if warnings else ""
        raise NoDataError(f"{p}: the log has no IMU messages (no IMU data; messages: {have}){why}")
    # magnetometer: the lowest instance logged
    mags: dict = {}
    for name, fmt, offs in _df_types(df, _DF_MAG_NAMES):
        want = {"TimeUS", "TimeMS", "I", "MagX", "MagY", "MagZ", "Health"}
        c, n_cut = _df_columns(buf, offs, fmt, want, warnings, p.name)
        if c is None:
            continue
        cut += n_cut
        tm = _df_time(c)
        if tm is None or not all(f"Mag{ax}" in c for ax in "XYZ"):
            continue
        field = np.column_stack([c[f"Mag{ax}"] for ax in "XYZ"]) * 1e-7  # milligauss -> tesla
        inst = c["I"].astype(int) if "I" in c else np.full(len(tm), _DF_MAG_NAMES[name])
        ok = c["Health"] > 0 if "Health" in c else np.ones(len(tm), bool)
        for i in np.unique(inst):
            k = (inst == i) & ok
            if k.any() and int(i) not in mags:
                mags[int(i)] = (tm[k], field[k])
    mag_src = None
    if mags:
        i_mag = min(mags)
        tm, field = mags[i_mag]
        tm, (field,) = longest_increasing_run(tm, [field], f"{p.name} MAG[{i_mag}]", warnings)
        mag_src = (tm, field)
    streams = {}
    for i in sorted(rows):
        t, w, a = rows[i]
        key = StreamKey(1, 1, "IMU", i)
        t, (w, a) = longest_increasing_run(t, [w, a], f"{p.name} {key}", warnings)
        mag = None
        if mag_src is not None and len(t):
            tm, field = mag_src
            mag = np.full((len(t), 3), np.nan)
            idx = np.clip(np.searchsorted(tm, t), 0, len(tm) - 1)
            ok = np.abs(tm[idx] - t) < 0.1
            mag[ok] = field[idx[ok]]
        streams[key] = ImuBatch(t, w, a, mag, 0.0, 0.0, {"stream": str(key)})
    # arming
    armed_at, disarmed = [], False
    for name, fmt, offs in _df_types(df, ("EV", "ARM")):
        c, n_cut = _df_columns(buf, offs, fmt, {"TimeUS", "TimeMS", "Id", "ArmState"}, warnings, p.name)
        if c is None:
            continue
        cut += n_cut
        te = _df_time(c)
        state = c.get("Id") if name == "EV" else c.get("ArmState")
        if te is None or state is None:
            continue
        on, off = (_DF_EV_ARMED, _DF_EV_DISARMED) if name == "EV" else (1, 0)
        armed_at += list(te[state == on])
        disarmed |= bool(np.any(state == off))
    return streams, [float(x) for x in sorted(set(armed_at))], disarmed, cut


def _df_corrupt(df, buf) -> tuple[int, bool]:
    """Runs of bytes between (or before) the indexed messages that belong to none; and
    whether the file ends in the header of a message cut off."""
    starts, lens = [], []
    for mtype, offs in enumerate(df.offsets):
        if len(offs) and mtype in df.formats:
            starts.append(np.asarray(offs, dtype=np.int64))
            lens.append(np.full(len(offs), int(df.formats[mtype].len), dtype=np.uint16))
    if not starts:
        return (1 if len(buf) else 0), False
    s = np.concatenate(starts)
    del starts
    order = np.argsort(s, kind="stable")
    s, e = s[order], s[order] + np.concatenate(lens)[order]
    del order, lens
    tail = buf[e[-1]:e[-1] + 3].tobytes() if e[-1] < len(buf) else b""
    return int(s[0] > 0) + int(np.sum(s[1:] != e[:-1])), 0 < len(tail) < 3 and DATAFLASH_HEAD.startswith(tail)


def log_kind(path) -> str:
    """What a log is, by its content (ULog magic, DataFlash FMT, MATLAB 5 header, x-io CSV
    header), then its extension: ``"ulog"``, ``"dataflash"``, ``"broad"``, ``"xio"`` or
    ``"tlog"`` (anything else is read as a telemetry log)."""
    from .xio import looks_like_xio

    p = check_file(path)
    with p.open("rb") as fh:
        head = fh.read(4096)
    if head[:7] == b"ULog\x01\x12\x35":
        return "ulog"
    if head[:3] == _DF_FMT_HEAD:  # an ArduPilot DataFlash log starts with its FMT messages
        return "dataflash"
    if head[:6] == b"MATLAB" or p.suffix.lower() == ".mat":  # a BROAD trial (MATLAB 5 file)
        return "broad"
    if looks_like_xio(head) or p.suffix.lower() == ".csv":
        return "xio"
    if p.suffix.lower() in (".tlog", ".mavlink", ".log", ".raw") or p.suffix == "":
        return "tlog"
    return {".ulg": "ulog", ".bin": "dataflash"}.get(p.suffix.lower(), "tlog")


def read_log(path, progress=None, mag: bool = True) -> LogData:
    """Any supported log, of the kind :func:`log_kind` tells. ``progress`` and ``mag``:
    :func:`read_tlog`'s, for a telemetry log (the other readers ignore them)."""
    kind = log_kind(path)
    if kind == "ulog":
        return read_ulog(path)
    if kind == "dataflash":
        return read_dataflash(path)
    if kind == "broad":
        from .broad import read_broad

        return read_broad(path)
    if kind == "xio":
        from .xio import read_xio_csv

        return read_xio_csv(path)
    return read_tlog(path, progress, mag)
