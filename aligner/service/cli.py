"""The ``aligner`` command line.

Every user mistake ends in one clear sentence on stderr and a documented exit code,
never a traceback: 0 aligned; 2 not converged; 3 no usable data; 4 bad input or
configuration; 5 motion; 6 link lost; 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import AlignerError

EXIT_OK, EXIT_NOT_CONVERGED, EXIT_NO_DATA, EXIT_BAD_INPUT, EXIT_MOTION, EXIT_LINK_LOST, EXIT_INTERRUPTED = 0, 2, 3, 4, 5, 6, 130


def _console():
    from rich.console import Console

    return Console()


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

    con = _console()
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
        _write_json(args.json, doc)
        con.print(f"wrote {args.json}")
    return EXIT_OK


def cmd_demo(args) -> int:
    """The emulated vehicle and the live aligner together (``--offline``: both methods on
    the simulated scenario, no link)."""
    if not args.offline:
        from .demo import run_demo
        from .live import exit_code

        doc, live, _ = run_demo(args.scenario, args.seed, args.speed, args.flavor, args.method,
                                headless=args.headless, json_out=args.json)
        if not args.headless:
            _print_result(doc)
        return exit_code(doc, live)
    return _demo_offline(args)


def _demo_offline(args) -> int:
    """Simulate a scenario, align it with both methods, show the result beside the truth."""
    from rich.table import Table

    from .. import units as u
    from .result import estimate_dict, fmt

    con = _console()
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
    "fine_s": "alignment.fine_s", "early_stop": "alignment.early_stop", "message": "input.message", "sysid": "input.sysid",
    "imu_rate_hz": "input.imu_rate_hz", "connect": "link.connect", "timeout_s": "link.timeout_s",
    "component_id": "link.component_id", "send": "link.send", "signing_key": "link.signing_key",
    "signed_only": "link.signed_only", "json": "output.json", "log_tlog": "output.log_tlog", "headless": "output.headless",
    "attitude_rate_hz": "output.attitude_rate_hz", "daemon": "daemon.enabled",
}


def _resolve(args):
    """Settings (command line > ALIGNER_* > --config > config/default.toml), the site,
    the sensor and its convergence thresholds."""
    from ..earth import Site
    from .config import load_convergence, load_sensor_profile, load_site
    from .settings import load_settings

    cli = {key: getattr(args, dest) for dest, key in _SETTING_OF.items() if hasattr(args, dest)}
    st = load_settings(cli=cli, config_file=args.config)
    si = st.site
    if si.name:
        if si.lat_deg is not None and st.source("site.lat_deg") == st.source("site.name"):
            raise _UserError("give either a site name or a latitude, not both", EXIT_BAD_INPUT)
        site = load_site(si.name) if si.lat_deg is None or st.source("site.name") == "cli" else None
        if site is None:
            site = Site(si.lat_deg, si.lon_deg, si.alt_m, gravity_m_s2=si.gravity_m_s2 or None)
    elif si.lat_deg is None:
        raise _UserError("give the site: --lat DEG [--lon DEG] [--alt M] or --site NAME (heading and gravity depend on it)",
                         EXIT_BAD_INPUT)
    else:
        site = Site(si.lat_deg, si.lon_deg, si.alt_m, gravity_m_s2=si.gravity_m_s2 or None)
    sensor = load_sensor_profile(st.alignment.sensor)
    conv = load_convergence(st.alignment.sensor)
    return st, site, sensor, conv


def cmd_replay(args) -> int:
    """Align a recorded log (tlog, ULog, DataFlash)."""
    from .replay import ReplayOptions, replay
    from .result import STATUS_EXIT

    st, site, sensor, conv = _resolve(args)
    a = st.alignment
    opts = ReplayOptions(method=a.method, aiding=a.aiding, reference_rpy_deg=a.reference_rpy_deg,
                         reference_sigma_deg=a.reference_sigma_deg, message=st.input.message or None,
                         sysid=st.input.sysid or None, coarse_s=a.coarse_s, fine_s=a.fine_s, early_stop=a.early_stop,
                         max_motion_s=a.max_motion_s, speed=max(0.0, args.speed))
    doc = replay(args.path, site, sensor, opts, conv)
    if st.output.json:
        _write_json(st.output.json, doc)
    if st.output.headless:
        print(json.dumps(doc))
    else:
        _print_result(doc)
    return STATUS_EXIT[doc["status"]]


def cmd_run(args) -> int:
    """Align a vehicle over a live MAVLink link."""
    from .live import RunOptions, exit_code, run_live
    from .session import SessionOptions

    st, site, sensor, conv = _resolve(args)
    a, ln = st.alignment, st.link
    if not ln.connect:
        raise _UserError("give the link: --connect URL (e.g. udpin:0.0.0.0:14550, tcp:127.0.0.1:5760, "
                         "/dev/ttyACM0,115200)", EXIT_BAD_INPUT)
    if a.aiding == "reference" and a.reference_rpy_deg is None:
        raise _UserError("--aiding reference needs --reference-rpy R,P,Y (degrees)", EXIT_BAD_INPUT)
    from drivers.links import load_key, parse_url

    parse_url(ln.connect)
    key = load_key(ln.signing_key) if ln.signing_key else None
    if ln.signed_only and key is None:
        raise _UserError("--signed-only needs --signing-key FILE", EXIT_BAD_INPUT)
    opts = RunOptions(
        connect=ln.connect,
        session=SessionOptions(method=a.method, coarse_s=a.coarse_s, fine_s=a.fine_s, early_stop=a.early_stop,
                               max_motion_s=a.max_motion_s, filter_rate_hz=a.filter_rate_hz),
        aiding=a.aiding, reference_rpy_deg=a.reference_rpy_deg, reference_sigma_deg=a.reference_sigma_deg,
        message=st.input.message or None, sysid=st.input.sysid or None, imu_rate_hz=st.input.imu_rate_hz,
        send=ln.send, component_id=ln.component_id, timeout_s=ln.timeout_s, daemon=st.daemon.enabled,
        attitude_rate_hz=st.output.attitude_rate_hz, log_tlog=st.output.log_tlog or None, key=key,
        signed_only=ln.signed_only, write_params=args.write_params or args.dry_run, dry_run=args.dry_run)
    if opts.write_params and not ln.send:
        raise _UserError("--write-params needs to send: drop --no-send", EXIT_BAD_INPUT)
    doc, live, _ = run_live(opts, site, sensor, conv, headless=st.output.headless, json_out=st.output.json or None)
    if not st.output.headless:
        _print_result(doc)
    return exit_code(doc, live)


def cmd_monitor(args) -> int:
    """Watch remote aligners (estimates nothing)."""
    import asyncio

    from drivers.links import load_key, parse_url

    from .monitor import Monitor

    parse_url(args.connect)
    mon = Monitor(args.connect, key=load_key(args.signing_key) if args.signing_key else None)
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
            dash.update(sts, selected=state["selected"])
        elif time.monotonic() >= state["next_line"]:
            state["next_line"] = time.monotonic() + 1.0
            print(json.dumps({"event": "status", "aligners": [_status_json(s) for s in sts]}), flush=True)

    if not args.headless:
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
        _write_json(args.json, out)
    if args.headless:
        print(json.dumps(dict(out, event="end")), flush=True)
    return EXIT_OK if mon.aligners else EXIT_NO_DATA


def _status_json(st):
    return {"sysid": st.link.sysid, "phase": st.phase, "progress": round(st.progress, 3), "eta_s": st.eta_s,
            "final_status": st.final_status, "results": st.alignments, "result": st.doc}


def _print_result(doc):
    from rich.table import Table

    from .result import fmt

    con = _console()
    colour = "green" if doc["status"] == "aligned" else "red"
    con.print(f"[{colour}]{doc['status']}[/]: {doc['message']}")
    if doc["attitude"]:
        t = Table(show_header=True)
        t.add_column("")
        t.add_column("value", justify="right")
        a = doc["attitude"]
        for i, n in enumerate(("roll", "pitch", "yaw")):
            v = a[f"{n}_deg"]
            t.add_row(f"{n} (deg)", fmt(v, a["sigma_deg"][i], 4) if v is not None else "[yellow]unavailable[/]")
        for key, unit, label in (("accel_bias", "ug", "accel {} (µg)"), ("gyro_bias", "dph", "gyro {} (deg/h)")):
            b = doc[key]
            for i, ax in enumerate("xyz"):
                t.add_row(label.format(ax), fmt(b[f"value_{unit}"][i], b[f"sigma_{unit}"][i], 3))
        t.add_row("heading source", a["heading_source"])
        con.print(t)
    for w in doc["warnings"]:
        con.print(f"[yellow]warning:[/] {w}")
    rep = doc.get("params")
    if rep:
        if rep.get("error"):
            con.print(f"[red]parameters not written:[/] {rep['error']}")
        for step in rep.get("plan", []):
            done = any(w["name"] == step["name"] for w in rep.get("written", []))
            con.print(f"{step['name']}: {step['current']:.6g} -> {step['new']:.6g} rad/s "
                      + ("[green]written, confirmed[/]" if done else "[dim](dry run: not written)[/]"))


def _write_json(path, doc):
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(doc, indent=2) + "\n")
    except OSError as exc:
        raise _UserError(f"cannot write {p}: {exc.strerror}", EXIT_BAD_INPUT) from None


class _UserError(Exception):
    def __init__(self, msg, code):
        super().__init__(msg)
        self.code = code


def _alignment_options(r):
    """Options shared by replay and run; None means "not given" (settings decide)."""
    r.add_argument("--config", metavar="FILE", help="a TOML config (see config/default.toml)")
    r.add_argument("--site", help="a named site of config/sites.toml")
    r.add_argument("--lat", type=float, help="latitude, deg")
    r.add_argument("--lon", type=float, help="longitude, deg")
    r.add_argument("--alt", type=float, help="height above the ellipsoid, m")
    r.add_argument("--gravity", type=float, help="measured local gravity, m/s^2 (default: WGS-84 normal gravity)")
    r.add_argument("--method", choices=("proposed", "conventional"))
    r.add_argument("--aiding", choices=("auto", "zupt", "reference"))
    r.add_argument("--reference-rpy", metavar="R,P,Y", help="reference attitude, degrees")
    r.add_argument("--reference-sigma-deg", type=float)
    r.add_argument("--message", choices=("HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU",
                                         "sensor_combined", "IMU"))
    r.add_argument("--sysid", type=int)
    r.add_argument("--sensor", help="sensor profile name or .toml path (default industrial-mems)")
    r.add_argument("--coarse-s", type=float, help="coarse window, s of vehicle time (default 30)")
    r.add_argument("--fine-s", type=float,
                   help="longest fine alignment, s of vehicle time (default: the sensor profile's max_fine_s)")
    r.add_argument("--no-early-stop", dest="early_stop", action="store_const", const=False,
                   help="keep filtering to the end of the data (or of --fine-s) after convergence")
    r.add_argument("--json", metavar="OUT", help="write the result (aligner.result/1)")
    r.add_argument("--headless", action="store_const", const=True, help="no tables or dashboard: JSON only")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="aligner", description="Static pre-flight alignment of a strapdown INS.")
    ap.add_argument("--version", action="version", version=f"aligner {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("paper", help="the paper's Tables 2 and 3 beside ours (scenario 'paper')")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", metavar="OUT", help="write the comparison as JSON (schema aligner.paper/1)")
    p.add_argument("--normal-gravity", action="store_true", help="use the WGS-84 normal gravity model, not the measured value")
    p.set_defaults(func=cmd_paper)
    r = sub.add_parser("replay", help="align a recorded log (MAVLink .tlog, PX4 .ulg, ArduPilot .bin)")
    r.add_argument("path")
    _alignment_options(r)
    r.add_argument("--speed", type=float, default=0.0, help="real-time factor (default 0: as fast as possible)")
    r.set_defaults(func=cmd_replay)
    n = sub.add_parser("run", help="align a vehicle over a live MAVLink link (dashboard, or --headless JSON lines)")
    n.add_argument("--connect", metavar="URL", help="udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT "
                                                    "or DEVICE[,BAUD]")
    _alignment_options(n)
    n.add_argument("--imu-rate-hz", type=float, help="IMU message rate to ask the autopilot for (default 100)")
    n.add_argument("--daemon", action="store_const", const=True,
                   help="after a result keep watching: publish it at 1 Hz, align again after the vehicle moves and rests")
    n.add_argument("--no-send", dest="send", action="store_const", const=False, help="listen only: send nothing")
    n.add_argument("--timeout-s", type=float, help="wall seconds without IMU data before link_lost (default 5)")
    n.add_argument("--log-tlog", metavar="FILE", help="record the raw link, both directions")
    n.add_argument("--component-id", type=int, help="our MAVLink component id (default 191, never 255)")
    n.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing secret (file readable by its owner only)")
    n.add_argument("--signed-only", action="store_const", const=True, help="refuse unsigned or wrongly signed input")
    n.add_argument("--attitude-rate-hz", type=float, help="ATTITUDE_QUATERNION_COV rate (default 2)")
    n.add_argument("--write-params", action="store_true",
                   help="after a converged result, write the gyro offsets (ArduPilot INS_GYROFFS_*, PX4 CAL_GYRO0_*OFF): "
                        "the current value plus the residual, confirmed by the echo")
    n.add_argument("--dry-run", action="store_true", help="with --write-params: show what would be written, write nothing")
    n.set_defaults(func=cmd_run)
    o = sub.add_parser("monitor", help="watch aligners on a link (estimates nothing): the operator's dashboard")
    o.add_argument("--connect", metavar="URL", required=True)
    o.add_argument("--signing-key", metavar="FILE")
    o.add_argument("--headless", action="store_true", help="JSON lines instead of the dashboard")
    o.add_argument("--json", metavar="OUT", help="write what was seen at the end (aligner.monitor/1)")
    o.add_argument("--duration-s", type=float, help="stop after this many seconds")
    o.add_argument("--until-result", action="store_true", help="stop once every aligner seen has published a result")
    o.set_defaults(func=cmd_monitor)
    from .bench import add_parser as _bench_parser

    _bench_parser(sub)
    from .noise_cmd import add_parser as _noise_parser

    _noise_parser(sub)
    m = sub.add_parser("sim", help="the emulated vehicle: stream a scenario over a link, or write it as a tlog",
                       add_help=False)
    m.add_argument("sim_args", nargs=argparse.REMAINDER)  # (main() hands these to sim.vehicle)
    d = sub.add_parser("demo", help="the emulated vehicle and the live aligner together, with the dashboard")
    d.add_argument("--scenario", default="two-position")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--speed", type=float, default=10.0, help="the vehicle's time factor (default 10)")
    d.add_argument("--flavor", choices=("px4", "ardupilot"), default="px4")
    d.add_argument("--method", choices=("proposed", "conventional"), default="proposed")
    d.add_argument("--headless", action="store_true", help="JSON lines instead of the dashboard")
    d.add_argument("--json", metavar="OUT", help="write the result")
    d.add_argument("--offline", action="store_true", help="no link: align the simulated scenario with both methods")
    d.set_defaults(func=cmd_demo)
    _list_parsers(sub)
    return ap


_LISTS = {  # command -> (what it lists, where the user's go in the user's configuration directory)
    "sites": ("the named sites (--site NAME)", "[sites.NAME] tables in sites.toml"),
    "sensors": ("the sensor profiles (--sensor NAME)", "sensors/NAME.toml"),
    "scenarios": ("the simulator's scenarios (aligner sim/demo --scenario NAME)", "scenarios/NAME.toml"),
}


def _list_parsers(sub) -> None:
    from .config import user_dir

    home = user_dir() or "$XDG_CONFIG_HOME/aligner"
    for command, (what, files) in _LISTS.items():
        ls = sub.add_parser(command, help=f"list {what}: shipped and the user's, one line each",
                            description=f"List {what}, one line each: name, summary, origin (shipped, user, or a "
                                        f"user's that overrides a shipped one of its name).",
                            epilog=f"Add your own as {files} in {home}.")
        ls.set_defaults(func=cmd_list)


def cmd_list(args) -> int:
    """Print the named sites, sensor profiles or scenarios: one line each, name, summary
    and origin (:func:`aligner.service.config.catalogue`)."""
    from .config import catalogue

    rows = catalogue(args.command)
    width = max((len(name) for name, _, _ in rows), default=0)
    for name, summary, origin in rows:
        print(f"{name:<{width}}  {summary}  [{origin}]")
    return EXIT_OK


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["sim"]:  # the emulated vehicle parses its own options
        from sim.vehicle import main as sim_main

        return sim_main(argv[1:])
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "func", None):
        ap.print_help()
        return EXIT_BAD_INPUT
    try:
        return args.func(args)
    except AlignerError as exc:
        print(f"aligner: {exc}", file=sys.stderr)
        return getattr(exc, "exit_code", 1)
    except _UserError as exc:
        print(f"aligner: {exc}", file=sys.stderr)
        return exc.code
    except KeyboardInterrupt:
        print("aligner: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
