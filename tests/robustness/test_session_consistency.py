"""The session's boundary (issue 19, points 5 and 6): a numerical failure of the estimator
is status ``failed`` with its own exit code, never a traceback; an unphysical result is
never ``aligned``; a NIS above its chi-square interval widens the sigmas and says so."""

import warnings
from dataclasses import replace

import numpy as np
import pytest

from aligner.errors import HeadingUnavailableWarning
from aligner.fine import Aiding, Aligner
from aligner.service.config import load_convergence
from aligner.record import Status
from aligner.record import STATUS_EXIT
from aligner.service.result import result_document
from aligner.service.consistency import NIS_GROSS, nis_interval
from aligner.service.session import Session, SessionOptions
from sim.scenario import load_scenario, simulate


@pytest.fixture(scope="module")
def rest():
    sc = load_scenario("self-tactical")
    return sc, simulate(sc, 0, duration_s=150.0)


def _session(sc, r, sensor=None, feed=True):
    s = Session(r.truth.site, sensor or sc.sensor_model(), Aiding(), SessionOptions(early_stop=False),
                load_convergence("tactical"))
    if feed:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", HeadingUnavailableWarning)
            for i0 in range(0, len(r.imu), 100):
                s.feed(r.imu[i0:i0 + 100])
    return s


def test_a_profile_far_below_the_measured_noise_gives_way_to_the_measurement(rest):
    sc, r = rest
    good = result_document(_session(sc, r).finish())
    sens = sc.sensor_model()
    doc = result_document(_session(sc, r, replace(sens, vrw=sens.vrw / 30, arw=sens.arw / 30)).finish())
    assert doc["status"] == "aligned" and any("measured noise is well above" in w for w in doc["warnings"])
    assert not any("chi-square" in w for w in doc["warnings"])  # the filters' noise is the data's
    # the sigmas are those of the right profile (the measurement has its own scatter), not 30 times smaller
    g, b = np.array(good["gyro_bias"]["sigma_dph"]), np.array(doc["gyro_bias"]["sigma_dph"])
    assert np.all(b > 0.8 * g), (b, g)


def test_a_triad_the_data_do_not_pin_down_is_not_reported_as_noiseless(rest):
    # gyros that read one value throughout (a coarse quantization, a stuck sensor): their
    # white noise is not measured, and the warning on the accelerometers' says so
    sc, r = rest
    imu = replace(r.imu, gyro=np.tile(r.imu.gyro.mean(axis=0), (len(r.imu), 1)))
    sens = sc.sensor_model()
    doc = result_document(_session(sc, replace(r, imu=imu), replace(sens, vrw=sens.vrw / 30)).finish())
    [w] = [w for w in doc["warnings"] if "measured noise is well above" in w]
    assert "gyro ARW not pinned down by the data" in w and "accelerometer VRW 10" in w, w


def test_a_noise_model_too_small_for_the_data_widens_every_sigma_and_says_so(rest, monkeypatch):
    sc, r = rest
    good = result_document(_session(sc, r).finish())
    assert good["status"] == "aligned" and not any("chi-square" in w for w in good["warnings"])
    # no measurement taken as informative: the profile's noise stands, 30 times too small
    monkeypatch.setattr(Aligner, "INFORMATIVE_RATIO", 0.0)
    sens = sc.sensor_model()
    s = _session(sc, r, replace(sens, vrw=sens.vrw / 30, arw=sens.arw / 30))
    rec = s.finish()
    doc = result_document(rec)
    nis = doc["consistency"]["nis"]
    lo, hi = nis_interval(4500)
    assert hi < nis < NIS_GROSS  # (about 1.4: above the interval, far from divergence)
    assert doc["status"] == "aligned"
    assert any("chi-square interval" in w and "widened" in w for w in doc["warnings"])
    core = s.aligner.estimate()  # the core's own, before the session's widening
    f = np.sqrt(core.nis)
    (note,) = [n for n in rec.notes if n.code == "noise_model_misfit"]  # the numbers beside the sentence
    assert note.values["factor"] == pytest.approx(f) and note.values["dof"] > 0 and note.values["nis"] == core.nis
    assert doc["attitude"]["sigma_deg"][0] == pytest.approx(np.rad2deg(core.euler_sigma[0]) * f, rel=1e-4)
    gz = core.gyro_bias[2]
    assert doc["gyro_bias"]["sigma_dph"][2] == pytest.approx(gz.sigma * f / (np.pi / 180 / 3600), rel=1e-4)


