"""The statistics of the sections: the live latencies and CPU over the aligners of a run,
and the accuracy over seeds (RMS error over the limit, over the noise limit and over the
reported sigma; NEES and its chi-square interval; convergence; the heading's own test)."""

from __future__ import annotations

import math
import statistics

import numpy as np

from .plan import STATES


def live_summary(res, n, rate_hz, duration_s):
    lat = np.concatenate([p["latencies"] for p in res["per"]]) * 1e3
    sent = res["sender"]["sent_per_port"]
    rates = [p["rate_hz"] for p in res["per"] if p["rate_hz"]]
    return {
        "count": n,
        "rate_hz": float(np.mean(rates)) if rates else None,
        "requested_rate_hz": rate_hz,
        "duration_s": duration_s,
        "latency_ms_p50": float(np.percentile(lat, 50)) if len(lat) else None,
        "latency_ms_p99": float(np.percentile(lat, 99)) if len(lat) else None,
        "latency_ms_max": float(lat.max()) if len(lat) else None,
        "latency_samples": int(len(lat)),
        "cpu_percent": 100.0 * res["cpu_s"] / res["wall_s"],
        "cpu_percent_estimator": 100.0 * res["feed_cpu_s"] / res["wall_s"],
        "dropped": int(sum(p["dropped"] for p in res["per"])),
        "missing": int(sum(max(0, sent - p["arrived"]) for p in res["per"])),
        "sent": int(sent * n),
        "unfed": int(sum(p["unfed"] for p in res["per"])),
        "phase_at_end": sorted({p["phase"] for p in res["per"]}),
        "estimate_every_s": res["per"][0]["estimate_every_s"],
        "sender_max_late_ms": 1e3 * res["sender"]["max_late_s"],
    }


def summarize_accuracy(runs: list) -> dict:
    from sim.accuracy import nees_interval

    out = {}
    for r in runs:
        out.setdefault(r["scenario"], {}).setdefault(r["method"], []).append(r)
    doc = {}
    for name, by_m in out.items():
        doc[name] = {}
        for method, rs in by_m.items():
            rs = sorted(rs, key=lambda r: r["seed"])
            ratio, ratio_noise, ratio_sigma = {}, {}, {}
            for i, st in enumerate(STATES):
                for key, dst in (("limit", ratio), ("noise_limit", ratio_noise), ("sigma", ratio_sigma)):
                    pairs = [(r["err"][i], r[key][i]) for r in rs if r[key] is not None and r[key][i] is not None
                             and math.isfinite(r["err"][i]) and r[key][i] > 0]
                    if key == "sigma":
                        dst[st] = math.sqrt(np.mean([(e / sg) ** 2 for e, sg in pairs])) if pairs else None
                    else:
                        dst[st] = (math.sqrt(np.mean([e * e for e, _ in pairs]))
                                   / math.sqrt(np.mean([lm * lm for _, lm in pairs]))) if pairs else None
            zmax = [max((abs(e) / sg for e, sg in zip(r["err"], r["sigma"] or []) if math.isfinite(e) and sg > 0),
                        default=0.0) for r in rs]
            ns = [r for r in rs if r["nees"] is not None]
            nees = float(np.mean([r["nees"] for r in ns])) if ns else None
            dof = sum(r["dof"] for r in ns)
            lo, hi = nees_interval(dof, len(ns)) if ns else (None, None)
            conv = [r["converge_s"] for r in rs if r["converge_s"] is not None]
            he = [r["heading_err"] for r in rs if r["heading_err"] is not None]
            hs = [r["heading_sigma"] for r in rs if r["heading_sigma"] is not None]
            hz = [(r["heading_err"], r["heading_sigma"]) for r in rs
                  if r["heading_err"] is not None and r["heading_sigma"] and r["heading_sigma"] > 0]
            doc[name][method] = {
                "rms_over_limit": ratio,
                "rms_over_noise_limit": ratio_noise,
                "rms_over_sigma": ratio_sigma,
                "seeds_beyond_10_sigma": sum(z > 10 for z in zmax),
                "nees": nees,
                "nees_dof_per_seed": (dof / len(ns)) if ns else None,
                "nees_interval_95": [float(lo), float(hi)] if ns else None,
                "nees_inside": bool(lo <= nees <= hi) if ns else None,
                "converge_s": statistics.median(conv) if conv else None,
                "heading_source": statistics.mode(r["heading_source"] for r in rs),
                "heading_error_deg_rms": math.degrees(math.sqrt(np.mean(np.square(he)))) if he else None,
                "heading_sigma_deg_mean": math.degrees(float(np.mean(hs))) if hs else None,
                "heading_max_abs_z": max(abs(e) / s for e, s in hz) if hz else None,
                # the printed heading's own test (in one orientation it is not in ``nees``):
                # mean z^2 over the seeds that printed one, with its 95% chi-square interval
                "heading_nees": float(np.mean([(e / s) ** 2 for e, s in hz])) if hz else None,
                "heading_nees_interval_95": ([float(x) for x in nees_interval(len(hz), len(hz))]
                                             if hz else None),
                "heading_withheld": (sum(r["heading_err"] is None for r in rs)
                                     if any(r["heading_source"] == "gyrocompass" for r in rs) else 0),
                "seeds": len(rs),
                "duration_s": rs[0]["duration_s"],
                "rate_hz": rs[0]["rate_hz"],
                "_hist0": rs[0]["hist"],
                "_trace0": rs[0].get("trace"),  # seed 0: [t, err x9, sigma x9] per reading
                "_nees_per_seed": [(r["seed"], r["nees"], r["dof"]) for r in rs],
            }
    return doc
