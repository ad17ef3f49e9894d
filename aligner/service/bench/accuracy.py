"""The ``accuracy`` section: :func:`sim.accuracy.accuracy_run` over scenarios, both methods
and seeds (in worker processes on a full run), summarized per scenario and method."""

from __future__ import annotations

import time

from .plan import METHODS, Plan
from .stats import summarize_accuracy


def bench_accuracy(plan: Plan, say=print) -> dict:
    from sim.accuracy import accuracy_run
    from sim.scenario import scenario_names

    names = list(plan.scenarios or scenario_names())
    jobs = [(n, m, s) for n in names for m in METHODS for s in range(plan.seeds)]
    runs = []
    t0 = time.perf_counter()
    left = {n: len(METHODS) * plan.seeds for n in names}

    def done(r):
        runs.append(r)
        left[r["scenario"]] -= 1
        if left[r["scenario"]] == 0:
            s = summarize_accuracy([x for x in runs if x["scenario"] == r["scenario"]])[r["scenario"]]
            parts = []
            for m in METHODS:
                v = s[m]
                worst = max((x for x in v["rms_over_limit"].values() if x is not None), default=None)
                parts.append(f"{m}: worst rms/limit {worst if worst is None else round(worst, 2)}, NEES "
                             f"{v['nees'] if v['nees'] is None else round(v['nees'], 2)} (95% "
                             f"{[round(float(x), 2) for x in v['nees_interval_95']] if v['nees_interval_95'] else None}), "
                             f"converged {v['converge_s']} s")
            say(f"accuracy {r['scenario']} ({plan.seeds} seeds, {time.perf_counter() - t0:.0f} s): " + "; ".join(parts))

    if plan.workers > 1:
        import concurrent.futures
        import multiprocessing

        with concurrent.futures.ProcessPoolExecutor(plan.workers, mp_context=multiprocessing.get_context("spawn")) as ex:
            futs = [ex.submit(accuracy_run, n, m, s, plan.accuracy_duration_s, 5.0, s == 0) for n, m, s in jobs]
            for f in concurrent.futures.as_completed(futs):
                done(f.result())
    else:
        for n, m, s in jobs:
            done(accuracy_run(n, m, s, plan.accuracy_duration_s, 5.0, s == 0))
    doc = summarize_accuracy(runs)
    return {k: doc[k] for k in names}
