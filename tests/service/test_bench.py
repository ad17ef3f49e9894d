"""``aligner bench --quick``: the JSON's schema and that its numbers are positive, finite
and structurally right. No timing thresholds: speed is measured by the benchmark, not
asserted by tests."""

import argparse
import json
import math

import numpy as np
import pytest

from aligner.fine import AlignConfig
from aligner.service.bench import METHODS, SCHEMA, STATES, add_parser, cmd_bench

def _pos(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0


def _nonneg(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x >= 0


# one worker runs this module (make test: --dist loadgroup), so the quick bench (the
# module fixture) runs once per suite, not once per xdist worker
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("bench")]


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bench")
    ap = argparse.ArgumentParser(prog="aligner")
    sub = ap.add_subparsers(dest="command")
    add_parser(sub)
    args = ap.parse_args(["bench", "--quick", "--json", str(tmp / "bench.json"), "--report", str(tmp / "report")])
    assert args.func is cmd_bench
    rc = args.func(args)
    return rc, json.loads((tmp / "bench.json").read_text()), tmp


def test_quick_bench_runs_and_writes_the_schema(bench):
    rc, doc, tmp = bench
    assert rc == 0
    assert doc["schema"] == SCHEMA == "aligner.bench/1"
    assert doc["plan"] == "quick"
    for key in ("machine", "core", "replay", "live", "memory", "accuracy"):
        assert key in doc, key
    m = doc["machine"]
    assert isinstance(m["cpu"], str) and m["cpu"]
    assert isinstance(m["cores"], int) and m["cores"] >= 1
    assert m["python"].count(".") == 2 and m["numpy"]


def test_core_and_replay_figures(bench):
    _, doc, _ = bench
    for method in METHODS:
        c = doc["core"][method]
        # at the product's filter rate, and at the 10 Hz of the earlier figures
        assert _pos(c["samples_per_s"]) and c["imu_rate_hz"] == 1000.0 and c["filter_rate_hz"] == AlignConfig().filter_rate_hz
        assert _pos(c["samples_per_s_filter_10hz"])
        assert c["samples"] > 0
    r = doc["replay"]
    assert _pos(r["msgs_per_s"]) and _pos(r["decode_only_msgs_per_s"]) and _pos(r["decode_recv_match_msgs_per_s"])
    assert r["replay_over_decode"] == pytest.approx(r["msgs_per_s"] / r["decode_only_msgs_per_s"], rel=1e-3)
    assert r["file"]["messages"] > r["file"]["highres_imu"] > 0
    assert r["status"] in ("aligned", "not_converged")


def test_live_and_vehicles(bench):
    _, doc, _ = bench
    lv = doc["live"]
    assert lv["rate_hz"] == pytest.approx(1000.0, rel=0.05)
    assert _pos(lv["latency_ms_p50"]) and _pos(lv["latency_ms_p99"]) and lv["latency_ms_p99"] >= lv["latency_ms_p50"]
    assert _pos(lv["cpu_percent"]) and _nonneg(lv["cpu_percent_estimator"])
    assert isinstance(lv["dropped"], int) and lv["dropped"] >= 0 and lv["latency_samples"] > 0
    v = lv["vehicles"]
    assert v["count"] == 2 and v["requested_rate_hz"] == 100.0 and _pos(v["rate_hz"])
    assert isinstance(v["dropped"], int) and v["dropped"] >= 0 and v["sent"] > 0
    assert _pos(v["latency_ms_p99"]) and _pos(v["cpu_percent"])
    # the bare reader under the latency target: it read the sender's datagrams (IMU and
    # heartbeat) and stamped them
    fl = lv["floor"]
    assert fl["read"] >= fl["sent"] * 0.9 > 0
    assert _pos(fl["latency_ms_p50"]) and fl["latency_ms_p99"] >= fl["latency_ms_p50"] and _pos(fl["cpu_percent"])
    assert fl["read_unstamped"] >= fl["sent"] * 0.9 and _pos(fl["cpu_percent_unstamped"])
    assert fl["read_rounds"] >= fl["sent"] * 0.9 and _pos(fl["cpu_percent_rounds"]) and fl["round_s"] < 0.002


def test_memory(bench):
    _, doc, _ = bench
    mm = doc["memory"]
    assert _pos(mm["rss_mb_start"]) and _pos(mm["rss_mb_end"]) and _pos(mm["emulated_hours"])
    assert mm["emulated_hours"] * 3600 > mm["start_at_vehicle_s"] > 0
    assert mm["samples"] > 0 and mm["series"]


def test_noise_reads_each_format_and_measures_the_noise_it_was_given(bench):
    from aligner.service.bench.noise import ARW_RAD_RTS

    _, doc, _ = bench
    nz = doc["noise"]
    assert set(nz["formats"]) == {"tlog", "dataflash"}
    arw_deg_rth = float(np.rad2deg(ARW_RAD_RTS) * 60.0)
    for name, r in nz["formats"].items():
        run = r["runs"][-1]
        assert r["rc"] == 0 and run["samples"] == nz["samples"] > 0, (name, r)
        assert _pos(r["wall_s"]) and _pos(r["peak_rss_mb"]) and _pos(r["file_mb"])
        assert run["rest_s"] == pytest.approx(nz["duration_s"], rel=0.05)  # a static record: all of it is rest
        # the command measured the white noise the log was written with (30 s at 1 kHz: a few %)
        assert np.allclose(run["arw_deg_rth"], arw_deg_rth, rtol=0.1), (name, run["arw_deg_rth"], arw_deg_rth)


def test_soak_gives_every_result_and_counts_every_fault(bench):
    _, doc, _ = bench
    sk = doc["soak"]
    assert sk["results_expected"] == 2 and sk["turns"] == 1
    vf, c = sk["vehicle_faults"], sk["aligner_counts"]
    assert vf["dropped"] > 0 and vf["duplicated"] > 0 and vf["corrupted"] > 0 and vf["paused_s"] == 3.0
    assert c["motion_events"] >= 1
    ck = sk["checks"]
    # behaviour, not timing: each rest gave its result and each kind of fault was counted
    for k in ("one_result_per_rest", "duplicates_counted", "corrupt_counted", "missing_counted", "reboot_counted"):
        assert ck[k], (k, sk)
    assert set(sk["statuses"]) <= {"aligned", "not_converged"}


def test_accuracy_structure(bench):
    _, doc, _ = bench
    acc = doc["accuracy"]
    assert list(acc) == ["self-tactical"]
    for method in METHODS:
        a = acc["self-tactical"][method]
        assert a["seeds"] == 2
        assert set(a["rms_over_limit"]) == set(STATES)
        for st, v in a["rms_over_limit"].items():
            assert v is None or _pos(v), (st, v)
        # one orientation, gyrocompassing: tilt and heading against the single-position limit
        for st in ("eps_n", "eps_e", "eps_d"):
            assert _pos(a["rms_over_limit"][st])
        assert a["rms_over_limit"]["accel_x"] is None and a["rms_over_limit"]["gyro_x"] is None  # unobservable
        assert _nonneg(a["nees"])
        lo, hi = a["nees_interval_95"]
        assert 0 < lo < hi
        assert _pos(a["converge_s"]) and a["converge_s"] <= a["duration_s"]
        assert a["heading_source"] == "gyrocompass"


def test_report_written_with_or_without_matplotlib(bench):
    _, doc, tmp = bench
    text = (tmp / "report" / "bench.md").read_text()
    assert text.startswith("# aligner bench (quick)")
    for section in ("## Against the targets of issue 6", "## Throughput", "## Live", "## Memory", "## Accuracy"):
        assert section in text
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        assert "matplotlib is not installed" in text
        return
    # (the optional extra, where it is installed): every plot written, linked, a PNG
    assert "stopped on an error" not in text
    names = ["heading_sigma", "nees"] + [f"error_self-tactical_{m}" for m in METHODS]
    for name in names:
        png = tmp / "report" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert f"![{name}]({name}.png)" in text


def test_bad_options_are_one_sentence_errors(capsys):
    ap = argparse.ArgumentParser(prog="aligner")
    add_parser(ap.add_subparsers(dest="command"))
    assert cmd_bench(ap.parse_args(["bench", "--quick", "--only", "nothing"])) == 4
    assert "unknown section" in capsys.readouterr().err
    assert cmd_bench(ap.parse_args(["bench", "--quick", "--seeds", "0"])) == 4
    assert cmd_bench(ap.parse_args(["bench", "--quick", "--only", "accuracy", "--scenarios", "self-tactical,nope"])) == 4
    assert "unknown scenario(s) nope" in capsys.readouterr().err


def test_the_magnetic_single_position_limit_is_the_error_a_compass_alignment_makes():
    # in one orientation the tilt takes the horizontal accelerometer bias, and the compass,
    # levelled with that tilt, turns by about tan(dip) per radian of it: the limit's attitude
    # error (whose Earth-rate leak is part of the gyro biases' limit) must be the error made,
    # heading included (0.08-0.65 deg on these seeds; the tilt alone would predict 0)
    from sim.accuracy import accuracy_run

    for seed in range(3):
        r = accuracy_run("mems", "proposed", seed, duration_s=60.0)
        pred, err = r["single_position_err"], r["err"][:3]
        assert abs(pred[2]) > math.radians(0.05)
        assert all(abs(p - e) < math.radians(0.15) for p, e in zip(pred, err)), (seed, pred, err)


def test_the_noise_limit_holds_the_quantization_the_samples_carry():
    # SCALED_IMU carries int16 milli-rad/s: at 200 Hz the gyro's white noise is 0.82 LSB, and
    # the LSB^2/12 of quantization adds 12 % to its variance. The limit's noise is the spread
    # of the samples actually sent, per axis, over sqrt(N)
    import numpy as np

    from aligner.fine import Aiding, align
    from sim.accuracy import limits
    from sim.scenario import load_scenario, simulate

    sc = load_scenario("mems-scaled")
    r = simulate(sc, 0, duration_s=30.0)
    est = align(r.imu, r.truth.site, sc.sensor_model(), AlignConfig(),
                Aiding(magnetometer=True, declination=r.truth.declination_rad, mag_hard_iron=tuple(r.truth.hard_iron)))
    _, noise, _ = limits(est, sc, r.truth)
    # (the limit is for the scenario's whole duration: N = rate x duration samples)
    spread = np.std(np.asarray(r.imu.gyro), axis=0) / math.sqrt(sc.rate_hz * sc.duration_s)
    for i in range(3):
        assert noise[6 + i] == pytest.approx(spread[i], rel=0.04), (i, noise[6 + i], spread[i])


def test_the_accuracy_run_draws_the_reference_attitude_error_from_its_sigma():
    # as the biases are drawn from their prior, the reference attitude is in error by its
    # own stated sigma: with the exact truth every attitude sigma is the reference's
    # allowance and the attitude z^2 about 0.06 (paper, 50 seeds), a NEES below its interval
    # that tests nothing. 5 seeds x 3 angles: mean z^2 in chi2(15)/15's 95 % interval
    # (1.53 here, the draws' own; the conventional filter's attitude is the reference's to
    # 1e-3 of its sigma. The proposed method's 6-state attitude leaves the reference by up
    # to 0.6 of its sigma in 120 s, pulled by its fixed means: 1.86 here, 1.62 over 600 s)
    from sim.accuracy import accuracy_run

    z = []
    for seed in range(5):
        r = accuracy_run("paper", "conventional", seed, duration_s=120.0)
        z += [e / s for e, s in zip(r["err"][:3], r["sigma"][:3])]
        # and the limit of the biases carries what the reference's error leaks into them
        assert all(lm >= nl for lm, nl in zip(r["limit"][3:], r["noise_limit"][3:]))
    assert 0.42 <= sum(x * x for x in z) / len(z) <= 1.83, z


def test_across_a_turn_the_noise_limit_is_the_bound_the_proposed_method_reaches():
    # section 9's limits are for one orientation; across the 180 deg turn of two-position
    # the tilt and the horizontal accelerometer biases are set by the gyro noise through
    # the 10.5-s turn: ARW sqrt(10.5 s) / 2 of tilt, g times it of bias (6 times VRW/(g
    # sqrt T)). The limit is eq. 23's Cramer-Rao bound over the true rest segments, and
    # the proposed method's report after the turn (eq. 23's solve) sits at it
    from sim.accuracy import accuracy_run
    from sim.scenario import load_scenario

    sc = load_scenario("two-position")
    r = accuracy_run("two-position", "proposed", 0)
    turn = sc.errors.arw * math.sqrt(10.5) / 2.0
    for i in (0, 1):
        assert r["noise_limit"][i] == pytest.approx(turn, rel=0.05)
        assert r["noise_limit"][3 + i] == pytest.approx(9.79 * turn, rel=0.05)
    for lim, sg in zip(r["noise_limit"], r["sigma"]):
        assert lim is not None and 0.95 <= sg / lim <= 1.05, (lim, sg)


def test_after_a_push_the_proposed_report_holds_the_trajectory_where_the_gyros_saw_no_turn():
    # bumped: the rest detector flags 2 s (its 0.5-s windows) for the 1-s push. Carried by
    # the gyros through all of it, the trajectory took twice the gyro noise and the report
    # sat 1.2 times above the bound in the tilt and the accelerometer biases; held through
    # the intervals that did not turn, it sits at the bound
    from sim.accuracy import accuracy_run

    r = accuracy_run("bumped", "proposed", 0)
    for lim, sg in zip(r["noise_limit"], r["sigma"]):
        assert lim is not None and 0.95 <= sg / lim <= 1.05, (lim, sg)
