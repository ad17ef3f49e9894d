"""``aligner noise``: characterise an IMU from a long rest and write its sensor profile.

``aligner noise PATH | --connect URL [--duration S] [--out PROFILE.toml] [--plot FILE.png] [--json OUT]``

Input: every log the aligner reads (:func:`drivers.logs.read_log`: tlog, ULog, DataFlash,
BROAD ``.mat``, x-io CSV; :func:`aligner.service.noise_input.load_file`), or a live MAVLink
link for ``--duration`` seconds of the vehicle's clock (the link, the stream request and its
fallback are :class:`aligner.service.live.LiveAligner`'s; its observer records the samples
instead of aligning, and it sends nothing but its heartbeat and the stream request:
:func:`aligner.service.noise_live.record_live`).

Rest: the rest detector of the alignment (:class:`aligner.motion.RestDetector`, built
from ``--sensor``'s thresholds as :class:`aligner.fine.Aligner` builds it), fed in chunks
(:func:`aligner.service.noise_input.rest_mask`); a log's samples from the first arming on
and a BROAD trial's ``movement`` flags are left out too. What the detector calls rest goes
to :func:`aligner.noisestream.measure`, which pools the rest runs (docs/noise.md).

Output: tables of the angle and velocity random walk, bias instability and rate random
walk per axis with their intervals, the closest sensor profile, and optionally the JSON
document ``aligner.noise/1``, a log-log Allan plot with the fitted lines (matplotlib) and
a sensor profile TOML that ``--sensor FILE`` accepts: :mod:`aligner.service.noise_report`
makes them.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

from ..errors import BadInputError, NoDataError
from ..record import STATUS_EXIT
from .noise_input import Progress, load_file, measure_tlog, open_tlog, rest_mask
from .noise_report import loadable_profiles, noise_document, print_tables, profile_toml, write_plot

#: the profile whose rest detector finds the rest first (the aligner's default profile)
DEFAULT_SENSOR = "industrial-mems"
#: a progress bar is shown (on a terminal) from this many samples on: a few seconds of work
LONG_SAMPLES = 500_000
#: bytes of a telemetry log from which it is read a chunk at a time (held whole, a log
#: costs about 60 MB a million samples and is read about 3 times faster: docs/speed.md)
STREAM_BYTES = 100_000_000
#: s, the least rest to measure on (the detector calls its first window rest; the
#: Allan deviation needs a few octaves of taus)
MIN_REST_S = 10.0


# ----------------------------------------------------------------------------------------
# the command


def _write_text(path, text: str) -> None:
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    except OSError as exc:
        raise BadInputError(f"cannot write {p}: {exc.strerror}") from None


def _measure_rest(inp, detector, progress: Progress):
    """:func:`aligner.noisestream.measure` over what ``detector``'s rest detector calls rest (of a
    :class:`~aligner.service.noise_input.NoiseInput`; of a :class:`~aligner.service.noise_lanes.MeasuredInput`, its lane's measurement)."""
    from ..noisestream import measure
    from .noise_lanes import MeasuredInput

    live = isinstance(inp, MeasuredInput)
    if live:
        lane = inp.lanes[detector.name]
        rest_s = lane.rest_samples / inp.rate_hz
    else:
        progress.enable(len(inp.t) >= LONG_SAMPLES)
        rest = rest_mask(inp.t, inp.gyro, inp.accel, detector, progress.task(f"rest ({detector.name})", len(inp.t)),
                         inp.rate_hz)
        rest &= inp.usable
        rest_s = float(rest.sum()) / inp.rate_hz
    if rest_s < MIN_REST_S:
        raise NoDataError(f"{inp.source}: the rest detector found {rest_s:.1f} s of rest in {inp.duration_s:.1f} s of "
                          f"{inp.stream}, the measurement needs {MIN_REST_S:g} s (the vehicle moved, or was armed): "
                          "record it standing still")
    done = progress.task("Allan deviations and fits", None)
    try:
        m = lane.stream.result() if live else measure(inp.t, inp.gyro, inp.accel, rest)
    except NoDataError as exc:
        raise NoDataError(f"{inp.source}: {exc} ({rest_s:.1f} s called rest by the detector, in pieces too "
                          "short)") from None
    done()
    progress.enable(False)
    return m


def _is_tlog(path) -> bool:
    """A telemetry log, as :func:`drivers.logs.read_log` tells them (by content, then name)."""
    from drivers.logs import log_kind

    return log_kind(path) == "tlog"


