"""Independent reference checks for the real recordings of ../shared/data.

Written from /work/shared/method.md with numpy, scipy, pyulog and pygeomag only: nothing
here imports the product (``aligner``, ``drivers``, ``sim``), and every file is read
here again, with its own frame conversion, so that a mistake in the product's readers
or estimators cannot be repeated by its check.

Conventions (method.md section 1): navigation frame NED, body FRD, ``C_b^n = Rz(yaw)
Ry(pitch) Rx(roll)``, a level resting accelerometer reads about ``[0, 0, -g]``.

What is computed over a rest span (:func:`check`)
------------------------------------------------
level
    from the mean specific force ``f``: ``roll = atan2(-f_y, -f_z)``, ``pitch =
    atan2(f_x, hypot(f_y, f_z))``; the unobservable horizontal accelerometer bias is
    taken as zero (method.md section 8), as the product reports it.
floors
    the standard error of the sample mean of each gyro and accelerometer axis from the
    spread of block means (method.md section 11), the largest over blocks of 1, 2 and 4 s
    that leave at least 10 blocks (so slow correlated noise is counted). Level floor:
    the accelerometer's standard errors carried through the level formulas.
vertical accelerometer bias
    ``b = (g - |f|) u`` with ``u = -f / |f|`` the measured down direction in body axes
    (horizontal bias zero, as for the level); ``g`` WGS-84 normal gravity at the site.
gyro bias
    mean gyro less the Earth rate ``C_n^b w_ie^n`` at the level above and the magnetic
    heading below; its check sigma carries the heading's uncertainty through the
    Earth rate (``W cos L`` times the heading sigma).
magnetic heading
    the mean field levelled with this module's own roll and pitch, ``psi = atan2(-m_E,
    m_N) + declination`` (WMM through pygeomag); its check sigma is the field's
    mismatch with the WMM (strength and dip) as an angle on the horizontal field, with
    the standard error of the mean field added.
optical truth (BROAD)
    ``opt_quat`` (w first) rotates IMU-frame vectors into BROAD's ENU-like lab frame:
    ``C_b^n = P C(q) T`` with ``T = diag(1, -1, -1)`` (IMU z-up -> FRD, 180 deg about x)
    and ``P`` the ENU -> NED swap ``[[0,1,0],[1,0,0],[0,0,-1]]``. Only the tilt is used:
    the lab frame's heading is its own, not true north. Truth roll ``atan2(C[2,1],
    C[2,2])``, pitch ``-asin(C[2,0])`` (row 3 of ``C_b^n``: down in body axes).
PX4's own estimate
    ``vehicle_attitude.q`` (w first, body FRD to NED) as roll/pitch/yaw, the mean over
    the span; ``estimator_sensor_bias`` where logged.
noise
    white-noise densities from the sample spread (ARW deg/sqrt(h), VRW micro-g/sqrt(Hz))
    and from the 1-s block means (their ratio shows noise correlated beyond white).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

G0 = 9.80665  # m/s^2 per g
W_IE = 7.292115e-5  # rad/s
DPH = math.pi / 180.0 / 3600.0  # rad/s per deg/h
UG = G0 * 1e-6  # m/s^2 per micro-g
T_ZUP_TO_FRD = np.diag([1.0, -1.0, -1.0])
P_ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass
class Rec:
    """One recording in SI units, body FRD; ``t`` s from its first sample; ``mag``
    tesla (NaN rows where absent) or None."""

    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    mag: np.ndarray | None
    truth_tilt: tuple | None = None  # (t, roll, pitch) rad, optical truth
    px4_att: tuple | None = None  # (t, roll, pitch, yaw) rad, PX4's estimate
    px4_bias: tuple | None = None  # (t, gyro (N,3) rad/s, accel (N,3) m/s^2), PX4's estimate
    extra: dict = field(default_factory=dict)


def _quat_dcm(q):
    """(N, 4) w-first quaternions -> (N, 3, 3) DCMs rotating body vectors into the frame."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def _dcm_rpy(C):
    return (np.arctan2(C[:, 2, 1], C[:, 2, 2]), -np.arcsin(np.clip(C[:, 2, 0], -1, 1)),
            np.arctan2(C[:, 1, 0], C[:, 0, 0]))


