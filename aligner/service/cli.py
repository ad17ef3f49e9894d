"""The ``aligner`` command line: its parser (every command's options and help) and
:func:`main`, which dispatches to the command (:mod:`aligner.service.commands`, and the
bench, noise and sim modules) and turns an error into its sentence and exit code.

Every user mistake ends in one clear sentence on stderr and a documented exit code
(:mod:`aligner.service.exits`), never a traceback; stdout carries the results.
"""

from __future__ import annotations

import argparse
import sys

from drivers.decode import INPUT_STREAMS

from .. import __version__
from ..errors import AlignerError

from .cli_output import UserError, say
from .commands import cmd_demo, cmd_list, cmd_monitor, cmd_paper, cmd_replay, cmd_run
from .exits import EXIT_BAD_INPUT, EXIT_INTERRUPTED, help_epilog


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors as bad input (exit 4, the exit table's), in one line."""

    def error(self, message):
        say(f"{self.prog.removeprefix('aligner ') if self.prog != 'aligner' else 'usage'}: {message} "
            f"(see {self.prog} --help)")
        sys.exit(EXIT_BAD_INPUT)


#: set by main() when help is asked for: the option help then lists the names
#: (sites, sensors, scenarios) found in the configuration, shipped and the user's
_HELP_NAMES = False


def _names(kind: str) -> str:
    if not _HELP_NAMES:
        return f"aligner {kind} lists them"
    try:
        from .config import catalogue

        return "one of " + ", ".join(name for name, _, _ in catalogue(kind)) + f" (aligner {kind})"
    except Exception:  # noqa: BLE001 - a broken user configuration must not break --help
        return f"aligner {kind} lists them"


_FORMATTER = argparse.RawDescriptionHelpFormatter

_REPLAY_EXAMPLES = """examples:
  aligner replay flight.tlog --site zurich-sitl
  aligner replay log.ulg --lat 47.397 --lon 8.546 --alt 488 --sensor tactical --json result.json
  aligner replay log.bin --lat 34.35 --lon 108.9 --headless | jq .status
"""
_RUN_EXAMPLES = """examples:
  aligner run --connect /dev/ttyACM0,115200 --site zurich-sitl
  aligner run --connect udpin:0.0.0.0:14550 --lat -35.363 --lon 149.165 --alt 584
  aligner run --connect tcp:127.0.0.1:5760 --site canberra-sitl --headless --json result.json
  aligner run --daemon --headless --connect /dev/ttyAMA0,921600 --site my-field --json /var/lib/aligner/result.json
"""


def _alignment_options(r):
    """Options shared by replay and run; None means "not given" (settings decide)."""
    r.add_argument("--config", metavar="FILE", help="a TOML config file (every key: config/default.toml)")
    r.add_argument("--site", metavar="NAME", help=f"a named site: {_names('sites')}")
    r.add_argument("--lat", type=float, metavar="DEG", help="latitude, degrees north (-90..90)")
    r.add_argument("--lon", type=float, metavar="DEG", help="longitude, degrees east (the magnetometer's declination "
                                                              "depends on it)")
    r.add_argument("--alt", type=float, metavar="M", help="height above the WGS-84 ellipsoid, m (default 0)")
    r.add_argument("--gravity", type=float, metavar="M/S2",
                   help="measured local gravity, m/s^2 (default: WGS-84 normal gravity at the site)")
    r.add_argument("--method", choices=("proposed", "conventional"),
                   help="fine-alignment method (default proposed; conventional: the paper's baseline)")
    r.add_argument("--aiding", choices=("auto", "zupt", "reference"),
                   help="auto: zero velocity, the site and the magnetometer when present; zupt: no magnetometer; "
                        "reference: a known attitude (--reference-rpy) (default auto)")
    r.add_argument("--reference-rpy", metavar="R,P,Y", help="reference attitude: roll, pitch, yaw in degrees")
    r.add_argument("--reference-sigma-deg", type=float, metavar="DEG",
                   help="1-sigma of the reference attitude, degrees (default 1e-5)")
    r.add_argument("--message", choices=INPUT_STREAMS, help="the IMU message to use (default: the best stream present)")
    r.add_argument("--sysid", type=int, metavar="N", help="the vehicle's MAVLink system id (default: the first seen)")
    r.add_argument("--sensor", metavar="NAME|FILE",
                   help=f"sensor profile (noise and convergence targets): {_names('sensors')}, or a .toml path "
                        "(default industrial-mems)")
    r.add_argument("--coarse-s", type=float, metavar="S", help="coarse window, s of vehicle time (default 30)")
    r.add_argument("--fine-s", type=float, metavar="S",
                   help="longest fine alignment, s of vehicle time (default: the sensor profile's max_fine_s)")
    r.add_argument("--no-early-stop", dest="early_stop", action="store_const", const=False,
                   help="keep filtering to the end of the data (or of --fine-s) after convergence")
    r.add_argument("--json", metavar="OUT", help="write the result (aligner.result/1) here; the directory must exist")
    r.add_argument("--headless", action="store_const", const=True,
                   help="no tables or dashboard: JSON lines on stdout")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="aligner", description="Static pre-flight alignment of a strapdown INS.",
                 epilog=help_epilog(), formatter_class=_FORMATTER)
    ap.add_argument("--version", action="version", version=f"aligner {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("paper", help="the paper's Tables 2 and 3 beside ours (scenario 'paper')",
                       epilog="example:\n  aligner paper --seed 3 --json paper.json\n\n" + help_epilog(),
                       formatter_class=_FORMATTER)
    p.add_argument("--seed", type=int, default=0, metavar="N", help="the simulation's random seed (default 0)")
    p.add_argument("--json", metavar="OUT", help="write the comparison as JSON (schema aligner.paper/1)")
    p.add_argument("--normal-gravity", action="store_true", help="use the WGS-84 normal gravity model, not the measured value")
    p.set_defaults(func=cmd_paper)
    r = sub.add_parser("replay", help="align a recorded log (MAVLink .tlog, PX4 .ulg, ArduPilot .bin)",
                       epilog=_REPLAY_EXAMPLES + "\n" + help_epilog(), formatter_class=_FORMATTER)
    r.add_argument("path", help="the log: .tlog (MAVLink), .ulg (PX4) or .bin (ArduPilot DataFlash)")
    _alignment_options(r)
    r.add_argument("--speed", type=float, default=0.0, metavar="X",
                   help="real-time factor: 1 replays at the log's pace (default 0: as fast as possible)")
    r.set_defaults(func=cmd_replay)
    n = sub.add_parser("run", help="align a vehicle over a live MAVLink link (dashboard, or --headless JSON lines)",
                       epilog=_RUN_EXAMPLES + "\n" + help_epilog(), formatter_class=_FORMATTER)
    n.add_argument("--connect", metavar="URL", help="udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT "
                                                    "or DEVICE[,BAUD] (e.g. /dev/ttyACM0,115200)")
    _alignment_options(n)
    n.add_argument("--imu-rate-hz", type=float, metavar="HZ", help="IMU message rate to ask the autopilot for, Hz "
                                                                   "(default 100)")
    n.add_argument("--wait-for-turn", dest="wait_for_turn", action="store_const", const=True,
                   help="once the aligner asks for a turn (one orientation leaves the level or a gyrocompass heading "
                        "above its target), wait for it until the fine limit instead of stopping with the advice")
    n.add_argument("--daemon", action="store_const", const=True,
                   help="stay up: wait for the vehicle however long, reconnect, publish the result at 1 Hz, align "
                        "again after the vehicle moves and rests or reboots; --json keeps the best result (marked "
                        "stale while the link is quiet)")
    n.add_argument("--no-send", dest="send", action="store_const", const=False, help="listen only: send nothing")
    n.add_argument("--timeout-s", type=float, metavar="S",
                   help="wall seconds without IMU data before link_lost (default 5); with --daemon: before the link "
                        "counts as quiet (the daemon waits on)")
    n.add_argument("--log-tlog", metavar="FILE", help="record the raw link, both directions (the directory must exist)")
    n.add_argument("--log-level", choices=("debug", "info", "warning", "error"),
                   help="log lines on stderr from this level (default info with --daemon, else warning)")
    n.add_argument("--component-id", type=int, metavar="N", help="our MAVLink component id, 1-254 (default 191)")
    n.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing secret (file readable by its owner only)")
    n.add_argument("--signed-only", action="store_const", const=True,
                   help="refuse unsigned input (the default with --signing-key; wrongly signed and replayed input "
                        "is always refused)")
    n.add_argument("--allow-unsigned", action="store_const", const=True,
                   help="with --signing-key: also accept input that carries no signature")
    n.add_argument("--attitude-rate-hz", type=float, metavar="HZ", help="ATTITUDE_QUATERNION_COV rate, Hz (default 2)")
    n.add_argument("--write-params", action="store_true",
                   help="after a converged result, write the gyro offsets (ArduPilot INS_GYROFFS_*, PX4 CAL_GYRO0_*OFF): "
                        "the current value plus the residual, confirmed by the echo")
    n.add_argument("--write-heading", action="store_true",
                   help="after an aligned result whose heading came from the gyrocompass or a reference, send it to "
                        "the autopilot's compass calibration (MAV_CMD_FIXED_MAG_CAL_YAW), confirmed by its ACK")
    n.add_argument("--heading-max-sigma-deg", type=float, metavar="DEG",
                   help="with --write-heading: the largest heading sigma that is sent (default 1)")
    n.add_argument("--dry-run", action="store_true",
                   help="with --write-params or --write-heading: show what would be done, change nothing")
    n.set_defaults(func=cmd_run)
    o = sub.add_parser("monitor", help="watch aligners on a link (estimates nothing): the operator's dashboard",
                       epilog="examples:\n  aligner monitor --connect udpin:0.0.0.0:14550\n"
                              "  aligner monitor --connect udpin:127.0.0.1:14551 --headless --until-result\n\n"
                              + help_epilog(), formatter_class=_FORMATTER)
    o.add_argument("--connect", metavar="URL", required=True, help="where the aligners publish (as for run --connect)")
    o.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing secret (file readable by its owner only)")
    o.add_argument("--allow-unsigned", action="store_true",
                   help="with --signing-key: also accept aligners that do not sign")
    o.add_argument("--headless", action="store_true", help="JSON lines instead of the dashboard")
    o.add_argument("--json", metavar="OUT", help="write what was seen at the end (aligner.monitor/1)")
    o.add_argument("--duration-s", type=float, metavar="S", help="stop after this many wall seconds")
    o.add_argument("--until-result", action="store_true", help="stop once every aligner seen has published a result")
    o.set_defaults(func=cmd_monitor)
    from .bench import add_parser as _bench_parser

    _bench_parser(sub)
    from .noise_cmd import add_parser as _noise_parser

    _noise_parser(sub)
    m = sub.add_parser("sim", help="the emulated vehicle: stream a scenario over a link, or write it as a tlog "
                                   "(aligner sim --help)", add_help=False)
    m.add_argument("sim_args", nargs=argparse.REMAINDER)  # (main() hands these to sim.vehicle_cli)
    d = sub.add_parser("demo", help="the emulated vehicle and the live aligner together, with the dashboard",
                       epilog="examples:\n  aligner demo\n  aligner demo --scenario mems --speed 20 --headless\n"
                              "  aligner demo --offline --scenario paper\n  aligner demo --guided\n\n" + help_epilog(),
                       formatter_class=_FORMATTER)
    d.add_argument("--scenario", default=None, metavar="NAME",
                   help=f"the simulated scenario: {_names('scenarios')} (default two-position; self-tactical with "
                        "--guided)")
    d.add_argument("--seed", type=int, default=0, metavar="N", help="the simulation's random seed (default 0)")
    d.add_argument("--speed", type=float, default=10.0, metavar="X",
                   help="the vehicle's time factor, vehicle s per wall s (default 10)")
    d.add_argument("--flavor", choices=("px4", "ardupilot"), default="px4", help="the emulated autopilot (default px4)")
    d.add_argument("--method", choices=("proposed", "conventional"), default="proposed",
                   help="fine-alignment method (default proposed)")
    d.add_argument("--headless", action="store_true", help="JSON lines instead of the dashboard")
    d.add_argument("--json", metavar="OUT", help="write the result (aligner.result/1); the directory must exist")
    d.add_argument("--offline", action="store_true", help="no link: align the simulated scenario with both methods")
    d.add_argument("--guided", action="store_true",
                   help="the guided turn: the vehicle stands in one orientation and turns when the aligner asks")
    d.set_defaults(func=cmd_demo)
    _list_parsers(sub)
    return ap


