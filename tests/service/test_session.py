"""The pipeline's estimator stage: phases, convergence and early stop, lasting motion."""

import numpy as np
import pytest

from aligner.configfiles import load_sensor_profile
from aligner.fine import Aiding
from aligner.imu import ImuBatch
from aligner.service.config import load_convergence
from aligner.service.result import result_document
from aligner.service.session import Session, SessionOptions
from sim.scenario import load_scenario, simulate


def _aiding(sc, r):
    mag = sc.aiding.magnetometer
    ref = tuple(np.atleast_2d(r.truth.reference_euler_rad)[0]) if sc.aiding.reference else None
    return Aiding(reference_rpy=ref, magnetometer=mag, declination=r.truth.declination_rad if mag else None,
                  mag_hard_iron=tuple(r.truth.hard_iron) if mag else (0.0, 0.0, 0.0))


def _run(name, seed=0, batch=None, chunk_s=0.1, conv=None, **opts):
    sc = load_scenario(name)
    r = simulate(sc, seed)
    b = batch if batch is not None else r.imu
    s = Session(r.truth.site, sc.sensor_model(), _aiding(sc, r), SessionOptions(**opts),
                conv or load_convergence(sc.sensor))
    n = max(1, int(round(chunk_s * b.rate_hz)))
    phases, trace = [], []
    doc = None
    for i0 in range(0, len(b), n):
        doc = s.feed(b[i0:i0 + n])
        if not phases or phases[-1] != s.phase:
            phases.append(s.phase)
        if s.phase == "fine":
            trace.append((s.fine_elapsed_s, s.eta_s, s.progress))
        if doc is not None:
            break
    doc = result_document(doc or s.finish())
    if phases[-1] != "result":
        phases.append(s.phase)
    return doc, r, phases, trace


@pytest.mark.slow
@pytest.mark.parametrize("early_stop", [True, False])
def test_paper_early_stop_ends_once_converged(early_stop):
    doc, r, phases, trace = _run("paper", early_stop=early_stop)
    assert doc["status"] == "aligned", doc["message"]
    assert phases == ["waiting_for_rest", "coarse", "fine", "result"]
    conv = load_convergence("tactical")
    fine = doc["input"]["fine_s"]
    if early_stop:
        assert conv.min_fine_s <= fine < 0.5 * 570 and "converged" in doc["message"]
        assert max(doc["accel_bias"]["sigma_ug"][:2]) <= conv.accel_bias_sigma_ug
        assert max(doc["gyro_bias"]["sigma_dph"]) <= conv.gyro_bias_sigma_dph
    else:
        assert fine == pytest.approx(570.0, abs=0.2) and "end of the data" in doc["message"]
    ba = np.array(doc["accel_bias"]["value_ug"][:2]) - r.truth.accel_bias[-1][:2] / 9.80665e-6
    assert np.all(np.abs(ba) < 3.5 * np.array(doc["accel_bias"]["sigma_ug"][:2]))
    # progress rises to 1 and the ETA is finite throughout the fine phase
    prog = [p for _, _, p in trace]
    assert all(0.0 <= p <= 1.0 for p in prog) and prog[-1] > prog[0]
    assert all(e is not None and np.isfinite(e) for _, e, _ in trace[10:])


@pytest.mark.slow
def test_one_position_tactical_heading_does_not_stop_early_and_says_why():
    doc, r, _, _ = _run("self-tactical")
    assert doc["status"] == "aligned" and doc["input"]["fine_s"] == pytest.approx(570.0, abs=0.2)
    assert doc["attitude"]["sigma_deg"][2] > 10.0
    assert any("above the 0.5 deg target" in w and "turn the vehicle" in w for w in doc["warnings"])


def test_heading_still_improving_at_the_limit_is_not_converged_with_the_reason():
    # two-position turns at 300 s: 20 s after the turn the heading is observable and still
    # improving, above a 0.05 deg target
    from dataclasses import replace

    conv = replace(load_convergence("tactical"), heading_sigma_deg=0.05)
    doc, _, _, _ = _run("two-position", fine_s=300.0, early_stop=False, conv=conv)
    assert doc["status"] == "not_converged", doc["message"]
    assert "not yet: heading" in doc["message"] and doc["attitude"]["yaw_deg"] is not None
    assert doc["input"]["fine_s"] == pytest.approx(300.0, abs=1.1)


