"""``make demo``: the emulated vehicle and the live aligner end with an aligned result."""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def test_make_demo_headless_ends_aligned(tmp_path):
    out = tmp_path / "demo.json"
    pr = subprocess.run(["make", "-s", "demo", f"ARGS=--headless --speed 30 --json {out}"], cwd=ROOT,
                        capture_output=True, text=True, timeout=300)
    assert pr.returncode == 0, pr.stderr[-2000:]
    events = [json.loads(x) for x in pr.stdout.splitlines() if x.startswith("{")]
    phases = [e["phase"] for e in events if e["event"] == "phase"]
    assert phases[:1] == ["waiting_for_imu"] and {"waiting_for_rest", "coarse", "fine", "result"} <= set(phases)
    doc = json.loads(out.read_text())
    assert doc["status"] == "aligned" and doc["attitude"]["heading_source"] == "gyrocompass"
    # two-position: the turn makes the heading observable; the truth ends at 45 + 180 deg
    err = (doc["attitude"]["yaw_deg"] - 225.0 + 180) % 360 - 180
    assert abs(err) < 3 * doc["attitude"]["sigma_deg"][2] and doc["attitude"]["sigma_deg"][2] < 0.5
    assert np.isfinite(doc["input"]["rate_hz"]) and doc["input"]["autopilot"] == "PX4"


def _aligner(*args, timeout=300):
    import os
    import sys

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "aligner", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, env=env)


def test_demo_guided_headless_turns_when_told_and_says_it_was_enough(tmp_path):
    out = tmp_path / "demo.json"
    pr = _aligner("demo", "--guided", "--headless", "--speed", "30", "--json", str(out))
    assert pr.returncode == 0, pr.stderr[-2000:]
    events = [json.loads(x) for x in pr.stdout.splitlines() if x.startswith("{")]
    states = [e["guidance"]["state"] for e in events if e["event"] == "guidance"]
    assert states == ["turn", "turning", "resting", "enough"], states
    doc = json.loads(out.read_text())
    g = doc["guidance"]
    assert doc["status"] == "aligned" and g["state"] == "enough"
    assert g["heading_sigma_before_deg"] > 5.0 > 0.5 >= g["heading_sigma_after_deg"]
    # self-tactical turned 90 deg when told: the truth ends at 45 + 90 deg
    err = (doc["attitude"]["yaw_deg"] - 135.0 + 180) % 360 - 180
    assert abs(err) < 3 * doc["attitude"]["sigma_deg"][2] + 0.05, (err, doc["attitude"])


def test_demo_guided_offline_is_bad_input_in_one_sentence():
    pr = _aligner("demo", "--guided", "--offline", timeout=60)
    assert pr.returncode == 4 and pr.stdout == "" and pr.stderr.count("\n") == 1, (pr.stdout, pr.stderr)
    assert "--guided" in pr.stderr and "Traceback" not in pr.stderr
