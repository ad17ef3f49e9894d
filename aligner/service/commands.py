"""The commands of the ``aligner`` command line, each a function of the parsed arguments
that returns the exit code (:mod:`aligner.service.cli` parses and dispatches): ``paper``,
``demo``, ``replay``, ``run``, ``monitor`` and the lists of sites, sensors and scenarios,
with what they share (the settings, site and sensor resolved from the options, and
the scenario simulated and aligned for ``paper`` and ``demo --offline``). ``bench``,
``noise`` and ``sim`` have modules of their own.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
import warnings

import numpy as np

from .. import __version__
from ..record import STATUS_EXIT

from .cli_output import UserError, console, out_path, print_result, say, say_unaligned, write_json
from .exits import EXIT_BAD_INPUT, EXIT_OK

EXIT_NO_DATA = STATUS_EXIT["no_data"]


def _align_scenario(name, method, seed, measured_gravity=True):
    """Simulate a scenario and align it with the aiding it allows."""
    from ..earth import Site
    from ..fine import AlignConfig, Aiding, align
    from sim.scenario import load_scenario, simulate

    sc = load_scenario(name)
    r = simulate(sc, seed)
    site = r.truth.site
    if measured_gravity:
        s = site.as_dict()
        site = Site(s["lat_deg"], s["lon_deg"], s["alt_m"], gravity_m_s2=s["gravity_m_s2"])
    ref = tuple(np.atleast_2d(r.truth.reference_euler_rad)[0]) if sc.aiding.reference else None
    mag = sc.aiding.magnetometer
    aid = Aiding(
        zupt=sc.aiding.zupt,
        position=sc.aiding.position,
        reference_rpy=ref,
        magnetometer=mag,
        declination=r.truth.declination_rad if mag else None,
        mag_hard_iron=tuple(r.truth.hard_iron) if mag else (0.0, 0.0, 0.0),
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est = align(r.imu, site, sc.sensor_model(), AlignConfig(method=method), aid)
    return est, r, sc


def cmd_paper(args) -> int:
    """The paper's Tables 2 and 3 beside the truth and our estimates."""
    from rich.table import Table

    from .. import units as u
    from .result import PAPER_TABLES, PAPER_TRUTH, estimate_dict, fmt

    con = console()
    ours = {}
    for method in ("conventional", "proposed"):
        t0 = time.perf_counter()
        est, r, sc = _align_scenario("paper", method, args.seed, measured_gravity=not args.normal_gravity)
        ours[method] = estimate_dict(est)
        ours[method]["elapsed_s"] = round(time.perf_counter() - t0, 3)
    truth = {
        "accel_bias_ug": [round(float(x), 6) for x in r.truth.accel_bias[-1] / u.UG],
        "gyro_bias_dph": [round(float(x), 6) for x in r.truth.gyro_bias[-1] / u.DPH],
    }
    tab = Table(title=f"scenario paper, seed {args.seed}: {sc.duration_s:g} s at {sc.rate_hz:g} Hz, reference attitude")
    tab.add_column("bias")
    tab.add_column("truth", justify="right")
    tab.add_column("paper conv. (T2)", justify="right")
    tab.add_column("paper prop. (T3)", justify="right")
    tab.add_column("ours conventional", justify="right")
    tab.add_column("ours proposed", justify="right")
    for key, unit, nd in (("accel_bias", "ug", 2), ("gyro_bias", "dph", 4)):
        for i, ax in enumerate("xyz"):
            row = [f"{'accel' if key == 'accel_bias' else 'gyro'} {ax} ({'µg' if unit == 'ug' else 'deg/h'})",
                   f"{truth[f'{key}_{unit}'][i]:.{nd}f}",
                   f"{PAPER_TABLES['conventional'][f'{key}_{unit}'][i]:.{nd}f}",
                   f"{PAPER_TABLES['proposed'][f'{key}_{unit}'][i]:.{nd}f}"]
            for m in ("conventional", "proposed"):
                b = ours[m][key]
                row.append(fmt(b[f"value_{unit}"][i], b[f"sigma_{unit}"][i], nd + 1))
            tab.add_row(*row)
    con.print(tab)
    gnote = ("normal gravity (its 30 µg uncertainty limits the vertical accelerometer bias)" if args.normal_gravity
             else "gravity given as measured (the simulator's), as with a local gravity survey")
    con.print(f"[dim]± is the reported 1-sigma; {gnote}. The paper's truth prints 2 deg/h for gyro z; both its "
              f"methods converge to 2.5 (method.md section 7).[/]")
    if args.json:
        doc = {
            "schema": "aligner.paper/1",
            "scenario": "paper",
            "seed": args.seed,
            "truth": truth,
            "paper": {
                "truth": PAPER_TRUTH,
                "conventional": PAPER_TABLES["conventional"],
                "proposed": PAPER_TABLES["proposed"],
            },
            "ours": ours,
        }
        write_json(args.json, doc)
        con.print(f"wrote {args.json}")
    return EXIT_OK


