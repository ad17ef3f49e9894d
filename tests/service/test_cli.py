import json
import subprocess
import sys

import pytest

from aligner.service.cli import main


@pytest.mark.slow
def test_paper_json_schema_and_numbers(tmp_path):
    out = tmp_path / "paper.json"
    assert main(["paper", "--seed", "1", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["schema"] == "aligner.paper/1"
    assert doc["truth"]["accel_bias_ug"] == [250.0, -200.0, -250.0]
    assert doc["truth"]["gyro_bias_dph"] == [2.0, 1.5, 2.5]
    assert doc["paper"]["conventional"]["accel_bias_ug"][0] == 506.7384
    assert doc["paper"]["proposed"]["gyro_bias_dph"][2] == 2.4994
    for m in ("conventional", "proposed"):
        R = doc["ours"][m]
        assert set(R["accel_bias"]) >= {"value_ug", "sigma_ug", "observable"}
        assert set(R["gyro_bias"]) >= {"value_dph", "sigma_dph", "observable"}
        for i in range(3):
            assert R["accel_bias"]["observable"][i] and R["gyro_bias"]["observable"][i]
            assert abs(R["accel_bias"]["value_ug"][i] - doc["truth"]["accel_bias_ug"][i]) < 3.5 * R["accel_bias"]["sigma_ug"][i]
            assert abs(R["gyro_bias"]["value_dph"][i] - doc["truth"]["gyro_bias_dph"][i]) < 3.5 * R["gyro_bias"]["sigma_dph"][i]


def test_demo_runs_offline(capsys):
    assert main(["demo", "--offline", "--scenario", "mems", "--seed", "2"]) == 0
    out = capsys.readouterr().out
    assert "magnetometer" in out and "unobservable" in out


@pytest.mark.slow
def test_user_mistakes_give_one_sentence_and_an_exit_code():
    p = subprocess.run([sys.executable, "-m", "aligner", "demo", "--scenario", "no-such"], capture_output=True, text=True)
    assert p.returncode == 4
    assert "unknown scenario 'no-such'" in p.stderr and "Traceback" not in p.stderr
    p = subprocess.run([sys.executable, "-m", "aligner", "paper", "--json", "/proc/forbidden/x.json"], capture_output=True, text=True)
    assert p.returncode == 4 and "cannot write" in p.stderr and "Traceback" not in p.stderr


def test_replay_with_a_named_site_and_bad_site_names(tmp_path):
    from sim.scenario import simulate
    from sim.tlog import write_tlog

    r = simulate("mems", 0, duration_s=40.0)
    p = tmp_path / "m.tlog"
    write_tlog(p, r.imu)
    out = tmp_path / "r.json"
    code = main(["replay", str(p), "--site", "scenario", "--coarse-s", "10", "--json", str(out), "--headless"])
    doc = json.loads(out.read_text())
    assert code == 0 and doc["status"] == "aligned" and abs(doc["site"]["lat_deg"] - 34.35) < 1e-9
    pr = subprocess.run([sys.executable, "-m", "aligner", "replay", str(p), "--site", "atlantis"], capture_output=True, text=True)
    assert pr.returncode == 4 and "a named site (" in pr.stderr and "'atlantis'" in pr.stderr and "Traceback" not in pr.stderr
    pr = subprocess.run([sys.executable, "-m", "aligner", "replay", str(p)], capture_output=True, text=True)
    assert pr.returncode == 4 and "give the site" in pr.stderr


@pytest.mark.slow
def test_aligner_sim_writes_a_log_and_refuses_an_unknown_scenario(tmp_path):
    out = tmp_path / "v.tlog"
    pr = subprocess.run([sys.executable, "-m", "aligner", "sim", "--scenario", "mems", "--out", str(out),
                         "--duration-s", "5"], capture_output=True, text=True, timeout=120)
    assert pr.returncode == 0 and out.stat().st_size > 10000, pr.stderr
    pr = subprocess.run([sys.executable, "-m", "aligner", "sim", "--scenario", "nonesuch", "--out", str(out)],
                        capture_output=True, text=True, timeout=120)
    assert pr.returncode == 4 and "nonesuch" in pr.stderr and "Traceback" not in pr.stderr


def test_a_replay_shows_progress_on_a_terminal_and_nothing_when_piped(tmp_path):
    import os
    import pty
    import select

    from sim.scenario import simulate
    from sim.tlog import write_tlog

    r = simulate("mems", 0, duration_s=120.0)
    log = tmp_path / "m.tlog"
    write_tlog(log, r.imu)
    argv = [sys.executable, "-m", "aligner", "replay", str(log), "--site", "scenario", "--no-early-stop", "--coarse-s", "10"]
    m, s = pty.openpty()  # stderr on a terminal
    p = subprocess.Popen(argv + ["--json", str(tmp_path / "a.json")], stdin=s, stdout=subprocess.DEVNULL, stderr=s)
    os.close(s)
    seen = b""
    for _ in range(10000):  # bounded: reads
        if not select.select([m], [], [], 60)[0]:
            break
        try:
            chunk = os.read(m, 65536)
        except OSError:  # the terminal closed with the process
            break
        if not chunk:
            break
        seen += chunk
    os.close(m)
    assert p.wait(timeout=60) == 0
    assert b"of 120 s of the log" in seen or b"of 119 s of the log" in seen, seen[-400:]
    pr = subprocess.run(argv + ["--json", str(tmp_path / "b.json")], capture_output=True, text=True, timeout=120)
    assert pr.returncode == 0 and pr.stderr == "" and "of the log" not in pr.stdout
    assert json.loads((tmp_path / "a.json").read_text())["attitude"] == json.loads((tmp_path / "b.json").read_text())["attitude"]


def test_signing_options_without_a_key_or_together_are_one_sentence(tmp_path, capsys):
    key = tmp_path / "key"
    key.write_text("a passphrase\n")
    key.chmod(0o600)
    cases = [(["--allow-unsigned"], "--allow-unsigned needs --signing-key"),
             (["--signed-only"], "--signed-only needs --signing-key"),
             (["--signing-key", str(key), "--allow-unsigned", "--signed-only"], "contradict each other")]
    for extra, text in cases:
        assert main(["run", "--connect", "udpin:127.0.0.1:9", "--lat", "34", "--lon", "58", "--headless", *extra]) == 4
        err = capsys.readouterr().err
        assert text in err and err.count("\n") == 1 and "Traceback" not in err
    assert main(["monitor", "--connect", "udpin:127.0.0.1:9", "--allow-unsigned", "--headless"]) == 4
    assert "--allow-unsigned needs --signing-key" in capsys.readouterr().err


def test_headless_replay_refused_says_it_in_one_line_on_stderr(shared_data_dir):
    """--headless puts the result on stdout as JSON; a refused log (RAW_IMU and SCALED_IMU2
    at 4 Hz, armed) is also one sentence on stderr, as without --headless."""
    pr = subprocess.run([sys.executable, "-m", "aligner", "replay", str(shared_data_dir / "ardupilot-sitl-vtol.tlog"),
                         "--site", "canberra-sitl", "--headless"], capture_output=True, text=True, timeout=120)
    assert pr.returncode == 4
    assert json.loads(pr.stdout.strip().splitlines()[-1])["status"] == "bad_input"
    lines = pr.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("aligner: bad_input: ") and "4.17 Hz" in lines[0], pr.stderr
