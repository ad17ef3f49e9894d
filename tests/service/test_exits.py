"""The exit codes: one table (aligner.record.EXIT_CODES), and the README, --help, the errors
and the processes agree with it."""

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from aligner import errors
from aligner.record import EXIT_CODES, STATUS_EXIT
from aligner.service.cli import main
from aligner.service.exits import SIGNAL_EXIT, exit_for

from ._peer import free_port

ROOT = Path(__file__).resolve().parents[2]
CMD = [sys.executable, "-m", "aligner"]


def test_a_signal_exits_with_a_code_of_the_table_for_interrupted():
    interrupted = {code for code, status, _ in EXIT_CODES if status == "interrupted"}
    assert set(SIGNAL_EXIT.values()) == interrupted == {128 + signal.SIGINT, 128 + signal.SIGTERM}
    assert exit_for("aligned", "SIGTERM") == 128 + signal.SIGTERM and exit_for("aligned", "quit") == 128 + signal.SIGINT


def test_the_readme_table_is_the_exit_table():
    rows = re.findall(r"^\|\s*(\d+)\s*\|\s*([\w-]+)\s*\|", (ROOT / "README.md").read_text(), re.M)
    assert rows, "the README has no exit-code table (| code | status | meaning |)"
    assert [(int(c), None if s == "-" else s) for c, s in rows] == [(c, s) for c, s, _ in EXIT_CODES]


@pytest.mark.parametrize("command", [[], ["run"], ["replay"], ["demo"], ["monitor"], ["paper"], ["bench"], ["noise"]])
def test_help_shows_the_exit_table(command, capsys):
    with pytest.raises(SystemExit) as ex:
        main(command + ["--help"])
    assert ex.value.code == 0
    out = capsys.readouterr().out
    flat = " ".join(out.split())
    for code, _, meaning in EXIT_CODES:
        assert f"{code} {meaning}" in flat, (code, meaning)
    if command in (["run"], ["replay"], ["demo"], ["monitor"], ["bench"], ["noise"]):
        assert "examples:" in out


def _subcommands():
    import argparse

    from aligner.service.cli import build_parser

    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return sub.choices


def test_every_option_of_every_command_says_what_it_is():
    """No option without a description in --help (sim has its own parser)."""
    missing = []
    for name, p in _subcommands().items():
        for a in p._actions:
            if a.option_strings and a.help in (None, "") and "-h" not in a.option_strings:
                missing.append(f"{name} {a.option_strings[0]}")
            if not a.option_strings and a.dest not in ("sim_args",) and not a.help:
                missing.append(f"{name} {a.dest}")
    assert not missing, missing


def test_the_errors_exit_codes_are_the_tables():
    assert errors.ConfigError.exit_code == errors.BadInputError.exit_code == STATUS_EXIT["bad_input"] == 4
    assert errors.NoDataError.exit_code == STATUS_EXIT["no_data"]
    assert errors.NotStationaryError.exit_code == STATUS_EXIT["motion"]
    assert errors.NotConvergedError.exit_code == STATUS_EXIT["not_converged"]
    assert errors.NumericalError.exit_code == STATUS_EXIT["failed"]
    assert errors.LinkError.exit_code == STATUS_EXIT["link_lost"]
    assert exit_for("aligned", "SIGTERM") == 143 and exit_for("interrupted", "quit") == 130
    assert exit_for("interrupted") == 130 and exit_for("no-such-status") == 1
    assert len({c for c, _, _ in EXIT_CODES}) == len(EXIT_CODES)


@pytest.mark.parametrize("argv, words", [
    (["run", "--no-such-option"], "unrecognized arguments"),
    (["replay"], "the following arguments are required: path"),
    (["run", "--method", "fast"], "invalid choice"),
    (["replay", "x.tlog", "--lat", "47", "--speed", "-1"], "--speed -1"),
    (["run", "--connect", "udpin:127.0.0.1:9", "--lat", "47", "--lon", "8", "--dry-run"], "--write-params"),
    (["run", "--connect", "udpin:127.0.0.1:9", "--lat", "47", "--lon", "8", "--json", "/nonexistent/dir/r.json"],
     "No such file or directory"),
    (["run", "--connect", "udpin:127.0.0.1:9", "--lat", "47", "--lon", "8", "--log-tlog", "/etc/passwd/x.tlog"],
     "Not a directory"),
])
def test_usage_errors_and_bad_paths_are_bad_input_in_one_line(argv, words):
    pr = subprocess.run(CMD + argv, capture_output=True, text=True, timeout=60)
    assert pr.returncode == 4, pr.stderr
    lines = pr.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and lines[0].startswith("aligner"), pr.stderr
    assert pr.stdout == ""
    assert not Path("/nonexistent/dir").exists()  # nothing created unasked


def test_a_port_in_use_is_bad_input_with_the_os_words():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        pr = subprocess.run(CMD + ["run", "--connect", f"udpin:127.0.0.1:{port}", "--lat", "47", "--lon", "8",
                                   "--timeout-s", "1"], capture_output=True, text=True, timeout=60)
    assert pr.returncode == 4 and "Address already in use" in pr.stderr and "Traceback" not in pr.stderr