def cmd_demo(args) -> int:
    """The emulated vehicle and the live aligner together (``--offline``: both methods on
    the simulated scenario, no link)."""
    if args.speed <= 0:
        raise UserError(f"--speed {args.speed:g}: the vehicle's time factor must be positive", EXIT_BAD_INPUT)
    out_path(args.json)
    if args.guided and args.offline:
        raise UserError("--guided needs the live demo (the vehicle turns when the aligner asks): drop --offline",
                        EXIT_BAD_INPUT)
    if args.scenario is None:
        args.scenario = "self-tactical" if args.guided else "two-position"
    if not args.offline:
        from .demo import run_demo
        from .live import exit_code

        from .live import hold_signals

        with hold_signals():
            doc, live, _ = run_demo(args.scenario, args.seed, args.speed, args.flavor, args.method,
                                    headless=args.headless, json_out=args.json,
                                    plain=not args.headless and not sys.stdout.isatty(), guided=args.guided)
            if not args.headless:
                print_result(doc)
        return exit_code(doc, live)
    return _demo_offline(args)


def _demo_offline(args) -> int:
    """Simulate a scenario, align it with both methods, show the result beside the truth."""
    from rich.table import Table

    from .. import units as u
    from .result import estimate_dict, fmt

    con = console()
    con.print(f"[bold]aligner {__version__}[/] demo: scenario [cyan]{args.scenario}[/], seed {args.seed} (offline)")
    rows = {}
    for method in ("conventional", "proposed"):
        with con.status(f"simulating and aligning ({method})..."):
            t0 = time.perf_counter()
            est, r, sc = _align_scenario(args.scenario, method, args.seed)
            rows[method] = (estimate_dict(est), time.perf_counter() - t0)
    tr = r.truth
    tab = Table(title=f"{sc.name}: {sc.description}", title_justify="left")
    tab.add_column("")
    tab.add_column("truth", justify="right")
    for m in rows:
        tab.add_column(m, justify="right")
    names = ("roll", "pitch", "yaw")
    true_e = np.rad2deg(tr.euler_rad[-1])
    for i, n in enumerate(names):
        cells = []
        for m, (d, _) in rows.items():
            v = d["attitude"][f"{n}_deg"]
            cells.append(fmt(v, d["attitude"]["sigma_deg"][i], 4) if v is not None else "[yellow]unavailable[/]")
        tab.add_row(f"{n} (deg)", f"{true_e[i] % 360 if i == 2 else true_e[i]:.4f}", *cells)
    for key, unit, scale, label in (("accel_bias", "ug", u.UG, "accel {} (µg)"), ("gyro_bias", "dph", u.DPH, "gyro {} (deg/h)")):
        truth_b = (tr.accel_bias if key == "accel_bias" else tr.gyro_bias)[-1] / scale
        for i, ax in enumerate("xyz"):
            cells = [fmt(d[key][f"value_{unit}"][i], d[key][f"sigma_{unit}"][i], 3) for d, _ in rows.values()]
            tab.add_row(label.format(ax), f"{truth_b[i]:.3f}", *cells)
    tab.add_row("heading source", "", *[d["attitude"]["heading_source"] for d, _ in rows.values()])
    tab.add_row("time (s)", "", *[f"{t:.1f}" for _, t in rows.values()])
    con.print(tab)
    for m, (d, _) in rows.items():
        for w in d["warnings"]:
            con.print(f"[yellow]{m}:[/] {w}")
    return EXIT_OK