_LISTS = {  # command -> (what it lists, where the user's go in the user's configuration directory)
    "sites": ("the named sites (--site NAME)", "[sites.NAME] tables in sites.toml"),
    "sensors": ("the sensor profiles (--sensor NAME)", "sensors/NAME.toml"),
    "scenarios": ("the simulator's scenarios (aligner sim/demo --scenario NAME)", "scenarios/NAME.toml"),
}


def _list_parsers(sub) -> None:
    from ..configfiles import user_dir

    home = user_dir() or "$XDG_CONFIG_HOME/aligner"
    for command, (what, files) in _LISTS.items():
        ls = sub.add_parser(command, help=f"list {what}: shipped and the user's, one line each",
                            description=f"List {what}, one line each: name, summary, origin (shipped, user, or a "
                                        f"user's that overrides a shipped one of its name).",
                            epilog=f"Add your own as {files} in {home}.")
        ls.set_defaults(func=cmd_list)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["sim"]:  # the emulated vehicle parses its own options
        from sim.vehicle_cli import main as sim_main

        return sim_main(argv[1:])
    global _HELP_NAMES
    _HELP_NAMES = any(a in ("-h", "--help") for a in argv)
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "func", None):
        ap.print_help()
        return EXIT_BAD_INPUT
    try:
        return args.func(args)
    except AlignerError as exc:
        say(exc)
        return getattr(exc, "exit_code", 1)
    except UserError as exc:
        say(exc)
        return exc.code
    except KeyboardInterrupt:
        say("interrupted")
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