def test_lat_without_lon_is_warned():
    port = free_port()
    pr = subprocess.run(CMD + ["run", "--connect", f"udpin:127.0.0.1:{port}", "--lat", "47", "--timeout-s", "0.5",
                               "--headless"], capture_output=True, text=True, timeout=60)
    assert pr.returncode == 6 and "no --lon" in pr.stderr and "declination" in pr.stderr


def _wait_line(stream, pred, limit=400):
    for _ in range(limit):  # bounded: lines, not seconds
        line = stream.readline()
        if not line:
            return None
        if pred(line):
            return line
    return None


def test_two_signals_in_fine_alignment_still_leave_the_result_line_and_the_json(tmp_path):
    """SIGINT twice, 10 ms apart (a double Ctrl-C), 10 s into fine alignment: exit 130,
    status interrupted with the estimate so far, as the last stdout line and in the file."""
    port = free_port()
    out = tmp_path / "r.json"
    veh = subprocess.Popen(CMD + ["sim", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", "mems", "--speed", "10"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    run = subprocess.Popen(CMD + ["run", "--connect", f"udpin:127.0.0.1:{port}", "--site", "scenario", "--coarse-s", "10",
                                  "--no-early-stop", "--headless", "--json", str(out)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        fine = _wait_line(run.stdout, lambda s: '"phase": "fine"' in s and '"event": "status"' in s)
        assert fine is not None, run.stderr.read() if run.poll() is not None else "no fine phase"
        run.send_signal(signal.SIGINT)
        time.sleep(0.01)
        run.send_signal(signal.SIGINT)
        rest, err = run.communicate(timeout=60)
    finally:
        for p in (run, veh):
            if p.poll() is None:
                p.kill()
                p.wait()
    assert run.returncode == 130 and "Traceback" not in err, err
    last = json.loads(rest.strip().splitlines()[-1])
    assert last["event"] == "result" and last["result"]["status"] == "interrupted"
    doc = json.loads(out.read_text())
    assert doc["status"] == "interrupted" and doc["interrupted"] == "SIGINT" and doc["attitude"] is not None


def test_the_daemon_tells_systemd_ready_and_watchdog_and_logs_for_journald(tmp_path):
    """Type=notify: READY=1 once listening, WATCHDOG=1 at half WATCHDOG_USEC; log lines with
    journald's priority prefix; SIGTERM twice: exit 143, the result line and the file."""
    addr = str(tmp_path / "notify")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(addr)
    sock.settimeout(10.0)
    out = tmp_path / "r.json"
    env = dict(os.environ, NOTIFY_SOCKET=addr, WATCHDOG_USEC="200000", JOURNAL_STREAM="8:1")
    p = subprocess.Popen(CMD + ["run", "--daemon", "--headless", "--connect", f"udpin:127.0.0.1:{free_port()}", "--lat",
                                "47", "--lon", "8", "--timeout-s", "0.3", "--json", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    got = []
    try:
        for _ in range(50):  # bounded: datagrams
            got.append(sock.recv(4096).decode())
            if any("READY=1" in g for g in got) and sum("WATCHDOG=1" in g for g in got) >= 2:
                break
        quiet = _wait_line(p.stdout, lambda s: '"event": "link"' in s)  # past --timeout-s: quiet, still up
        assert quiet is not None and '"quiet"' in quiet
        p.send_signal(signal.SIGTERM)
        time.sleep(0.01)
        p.send_signal(signal.SIGTERM)
        so, se = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        sock.close()
    assert any("READY=1" in g for g in got) and sum("WATCHDOG=1" in g for g in got) >= 2, got
    assert p.returncode == 143, se
    assert "<4>aligner.live: no IMU data" in se and "waiting for the vehicle" in se  # quiet, not ended
    assert json.loads(so.strip().splitlines()[-1])["result"]["status"] == "interrupted"
    assert json.loads(out.read_text())["interrupted"] == "SIGTERM"


@pytest.mark.parametrize("connect, words", [
    ("/dev/ttyNO-SUCH-DEVICE,115200", "no such device /dev/ttyNO-SUCH-DEVICE"),
    ("tcp:127.0.0.1:{port}", "connection refused by 127.0.0.1:{port}"),
])
def test_link_errors_are_named(connect, words):
    port = free_port()  # (a UDP port: nothing listens on its TCP twin either)
    connect, words = connect.format(port=port), words.format(port=port)
    pr = subprocess.run(CMD + ["run", "--connect", connect, "--lat", "47", "--lon", "8", "--timeout-s", "1"],
                        capture_output=True, text=True, timeout=60)
    assert pr.returncode == 6, pr.stderr
    last = pr.stderr.strip().splitlines()[-1]
    assert last.startswith("aligner: link_lost") and words in last, pr.stderr


def test_permission_denied_names_the_group_to_join(tmp_path):
    import errno
    import grp

    from drivers.links import describe_link_error, parse_url

    dev = tmp_path / "ttyUSB9"
    dev.write_bytes(b"")
    group = grp.getgrgid(dev.stat().st_gid).gr_name
    text = describe_link_error(parse_url(f"{dev},57600"), OSError(errno.EACCES, "Permission denied"))
    assert f"permission denied on {dev}" in text and f"usermod -aG {group} $USER" in text
