"""``aligner noise`` on simulator tlogs written by ``aligner sim``, and on bad input."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from aligner import units as u
from aligner.configfiles import load_sensor_profile, sensor_profile_names
from aligner.service.cli import main

from ._peer import free_port

ARW, VRW = 0.3, 120.0  # deg/sqrt(h), micro-g/sqrt(Hz): the simulated sensor's white noise
RATE, DURATION = 200.0, 300.0

SCENARIO = f"""
name = "noise-bench"
description = "industrial MEMS IMU at rest, for aligner noise"
sensor = "industrial-mems"
rate_hz = {RATE}
duration_s = {DURATION}
message = "HIGHRES_IMU"

[site]
lat_deg = 34.35
lon_deg = 58.68
alt_m = 1100.0

[attitude]
roll_deg = 2.0
pitch_deg = -1.5
yaw_deg = 45.0

[imu]
accel_bias_mg = [20.0, -15.0, 30.0]
gyro_bias_dps = [0.3, -0.2, 0.25]
arw_deg_rth = {ARW}
vrw_ug_rthz = {VRW}

[mag]
hard_iron_mgauss = [30.0, -20.0, 10.0]
noise_mgauss = 2.0
year = 2026.5

[aiding]
zupt = true
position = true
reference = false
magnetometer = true
"""

MOTION = """
[[motion]]
kind = "yaw_turn"
start_s = 100.0
angle_deg = 90.0
rate_deg_s = 18.0
ramp_s = 0.5
"""


def _scenario(tmp_path, extra=""):
    p = tmp_path / "noise-bench.toml"
    p.write_text(SCENARIO + extra)
    return p


def _sim_tlog(tmp_path, seed, extra=""):
    out = tmp_path / f"s{seed}.tlog"
    assert main(["sim", "--scenario", str(_scenario(tmp_path, extra)), "--seed", str(seed), "--out", str(out)]) == 0
    return out


def _noise(path, tmp_path, *more):
    js = tmp_path / f"{path.stem}.json"
    code = main(["noise", str(path), "--json", str(js), *more])
    return code, json.loads(js.read_text()) if js.exists() else None


def test_white_noise_inside_its_intervals_over_seeds(tmp_path, capsys):
    # 4 seeds x 3 axes x 2 sensors: each 95 % interval holds the simulated value; 20 of 24
    # at least (P(fewer) = 0.6 % if the intervals hold their confidence)
    inside, n, err = 0, 0, []
    for seed in range(4):
        code, doc = _noise(_sim_tlog(tmp_path, seed), tmp_path)
        assert code == 0
        for sensor, key, truth in (("gyro", "arw_deg_rth", ARW), ("accel", "vrw_ug_rthz", VRW)):
            for ax in "xyz":
                f = doc[sensor][ax][key]
                lo, hi = f["interval"]
                inside += lo <= truth <= hi
                n += 1
                err.append(f["value"] / truth - 1.0)
    assert inside >= 20, (inside, n)
    # 60 000 samples: the white noise to a few per cent (its 1-sigma is about 0.5 %)
    assert np.max(np.abs(err)) < 0.03, err
    out = capsys.readouterr().out
    assert "rest used 300.0 s of 300.0 s" in out and "closest profile: industrial-mems" in out


def test_json_schema_keys_and_intervals(tmp_path):
    code, doc = _noise(_sim_tlog(tmp_path, 7), tmp_path)
    assert code == 0 and doc["schema"] == "aligner.noise/1"
    keys = {"gyro": ("arw_deg_rth", "bias_instability_dph", "rrw_deg_h_rth"),
            "accel": ("vrw_ug_rthz", "bias_instability_ug", "rrw_ug_rth")}
    for sensor, names in keys.items():
        assert set(doc[sensor]) == {"x", "y", "z"}
        for ax in "xyz":
            for k in names:
                f = doc[sensor][ax][k]
                lo, hi = f["interval"]
                assert 0.0 <= lo <= f["value"] <= hi, (sensor, ax, k, f)
            c = doc[sensor][ax]["allan"]
            assert len(c["tau_s"]) == len(c["adev"]) == len(c["lo"]) == len(c["hi"]) >= 10
            assert all(a <= b for a, b in zip(c["tau_s"], c["tau_s"][1:]))
    assert doc["rest"]["seconds"] == pytest.approx(DURATION, abs=1.0) and doc["rest"]["runs"] == 1
    assert doc["input"]["rate_hz"] == pytest.approx(RATE) and doc["input"]["message"] == "HIGHRES_IMU"
    assert doc["closest_profile"]["name"] in sensor_profile_names()
    assert set(doc["profile_distances"]) == set(sensor_profile_names())
    assert doc["confidence"] == 0.95


def test_only_the_rest_is_used(tmp_path):
    # a 90 deg turn at 100 s: its 5.5 s (and the detector's settling) are left out, two runs
    code, doc = _noise(_sim_tlog(tmp_path, 3, MOTION), tmp_path)
    assert code == 0
    r = doc["rest"]
    assert r["runs"] == 2 and DURATION - 12.0 < r["seconds"] < DURATION - 5.0, r  # (the detector settles in 2-6 s)
    for ax in "xyz":  # the turn's 18 deg/s would swamp a 0.3 deg/sqrt(h) white noise
        lo, hi = doc["gyro"][ax]["arw_deg_rth"]["interval"]
        assert lo <= ARW * 1.05 and hi >= ARW * 0.95


def test_written_profile_loads_and_replay_runs_on_it(tmp_path):
    tlog = _sim_tlog(tmp_path, 11)
    prof = tmp_path / "my-imu.toml"
    code, doc = _noise(tlog, tmp_path, "--out", str(prof))
    assert code == 0 and doc["profile_written"] == str(prof)
    s = load_sensor_profile(prof)
    closest = load_sensor_profile(doc["closest_profile"]["name"])
    # the largest axis's white noise, and the closest profile's bias priors (said in the file)
    assert s.arw / u.ARW_DEG_RTH == pytest.approx(max(doc["gyro"][a]["arw_deg_rth"]["value"] for a in "xyz"), rel=1e-4)
    assert s.vrw / u.VRW_UG_RTHZ == pytest.approx(max(doc["accel"][a]["vrw_ug_rthz"]["value"] for a in "xyz"), rel=1e-4)
    assert s.gyro_bias_sigma == closest.gyro_bias_sigma and s.accel_bias_sigma == closest.accel_bias_sigma
    assert s.rest_window == closest.rest_window
    text = prof.read_text()
    assert f"from '{closest.name}'" in text and "Bias priors" in text
    out = tmp_path / "r.json"
    code = main(["replay", str(tlog), "--sensor", str(prof), "--site", "scenario", "--coarse-s", "10", "--json",
                 str(out), "--headless"])
    r = json.loads(out.read_text())
    assert code == 0 and r["status"] == "aligned", r["message"]


def test_gauss_markov_constants_are_the_processes_peak():
    from scipy.optimize import minimize_scalar

    from aligner.service.noise_report import GM_PEAK_ADEV, GM_PEAK_TAU, gauss_markov_from_allan

    def gm_adev(tau, s, T):  # the exact Allan deviation of a first-order Gauss-Markov process
        x = tau / T
        return math.sqrt(2 * s * s * T / tau * (1 - (3 - 4 * math.exp(-x) + math.exp(-2 * x)) / (2 * x)))

    res = minimize_scalar(lambda x: -gm_adev(x, 1.0, 1.0), bounds=(0.1, 10.0), method="bounded",
                          options={"xatol": 1e-9})
    assert res.x == pytest.approx(GM_PEAK_TAU, rel=1e-5) and -res.fun == pytest.approx(GM_PEAK_ADEV, rel=1e-6)
    # the converted process peaks at the flicker floor, where white and rate random walk cross
    B, N, K = 1e-5, 1e-4, 1e-7
    s, T, basis = gauss_markov_from_allan(B, N, K, [1.0, 1e6])
    tau_min = math.sqrt(3) * N / K
    assert basis == "white/rrw crossing" and T * GM_PEAK_TAU == pytest.approx(tau_min)
    assert gm_adev(tau_min, s, T) == pytest.approx(math.sqrt(2 * math.log(2) / math.pi) * B, rel=1e-5)
    assert gauss_markov_from_allan(B, N, 0.0, [1.0, 500.0])[1] == pytest.approx(500.0 / GM_PEAK_TAU)
    assert gauss_markov_from_allan(0.0, N, K, [1.0, 500.0])[0] == 0.0


def test_a_sampled_gauss_markov_peaks_where_the_constants_say():
    """The constants against samples, not the formula: the simulator's Gauss-Markov
    process (sim.imu_model.gauss_markov) through allantools' overlapping Allan deviation
    peaks at GM_PEAK_ADEV * sigma near GM_PEAK_TAU * T, so the profile a measurement writes
    (sigma, T) puts the process's peak on the floor that was measured."""
    import allantools
    import numpy as np

    from aligner.service.noise_report import GM_PEAK_ADEV, GM_PEAK_TAU
    from sim.imu_model import gauss_markov

    rate, T, sigma = 20.0, 2.0, 1.0
    taus = T * GM_PEAK_TAU * np.array([0.5, 1.0, 2.0])
    adev = []
    for seed in range(4):  # 4 seeds x 3 axes of 4000 correlation times each
        x = gauss_markov(int(8000 * T * rate), sigma, T, 1.0 / rate, np.random.default_rng(seed))
        for ax in range(3):
            _, d, _, _ = allantools.oadev(x[:, ax], rate=rate, data_type="freq", taus=taus)
            adev.append(d)
    adev = np.mean(adev, axis=0)
    # the peak: at the middle tau, the flanks an octave either side lower
    assert adev[1] == pytest.approx(GM_PEAK_ADEV * sigma, rel=0.02)
    assert adev[0] < adev[1] and adev[2] < adev[1]