def load_px4(path) -> Rec:
    from pyulog import ULog

    ul = ULog(str(path))
    ds = {d.name: d.data for d in ul.data_list if d.multi_id == 0}
    sc = ds["sensor_combined"]
    t_abs = sc["timestamp"] * 1e-6
    t0 = t_abs[0]
    w = np.column_stack([sc[f"gyro_rad[{i}]"] for i in range(3)]).astype(float)
    a = np.column_stack([sc[f"accelerometer_m_s2[{i}]"] for i in range(3)]).astype(float)
    mag = None
    if "vehicle_magnetometer" in ds:
        vm = ds["vehicle_magnetometer"]
        tm = vm["timestamp"] * 1e-6
        m = np.column_stack([vm[f"magnetometer_ga[{i}]"] for i in range(3)]) * 1e-4
        mag = np.column_stack([np.interp(t_abs, tm, m[:, i]) for i in range(3)])
    elif "magnetometer_ga[0]" in sc:
        mag = np.column_stack([sc[f"magnetometer_ga[{i}]"] for i in range(3)]).astype(float) * 1e-4
    rec = Rec(t_abs - t0, w, a, mag)
    if "vehicle_attitude" in ds:
        va = ds["vehicle_attitude"]
        r, p, y = _dcm_rpy(_quat_dcm(np.column_stack([va[f"q[{i}]"] for i in range(4)]).astype(float)))
        rec.px4_att = (va["timestamp"] * 1e-6 - t0, r, p, y)
    if "estimator_sensor_bias" in ds:
        eb = ds["estimator_sensor_bias"]
        rec.px4_bias = (eb["timestamp"] * 1e-6 - t0, np.column_stack([eb[f"gyro_bias[{i}]"] for i in range(3)]),
                        np.column_stack([eb[f"accel_bias[{i}]"] for i in range(3)]))
    if "actuator_armed" in ds:
        arm = ds["actuator_armed"]
        on = arm["timestamp"][arm["armed"] > 0] * 1e-6 - t0
        rec.extra["armed_at"] = float(on.min()) if len(on) else None
    return rec


def load_broad(path) -> Rec:
    import scipy.io

    m = scipy.io.loadmat(str(path))
    T = T_ZUP_TO_FRD
    n = len(m["imu_acc"])
    rate = float(np.asarray(m["sampling_rate"]).reshape(-1)[0])
    rec = Rec(np.arange(n) / rate, m["imu_gyr"] @ T.T, m["imu_acc"] @ T.T, (m["imu_mag"] * 1e-6) @ T.T)
    q = np.asarray(m["opt_quat"], float)
    ok = np.isfinite(q).all(axis=1)
    C = P_ENU_TO_NED @ _quat_dcm(q[ok]) @ T
    r, p, _ = _dcm_rpy(C)
    rec.truth_tilt = (rec.t[ok], r, p)
    return rec


def load_xio(path) -> Rec:
    a = np.loadtxt(str(path), delimiter=",", skiprows=1)
    T = T_ZUP_TO_FRD
    return Rec(a[:, 0] - a[0, 0], np.deg2rad(a[:, 1:4]) @ T.T, (a[:, 4:7] * G0) @ T.T, (a[:, 7:10] * 1e-6) @ T.T)


def load(path) -> Rec:
    s = Path(path).suffix.lower()
    return {".ulg": load_px4, ".mat": load_broad, ".csv": load_xio}[s](path)


# ----------------------------------------------------------------------------- statistics