# command-line option (argparse dest) -> settings key (aligner.service.settings)
_SETTING_OF = {
    "site": "site.name", "lat": "site.lat_deg", "lon": "site.lon_deg", "alt": "site.alt_m", "gravity": "site.gravity_m_s2",
    "method": "alignment.method", "aiding": "alignment.aiding", "reference_rpy": "alignment.reference_rpy_deg",
    "reference_sigma_deg": "alignment.reference_sigma_deg", "sensor": "alignment.sensor", "coarse_s": "alignment.coarse_s",
    "fine_s": "alignment.fine_s", "early_stop": "alignment.early_stop", "wait_for_turn": "alignment.wait_for_turn", "message": "input.message", "sysid": "input.sysid",
    "imu_rate_hz": "input.imu_rate_hz", "connect": "link.connect", "timeout_s": "link.timeout_s",
    "component_id": "link.component_id", "send": "link.send", "signing_key": "link.signing_key",
    "signed_only": "link.signed_only", "allow_unsigned": "link.allow_unsigned", "json": "output.json", "log_tlog": "output.log_tlog", "headless": "output.headless",
    "attitude_rate_hz": "output.attitude_rate_hz", "daemon": "daemon.enabled",
}


def _resolve(args):
    """Settings (command line > ALIGNER_* > --config > config/default.toml), the site,
    the sensor and its convergence thresholds."""
    from ..configfiles import load_sensor_profile
    from ..earth import Site
    from .config import load_convergence, load_site
    from .settings import load_settings

    cli = {key: getattr(args, dest) for dest, key in _SETTING_OF.items() if hasattr(args, dest)}
    st = load_settings(cli=cli, config_file=args.config)
    si = st.site
    if si.name:
        if si.lat_deg is not None and st.source("site.lat_deg") == st.source("site.name"):
            raise UserError("give either a site name or a latitude, not both", EXIT_BAD_INPUT)
        site = load_site(si.name) if si.lat_deg is None or st.source("site.name") == "cli" else None
        if site is None:
            site = Site(si.lat_deg, si.lon_deg, si.alt_m, gravity_m_s2=si.gravity_m_s2 or None)
    elif si.lat_deg is None:
        raise UserError("give the site: --lat DEG [--lon DEG] [--alt M] or --site NAME (heading and gravity depend on it)",
                        EXIT_BAD_INPUT)
    else:
        if st.source("site.lon_deg") == "default" and not si.lon_deg:
            say("warning: no --lon: longitude 0 is assumed; only the magnetometer's declination depends on it (a "
                "magnetic heading can be off by degrees): give --lon DEG")
        site = Site(si.lat_deg, si.lon_deg, si.alt_m, gravity_m_s2=si.gravity_m_s2 or None)
    sensor = load_sensor_profile(st.alignment.sensor)
    conv = load_convergence(st.alignment.sensor)
    return st, site, sensor, conv


def cmd_replay(args) -> int:
    """Align a recorded log (tlog, ULog, DataFlash)."""
    from .replay import ReplayOptions, replay

    if args.speed < 0:
        raise UserError(f"--speed {args.speed:g}: the real-time factor must be 0 (as fast as possible) or positive",
                        EXIT_BAD_INPUT)
    st, site, sensor, conv = _resolve(args)
    out_path(st.output.json)
    a = st.alignment
    opts = ReplayOptions(method=a.method, aiding=a.aiding, reference_rpy_deg=a.reference_rpy_deg,
                         reference_sigma_deg=a.reference_sigma_deg, message=st.input.message or None,
                         sysid=st.input.sysid or None, coarse_s=a.coarse_s, fine_s=a.fine_s, early_stop=a.early_stop,
                         max_motion_s=a.max_motion_s, speed=args.speed)
    with _replay_progress(enabled=not st.output.headless and sys.stderr.isatty()) as progress:
        doc = replay(args.path, site, sensor, opts, conv, on_progress=progress)
    if st.output.json:
        write_json(st.output.json, doc)
    if st.output.headless:
        print(json.dumps(doc))
        say_unaligned(doc)
    else:
        print_result(doc)
    return STATUS_EXIT[doc["status"]]