def test_plot_and_its_missing_matplotlib(tmp_path, monkeypatch, capsys):
    pytest.importorskip("matplotlib")
    png = tmp_path / "allan.png"
    code, _ = _noise(_sim_tlog(tmp_path, 5), tmp_path, "--plot", str(png))
    assert code == 0 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    png.unlink()
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # an import of it now fails
    capsys.readouterr()
    code, _ = _noise(tmp_path / "s5.tlog", tmp_path, "--plot", str(png))
    err = capsys.readouterr().err
    assert code == 0 and not png.exists()
    assert err.count("\n") == 1 and "matplotlib" in err and "no plot written" in err


def _run(*args):
    return subprocess.run([sys.executable, "-m", "aligner", "noise", *args], capture_output=True, text=True,
                          timeout=120)


def test_bad_input_is_one_sentence_and_its_exit_code(tmp_path):
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(np.random.default_rng(0).integers(0, 256, 3000, dtype=np.uint8).tobytes())
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    cases = [((str(junk),), 4, "junk.tlog"), ((str(tmp_path / "none.tlog"),), 4, "no such file"),
             ((str(empty),), 3, "empty"), ((), 4, "give a log file or --connect"),
             ((str(junk), "--out", "x.txt"), 4, ".toml"), (("--connect", "nonsense"), 4, "connection string")]
    for args, rc, words in cases:
        p = _run(*args)
        assert p.returncode == rc, (args, p.returncode, p.stderr)
        assert words in p.stderr and "Traceback" not in p.stderr, (args, p.stderr)
        assert p.stderr.count("\n") == 1 and p.stdout == "", (args, p.stderr, p.stdout)