def block_means(t, x, block_s):
    """(nb, k) means of x over consecutive blocks of ``block_s`` seconds (incomplete
    last block dropped)."""
    k = np.floor((t - t[0]) / block_s).astype(int)
    nb = int(k.max())  # the last block (index nb) may be incomplete
    if nb < 1:
        return np.empty((0, x.shape[1]))
    keep = k < nb
    cnt = np.bincount(k[keep], minlength=nb)
    return np.stack([np.bincount(k[keep], weights=x[keep, i], minlength=nb) for i in range(x.shape[1])], 1) / cnt[:, None]


def sem(t, x, blocks=(1.0, 2.0, 4.0), min_blocks=10):
    """Standard error of the sample mean of each column of x, (k,): the largest over the
    block lengths that leave ``min_blocks`` blocks (at least the 1-s one). ``t`` and
    ``x`` may be lists of segments (rests apart in time): blocks never straddle two."""
    segs = list(zip(t, x)) if isinstance(t, list) else [(t, x)]
    out = None
    for b in blocks:
        m = np.concatenate([block_means(ts, xs, b) for ts, xs in segs])
        if len(m) < min_blocks and out is not None:
            break
        s = m.std(axis=0, ddof=1) / math.sqrt(len(m)) if len(m) > 1 else np.full(x.shape[1], np.inf)
        out = s if out is None else np.maximum(out, s)
    return out


def level(f):
    """(roll, pitch) rad from a mean specific force (3,) in FRD."""
    return math.atan2(-f[1], -f[2]), math.atan2(f[0], math.hypot(f[1], f[2]))


def level_floor(f, sem_f):
    """1-sigma of (roll, pitch) rad that the accelerometer mean's standard errors allow."""
    J = np.zeros((2, 3))
    for i in range(3):
        d = np.zeros(3)
        d[i] = 1e-6
        J[:, i] = (np.array(level(f + d)) - np.array(level(f - d))) / 2e-6
    return np.sqrt((J ** 2) @ (sem_f ** 2))


def c_b_n(roll, pitch, yaw):
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Rz @ Ry @ Rx


def normal_gravity(lat_deg, alt_m):
    """WGS-84 Somigliana normal gravity with the free-air height term, m/s^2."""
    s2 = math.sin(math.radians(lat_deg)) ** 2
    g0 = 9.7803253359 * (1 + 0.00193185265241 * s2) / math.sqrt(1 - 0.00669437999013 * s2)
    return g0 * (1 - 2 * alt_m / 6378137.0 * (1 + 0.00335281 + 0.00344978650684 - 2 * 0.00335281 * s2)
                 + 3 * (alt_m / 6378137.0) ** 2)


def wmm(lat_deg, lon_deg, alt_m, year=2026.5):
    """(field_n (3,) tesla NED, declination rad) from the WMM."""
    from pygeomag import GeoMag

    r = GeoMag().calculate(glat=lat_deg, glon=((lon_deg + 180) % 360) - 180, alt=alt_m / 1000.0, time=year)
    return np.array([r.x, r.y, r.z]) * 1e-9, math.radians(r.d)


def noise(t, x, scale):
    """(white density from the sample spread, the same from 1-s block means), (k,) each,
    in ``x``'s unit times sqrt(s) divided by ``scale``."""
    dt = float(np.median(np.diff(t)))
    white = x.std(axis=0, ddof=1) * math.sqrt(dt)
    m = block_means(t, x, 1.0)
    block = m.std(axis=0, ddof=1) * 1.0 if len(m) > 2 else np.full(x.shape[1], np.nan)
    return white / scale, block / scale