def cmd_noise(args) -> int:
    """Measure the noise of an IMU at rest (module docstring)."""
    import json

    from ..configfiles import load_sensor_profile

    if (args.path is None) == (args.connect is None):
        raise BadInputError("give a log file or --connect URL (one of them)")
    if args.out and Path(args.out).suffix != ".toml":
        raise BadInputError(f"--out {args.out}: a sensor profile must end in .toml (--sensor FILE reads it as a path)")
    detector = load_sensor_profile(args.sensor or DEFAULT_SENSOR)
    profiles, bad = loadable_profiles()
    tlog = None
    with Progress(True) as progress, contextlib.ExitStack() as stack:
        if args.connect:
            from .noise_live import record_live  # (the live service's imports: only for a link)

            inp = record_live(args.connect, args.duration, detector, args.message, args.sysid or None,
                              args.imu_rate_hz, args.timeout_s, progress=progress,
                              candidates=profiles if args.sensor is None else None)
        else:
            # a long telemetry log is read a chunk at a time (what is held does not grow with it)
            big = Path(args.path).is_file() and Path(args.path).stat().st_size >= STREAM_BYTES
            tlog = open_tlog(args.path, args.message, args.sysid or None, progress) if big and _is_tlog(args.path) else None
            stack.callback(lambda: tlog is not None and tlog.close())
            inp = (measure_tlog(tlog, {detector.name: detector}, progress) if tlog is not None else
                   load_file(args.path, args.message, args.sysid or None, progress=progress))
        m = _measure_rest(inp, detector, progress)
        if args.sensor is None and profiles:
            # the rest detector's thresholds are a grade's: find the rest again with the
            # closest grade's when it is another one (a streamed log: read again with it)
            from ..noise import closest_profile
            from .noise_lanes import MeasuredInput

            prof, _ = closest_profile(m, list(profiles.values()))
            if prof.name != detector.name:
                detector = prof
                if isinstance(inp, MeasuredInput) and prof.name not in inp.lanes:
                    inp = measure_tlog(tlog, {prof.name: prof}, progress)
                m = _measure_rest(inp, detector, progress)
    doc = noise_document(m, inp, profiles)
    doc["rest"]["detector"] = detector.name
    doc["warnings"] += bad
    doc["profile_written"] = None
    if args.out:
        _write_text(args.out, profile_toml(m, doc, name=Path(args.out).stem) + "\n")
        doc["profile_written"] = str(args.out)
    if args.plot:
        write_plot(m, args.plot)
    if args.json:
        _write_text(args.json, json.dumps(doc, indent=2) + "\n")
    print_tables(doc)
    for what, p in (("sensor profile", args.out), ("JSON", args.json)):
        if p:
            print(f"wrote the {what} {p}")
    if args.plot and Path(args.plot).exists():
        print(f"wrote the Allan plot {args.plot}")
    return STATUS_EXIT["aligned"]


def add_parser(subparsers):
    """Register ``aligner noise`` on an argparse subparsers object."""
    from .exits import add_command

    p = add_command(
        subparsers, "noise", help="characterise an IMU from a long rest (Allan deviation) and write its sensor profile",
        description="Measure the angle and velocity random walk, bias instability and rate random walk of each axis "
                    "from the rest in a log or a live link (JSON aligner.noise/1; docs/noise.md).",
        examples=["aligner noise long-rest.ulg --out ~/.config/aligner/sensors/my-imu.toml --plot allan.png",
                  "aligner noise --connect /dev/ttyACM0,115200 --duration 1800 --json noise.json"])
    p.add_argument("path", nargs="?", help="a log: .tlog, .ulg, .bin, BROAD .mat, x-io .csv")
    p.add_argument("--connect", metavar="URL", help="a live link instead: udpin:HOST:PORT, tcp:HOST:PORT, DEVICE[,BAUD]")
    p.add_argument("--duration", type=float, default=600.0, metavar="S",
                   help="with --connect: seconds of the vehicle's clock to record (default 600)")
    p.add_argument("--out", metavar="PROFILE.toml", help="write a sensor profile (--sensor FILE accepts it)")
    p.add_argument("--plot", metavar="FILE.png", help="write the log-log Allan plot with the fitted lines (matplotlib)")
    p.add_argument("--json", metavar="OUT", help="write the figures (aligner.noise/1)")
    p.add_argument("--sensor", metavar="NAME|FILE", help=f"the profile whose rest detector decides what is rest (default: "
                                    f"{DEFAULT_SENSOR}, then the closest profile's)")
    from drivers.decode import INPUT_STREAMS

    p.add_argument("--message", choices=INPUT_STREAMS,
                   help="the IMU message or log stream to use (default: the best one present)")
    p.add_argument("--sysid", type=int, metavar="N", help="the vehicle's MAVLink system id (default: the first heard)")
    p.add_argument("--imu-rate-hz", type=float, default=100.0, metavar="HZ",
                   help="with --connect: IMU rate to ask for (default 100)")
    p.add_argument("--timeout-s", type=float, default=5.0, metavar="S",
                   help="with --connect: wall seconds without IMU data before giving up (default 5)")
    p.set_defaults(func=cmd_noise)
    return p