def test_a_log_in_motion_throughout_is_no_data(tmp_path):
    # rocking by 5 deg all the time: no rest to measure on
    turn = '\n[[motion]]\nkind = "sway"\namplitude_deg = 5.0\nfreq_hz = 0.5\n'
    out = tmp_path / "turning.tlog"
    assert main(["sim", "--scenario", str(_scenario(tmp_path, turn)), "--out", str(out), "--duration-s", "150"]) == 0
    p = _run(str(out))
    assert p.returncode == 3 and "s of rest in 150.0 s" in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.count("\n") == 1


def test_live_link_for_a_duration(tmp_path):
    # the emulated vehicle at 20x over loopback UDP; the recorder asks for 200 Hz and keeps
    # 60 s of the vehicle's clock
    port = free_port()
    veh = subprocess.Popen([sys.executable, "-m", "aligner", "sim", "--connect", f"udpout:127.0.0.1:{port}",
                            "--scenario", str(_scenario(tmp_path)), "--seed", "4", "--speed", "20", "--loop"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        js = tmp_path / "live.json"
        code = main(["noise", "--connect", f"udpin:127.0.0.1:{port}", "--duration", "60", "--imu-rate-hz", "200",
                     "--timeout-s", "20", "--json", str(js)])
    finally:
        veh.terminate()
        veh.wait(10)
    doc = json.loads(js.read_text())
    assert code == 0 and doc["input"]["message"] == "HIGHRES_IMU"
    assert doc["input"]["rate_hz"] == pytest.approx(RATE, rel=0.01)
    assert 60.0 <= doc["input"]["duration_s"] < 70.0 and doc["rest"]["seconds"] > 55.0
    for ax in "xyz":
        assert doc["gyro"][ax]["arw_deg_rth"]["value"] == pytest.approx(ARW, rel=0.1)
        assert doc["accel"][ax]["vrw_ug_rthz"]["value"] == pytest.approx(VRW, rel=0.1)


def test_rest_mask_read_a_chunk_at_a_time_is_the_detectors_verdict():
    # 200 s at 100 Hz with a 90 deg turn at 100 s: the verdicts read chunk by chunk (no
    # window index of every sample at once) are the detector's for the whole series
    from aligner.motion import RestDetector
    from aligner.service.noise_input import CHUNK_S, rest_mask

    rate, n = 100.0, 20_000
    rng = np.random.default_rng(4)
    t = np.arange(1, n + 1) / rate
    g = rng.normal(0.0, 1e-3, (n, 3))
    g[10_000:10_500, 2] += math.radians(18.0)
    a = rng.normal(0.0, 1e-2, (n, 3)) + [0.0, 0.0, -9.8]
    sensor = load_sensor_profile("industrial-mems")
    got = rest_mask(t, g, a, sensor, rate_hz=rate)
    det = RestDetector(window=sensor.rest_window, max_rotation=sensor.rest_max_rotation,
                       max_accel_change=sensor.rest_max_accel_change, gyro_sigma=sensor.gyro_sample_sigma(rate),
                       accel_sigma=sensor.accel_sample_sigma(rate))
    step = int(CHUNK_S * rate)
    for i in range(0, n, step):
        det.feed(t[i:i + step], g[i:i + step], a[i:i + step])
    want = det.rest_at(t)
    assert np.array_equal(got, want)
    assert 0.8 * n < got.sum() < n and not got[10_000:10_500].any()


def test_a_live_recording_is_measured_as_it_comes_as_the_file_path_would():
    # the recorder's lanes (rest detector and NoiseStream per profile) against rest_mask
    # and measure over the whole recording: 300 s at 100 Hz with a turn, batches of any
    # size; what the recorder keeps stays within a couple of detector chunks
    from types import SimpleNamespace

    from aligner.noisestream import measure
    from aligner.service.noise_input import chunk_samples, rest_mask
    from aligner.service.noise_live import _Recorder

    rate, n = 100.0, 30_000
    rng = np.random.default_rng(6)
    t = np.arange(1, n + 1) / rate
    g = rng.normal(0.0, 3e-4, (n, 3)) + [1e-4, -2e-4, 5e-5]
    g[12_000:12_500, 2] += math.radians(18.0)
    a = rng.normal(0.0, 5e-3, (n, 3)) + [0.0, 0.0, -9.8]
    sensors = {name: load_sensor_profile(name) for name in ("industrial-mems", "consumer-mems")}
    rec = _Recorder(1e9, sensors)
    rec.live = SimpleNamespace(stop=lambda why: None)
    i, held = 0, []
    while i < n:
        j = min(n, i + int(rng.integers(1, 400)))
        rec.batch(SimpleNamespace(t=t[i:j], gyro=g[i:j], accel=a[i:j]))
        i = j
        if rec.lanes:
            held.append(rec._ngroup + max(sum(len(p[0]) for p in lane.pending) for lane in rec.lanes.values()))
    rec.finish()
    assert max(held) < 3 * chunk_samples(rate)
    for name, sensor in sensors.items():
        rest = rest_mask(t, g, a, sensor, rate_hz=rate)
        lane = rec.lanes[name]
        assert lane.rest_samples == rest.sum() and 0.8 * n < rest.sum() < n
        want, got = measure(t, g, a, rest), lane.stream.result()
        assert (got.n_samples, got.n_runs) == (want.n_samples, want.n_runs)
        for tw, tg in ((want.gyro, got.gyro), (want.accel, got.accel)):
            for attr in ("white", "white_hi", "bias_instability", "rrw", "mean", "mean_se", "drift_p"):
                np.testing.assert_allclose(getattr(tg, attr), getattr(tw, attr), rtol=1e-8, err_msg=attr)



def test_notes_are_one_line_each_into_a_pipe(tmp_path, shared_data_dir):
    # the x-io recording: its Allan curves are not all white-noise ones, and the note that
    # says so is longer than a terminal's 80 columns
    js = tmp_path / "n.json"
    pr = subprocess.run([sys.executable, "-m", "aligner", "noise", str(shared_data_dir / "xio-fusion-sensor-data.csv"),
                         "--json", str(js)], capture_output=True, text=True, timeout=300)
    assert pr.returncode == 0, pr.stderr
    warnings = json.loads(js.read_text())["warnings"]
    assert any(len(w) > 80 for w in warnings), warnings
    lines = pr.stdout.splitlines()
    for w in warnings:  # each note whole on one line of the pipe, not wrapped at 80 columns
        assert f"note: {w}" in lines, (w, pr.stdout)


def test_a_profile_takes_only_the_noise_the_data_pin_down(tmp_path, shared_data_dir):
    # the PX4 bench log: 63 s of rest through PX4's on-board filter, the white-noise
    # intervals reach down to 0; the profile keeps the closest profile's values there
    out = tmp_path / "bench-imu.toml"
    js = tmp_path / "bench.json"
    assert main(["noise", str(shared_data_dir / "px4-bench-sample.ulg"), "--out", str(out), "--json", str(js)]) == 0
    doc = json.loads(js.read_text())
    closest = load_sensor_profile(doc["closest_profile"]["name"])
    prof = load_sensor_profile(str(out))
    for sensor, key, written, base in (("accel", "vrw_ug_rthz", prof.vrw, closest.vrw), ("gyro", "arw_deg_rth", prof.arw,
                                                                                         closest.arw)):
        lows = [doc[sensor][ax][key]["interval"][0] for ax in "xyz"]
        highs = [doc[sensor][ax][key]["interval"][1] for ax in "xyz"]
        pinned = [lo > 0 and hi < 3 * lo for lo, hi in zip(lows, highs)]
        assert not any(pinned), (sensor, lows, highs)  # (what the check is about)
        assert written == pytest.approx(base), (sensor, written, base)
    assert "does not pin it down" in out.read_text()
    # a long simulated rest pins the noise down: the profile carries the measured value
    tlog = _sim_tlog(tmp_path, 5)
    out2 = tmp_path / "sim-imu.toml"
    assert main(["noise", str(tlog), "--out", str(out2)]) == 0
    assert load_sensor_profile(str(out2)).arw / u.ARW_DEG_RTH == pytest.approx(ARW, rel=0.05)


def _part(path, r, i0, i1, t_shift=0.0, armed=False, t0_unix=1.7e9, index=None):
    """A slice of a simulation (or the samples ``index``) as a tlog of its own (to be joined
    to others), the vehicle's clock shifted by ``t_shift``, its heartbeats armed or not."""
    from pymavlink.dialects.v20 import common as mv

    from aligner.imu import ImuBatch
    from sim.tlog import write_tlog

    b = r.imu
    sl = slice(i0, i1) if index is None else index
    hb = mv.MAVLink_heartbeat_message(mv.MAV_TYPE_QUADROTOR, mv.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                      mv.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0, 0, mv.MAV_STATE_STANDBY, 3)
    write_tlog(path, ImuBatch(b.t[sl] + t_shift, b.gyro[sl], b.accel[sl]), t0_unix=t0_unix, heartbeat=hb)
    return path.read_bytes()


@pytest.mark.parametrize("case", ["turn", "armed", "reboot", "repeated"])
def test_a_log_read_a_chunk_at_a_time_gives_the_document_of_the_whole_log(tmp_path, monkeypatch, case):
    # the streamed reader (drivers.tlogstream, lanes as a live link) against the whole-log
    # path (read_tlog, rest_mask, measure): the same document, numbers to 1e-9
    from aligner.service import noise_cmd
    from sim.scenario import load_scenario, simulate

    sc = load_scenario(_scenario(tmp_path, MOTION if case == "turn" else ""))
    r = simulate(sc, 4)
    n = len(r.imu)
    log = tmp_path / f"{case}.tlog"
    if case == "turn":
        log.write_bytes(_part(tmp_path / "a.part", r, 0, n))
    elif case == "armed":  # disarmed for 200 s, then armed: the last 100 s are not used
        k = int(200 * RATE)
        log.write_bytes(_part(tmp_path / "a.part", r, 0, k) + _part(tmp_path / "b.part", r, k, n, armed=True))
    elif case == "reboot":  # the clock restarts at 100 s: the longer run (the last 200 s) is used
        k = int(100 * RATE)
        log.write_bytes(_part(tmp_path / "a.part", r, 0, k)
                        + _part(tmp_path / "b.part", r, k, n, t_shift=-float(r.imu.t[k]) + 0.005, t0_unix=1.7e9 + 200))
    else:  # 50 samples written twice each (a logger's repeated stamps), at 150 s
        k = int(150 * RATE)
        twice = np.concatenate([np.repeat(np.arange(k, k + 50), 2), np.arange(k + 50, n)])
        log.write_bytes(_part(tmp_path / "a.part", r, 0, k) + _part(tmp_path / "b.part", r, 0, 0, index=twice))
    docs = {}
    real = {"whole": noise_cmd.load_file, "streamed": noise_cmd.measure_tlog}

    def not_this(*a, **k):
        raise AssertionError("the other path was taken")

    for how, limit, other in (("whole", 10 ** 12, "measure_tlog"), ("streamed", 0, "load_file")):
        monkeypatch.setattr(noise_cmd, "STREAM_BYTES", limit)
        monkeypatch.setattr(noise_cmd, "load_file", real["whole"])
        monkeypatch.setattr(noise_cmd, "measure_tlog", real["streamed"])
        monkeypatch.setattr(noise_cmd, other, not_this)  # (each run takes its own path, and only it)
        js = tmp_path / f"{how}.json"
        assert main(["noise", str(log), "--json", str(js)]) == 0
        docs[how] = json.loads(js.read_text())
    a, b = docs["whole"], docs["streamed"]
    assert a["input"] == b["input"] and a["rest"] == b["rest"] and a["closest_profile"] == b["closest_profile"]
    assert sorted(a["warnings"]) == sorted(b["warnings"]), (a["warnings"], b["warnings"])
    for sensor in ("gyro", "accel"):
        for ax in "xyz":
            for k, v in a[sensor][ax].items():
                w = b[sensor][ax][k]
                if isinstance(v, dict) and "value" in v:
                    np.testing.assert_allclose([w["value"], *w["interval"]], [v["value"], *v["interval"]], rtol=1e-9,
                                               atol=1e-12, err_msg=f"{sensor} {ax} {k}")
    if case == "armed":
        assert any("armed at 200.0 s" in w for w in b["warnings"]) and b["rest"]["seconds"] < 201.0
    if case == "reboot":
        assert any("clock went back 1 time" in w for w in b["warnings"]) and 199.0 < b["input"]["duration_s"] < 201.0
    if case == "repeated":
        assert any("50 repeated timestamp(s) dropped" in w for w in b["warnings"])