def quiet(rec: Rec, span, factor=2.0):
    """Per 1-s block of the span: the largest gyro spread (rad/s, norm of per-axis std)
    relative to the recording's quietest blocks' median, and the largest turn of the
    block-mean specific force from the span's mean (deg). A rest: ratio <= factor."""
    sel = (rec.t >= span[0]) & (rec.t < span[1])
    t, w, f = rec.t[sel], rec.gyro[sel], rec.accel[sel]
    k = np.floor((t - t[0])).astype(int)
    nb = int(k.max()) + 1
    sd = np.array([np.linalg.norm(w[k == i].std(axis=0)) for i in range(nb) if (k == i).sum() > 5])
    kk = np.floor(rec.t).astype(int)
    allsd = np.array([np.linalg.norm(rec.gyro[kk == i].std(axis=0)) for i in range(int(kk.max()) + 1) if (kk == i).sum() > 5])
    base = float(np.median(np.sort(allsd)[: max(5, len(allsd) // 4)]))
    fm = block_means(t, f, 1.0)
    mean = f.mean(axis=0)
    turn = np.degrees(np.arccos(np.clip((fm @ mean) / (np.linalg.norm(fm, axis=1) * np.linalg.norm(mean)), -1, 1)))
    return float(sd.max() / base), float(turn.max()) if len(turn) else 0.0


# ----------------------------------------------------------------------------- the check

def check(rec: Rec, span, site, bias_spans=None):
    """The independent values over a rest span (s from the first sample).

    Parameters
    ----------
    rec : a recording from :func:`load`
    span : (t0, t1) s, the rest the check uses (samples with t0 <= t < t1)
    site : (lat_deg, lon_deg, alt_m)
    bias_spans : list of (t0, t1) or None, the rests (one orientation) over which the
        biases, their floors and the noise are taken (default: ``[span]``); the level
        and the heading are those of ``span``, the attitude at its end.

    Returns
    -------
    dict with, in degrees, micro-g and deg/h: ``roll_deg``, ``pitch_deg``,
    ``level_floor_deg`` (2,), ``yaw_deg`` and ``yaw_sigma_deg`` (magnetic), ``dip_deg``,
    ``field_ut``, ``wmm_dip_deg``, ``wmm_field_ut``, ``accel_bias_ug`` (3,),
    ``accel_floor_ug`` (3,), ``gyro_bias_dph`` (3,), ``gyro_floor_dph`` (3,),
    ``gyro_check_sigma_dph`` (3,), ``arw_deg_rth`` and ``vrw_ug_rthz`` (3,) white and from
    1-s blocks, ``truth_roll_deg``/``truth_pitch_deg`` (BROAD), ``px4_*`` (PX4).
    """
    lat, lon, alt = site
    sel = (rec.t >= span[0]) & (rec.t < span[1])
    t, w, f = rec.t[sel], rec.gyro[sel], rec.accel[sel]
    out = {"span_s": (float(t[0]), float(t[-1])), "samples": int(sel.sum())}
    fm = f.mean(axis=0)
    segs = [(rec.t >= a) & (rec.t < b) for a, b in (bias_spans or [span])]
    tb = [rec.t[s] for s in segs]
    sf = sem(tb, [rec.accel[s] for s in segs])
    sw = sem(tb, [rec.gyro[s] for s in segs])
    fb = np.concatenate([rec.accel[s] for s in segs]).mean(axis=0)
    wb = np.concatenate([rec.gyro[s] for s in segs]).mean(axis=0)
    out["bias_samples"] = int(sum(s.sum() for s in segs))
    roll, pitch = level(fm)
    out["roll_deg"], out["pitch_deg"] = math.degrees(roll), math.degrees(pitch)
    out["level_floor_deg"] = np.degrees(level_floor(fm, sf))
    g = normal_gravity(lat, alt)
    u = -fb / np.linalg.norm(fb)
    out["accel_bias_ug"] = (g - np.linalg.norm(fb)) * u / UG
    out["accel_floor_ug"] = sf / UG
    out["accel_check_sigma_ug"] = np.abs(u) * 100.0  # gravity anomaly up to ~100 micro-g
    B_n, decl = wmm(lat, lon, alt)
    out["wmm_field_ut"] = float(np.linalg.norm(B_n) * 1e6)
    out["wmm_dip_deg"] = math.degrees(math.atan2(B_n[2], math.hypot(B_n[0], B_n[1])))
    out["declination_deg"] = math.degrees(decl)
    yaw = None
    if rec.mag is not None:
        m = rec.mag[sel]
        good = np.isfinite(m).all(axis=1)
        if good.sum() > 10:
            mm = m[good].mean(axis=0)
            lev = c_b_n(roll, pitch, 0.0) @ mm  # field in a level frame whose x is the body's heading
            psi_m = math.atan2(-lev[1], lev[0])
            yaw = (psi_m + decl) % (2 * math.pi)
            bh, bv = math.hypot(lev[0], lev[1]), lev[2]
            bh_w, bv_w = math.hypot(B_n[0], B_n[1]), B_n[2]
            sm = sem(t[good], m[good])
            mis = math.hypot(bh - bh_w, bv - bv_w) / bh  # a disturbance this size turns it about this much
            out["yaw_deg"] = math.degrees(yaw)
            out["yaw_sigma_deg"] = math.degrees(math.hypot(mis, np.linalg.norm(sm) / bh))
            out["dip_deg"] = math.degrees(math.atan2(bv, bh))
            out["field_ut"] = float(np.linalg.norm(mm) * 1e6)
    # gyro bias: the Earth rate needs a heading; the magnetic one, its sigma carried through
    wl = np.array([W_IE * math.cos(math.radians(lat)), 0.0, -W_IE * math.sin(math.radians(lat))])
    psi = yaw if yaw is not None else 0.0
    psi_sigma = math.radians(out["yaw_sigma_deg"]) if yaw is not None else math.pi
    C = c_b_n(roll, pitch, psi)
    earth_b = C.T @ wl
    dC = (c_b_n(roll, pitch, psi + 1e-6) - c_b_n(roll, pitch, psi - 1e-6)) / 2e-6
    d_earth = dC.T @ wl
    out["gyro_bias_dph"] = (wb - earth_b) / DPH
    out["gyro_floor_dph"] = sw / DPH
    out["gyro_check_sigma_dph"] = np.minimum(np.abs(d_earth) * psi_sigma, W_IE * math.cos(math.radians(lat))) / DPH
    s0 = segs[-1]
    out["arw_deg_rth"], out["arw_block_deg_rth"] = noise(rec.t[s0], rec.gyro[s0], math.radians(1) / 60.0)
    out["vrw_ug_rthz"], out["vrw_block_ug_rthz"] = noise(rec.t[s0], rec.accel[s0], UG)
    if rec.truth_tilt is not None:
        tt, r, p = rec.truth_tilt
        s = (tt >= span[0]) & (tt < span[1])
        if s.sum() > 10:
            out["truth_roll_deg"], out["truth_pitch_deg"] = math.degrees(r[s].mean()), math.degrees(p[s].mean())
            out["truth_spread_deg"] = float(np.degrees(max(r[s].std(), p[s].std())))
    if rec.px4_att is not None:
        ta, r, p, y = rec.px4_att
        s = (ta >= span[0]) & (ta < span[1])
        if s.sum():
            out["px4_roll_deg"], out["px4_pitch_deg"] = math.degrees(r[s].mean()), math.degrees(p[s].mean())
            out["px4_yaw_deg"] = math.degrees(math.atan2(np.sin(y[s]).mean(), np.cos(y[s]).mean())) % 360
    if rec.px4_bias is not None:
        tb, gb, ab = rec.px4_bias
        s = (tb >= span[0]) & (tb < span[1])
        if s.sum():
            out["px4_gyro_bias_dph"] = gb[s].mean(axis=0) / DPH
            out["px4_accel_bias_ug"] = ab[s].mean(axis=0) / UG
    return out