class _replay_progress:
    """A progress bar on stderr for a replay on a terminal (none when piped): log seconds
    aligned of the log's, and the wall seconds left at the pace so far."""

    def __init__(self, enabled):
        self.enabled, self.bar, self.task = enabled, None, None

    def __enter__(self):
        if not self.enabled:
            return None
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        self.bar = Progress(TextColumn("replay"), BarColumn(), TextColumn("{task.completed:.0f} of {task.total:.0f} s "
                                                                          "of the log"),
                            TimeRemainingColumn(), console=Console(stderr=True), transient=True)
        self.bar.start()
        return self

    def __call__(self, done_s, total_s):
        if self.task is None:
            self.task = self.bar.add_task("replay", total=max(total_s, 1e-9))
        self.bar.update(self.task, completed=done_s)

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.stop()
        return False


def cmd_run(args) -> int:
    """Align a vehicle over a live MAVLink link."""
    from .live import RunOptions, exit_code, run_live
    from .session import SessionOptions

    if args.dry_run and not (args.write_params or args.write_heading):
        raise UserError("--dry-run shows what --write-params or --write-heading would do: give one of them",
                        EXIT_BAD_INPUT)
    if args.heading_max_sigma_deg is not None and not args.heading_max_sigma_deg > 0:
        raise UserError(f"--heading-max-sigma-deg must be above 0 deg, not {args.heading_max_sigma_deg:g}",
                        EXIT_BAD_INPUT)
    st, site, sensor, conv = _resolve(args)
    _setup_logging(args.log_level or ("info" if st.daemon.enabled else "warning"))
    out_path(st.output.json)
    out_path(st.output.log_tlog, "--log-tlog")
    a, ln = st.alignment, st.link
    if not ln.connect:
        raise UserError("give the link: --connect URL (e.g. udpin:0.0.0.0:14550, tcp:127.0.0.1:5760, "
                        "/dev/ttyACM0,115200)", EXIT_BAD_INPUT)
    if a.aiding == "reference" and a.reference_rpy_deg is None:
        raise UserError("--aiding reference needs --reference-rpy R,P,Y (degrees)", EXIT_BAD_INPUT)
    from drivers.links import load_key, parse_url

    parse_url(ln.connect)
    key = load_key(ln.signing_key) if ln.signing_key else None
    if ln.signed_only and key is None:
        raise UserError("--signed-only needs --signing-key FILE", EXIT_BAD_INPUT)
    if ln.allow_unsigned and key is None:
        raise UserError("--allow-unsigned needs --signing-key FILE (without a key nothing is signed)", EXIT_BAD_INPUT)
    if ln.allow_unsigned and ln.signed_only:
        raise UserError("--allow-unsigned and --signed-only contradict each other: choose one", EXIT_BAD_INPUT)
    opts = RunOptions(
        connect=ln.connect,
        session=SessionOptions(method=a.method, coarse_s=a.coarse_s, fine_s=a.fine_s, early_stop=a.early_stop,
                               max_motion_s=a.max_motion_s, filter_rate_hz=a.filter_rate_hz,
                               wait_for_turn=a.wait_for_turn),
        aiding=a.aiding, reference_rpy_deg=a.reference_rpy_deg, reference_sigma_deg=a.reference_sigma_deg,
        message=st.input.message or None, sysid=st.input.sysid or None, imu_rate_hz=st.input.imu_rate_hz,
        send=ln.send, component_id=ln.component_id, timeout_s=ln.timeout_s, daemon=st.daemon.enabled,
        attitude_rate_hz=st.output.attitude_rate_hz, log_tlog=st.output.log_tlog or None, key=key,
        signed_only=ln.signed_only, allow_unsigned=ln.allow_unsigned, write_params=args.write_params,
        dry_run=args.dry_run, write_heading=args.write_heading,
        heading_max_sigma_deg=args.heading_max_sigma_deg if args.heading_max_sigma_deg is not None else 1.0)
    if opts.write_params and not ln.send:
        raise UserError("--write-params needs to send: drop --no-send", EXIT_BAD_INPUT)
    if opts.write_heading and not ln.send:
        raise UserError("--write-heading needs to send: drop --no-send", EXIT_BAD_INPUT)
    from .live import hold_signals

    with hold_signals():
        doc, live, _ = run_live(opts, site, sensor, conv, headless=st.output.headless, json_out=st.output.json or None,
                                plain=not st.output.headless and not sys.stdout.isatty())
        if not st.output.headless:
            print_result(doc)
        else:
            say_unaligned(doc)
    return exit_code(doc, live)