def test_lasting_motion_gives_the_result_of_the_rest_before_it():
    sc = load_scenario("mems")
    r = simulate(sc, 1, duration_s=120.0)
    b = r.imu
    spin = b.t > b.t[0] + 70.0  # a 30-deg/s turn from 70 s that does not stop (a drive)
    g = b.gyro.copy()
    g[spin, 2] += np.deg2rad(30.0)
    moved = ImuBatch(b.t, g, b.accel, b.mag, b.accel_lsb, b.gyro_lsb)
    doc, _, phases, _ = _run("mems", seed=1, batch=moved, early_stop=False)
    assert doc["status"] == "aligned", doc["message"]
    assert any("did not stop within 20 s" in w for w in doc["warnings"])
    # the attitude is the one at rest: the yaw of the rest, not turned by the spin
    yaw_rest = np.rad2deg(r.truth.euler_rad[0][2]) % 360
    assert abs((doc["attitude"]["yaw_deg"] - yaw_rest + 180) % 360 - 180) < 3.0
    assert doc["input"]["fine_s"] < 45.0


def test_motion_soon_after_coarse_is_a_motion_status():
    sc = load_scenario("mems")
    r = simulate(sc, 1, duration_s=90.0)
    b = r.imu
    g = b.gyro.copy()
    g[b.t > b.t[0] + 35.0, 2] += np.deg2rad(30.0)
    doc, _, _, _ = _run("mems", seed=1, batch=ImuBatch(b.t, g, b.accel, b.mag, b.accel_lsb, b.gyro_lsb))
    assert doc["status"] == "motion" and "s of fine alignment" in doc["message"]


def test_a_diverged_filter_prints_no_attitude():
    # a MEMS IMU aligned with the navigation-grade profile (the wrong --sensor): the
    # filter's noise is thousands of times too small and it diverges (mean NIS ~2e6);
    # the result must say so and print nothing. (Until the conventional filter learnt to
    # follow the heading a push reveals, bumped with prior-drawn biases did this too.)
    sc = load_scenario("mems")
    r = simulate(sc, 0, duration_s=200.0)
    s = Session(r.truth.site, load_sensor_profile("navigation"), Aiding(),
                SessionOptions(method="conventional", early_stop=False), load_convergence("tactical"))
    b = r.imu
    for i0 in range(0, len(b), 100):
        s.feed(b[i0:i0 + 100])
    doc = result_document(s.finish())
    assert doc["status"] == "not_converged" and "diverged" in doc["message"]
    assert doc["attitude"] is None and doc["consistency"]["nis"] > 100
    # the message says which update and what the data looked like, and what to do
    msg = doc["message"]
    assert "the zero velocity updates were inconsistent" in msg and "gyro noise" in msg, msg
    assert "`--sensor industrial-mems`" in msg and "align again at rest" not in msg


@pytest.mark.parametrize("method", ["proposed", "conventional"])
def test_a_compass_turning_away_is_named_as_the_cause(method):
    """The field read by the compass turns 60 deg about the vertical from t = 40 s, its
    strength and dip unchanged (so the per-update field check passes it): the filter
    diverges, and the compass, the first aid whose updates went wrong, is named, even where
    the zero-velocity updates it corrupted end far worse (conventional: NIS 1e9 against
    the compass's 2e5)."""
    sc = load_scenario("mems")
    r = simulate(sc, 0)
    b = r.imu
    ang = np.radians(np.clip(b.t - 40.0, 0.0, 60.0))
    m = b.mag.copy()
    m[:, 0] = np.cos(ang) * b.mag[:, 0] - np.sin(ang) * b.mag[:, 1]
    m[:, 1] = np.sin(ang) * b.mag[:, 0] + np.cos(ang) * b.mag[:, 1]
    doc, _, _, _ = _run("mems", batch=ImuBatch(b.t, b.gyro, b.accel, m, b.accel_lsb, b.gyro_lsb), method=method,
                        early_stop=False)
    msg = doc["message"]
    assert doc["status"] == "not_converged" and "diverged" in msg, msg
    assert "the compass updates were inconsistent" in msg and "the first to go wrong" in msg, msg
    t0 = float(msg.split("the first to go wrong, at t = ")[1].split(" s")[0])
    assert 40.0 < t0 < 50.0 and "`--aiding zupt`" in msg


