"""The output: the JSON's rounding, the table against the targets, the console tables and
the Markdown report with its plots."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .plan import METHODS, STATES, TARGETS


def _r(x, nd=4):
    """JSON-able, rounded, None for NaN/inf."""
    if x is None:
        return None
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    x = float(x)
    if not math.isfinite(x):
        return None
    if x == 0:
        return 0.0
    return round(x, max(nd, nd - int(math.floor(math.log10(abs(x)))) - 1) if abs(x) < 1 else nd)


def clean(o):
    if isinstance(o, dict):
        return {str(k): clean(v) for k, v in o.items() if not str(k).startswith("_")}
    if isinstance(o, (list, tuple)):
        return [clean(v) for v in o]
    if isinstance(o, (float, np.floating, np.integer, np.bool_)):
        return _r(o, 6) if isinstance(o, (float, np.floating)) else _r(o)
    return o


def fmt(x, spec=",.0f", none="-"):
    return none if x is None else format(x, spec)


def targets_rows(doc) -> list:
    """(what, measured, target, met) rows."""
    rows = []
    c, rp, lv, mm = doc.get("core"), doc.get("replay"), doc.get("live"), doc.get("memory")
    if c:
        for m, key in (("proposed", "core_proposed_samples_per_s"), ("conventional", "core_conventional_samples_per_s")):
            v = c[m]["samples_per_s"]
            rows.append((f"core {m}, samples/s (1 kHz, filter {c[m]['filter_rate_hz']:g} Hz)", fmt(v), f">= {TARGETS[key]:,}",
                         v >= TARGETS[key]))
    if rp:
        v = rp["replay_over_decode"]
        rows.append(("replay / pymavlink parse_buffer decode", f"{v:.0%} ({fmt(rp['msgs_per_s'])} vs "
                     f"{fmt(rp['decode_only_msgs_per_s'])} msgs/s)", ">= 80%", v >= TARGETS["replay_over_decode"]))
    if lv:
        p99 = lv["latency_ms_p99"]
        rows.append(("live 1 kHz latency p99, ms", fmt(p99, ".2f"), "<= 2", p99 is not None and p99 <= 2.0))
        rows.append(("live 1 kHz CPU, % of a core", fmt(lv["cpu_percent"], ".1f"), "<= 5", lv["cpu_percent"] <= 5.0))
        fl = lv.get("floor")
        if fl and fl.get("cpu_percent") is not None:
            # not a target: what the latency target costs at the least (met only if it is under the CPU's)
            rows.append(("  floor: a bare reader at 1 kHz, p99 ms; CPU %",
                         f"{fmt(fl['latency_ms_p99'], '.2f')}; {fl['cpu_percent']:.1f} "
                         f"({fmt(fl['cpu_percent_unstamped'], '.1f')} unstamped, "
                         f"{fmt(fl['cpu_percent_rounds'], '.1f')} in {1e3 * fl['round_s']:g}-ms rounds)",
                         "(what p99 <= 2 costs)", None))
        vh = lv["vehicles"]
        full = vh["count"] >= TARGETS["vehicles"] and vh["requested_rate_hz"] >= TARGETS["vehicles_rate_hz"]
        rows.append((f"{vh['count']} vehicles x {vh['requested_rate_hz']:g} Hz, drops (+ missing)",
                     f"{vh['dropped']} (+{vh['missing']})", "0 at 10 x 400 Hz",
                     (vh["dropped"] + vh["missing"] == 0) if full else None))
    if mm:
        g = mm["rss_mb_growth"]
        rows.append((f"memory growth over {mm['emulated_hours']:.2f} emulated h at {mm['speed']:g}x, MB",
                     fmt(g, "+.1f"), "within 5 MB over 1 h", (abs(g) <= 5.0) if mm["emulated_hours"] >= 0.99 else None))
    nz = doc.get("noise")
    if nz:
        for name, r in nz["formats"].items():
            # not a target: what holding the samples costs (the file's readers keep them all)
            rows.append((f"aligner noise, {name}, {nz['duration_s'] / 3600:.2f} h at {nz['imu_rate_hz']:g} Hz: s; "
                         "peak RSS MB", f"{r['wall_s']:.1f}; {r['peak_rss_mb']:.0f}", "(measured)", None if r["rc"] == 0
                         else False))
    sk = doc.get("soak")
    if sk:
        bad = [k for k, v in sk["checks"].items() if not v]
        rows.append((f"soak {sk['emulated_s'] / 3600:.2f} h at {sk['speed']:g}x with faults: results; RSS growth, MB",
                     f"{sk['results']}/{sk['results_expected']}; {fmt(sk['rss_mb_growth'], '+.1f')}",
                     "all; every fault counted; within 5 MB", not bad if sk["emulated_s"] >= 3599 else None))
    acc = doc.get("accuracy") or {}
    for name, by_m in acc.items():
        for m, v in by_m.items():
            vals = [x for x in v["rms_over_limit"].values() if x is not None]
            worst = max(vals) if vals else None
            ok_nees = v["nees_inside"]
            rows.append((f"accuracy {name} {m}: worst rms/limit; NEES", f"{fmt(worst, '.2f')}; {fmt(v['nees'], '.2f')}",
                         "<= 1.2; inside 95%", (worst is None or worst <= 1.2) and ok_nees is not False))
    return rows


def print_tables(doc, con):
    from rich.table import Table

    t = Table(title=f"aligner bench ({doc['plan']}) on {doc['machine']['cpu']}, {doc['machine']['cores']} cores")
    for col in ("measured", "value", "target", "met"):
        t.add_column(col, justify="left" if col == "measured" else "right")
    for what, val, tgt, ok in targets_rows(doc):
        t.add_row(what, val, tgt, "-" if ok is None else ("[green]yes[/]" if ok else "[red]no[/]"))
    con.print(t)
    acc = doc.get("accuracy") or {}
    if acc:
        a = Table(title="accuracy: RMS error / method.md section 9 limit per state; NEES (95% interval); converge_s")
        a.add_column("scenario / method")
        for st in STATES:
            a.add_column(st, justify="right")
        a.add_column("NEES", justify="right")
        a.add_column("conv. s", justify="right")
        for name, by_m in acc.items():
            for m, v in by_m.items():
                iv = v["nees_interval_95"]
                a.add_row(f"{name} / {m}", *[fmt(v["rms_over_limit"][s], ".2f") for s in STATES],
                          "-" if v["nees"] is None else f"{v['nees']:.2f} [{iv[0]:.1f}, {iv[1]:.1f}]",
                          fmt(v["converge_s"], ".0f"))
        con.print(a)


def write_report(doc: dict, out_dir) -> Path:
    """A Markdown report (PNG plots when matplotlib is importable)."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    m = doc["machine"]
    L = [f"# aligner bench ({doc['plan']})", "",
         f"{doc['created']}; {m['cpu']}, {m['cores']} cores; Python {m['python']}, numpy {m['numpy']}, "
         f"pymavlink {m['pymavlink']}; aligner {m['aligner']}. Command: `{doc['command']}`; {doc['elapsed_s']:.0f} s.", "",
         "## Against the targets of issue 6", "", "| measured | value | target | met |", "|---|---:|---:|:---:|"]
    for what, val, tgt, ok in targets_rows(doc):
        L.append(f"| {what} | {val} | {tgt} | {'-' if ok is None else ('yes' if ok else '**no**')} |")
    c = doc.get("core")
    if c:
        L += ["", "## Throughput", "", f"Core: {c['feed']}, scenario {c['scenario']} at 1 kHz, filter at "
              f"{c[METHODS[0]]['filter_rate_hz']:g} Hz.", "",
              "| method | samples/s (1-s batches) | samples/s (one call) | samples/s, 10 Hz filter | samples | CPU/wall |",
              "|---|---:|---:|---:|---:|---:|"]
        for mth in METHODS:
            v = c[mth]
            L.append(f"| {mth} | {v['samples_per_s']:,.0f} | {v['samples_per_s_one_call']:,.0f} | "
                     f"{fmt(v.get('samples_per_s_filter_10hz'))} | {v['samples']} | {fmt(v['cpu_per_wall'], '.2f')} |")
    rp = doc.get("replay")
    if rp:
        L += ["", f"Replay of a {rp['file']['duration_s']:g}-s 1-kHz HIGHRES_IMU tlog ({rp['file']['messages']} messages): "
              f"end to end {rp['msgs_per_s']:,.0f} msgs/s; pymavlink `parse_buffer` {rp['decode_only_msgs_per_s']:,.0f}/s; "
              f"`mavutil` `recv_match` {rp['decode_recv_match_msgs_per_s']:,.0f}/s; result status {rp['status']}."]
    lv = doc.get("live")
    if lv:
        vh = lv["vehicles"]
        L += ["", "## Live", "", lv["method"] + ".", "",
              "| run | rate Hz | p50 ms | p99 ms | CPU % | dropped | missing |", "|---|---:|---:|---:|---:|---:|---:|",
              f"| 1 x 1000 Hz, {lv['duration_s']:g} s | {fmt(lv['rate_hz'], '.1f')} | {fmt(lv['latency_ms_p50'], '.2f')} | "
              f"{fmt(lv['latency_ms_p99'], '.2f')} | {lv['cpu_percent']:.1f} | {lv['dropped']} | {lv['missing']} |",
              f"| {vh['count']} x {vh['requested_rate_hz']:g} Hz, {vh['duration_s']:g} s | {fmt(vh['rate_hz'], '.1f')} | "
              f"{fmt(vh['latency_ms_p50'], '.2f')} | {fmt(vh['latency_ms_p99'], '.2f')} | {vh['cpu_percent']:.1f} | "
              f"{vh['dropped']} | {vh['missing']} |"]
        for name, v in (lv.get("variants") or {}).items():
            L.append(f"| variant {name}, 1 x 1000 Hz, {v['duration_s']:g} s | | {fmt(v['latency_ms_p50'], '.2f')} | "
                     f"{fmt(v['latency_ms_p99'], '.2f')} | {v['cpu_percent']:.1f} | {v['dropped']} | {v['missing']} |")
        L += ["", f"Of the CPU, {lv['cpu_percent_estimator']:.1f}% of a core is spent inside `Session.feed` (the estimator "
              "thread) at 1 kHz; the rest is the event loop (datagrams, parsing, decoding, publishing).",
              f"The service hands samples to the estimator every {lv['estimate_every_s']:g} s "
              "(`RunOptions.estimate_every_s`), which bounds the latency from below."]
        fl = lv.get("floor")
        if fl:
            L += ["", f"The floor: {fl['method']}. Over {fl['duration_s']:g} s it read {fl['read']} datagrams at "
                  f"p50 {fmt(fl['latency_ms_p50'], '.3f')} ms, p99 {fmt(fl['latency_ms_p99'], '.3f')} ms, for "
                  f"{fmt(fl['cpu_percent'], '.1f')}% of a core ({fmt(fl['cpu_percent_unstamped'], '.1f')}% with "
                  f"plain reads, which cannot tell the latency; {fmt(fl['cpu_percent_rounds'], '.1f')}% reading what "
                  f"gathered every {1e3 * fl['round_s']:g} ms, the longest round that could still meet the latency "
                  "target). A service that meets the 2-ms target wakes at least that often, so this is what it spends "
                  "before decoding a message or using a sample; the CPU target is 5%."]
    mm = doc.get("memory")
    if mm:
        L += ["", "## Memory", "", mm["run"] + ".", "",
              f"RSS {mm['rss_mb_start']:.1f} MB at {mm['start_at_vehicle_s']:.0f} vehicle s, {mm['rss_mb_end']:.1f} MB at "
              f"{mm['emulated_s']:.0f} vehicle s ({mm['emulated_hours']:.3f} h; growth {mm['rss_mb_growth']:+.1f} MB, "
              f"peak {mm['rss_mb_max']:.1f} MB, {mm['dropped']} dropped). The estimator was at most "
              f"{fmt(mm['max_lag_s'], '.1f')} vehicle s behind what had arrived (a backlog waits in memory); "
              f"`Session.feed` took {fmt(mm['feed_cpu_ms_per_vehicle_s_first_tenth'], '.2f')} ms CPU per vehicle second "
              f"in the first tenth of the run and {fmt(mm['feed_cpu_ms_per_vehicle_s_last_tenth'], '.2f')} ms in the "
              "last."]
    nz = doc.get("noise")
    if nz:
        L += ["", "## aligner noise on a long log", "", nz["run"] + ".", "",
              "| format | file MB | wall s | peak RSS MB | MB per million samples | rest s |", "|---|---:|---:|---:|---:|---:|"]
        for name, r in nz["formats"].items():
            last = r["runs"][-1]
            L.append(f"| {name} | {r['file_mb']:.0f} | {r['wall_s']:.1f} | {r['peak_rss_mb']:.0f} | "
                     f"{fmt(r['peak_rss_mb_per_million_samples'], '.0f')} | {fmt(last.get('rest_s'), '.0f')} |")
    acc = doc.get("accuracy") or {}
    if acc:
        L += ["", "## Accuracy", "", doc.get("accuracy_note", ""), "",
              "| scenario | method | " + " | ".join(STATES) + " | NEES [95%] | conv. s | heading err deg (RMS) | "
              "sigma deg | max z | heading z^2 [95%] (withheld) |", "|---|---|" + "---:|" * (len(STATES) + 6)]
        for name, by_m in acc.items():
            for mth, v in by_m.items():
                iv = v["nees_interval_95"]
                nees = "-" if v["nees"] is None else f"{v['nees']:.2f} [{iv[0]:.2f}, {iv[1]:.2f}]"
                L.append(f"| {name} | {mth} | " + " | ".join(fmt(v["rms_over_limit"][s], ".2f") for s in STATES)
                         + f" | {nees} | {fmt(v['converge_s'], '.0f')} | {fmt(v['heading_error_deg_rms'], '.3f')} | "
                         f"{fmt(v['heading_sigma_deg_mean'], '.3f')} | {fmt(v['heading_max_abs_z'], '.2f')} | "
                         + ("-" if v.get("heading_nees") is None else
                            f"{v['heading_nees']:.2f} [{v['heading_nees_interval_95'][0]:.2f}, "
                            f"{v['heading_nees_interval_95'][1]:.2f}] ({v.get('heading_withheld', 0)})") + " |")
    if acc:
        for key, what in (("rms_over_noise_limit", "RMS error / the noise limit alone (section 9, no single-position term)"),
                          ("rms_over_sigma", "RMS of error / reported sigma (1 when the sigmas are honest)")):
            L += ["", f"{what}:", "", "| scenario | method | " + " | ".join(STATES) + " | seeds beyond 10 sigma |",
                  "|---|---|" + "---:|" * (len(STATES) + 1)]
            for name, by_m in acc.items():
                for mth, v in by_m.items():
                    L.append(f"| {name} | {mth} | " + " | ".join(fmt(v[key][s], ".2f") for s in STATES)
                             + f" | {v['seeds_beyond_10_sigma']} of {v['seeds']} |")
    pp = doc.get("paper")
    if pp:
        L += ["", "## The paper's Tables 2 and 3 beside ours (scenario `paper`, seed 0)", "",
              "| bias | truth | paper conv. (T2) | paper prop. (T3) | ours conventional | ours proposed |",
              "|---|---:|---:|---:|---:|---:|"]
        for key, unit, sig, nd in (("accel_bias_ug", "µg", "accel_sigma_ug", 1), ("gyro_bias_dph", "deg/h", "gyro_sigma_dph", 4)):
            for i, ax in enumerate("xyz"):
                ours = [f"{fmt(pp['ours'][mth][key][i], f'.{nd}f')} ± {fmt(pp['ours'][mth][sig][i], f'.{nd}f')}"
                        for mth in ("conventional", "proposed")]
                L.append(f"| {key.split('_')[0]} {ax} ({unit}) | {pp['truth'][key][i]:.{nd}f} | "
                         f"{pp['paper']['conventional'][key][i]:.{nd}f} | {pp['paper']['proposed'][key][i]:.{nd}f} | "
                         + " | ".join(ours) + " |")
    plots = _plots(doc, d)
    L += ["", "## Plots", ""]
    if plots is None:
        L.append("matplotlib is not installed (an optional extra): no plots; the tables above hold the figures.")
    else:
        plots, failed = plots
        L += [f"![{p.stem}]({p.name})" for p in plots] or ["(nothing to plot)"]
        if failed:
            L += ["", f"The plots after these stopped on an error (the figures are in the tables above): {failed}"]
    path = d / "bench.md"
    path.write_text("\n".join(L) + "\n")
    return path