def _setup_logging(level: str) -> None:
    """Log lines on stderr; under systemd (JOURNAL_STREAM set) with the syslog priority
    prefix journald reads (``<4>`` warning), so no timestamps of our own."""
    if getattr(_setup_logging, "done", False):
        return
    _setup_logging.done = True
    h = logging.StreamHandler(sys.stderr)
    if os.environ.get("JOURNAL_STREAM"):
        prio = {"DEBUG": 7, "INFO": 6, "WARNING": 4, "ERROR": 3, "CRITICAL": 2}

        class _Journal(logging.Formatter):
            def format(self, rec):
                return f"<{prio.get(rec.levelname, 6)}>{super().format(rec)}"

        h.setFormatter(_Journal("%(name)s: %(message)s"))
    else:
        h.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger("aligner")
    root.addHandler(h)
    root.setLevel(level.upper())
    root.propagate = False


def cmd_monitor(args) -> int:
    """Watch remote aligners (estimates nothing)."""
    import asyncio

    from drivers.links import load_key, parse_url

    from .monitor import Monitor

    parse_url(args.connect)
    if args.allow_unsigned and not args.signing_key:
        raise UserError("--allow-unsigned needs --signing-key FILE (without a key nothing is signed)", EXIT_BAD_INPUT)
    mon = Monitor(args.connect, key=load_key(args.signing_key) if args.signing_key else None,
                  allow_unsigned=bool(args.allow_unsigned))
    until = (lambda m: m.aligners and all(a.final_status for a in m.aligners.values())) if args.until_result else None
    dash = keys = None
    state = {"selected": 0, "next_line": 0.0}

    def update(m):
        sts = m.statuses()
        if dash is not None:
            for k in keys.read_keys():
                if k == "q":
                    raise KeyboardInterrupt
                if k.isdigit() and sts:
                    state["selected"] = min(int(k) - 1, len(sts) - 1) if k != "0" else 0
                if k == "\t" and sts:
                    state["selected"] = (state["selected"] + 1) % len(sts)
                if k == "w":
                    dash.key_w(sts, state["selected"])
            dash.update(sts, selected=state["selected"])
        elif time.monotonic() >= state["next_line"]:
            state["next_line"] = time.monotonic() + 1.0
            print(json.dumps({"event": "status", "aligners": [_status_json(s) for s in sts]}), flush=True)

    if not args.headless and sys.stdout.isatty():  # (no terminal: the plain lines below)
        from .dashboard import Dashboard, KeyReader

        dash, keys = Dashboard(), KeyReader()
        dash.start()
        keys.start()
    try:
        asyncio.run(mon.run(on_update=update, until=until, duration_s=args.duration_s))
    except KeyboardInterrupt:
        pass
    finally:
        if dash is not None:
            keys.stop()
            dash.stop()
    out = {"schema": "aligner.monitor/1", "aligners": [_status_json(s) for s in mon.statuses()]}
    if args.json:
        write_json(args.json, out)
    if args.headless:
        print(json.dumps(dict(out, event="end")), flush=True)
    return EXIT_OK if mon.aligners else EXIT_NO_DATA


def _status_json(st):
    return {"sysid": st.link.sysid, "phase": st.phase, "progress": round(st.progress, 3), "eta_s": st.eta_s,
            "final_status": st.final_status, "results": st.alignments, "result": st.doc}


def cmd_list(args) -> int:
    """Print the named sites, sensor profiles or scenarios: one line each, name, summary
    and origin (:func:`aligner.service.config.catalogue`)."""
    from .config import catalogue

    rows = catalogue(args.command)
    width = max((len(name) for name, _, _ in rows), default=0)
    for name, summary, origin in rows:
        print(f"{name:<{width}}  {summary}  [{origin}]")
    return EXIT_OK
