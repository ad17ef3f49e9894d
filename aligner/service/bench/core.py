"""The ``core`` section: the estimation core alone, fed in 1-s batches, and its profile."""

from __future__ import annotations

import math
import time
import warnings
from pathlib import Path

from .host import cpu_s
from .inputs import scenario_1khz
from .plan import METHODS, Plan


def bench_core(plan: Plan, say=print) -> dict:
    from ...fine import AlignConfig, Aiding, align
    from sim.scenario import simulate

    sc = scenario_1khz(plan.core_s)
    r = simulate(sc, 0)
    n = len(r.imu)
    site, sensor, aid = r.truth.site, sc.sensor_model(), Aiding(zupt=True, position=True)
    out = {}
    rate = AlignConfig().filter_rate_hz  # the product's filter rate

    def timed(cfg, repeats):  # the best of the repeats, in 1-s batches
        best, cpu_ratio = math.inf, None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for _ in range(repeats):
                c0, t0 = cpu_s(), time.perf_counter()
                est = align(r.imu, site, sensor, cfg, aid, chunk_s=1.0)
                dt = time.perf_counter() - t0
                if dt < best:
                    best, cpu_ratio = dt, (cpu_s() - c0) / dt
        return best, cpu_ratio, est

    for method in METHODS:
        cfg = AlignConfig(method=method, filter_rate_hz=rate)
        best, cpu_ratio, est = timed(cfg, plan.core_repeats)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            align(r.imu, site, sensor, cfg, aid)
            whole = time.perf_counter() - t0
        out[method] = {"samples_per_s": n / best, "imu_rate_hz": sc.rate_hz, "filter_rate_hz": cfg.filter_rate_hz,
                       "samples": n, "seconds": best, "repeats": plan.core_repeats,
                       "samples_per_s_one_call": n / whole, "cpu_per_wall": cpu_ratio,
                       "heading_source": est.heading_source}
        if rate != 10.0:
            # the earlier default, for comparison with figures measured at it
            b10, _, _ = timed(AlignConfig(method=method, filter_rate_hz=10.0), plan.core_repeats)
            out[method]["samples_per_s_filter_10hz"] = n / b10
        if plan.profile:
            out[method]["profile"] = _profile(lambda: align(r.imu, site, sensor, cfg, aid, chunk_s=1.0))
        at10 = out[method].get("samples_per_s_filter_10hz")
        say(f"core {method}: {n / best:,.0f} samples/s ({n} samples at {sc.rate_hz:g} Hz, filter {rate:g} Hz, "
            f"1-s batches; {n / whole:,.0f}/s in one call" + (f"; {at10:,.0f}/s with a 10 Hz filter" if at10 else "") + ")")
    return {"scenario": "self-tactical", "feed": "aligner.fine.align(chunk_s=1.0), finalize included", **out}


def _profile(fn, top=10) -> dict:
    """cProfile of one call: the functions with the most own time, and the share of the
    filter steps (``Aligner._run``) and of the Kalman corrections."""
    import cProfile
    import pstats

    pr = cProfile.Profile()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pr.enable()
        fn()
        pr.disable()
    st = pstats.Stats(pr)
    total = st.total_tt
    rows = []
    cum = {}
    for (file, line, func), (cc, nc, tt, ct, _) in st.stats.items():
        name = f"{Path(file).name}:{line}({func})" if line else func
        rows.append((tt, ct, nc, name))
        cum[func] = max(cum.get(func, 0.0), ct)
    rows.sort(reverse=True)
    return {"total_s_profiled": total,
            "top_own_time": [{"function": nm, "calls": nc, "own_s": tt, "cum_s": ct, "own_share": tt / total}
                             for tt, ct, nc, nm in rows[:top]],
            "share_fine_filter_steps": cum.get("_run", 0.0) / total, "share_kalman_correct": cum.get("correct", 0.0) / total,
            "share_preintegrate": cum.get("preintegrate", 0.0) / total, "share_coarse": cum.get("_do_coarse", 0.0) / total}
