"""The joint NEES of the attitude as it leaves the product: the result document's
``attitude`` block (``sigma_deg`` and ``correlation``, the covariance the vehicle also
gets in ATTITUDE_QUATERNION_COV), against the truth, over seeds.

Each run is :func:`sim.accuracy.accuracy_run`'s (biases, a reference's and a compass's
errors drawn per seed; streamed in 1-s batches), then the session's consistency test
(:func:`aligner.service.consistency.consistency`, which may widen every sigma) and
:func:`aligner.service.result.result_document`, read back from its JSON. The error is
the published roll, pitch and yaw less the true ones (the yaw wrapped): to first order
``J eps`` with ``eps`` the small-angle error of method.md (``C^ = (I - [eps x]) C``) and
``J`` the Euler angles' Jacobian, which is how the report makes their covariance. The
2x2 level block without a heading, the 3x3 with one.

Beside it, on a swaying base, the joint NEES of the level and the vertical accelerometer
bias from the report's covariance (not published: the cross term is the report's own).

    python -m aligner.service.bench.published_nees --scenarios sway,engine --seeds 50
"""

from __future__ import annotations

import argparse
import json
import math
import warnings

import numpy as np

from sim.accuracy import aiding_for, declination_error_for, nees_interval, reference_error_for
from sim.scenario import load_scenario, simulate

from ...attitude import attitude_error, euler_to_dcm
from ...earth import Site
from ...fine import AlignConfig, Aligner
from ...observability import euler_jacobian
from ...record import AlignmentRecord, Status

SCENARIOS = ("sway", "engine", "self-tactical", "mems", "two-position", "paper")
METHODS = ("proposed", "conventional")


def published_run(name: str, method: str, seed: int) -> dict:
    """One scenario, method and seed: the published attitude's error (rad, roll, pitch,
    yaw), its published covariance, their NEES (``k`` dof) and z^2 per angle, and the
    level and vertical accelerometer bias error and covariance of the report."""
    from ..consistency import consistency
    from ..result import result_document

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = simulate(load_scenario(name), seed, randomize_biases=True)
        sc, tr, imu = r.scenario, r.truth, r.imu
        s = tr.site.as_dict()
        site = Site(s["lat_deg"], s["lon_deg"], s["alt_m"], gravity_m_s2=s["gravity_m_s2"])
        al = Aligner(site, sc.sensor_model(), AlignConfig(method=method),
                     aiding_for(sc, tr, reference_error=reference_error_for(sc, seed),
                                declination_error=declination_error_for(sc, seed)))
        step = max(1, int(round(sc.rate_hz)))
        for i0 in range(0, len(imu), step):
            al.feed(imu[i0:i0 + step])
        est, _, _ = consistency(al.finalize(), al)
    doc = json.loads(json.dumps(result_document(AlignmentRecord(status=Status.ALIGNED, message="", method=method,
                                                                estimate=est))))
    att = doc["attitude"]
    k = 3 if att["yaw_deg"] is not None else 2
    pub = np.deg2rad([att["roll_deg"], att["pitch_deg"], att["yaw_deg"] if k == 3 else 0.0])
    de = pub - np.asarray(tr.euler_rad[-1], dtype=float)
    de[2] = (de[2] + math.pi) % (2 * math.pi) - math.pi
    sig = np.deg2rad([float(x) for x in att["sigma_deg"][:k]])
    rho = np.array([[float(x) for x in row[:k]] for row in att["correlation"][:k]])
    S = rho * np.outer(sig, sig)
    # the report's own level and vertical accelerometer bias (eps N, E and b^_az - b_az)
    idx = [0, 1, 5]
    az = est.accel_bias[2]
    e3 = np.concatenate([attitude_error(est.C_b_n, tr.C_b_n[-1])[:2],
                         [0.0 if az.value is None else az.value - tr.accel_bias[-1][2]]])
    P3 = np.asarray(est.P)[np.ix_(idx, idx)]
    # the small-angle error through the Jacobian, as a check of the Euler difference
    C_pub = euler_to_dcm(*(pub if k == 3 else [pub[0], pub[1], tr.euler_rad[-1][2]]))
    de_sa = euler_jacobian(C_pub) @ attitude_error(C_pub, tr.C_b_n[-1])
    return {"scenario": name, "method": method, "seed": seed, "k": k, "heading_source": att["heading_source"],
            "nees": float(de[:k] @ np.linalg.solve(S, de[:k])),
            "nees_small_angle": float(de_sa[:k] @ np.linalg.solve(S, de_sa[:k])),
            "z2": (de[:k] / sig).__pow__(2).tolist(),
            "level_accel_z_nees": float(e3 @ np.linalg.solve(P3, e3)) if az.observable else None,
            "level_accel_z_err": e3.tolist(), "level_accel_z_P": P3.tolist()}


def summary(runs: list) -> dict:
    """Mean NEES per dof over the runs of one scenario and method, its 95 % interval, and
    the mean z^2 per angle (and the level and vertical accelerometer's joint NEES)."""
    n, k = len(runs), runs[0]["k"]
    lo, hi = nees_interval(k * n, n) / k
    la = [r["level_accel_z_nees"] for r in runs if r["level_accel_z_nees"] is not None]
    la_iv = nees_interval(3 * len(la), len(la)) / 3 if la else None
    return {"seeds": n, "dof": k, "nees": float(np.mean([r["nees"] for r in runs]) / k),
            "interval": [float(lo), float(hi)], "z2": np.mean([r["z2"] for r in runs], axis=0).tolist(),
            "level_accel_z_nees": float(np.mean(la) / 3) if la else None,
            "level_accel_z_interval": None if la_iv is None else [float(x) for x in la_iv]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--jsonl", help="append every run here")
    a = ap.parse_args(argv)
    print("| scenario | method | seeds | joint NEES per dof (dof) | 95 % interval | z^2 roll, pitch, yaw "
          "| level + accel z NEES per dof (95 %) |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for name in a.scenarios.split(","):
        for method in a.methods.split(","):
            runs = []
            for seed in range(a.seeds):
                runs.append(published_run(name, method, seed))
                if a.jsonl:
                    with open(a.jsonl, "a") as f:
                        f.write(json.dumps(runs[-1]) + "\n")
            s = summary(runs)
            la = "-" if s["level_accel_z_nees"] is None else (
                f"{s['level_accel_z_nees']:.2f} ({s['level_accel_z_interval'][0]:.2f}-{s['level_accel_z_interval'][1]:.2f})")
            print(f"| {name} | {method} | {s['seeds']} | {s['nees']:.2f} ({s['dof']}) | {s['interval'][0]:.2f}-"
                  f"{s['interval'][1]:.2f} | {', '.join(f'{x:.2f}' for x in s['z2'])} | {la} |", flush=True)


if __name__ == "__main__":
    main()
