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
    """Offline for now: simulate a scenario, align it with both methods, show the result."""
    from rich.table import Table

    from .. import units as u
    from .result import estimate_dict, fmt

    con = _console()
    con.print(f"[bold]aligner {__version__}[/] demo: scenario [cyan]{args.scenario}[/], seed {args.seed} "
              "(offline: the emulated vehicle and live dashboard come with the live service)")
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


def cmd_replay(args) -> int:
    """Align a recorded log (tlog, ULog)."""
    from ..earth import Site
    from .config import load_convergence, load_sensor_profile
    from .replay import ReplayOptions, replay
    from .result import STATUS_EXIT

    if args.site is not None:
        if args.lat is not None:
            raise _UserError("give either --site NAME or --lat/--lon/--alt, not both", EXIT_BAD_INPUT)
        from .config import load_site

        site = load_site(args.site)
    elif args.lat is None:
        raise _UserError("give the site: --lat DEG [--lon DEG] [--alt M] or --site NAME (heading and gravity depend on it)",
                         EXIT_BAD_INPUT)
    else:
        site = Site(args.lat, args.lon, args.alt, gravity_m_s2=args.gravity)
    sensor = load_sensor_profile(args.sensor)
    rpy = None
    if args.reference_rpy:
        try:
            rpy = tuple(float(x) for x in args.reference_rpy.split(","))
            assert len(rpy) == 3
        except (ValueError, AssertionError):
            raise _UserError(f"--reference-rpy takes three comma-separated angles in degrees, got {args.reference_rpy!r}",
                             EXIT_BAD_INPUT) from None
    opts = ReplayOptions(method=args.method, aiding=args.aiding, reference_rpy_deg=rpy,
                         reference_sigma_deg=args.reference_sigma_deg, message=args.message, sysid=args.sysid,
                         coarse_s=args.coarse_s, fine_s=args.fine_s, early_stop=not args.no_early_stop,
                         speed=max(0.0, args.speed))
    doc = replay(args.path, site, sensor, opts, load_convergence(args.sensor))
    if args.json:
        _write_json(args.json, doc)
    if args.headless:
        print(json.dumps(doc))
    else:
        _print_result(doc)
    return STATUS_EXIT[doc["status"]]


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


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="aligner", description="Static pre-flight alignment of a strapdown INS.")
    ap.add_argument("--version", action="version", version=f"aligner {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("paper", help="the paper's Tables 2 and 3 beside ours (scenario 'paper')")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", metavar="OUT", help="write the comparison as JSON (schema aligner.paper/1)")
    p.add_argument("--normal-gravity", action="store_true", help="use the WGS-84 normal gravity model, not the measured value")
    p.set_defaults(func=cmd_paper)
    r = sub.add_parser("replay", help="align a recorded log (MAVLink .tlog or PX4 .ulg)")
    r.add_argument("path")
    r.add_argument("--site", help="a named site of config/sites.toml")
    r.add_argument("--lat", type=float)
    r.add_argument("--lon", type=float, default=0.0)
    r.add_argument("--alt", type=float, default=0.0)
    r.add_argument("--gravity", type=float, default=None, help="measured local gravity, m/s^2")
    r.add_argument("--method", choices=("proposed", "conventional"), default="proposed")
    r.add_argument("--aiding", choices=("auto", "zupt", "reference"), default="auto")
    r.add_argument("--reference-rpy", metavar="R,P,Y")
    r.add_argument("--reference-sigma-deg", type=float, default=1e-5)
    r.add_argument("--message", choices=("HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU", "sensor_combined"))
    r.add_argument("--sysid", type=int)
    r.add_argument("--sensor", default="industrial-mems", help="sensor profile name or .toml path")
    r.add_argument("--coarse-s", type=float, default=30.0)
    r.add_argument("--fine-s", type=float, default=None,
                   help="longest fine alignment, s of vehicle time (default: the sensor profile's max_fine_s)")
    r.add_argument("--no-early-stop", action="store_true",
                   help="keep filtering to the end of the data (or of --fine-s) after convergence")
    r.add_argument("--speed", type=float, default=0.0, help="real-time factor (default 0: as fast as possible)")
    r.add_argument("--json", metavar="OUT")
    r.add_argument("--headless", action="store_true", help="print the result as JSON only")
    r.set_defaults(func=cmd_replay)
    d = sub.add_parser("demo", help="simulate a scenario and align it (offline for now)")
    d.add_argument("--scenario", default="two-position")
    d.add_argument("--seed", type=int, default=0)
    d.set_defaults(func=cmd_demo)
    return ap


def main(argv=None) -> int:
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