def _plots(doc, d: Path):
    """The PNG plots: ``(paths, error)``, the error (a sentence, or None) of the plot that
    stopped them; None without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except Exception:
        return None
    out = []
    acc = doc.get("accuracy") or {}
    try:
        if acc:
            fig, ax = plt.subplots(figsize=(8, 5))
            for name, by_m in acc.items():
                for mth, v in by_m.items():
                    h = v.get("_hist0") or []
                    if h:
                        ax.semilogy([t for t, _ in h], [math.degrees(s) for _, s in h], label=f"{name} {mth}")
            ax.set_xlabel("s from the first sample (seed 0)")
            ax.set_ylabel("heading sigma, deg")
            ax.legend(fontsize=6)
            p = d / "heading_sigma.png"
            fig.savefig(p, dpi=100)
            plt.close(fig)
            out.append(p)
            fig, ax = plt.subplots(figsize=(8, 5))
            for name, by_m in acc.items():
                for mth, v in by_m.items():
                    pts = [(s, n / k) for s, n, k in v.get("_nees_per_seed") or [] if n is not None and k]
                    if pts:
                        ax.plot([s for s, _ in pts], [x for _, x in pts], ".", label=f"{name} {mth}")
            ax.axhline(1.0, color="k", lw=0.5)
            ax.set_xlabel("seed")
            ax.set_ylabel("NEES / dof")
            ax.legend(fontsize=6)
            p = d / "nees.png"
            fig.savefig(p, dpi=100)
            plt.close(fig)
            out.append(p)
            units = [("deg", math.degrees(1.0))] * 3 + [("micro-g", 1e6 / 9.80665)] * 3 + [("deg/h", math.degrees(3600.0))] * 3
            for name, by_m in acc.items():
                for mth, v in by_m.items():
                    tr = v.get("_trace0") or []
                    if not tr:
                        continue
                    fig, axes = plt.subplots(3, 3, figsize=(12, 8), sharex=True)
                    t = [r[0] for r in tr]
                    for i, st in enumerate(STATES):
                        ax = axes[i // 3][i % 3]
                        unit, f = units[i]
                        e = [np.nan if r[1 + i] is None else r[1 + i] * f for r in tr]
                        sg = [3 * r[10 + i] * f for r in tr]
                        ax.plot(t, e, lw=0.8, label="error")
                        ax.plot(t, sg, "k--", lw=0.6, label="+-3 sigma")
                        ax.plot(t, [-x for x in sg], "k--", lw=0.6)
                        late = [x for x in sg[len(sg) // 2:] if math.isfinite(x)]
                        lim = max(max((abs(x) for x in e if math.isfinite(x)), default=0.0), max(late, default=0.0))
                        if lim > 0:
                            ax.set_ylim(-1.3 * lim, 1.3 * lim)
                        ax.set_title(f"{st} ({unit})", fontsize=8)
                        ax.tick_params(labelsize=7)
                    axes[2][1].set_xlabel("s from the first sample (seed 0)")
                    axes[0][0].legend(fontsize=6)
                    fig.suptitle(f"{name}, {mth}: error and +-3 sigma (NaN: not reported, unobservable)", fontsize=9)
                    fig.tight_layout()
                    p = d / f"error_{name}_{mth}.png"
                    fig.savefig(p, dpi=90)
                    plt.close(fig)
                    out.append(p)
    except Exception as exc:  # noqa: BLE001 - a plot must not cost the report, and says why it is missing
        return out, f"{type(exc).__name__}: {exc}"
    return out, None