@pytest.mark.slow
def test_the_stop_after_a_turn_does_not_depend_on_how_the_samples_were_batched():
    # after the turn the running estimate is a re-run at fixed rests (5 s x 2^k); the
    # trend that decides "settled" is taken between estimates, not between checks, so a
    # live link's uneven batches stop the session where a steady replay does. (Before:
    # one batching stopped 66 s after the turn, another never, on the same data.)
    sc = load_scenario("two-position")
    r = simulate(sc, 0, duration_s=420.0)
    stops = []
    for sizes in ([100], [1, 5, 20, 100], [3, 40, 100]):
        rng = np.random.default_rng(len(sizes))
        s = Session(r.truth.site, sc.sensor_model(), _aiding(sc, r), SessionOptions(coarse_s=30.0),
                    load_convergence("tactical"))
        i, doc = 0, None
        while i < len(r.imu) and doc is None:
            k = int(rng.choice(sizes))
            doc = s.feed(r.imu[i:i + k])
            i += k
        assert doc is not None, "ran to the end of the data without stopping"
        doc = result_document(doc)
        assert doc["status"] == "aligned" and "converged" in doc["message"], doc["message"]
        assert any("changed orientation" in w for w in doc["warnings"])
        stops.append(doc["input"]["aligned_s"])
    turn_end = 300.0 + 10.0
    assert all(turn_end + 60.0 < t < 410.0 for t in stops), stops  # the re-run at 80 s of rest settled it
    assert max(stops) - min(stops) < 3.0, stops


@pytest.mark.parametrize("chunk_s", [0.1, 7.3])
def test_fine_limit_is_the_fine_time_whatever_the_batching(chunk_s):
    # a loaded machine hands the session bigger batches: the fine time is still the limit,
    # to the sample (the samples after it are not used), not the limit plus a batch
    doc, r, _, _ = _run("self-tactical", chunk_s=chunk_s, fine_s=90.0, early_stop=False)
    assert doc["status"] == "aligned" and "90 s of fine alignment" in doc["message"], doc["message"]
    assert doc["input"]["fine_s"] == pytest.approx(90.0, abs=1.5 / r.scenario.rate_hz)


def _noise_run(name, profile=None, seed=0, duration_s=60.0):
    sc = load_scenario(name)
    r = simulate(sc, seed, duration_s=duration_s)
    sensor = load_sensor_profile(profile) if profile else sc.sensor_model()
    s = Session(r.truth.site, sensor, _aiding(sc, r), SessionOptions(coarse_s=30.0), load_convergence(sc.sensor))
    doc = None
    for i0 in range(0, len(r.imu), 50):
        doc = s.feed(r.imu[i0:i0 + 50])
        if doc is not None:
            break
    return result_document(doc or s.finish()), sc


@pytest.mark.parametrize("name", ["mems", "paper"])
def test_the_noise_block_measures_the_simulated_noise_and_names_its_profile(name):
    doc, sc = _noise_run(name)
    nb = doc["noise"]
    prof = load_sensor_profile(sc.sensor)
    assert nb["profile"]["name"] == sc.sensor and nb["closest_profile"]["name"] == sc.sensor
    for key, true, unit in (("gyro_arw", prof.arw, 1.0 / 60.0 * np.pi / 180.0), ("accel_vrw", prof.vrw, 9.80665e-6)):
        k = f"{key}_deg_rth" if key == "gyro_arw" else f"{key}_ug_rthz"
        vals = np.array(nb[k], float)
        lo, hi = np.array(nb[k.replace("_deg", "_interval_deg").replace("_ug", "_interval_ug")], float).T
        assert np.all((lo <= true / unit * 1.02) & (true / unit * 0.98 <= hi)), (k, lo, hi, true / unit)
        assert np.all(np.abs(vals * unit / true - 1) < 0.2), (k, vals)
    assert not any("measured white noise is that of" in w for w in doc["warnings"])


def test_a_sensor_that_fits_another_profile_is_named_with_its_option():
    doc, _ = _noise_run("mems", profile="tactical")  # an industrial MEMS declared tactical
    nb = doc["noise"]
    assert nb["profile"]["name"] == "tactical" and nb["closest_profile"]["name"] == "industrial-mems"
    assert nb["in_filter"]["gyro_arw_deg_rth"] >= max(nb["gyro_arw_deg_rth"])  # its sigmas are the data's
    (w,) = [w for w in doc["warnings"] if "measured white noise is that of" in w]
    assert "'industrial-mems'" in w and "`--sensor industrial-mems`" in w