def test_the_interval_is_the_chi_square_one_for_the_degrees_of_freedom():
    lo, hi = nis_interval(1000)
    assert 0.85 < lo < 0.9 < 1.1 < hi < 1.16
    lo2, hi2 = nis_interval(100000)
    assert hi2 - lo2 < 0.1 * (hi - lo)  # more updates, a narrower interval


@pytest.mark.parametrize("exc", [np.linalg.LinAlgError("Singular matrix"), FloatingPointError("overflow"),
                                 ValueError("array must not contain infs or NaNs")])
def test_a_numerical_failure_is_status_failed_with_its_own_exit_code(rest, monkeypatch, exc):
    sc, r = rest

    def broken(self):
        raise exc

    monkeypatch.setattr(Aligner, "finalize", broken)
    doc = result_document(_session(sc, r).finish())
    assert doc["status"] == "failed" and doc["attitude"] is None
    assert doc["message"].count(". ") == 0 and "arithmetic failed" in doc["message"]
    assert STATUS_EXIT["failed"] == 7 and 7 not in [v for k, v in STATUS_EXIT.items() if k != "failed"]


def test_a_failure_while_running_ends_the_session_failed(rest, monkeypatch):
    sc, r = rest

    def broken(self):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(Aligner, "estimate", broken)
    s = _session(sc, r)
    assert s.done and s.result.status == Status.FAILED


def test_an_unphysical_sigma_is_never_aligned(rest, monkeypatch):
    sc, r = rest
    real = Aligner.finalize

    def wide(self):
        est = real(self)
        return replace(est, euler_sigma=np.array([np.deg2rad(19655.0), est.euler_sigma[1], est.euler_sigma[2]]))

    monkeypatch.setattr(Aligner, "finalize", wide)
    doc = result_document(_session(sc, r).finish())
    assert doc["status"] == "failed" and "roll sigma 19655 deg" in doc["message"] and doc["attitude"] is None


def test_a_heading_the_widening_makes_too_wide_is_withdrawn(rest, monkeypatch):
    # the core prints a gyrocompass heading (one orientation, tactical: about 14 deg); the
    # session widens every sigma by sqrt(NIS) for a noise model 30 times too small, and a
    # heading wider than 20 deg is one the report itself would not print
    from aligner.coarse import MAX_HEADING_SIGMA

    sc, r = rest
    monkeypatch.setattr(Aligner, "INFORMATIVE_RATIO", 0.0)
    sens = sc.sensor_model()
    s = _session(sc, r, replace(sens, vrw=sens.vrw / 30, arw=sens.arw / 30))
    doc = result_document(s.finish())
    core = s.aligner.estimate()
    f = np.sqrt(core.nis)
    assert core.heading_source == "gyrocompass" and core.euler_sigma[2] <= MAX_HEADING_SIGMA < core.euler_sigma[2] * f
    att = doc["attitude"]
    assert att["yaw_deg"] is None and att["heading_source"] == "none" and att["sigma_deg"][2] is None
    assert all(row[2] is None for row in att["correlation"])
    assert any(w.startswith("heading not resolved: the gyrocompass heading the fine alignment gave") for w in doc["warnings"])
    # nothing claimed tighter than the widened core: the level, and every gyro bias sigma
    assert att["sigma_deg"][0] == pytest.approx(np.rad2deg(core.euler_sigma[0]) * f, rel=1e-4)
    for a, g in zip(doc["gyro_bias"]["sigma_dph"], core.gyro_bias):
        assert a >= g.sigma * f / (np.pi / 180 / 3600) * (1 - 1e-5)
    # with the heading gone, the horizontal gyro biases are not printed
    assert doc["gyro_bias"]["value_dph"][0] is None and doc["gyro_bias"]["value_dph"][1] is None
