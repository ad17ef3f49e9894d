"""Every real recording of ../shared/data replayed, each printed number held against an
independent check (tests/real/_independent.py, which shares no code with the product).

For every recording, both methods, the default profile and the one its measured noise
fits (:func:`fitting_profile`), four claims:

(a) no printed sigma is below the data's floor: a bias sigma below the standard error of
    the rest's sample mean, a level sigma below what the accelerometer mean allows;
(b) every printed value lies within 4 of its sigmas of the independent check (the
    check's own uncertainty, where it has one, added in quadrature);
(c) the two methods agree within their joint sigma (both estimate from the same samples,
    so their difference has far less spread than either);
(d) the replay produces a result: an attitude, a status that is not a failure.

Sites. BROAD: Berlin, 52.5 N 13.4 E 40 m (the dataset's lab). PX4 SITL: PX4's default
SITL home (zurich-sitl of config/sites.toml). PX4 bench and x-io: not given. Their
MEMS gyros cannot see Earth rate (bias sigma hundreds of times it), so the latitude
sets only gravity (+-0.26 % from equator to pole) and the Earth rate subtracted from a
gyro bias (15 deg/h at most); the assumed sites (Zurich 47.4 N 8.5 E 400 m for the PX4
bench, as tests/drivers/test_replay_real.py; Bristol 51.45 N 2.59 W 50 m for x-io, the
company's seat) are given to the product and to the check alike, so the comparison is
conditional on them, and the check's WMM field and declination are those of that site.

Rest spans (s from the first sample), from the data's README and verified by
:func:`test_rest_spans_are_quiet` (every 1-s block's gyro spread within 2 times the
recording's quietest, the block-mean specific force turned by under 0.2 deg):

- PX4 bench: handled until 6.5 s, then rest to the end: 7.5-68.9.
- PX4 SITL: rests disarmed, armed at 14.9 s: 0-14.5.
- BROAD 02: rest to 39 s, then slow rotation: 0-38.5.
- BROAD 28: rest to about 35 s (a tap at 35 s, motion from 37 s): 0-34.5.
- x-io: rests 0-12.5 s, moves, rests from 95 s; a tap 100-102.5 s turns it 0.2 deg and a
  small motion 115-118.5 s another 0.1 deg in pitch; a magnet near it from 100 to 119 s
  (field 37.9 uT and a heading 150 deg off while the gyros saw no turn). The product
  aligns over the last rest (from 102.5 s): level and heading from 119-135.4, biases
  and floors from 104-114.5 and 119-135.4 (one orientation within 0.1 deg).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from aligner.configfiles import load_sensor_profile
from aligner.earth import Site
from aligner.service.replay import ReplayOptions, replay
from shared_data import shared_data

from . import _independent as ind

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
DATA = shared_data()
N_SIGMA = 4.0

RECORDINGS = {
    "px4-bench": dict(file="px4-bench-sample.ulg", site=(47.4, 8.5, 400.0), rest=(7.5, 68.9)),
    "px4-sitl": dict(file="px4-sitl-takeoff.ulg", site=(47.397742, 8.545594, 488.0), rest=(0.0, 14.5)),
    "broad-02": dict(file="broad-02-slow-rotation.mat", site=(52.5, 13.4, 40.0), rest=(0.0, 38.5)),
    "broad-28": dict(file="broad-28-stationary-magnet.mat", site=(52.5, 13.4, 40.0), rest=(0.0, 34.5)),
    "xio": dict(file="xio-fusion-sensor-data.csv", site=(51.45, -2.59, 50.0), rest=(119.0, 135.4),
                bias_spans=[(104.0, 114.5), (119.0, 135.4)]),
}
#: option sets: the CLI's defaults everywhere; PX4 SITL's 14.9 s of rest before arming is
#: shorter than the default 30-s coarse window, so it also runs with a 10-s one
OPTIONS = {"default": ReplayOptions()}
EXTRA_OPTIONS = {"px4-sitl": {"coarse10": ReplayOptions(coarse_s=10.0)}}
METHODS = ("proposed", "conventional")


def _path(name) -> Path:
    p = DATA / RECORDINGS[name]["file"]
    assert p.exists(), f"{p} is missing: the shared recordings must sit beside the repository"
    return p


@lru_cache(maxsize=None)
def recording(name):
    return ind.load(_path(name))


def default_profile() -> str:
    return tomllib.loads((ROOT / "config" / "default.toml").read_text())["alignment"]["sensor"]


@lru_cache(maxsize=None)
def noise_of(name):
    """Measured white noise of the rest, per axis: (ARW deg/sqrt(h), VRW micro-g/sqrt(Hz))."""
    r = RECORDINGS[name]
    c = ind.check(recording(name), r["rest"], r["site"], r.get("bias_spans"))
    return c["arw_deg_rth"], c["vrw_ug_rthz"]


@lru_cache(maxsize=None)
def fitting_profile(name) -> str:
    """The sensor profile whose white noise is nearest the measured, in the sum over the
    six axes of |log(measured / profile)| (ARW and VRW weigh alike)."""
    arw, vrw = noise_of(name)
    best = None
    for p in sorted((ROOT / "config" / "sensors").glob("*.toml")):
        prof = tomllib.loads(p.read_text())
        d = float(np.sum(np.abs(np.log(arw / prof["gyro"]["arw_deg_rth"])))
                  + np.sum(np.abs(np.log(vrw / prof["accel"]["vrw_ug_rthz"]))))
        if best is None or d < best[0]:
            best = (d, prof["name"])
    return best[1]


def runs():
    """(recording, method, profile, option set) of the matrix, each once."""
    out = []
    for name in RECORDINGS:
        profiles = list(dict.fromkeys([default_profile(), fitting_profile(name)]))
        opts = {**OPTIONS, **EXTRA_OPTIONS.get(name, {})}
        for prof in profiles:
            for o in opts:
                for m in METHODS:
                    out.append((name, m, prof, o))
    return out


@lru_cache(maxsize=None)
def product(name, method, profile, opt):
    r = RECORDINGS[name]
    opts = {**OPTIONS, **EXTRA_OPTIONS.get(name, {})}[opt]
    return replay(_path(name), Site(*r["site"]), load_sensor_profile(profile), replace(opts, method=method))


@lru_cache(maxsize=None)
def reference(name, aligned_s):
    """The independent check over the rest span, ended where the product's alignment
    ended (it saw no sample after that)."""
    r = RECORDINGS[name]
    t0, t1 = r["rest"]
    if aligned_s is not None:
        t1 = min(t1, aligned_s)
    spans = [(a, min(b, t1)) for a, b in r.get("bias_spans", [(t0, t1)]) if a < t1]
    return ind.check(recording(name), (t0, t1), r["site"], spans)


def quantities(doc, chk):
    """Every printed quantity with its sigma, floor and independent check:
    ``[(label, value, sigma, floor or None, [(check name, value, check sigma)])]``."""
    out = []
    att = doc.get("attitude")
    if att:
        s = att["sigma_deg"]
        lf = chk["level_floor_deg"]
        for i, k in enumerate(("roll", "pitch")):
            refs = [("accel-level", chk[f"{k}_deg"], 0.0)]
            if f"truth_{k}_deg" in chk:
                refs.append(("optical", chk[f"truth_{k}_deg"], chk["truth_spread_deg"]))
            if f"px4_{k}_deg" in chk:
                refs.append(("px4", chk[f"px4_{k}_deg"], 0.0))
            out.append((f"{k}_deg", att[f"{k}_deg"], s[i], float(lf[i]), refs))
        if att.get("heading_source") not in (None, "none") and att.get("yaw_deg") is not None:
            refs = [("magnetic", chk["yaw_deg"], chk["yaw_sigma_deg"])] if "yaw_deg" in chk else []
            out.append(("yaw_deg", att["yaw_deg"], s[2], None, refs))
    for blk, unit, floor, val, csig in (("accel_bias", "ug", "accel_floor_ug", "accel_bias_ug", "accel_check_sigma_ug"),
                                        ("gyro_bias", "dph", "gyro_floor_dph", "gyro_bias_dph", "gyro_check_sigma_dph")):
        b = doc.get(blk)
        if not b:
            continue
        for i, ax in enumerate("xyz"):
            v, sg = b[f"value_{unit}"][i], b[f"sigma_{unit}"][i]
            if sg is None:
                continue
            refs = [("mean", float(chk[val][i]), float(chk[csig][i]))] if v is not None else []
            out.append((f"{blk}_{ax}_{unit}", v, sg, float(chk[floor][i]), refs))
    return out


def _wrap(d, label):
    return (d + 180.0) % 360.0 - 180.0 if label == "yaw_deg" else d


def evaluate(name, method, profile, opt):
    doc = product(name, method, profile, opt)
    chk = reference(name, (doc.get("input") or {}).get("aligned_s"))
    return doc, chk, quantities(doc, chk)


CASES = runs()
IDS = ["-".join(c) for c in CASES]


@pytest.mark.parametrize("name", list(RECORDINGS))
def test_rest_spans_are_quiet(name):
    r = RECORDINGS[name]
    for span in [r["rest"]] + r.get("bias_spans", []):
        ratio, turn = ind.quiet(recording(name), span)
        assert ratio <= 2.0 and turn < 0.2, (span, ratio, turn)


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_result_is_produced(case):
    doc = product(*case)
    assert doc["status"] not in ("failed", "bad_input", "no_data"), doc["message"]
    assert doc["attitude"] is not None, (doc["status"], doc["message"])


def _check_rest_s(name, aligned_s):
    """Seconds of the spans the check's bias floors are taken over."""
    r = RECORDINGS[name]
    t0, t1 = r["rest"]
    if aligned_s is not None:
        t1 = min(t1, aligned_s)
    return sum(max(0.0, min(b, t1) - a) for a, b in r.get("bias_spans", [(t0, t1)]))


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_no_sigma_below_the_data_floor(case):
    doc, _, q = evaluate(*case)
    assert q, f"nothing printed to hold against the floor ({doc['status']}: {doc['message']})"
    inp = doc.get("input") or {}
    used, end = inp.get("rest_s"), inp.get("aligned_s")
    if used and end and used > 1.05 * _check_rest_s(case[0], end):
        # the product used more rest than the check's spans (x-io: its own rest window
        # holds knocks the check leaves out): the floor of what it used is the check's
        # statistic over that span, the last `rest_s` of its data
        span = (end - used, end)
        q = quantities(doc, ind.check(recording(case[0]), span, RECORDINGS[case[0]]["site"], [span]))
    # the product makes the same statistic from its 0.2-s interval sums, with blocks whose
    # edges fall elsewhere, and takes a longer block only where its spread is larger beyond
    # its own uncertainty; a spread of nb block means is itself uncertain by
    # 1/sqrt(2 (nb - 1)) (nb of the 2-s blocks the check's longest usable length leaves,
    # at least 10), so a floor is "below" only beyond twice that
    span_s = used if used else _check_rest_s(case[0], end)
    tol = 2.0 / math.sqrt(2.0 * (max(10, int(span_s / 2.0)) - 1))
    low = [(lab, sg, fl) for lab, _, sg, fl, _ in q if fl is not None and not sg >= (1.0 - tol) * fl]
    assert not low, "sigma below the data's floor (label, sigma, floor): " + repr(low)


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_values_within_4_sigma_of_the_checks(case):
    doc, _, q = evaluate(*case)
    assert q, f"nothing printed to hold against the checks ({doc['status']}: {doc['message']})"
    bad = []
    for lab, v, sg, _, refs in q:
        for ref, c, cs in refs:
            d = _wrap(v - c, lab)
            if not abs(d) <= N_SIGMA * math.hypot(sg, cs):
                bad.append((lab, ref, round(v, 4), round(c, 4), round(d / math.hypot(sg, cs), 1)))
    assert not bad, "printed values beyond 4 sigma of the check (label, check, value, check value, z): " + repr(bad)


PAIRS = sorted({(n, p, o) for n, _, p, o in CASES})


@pytest.mark.parametrize("pair", PAIRS, ids=["-".join(p) for p in PAIRS])
def test_methods_agree_within_joint_sigma(pair):
    n, p, o = pair
    qa = {lab: (v, sg) for lab, v, sg, _, _ in evaluate(n, "proposed", p, o)[2] if v is not None}
    qb = {lab: (v, sg) for lab, v, sg, _, _ in evaluate(n, "conventional", p, o)[2] if v is not None}
    assert qa and qb, "a method printed nothing to compare"
    bad = []
    for lab in sorted(set(qa) & set(qb)):
        (a, sa), (b, sb) = qa[lab], qb[lab]
        if not abs(_wrap(a - b, lab)) <= math.hypot(sa, sb):
            bad.append((lab, round(a, 4), round(b, 4), round(_wrap(a - b, lab) / math.hypot(sa, sb), 2)))
    assert not bad, "methods disagree beyond their joint sigma (label, proposed, conventional, d/joint): " + repr(bad)
