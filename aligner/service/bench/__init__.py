"""``aligner bench``: speed and accuracy, measured and saved.

Sections (each timed in this process, on this machine, in the same run):

``core``
    The estimation core alone: :func:`aligner.fine.align` fed in 1-s batches
    (``chunk_s=1``, as the live service feeds it), ``finalize`` included, on
    ``self-tactical`` simulated at 1 kHz with the filter at 10 Hz; the time of the align
    call only (not the simulation), best of a few repeats.
``replay``
    A HIGHRES_IMU tlog (:func:`sim.tlog.write_tlog`, 1 kHz) decoded by pymavlink alone
    (``MAVLink.parse_buffer`` over the file's frames in 64 KiB chunks, the faster of
    pymavlink's two paths; ``mavutil.mavlink_connection(...).recv_match`` is timed too,
    for reference) and aligned end to end by :func:`aligner.service.replay.replay`
    (``early_stop=False``), all messages of the file counted.
``live``
    A :class:`~aligner.service.live.LiveAligner` on ``udpin`` loopback fed HIGHRES_IMU at
    1 kHz, one datagram per message, by a sender in a subprocess (so the CPU of this
    process is the aligner's). Latency: from the link's arrival stamp of a datagram
    (``time.monotonic()`` as the link takes it in) to the return of the ``Session.feed`` call
    of the batch holding it, recorded from outside by :class:`~aligner.service.bench.timed_live.TimedLive`. The first
    second (the stream choice waits 0.5 s) is left out. ``vehicles``: several
    LiveAligners in this process at once, each on its own port, with their drops.
``memory``
    Resident size (``VmRSS``) of this process running a LiveAligner over the emulated
    vehicle (:mod:`sim.vehicle`, in a subprocess) faster than real time, filtering the
    whole stream (no early stop).
``noise``
    ``aligner noise`` (:mod:`aligner.service.noise_cmd`) in a fresh interpreter on a tlog
    and on a DataFlash log of a synthetic static hour at 1 kHz: wall time and the child's
    peak resident size.
``accuracy``
    Both methods on the scenarios of ``config/scenarios``, biases drawn from the sensor
    prior for each seed and a reference attitude's error from its stated sigma (so that
    NEES tests the filter, not the prior; gravity given as
    measured: tests/aligner/test_consistency.py), streamed in 1-s batches: the runs, limits,
    error draws and NEES of :mod:`sim.accuracy`, which the accuracy tests share.
    ``rms_over_limit`` per state = RMS error over seeds / RMS of the limit of method.md
    section 9: biases ``VRW/sqrt(T)``, ``ARW/sqrt(T)``; tilt ``VRW/(g sqrt(T))`` and,
    while the horizontal accelerometer biases are unobservable (one orientation),
    root-sum-square with the single-position error ``Da_h/g``; gyrocompass heading
    ``ARW/(W cos L sqrt(T))`` and, in one orientation, root-sum-square with
    ``Dg_E/(W cos L) - tan L Da_E/g`` (tests/aligner/_runs.py), and for the biases the
    same attitude error carried into the body axes (``-C^T [g x] eps``, ``C^T [w_ie x]
    eps``: what leaks into the flagged-observable axes at a tilt; a compass heading
    carries the tilt's share, a reference attitude its drawn error); ``T`` the
    scenario's duration; white noise with the quantization in (``LSB^2/12``); across a
    turn, the Cramer-Rao bound of eq. 23 over the true rest segments with the gyro noise
    through each motion (:func:`sim.accuracy.orientations_bound`); null where section 9 gives no
    limit (an unobservable bias, a magnetic or reference heading).
    ``rms_over_noise_limit``: the same against the noise terms alone; ``rms_over_sigma``: RMS of error / reported sigma per state; ``seeds_beyond_10_sigma``.
    ``nees``: mean over seeds of ``e^T P^-1 e`` over the states the report flags
    observable, with the 95% chi-square interval of that mean.
    ``converge_s``: median over seeds of the first time (from the first sample) the
    streamed heading sigma is within 2x of its final value (the end of the data when only
    the final second pass gets there).

``--quick`` is a smoke run of a few seconds (the test suite runs it; no timing is
asserted anywhere).

The package: this module is the command (:func:`add_parser`, :func:`cmd_bench`,
:func:`run_bench`); one module per section (``core``, ``replay``, ``live``, ``memory``,
``noise``, ``soak``, ``accuracy``, ``paper``); ``plan`` (the schema, the targets, the plans),
``host`` (the host's probes), ``inputs`` (the simulated data of the timed sections),
``timed_live`` (the recording LiveAligner), ``stats`` (the statistics), ``report`` (the
JSON's rounding, the tables, the Markdown report and plots). ``sender.py`` and
``floor.py`` are the live section's standard-library programs, run as scripts in their
own interpreters; ``published_nees`` (``python -m aligner.service.bench.published_nees``)
measures the joint NEES of the attitude as the result document publishes it
(docs/accuracy.md). The accuracy runs, limits, error draws and NEES are
:mod:`sim.accuracy`'s.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from .accuracy import bench_accuracy
from .core import bench_core
from .host import machine_info
from .live import bench_live
from .memory import bench_memory
from .noise import bench_noise
from .paper import bench_paper
from .plan import METHODS, SCHEMA, STATES, TARGETS, Plan, plan_for
from .replay import bench_replay
from .report import clean, print_tables, targets_rows, write_report
from .soak import bench_soak

__all__ = ["METHODS", "SCHEMA", "SECTIONS", "STATES", "TARGETS", "Plan", "add_parser", "cmd_bench", "machine_info",
           "main", "plan_for", "run_bench", "targets_rows", "write_report"]


def add_parser(subparsers):
    """Register ``aligner bench`` on an argparse subparsers object."""
    from ..exits import add_command

    p = add_command(
        subparsers, "bench", help="measure speed, memory and accuracy on this machine; JSON aligner.bench/1",
        description="Benchmark the core, replay, the live service, memory and accuracy (docs/speed.md, "
                    "docs/accuracy.md).",
        examples=["aligner bench --quick", "aligner bench --only core --json core.json",
                  "aligner bench --only accuracy --scenarios sway,engine --seeds 50 --report report/"])
    p.add_argument("--quick", action="store_true", help="a smoke run of a few seconds (the test suite runs it)")
    p.add_argument("--json", metavar="OUT", help="write the aligner.bench/1 JSON here")
    p.add_argument("--report", metavar="DIR", help="write a Markdown report (and PNG plots with matplotlib) here")
    p.add_argument("--seeds", type=int, metavar="N", help="seeds per scenario and method for the accuracy section "
                                                           "(default 20; --quick 2)")
    p.add_argument("--only", metavar="SECTIONS", help="comma-separated subset of " + ",".join(SECTIONS))
    p.add_argument("--scenarios", metavar="NAMES", help="comma-separated scenarios for the accuracy section (default: all "
                                                         "of config/scenarios; --quick self-tactical)")
    p.set_defaults(func=cmd_bench)
    return p


SECTIONS = ("core", "replay", "live", "memory", "noise", "soak", "accuracy", "paper")


def run_bench(quick=False, seeds=None, only=None, say=print, scenarios=None) -> dict:
    plan = plan_for(quick, seeds)
    if scenarios:
        plan = replace(plan, scenarios=tuple(scenarios))
    want = set(only or SECTIONS)
    t0 = time.perf_counter()
    doc = {"schema": SCHEMA, "plan": plan.name, "command": "aligner bench" + (" --quick" if quick else ""),
           "created": time.strftime("%Y-%m-%d %H:%M:%S %z"),
           "machine": machine_info(), "section_s": {}}

    def timed(name, fn, *a):
        # wall-clock seconds of each section (what a --quick run spends where)
        t = time.perf_counter()
        try:
            return fn(*a)
        finally:
            doc["section_s"][name] = round(time.perf_counter() - t, 2)

    say(f"machine: {doc['machine']['cpu']}, {doc['machine']['cores']} cores, Python {doc['machine']['python']}, "
        f"numpy {doc['machine']['numpy']}")
    with tempfile.TemporaryDirectory(prefix="aligner-bench-") as td:
        tmp = Path(td)
        if "core" in want:
            doc["core"] = timed("core", bench_core, plan, say)
        if "replay" in want:
            doc["replay"] = timed("replay", bench_replay, plan, tmp, say)
        if "live" in want:
            doc["live"] = timed("live", bench_live, plan, tmp, say)
    if "memory" in want:
        doc["memory"] = timed("memory", bench_memory, plan, say)
    if "noise" in want:
        with tempfile.TemporaryDirectory(prefix="aligner-noise-") as td:
            doc["noise"] = timed("noise", bench_noise, plan, Path(td), say)
    if "soak" in want:
        with tempfile.TemporaryDirectory(prefix="aligner-soak-") as td:
            doc["soak"] = timed("soak", bench_soak, plan, Path(td), say)
    if "accuracy" in want:
        doc["accuracy"] = timed("accuracy", bench_accuracy, plan, say)
        doc["accuracy_note"] = (
            f"{plan.seeds} seeds per scenario and method, biases drawn from the sensor prior per seed (and a "
            f"reference attitude's error from its own sigma), gravity as measured, {'durations cut to %g s' % plan.accuracy_duration_s if plan.accuracy_duration_s else 'full durations'}"
            "; rms_over_limit = RMS error / RMS of the method.md section 9 limit (null: no limit there); NEES = mean "
            "over seeds of e^T P^-1 e over the observable states; converge_s = median over seeds of the first time "
            "the heading sigma is within 2x of its final value")
    if "paper" in want and plan.paper:
        doc["paper"] = timed("paper", bench_paper, say)
    doc["elapsed_s"] = time.perf_counter() - t0
    return doc


def cmd_bench(args) -> int:
    from rich.console import Console

    con = Console(width=None if sys.stdout.isatty() else 150)
    only = [s.strip() for s in args.only.split(",") if s.strip()] if getattr(args, "only", None) else None
    if only and set(only) - set(SECTIONS):
        print(f"aligner bench: unknown section(s) {', '.join(sorted(set(only) - set(SECTIONS)))} "
              f"(known: {', '.join(SECTIONS)})", file=sys.stderr)
        return 4
    if getattr(args, "seeds", None) is not None and args.seeds < 1:
        print("aligner bench: --seeds must be at least 1", file=sys.stderr)
        return 4
    scenarios = None
    if getattr(args, "scenarios", None):
        from sim.scenario import scenario_names

        scenarios = [x.strip() for x in args.scenarios.split(",") if x.strip()]
        unknown = sorted(set(scenarios) - set(scenario_names()))
        if unknown or not scenarios:
            what = ", ".join(unknown) if unknown else repr(args.scenarios)
            print(f"aligner bench: unknown scenario(s) {what} (known: {', '.join(scenario_names())})", file=sys.stderr)
            return 4

    def say(msg):
        con.print(msg, markup=False, highlight=False)

    doc = run_bench(quick=args.quick, seeds=args.seeds, only=only, say=say, scenarios=scenarios)
    doc["command"] = "aligner bench" + (" --quick" if args.quick else "") + (f" --seeds {args.seeds}" if args.seeds else "") \
        + (f" --only {args.only}" if only else "") + (f" --scenarios {','.join(scenarios)}" if scenarios else "")
    print_tables(doc, con)
    if args.json:
        p = Path(args.json)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(clean(doc), indent=1) + "\n")
        con.print(f"wrote {args.json}")
    if args.report:
        con.print(f"wrote {write_report(doc, args.report)}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="aligner")
    sub = ap.add_subparsers(dest="command", required=True)
    add_parser(sub)
    args = ap.parse_args(["bench", *(sys.argv[1:] if argv is None else argv)])
    return cmd_bench(args)
