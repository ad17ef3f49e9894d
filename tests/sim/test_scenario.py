"""Scenario files against shared/scenarios.md, config errors, and the simulation."""

from dataclasses import replace

import numpy as np
import pytest

from aligner import earth
from aligner import units as u
from aligner.configfiles import load_sensor_profile
from aligner.errors import ConfigError
from aligner.imu import ImuBatch, validate
from sim.imu_model import ErrorModel
from sim.disturbance import RandomVibration, Sway, Vibration
from sim.motion import Push, YawTurn, euler_to_dcm
from sim.scenario import load_scenario, scenario_from_dict, scenario_names, simulate

DEG = np.pi / 180

# ---------------------------------------------------------------- scenarios.md, by hand
TACT = dict(
    accel_bias=np.array([250.0, -200.0, -250.0]) * u.UG,
    gyro_bias=np.array([2.0, 1.5, 2.5]) * u.DPH,
    arw=0.005 * u.ARW_DEG_RTH,
    vrw=10.0 * u.VRW_UG_RTHZ,
    sensor="tactical",
    rate=100.0,
    duration=600.0,
    message="HIGHRES_IMU",
    mag=None,
)
MEMS = dict(
    accel_bias=np.array([20.0, -15.0, 30.0]) * u.MG,
    gyro_bias=np.array([0.3, -0.2, 0.25]) * u.DPS,
    arw=0.2 * u.ARW_DEG_RTH,
    vrw=70.0 * u.VRW_UG_RTHZ,
    sensor="industrial-mems",
    rate=400.0,
    duration=120.0,
    message="HIGHRES_IMU",
    mag=(np.array([30.0, -20.0, 10.0]) * u.MGAUSS_T, 2.0 * u.MGAUSS_T),
)
NO_REF = dict(zupt=True, position=True, reference=False, magnetometer=False)
EXPECTED = {
    "paper": dict(TACT, motion=[], aiding=dict(NO_REF, reference=True)),
    "self-tactical": dict(TACT, motion=[], aiding=NO_REF),
    "two-position": dict(TACT, motion=[YawTurn(300.0, 180.0, 18.0)], aiding=NO_REF),
    "nav-grade": dict(
        TACT,
        accel_bias=np.array([30.0, -20.0, 40.0]) * u.UG,
        gyro_bias=np.array([0.005, -0.004, 0.006]) * u.DPH,
        arw=0.001 * u.ARW_DEG_RTH,
        vrw=5.0 * u.VRW_UG_RTHZ,
        sensor="navigation",
        rate=200.0,
        duration=900.0,
        motion=[],
        aiding=NO_REF,
    ),
    "mems": dict(MEMS, motion=[], aiding=dict(NO_REF, magnetometer=True)),
    "mems-scaled": dict(MEMS, rate=200.0, message="SCALED_IMU", motion=[], aiding=dict(NO_REF, magnetometer=True)),
    "gusty": dict(TACT, motion=[Sway(0.02, 0.7), Vibration(0.05, 12.0)], aiding=NO_REF),
    "bumped": dict(TACT, motion=[Push(200.0, 5.0, 1.0)], aiding=NO_REF),
}
NAV = dict(EXPECTED["nav-grade"], duration=900.0)
EXPECTED["sway"] = dict(
    NAV, motion=[Sway((0.25, 0.22, 0.03), 0.35, (0.0, 90.0, 30.0)), Sway((0.06, 0.08, 0.01), 0.55, (40.0, 130.0, 200.0))]
)
EXPECTED["engine"] = dict(
    NAV, motion=[Sway((0.1, 0.08, 0.01), 0.45, (0.0, 90.0, 30.0)), RandomVibration(0.055, 22.0 * u.MG, (10.0, 80.0), 24)]
)
# the declared profile's noise times 30 (ARW) and 40 (VRW)
EXPECTED["noise-mismatch"] = dict(TACT, arw=30 * 0.005 * u.ARW_DEG_RTH, vrw=40 * 10.0 * u.VRW_UG_RTHZ, motion=[], aiding=NO_REF)


def test_every_scenario_has_a_file():
    assert set(scenario_names()) == set(EXPECTED)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_scenario_numbers_match_scenarios_md(name):
    sc = load_scenario(name)
    ex = EXPECTED[name]
    assert sc.name == name
    assert sc.sensor == ex["sensor"]
    load_sensor_profile(sc.sensor)  # exists
    assert sc.rate_hz == ex["rate"]
    assert sc.duration_s == ex["duration"]
    assert sc.message == ex["message"]
    assert (sc.site.lat_deg, sc.site.lon_deg, sc.site.alt_m) == (34.35, 58.68, 1100.0)
    assert sc.site.gravity_m_s2 is None
    np.testing.assert_allclose(sc.attitude_deg, [2.0, -1.5, 45.0], rtol=1e-14)
    e = sc.errors
    np.testing.assert_allclose(e.accel_bias, ex["accel_bias"], rtol=1e-14)
    np.testing.assert_allclose(e.gyro_bias, ex["gyro_bias"], rtol=1e-14)
    assert e.arw == pytest.approx(ex["arw"], rel=1e-14)
    assert e.vrw == pytest.approx(ex["vrw"], rel=1e-14)
    assert e.accel_bias_instability == 0 and e.gyro_bias_instability == 0  # white noise, constants
    assert e.accel_scale == (0.0,) * 3 and e.gyro_scale == (0.0,) * 3
    assert np.all(np.asarray(e.accel_misalignment) == 0) and np.all(np.asarray(e.gyro_misalignment) == 0)
    if sc.message == "SCALED_IMU":
        assert e.accel_lsb == pytest.approx(u.MG) and e.gyro_lsb == pytest.approx(u.MRAD_S)
        assert e.accel_range == pytest.approx(32767 * u.MG) and e.gyro_range == pytest.approx(32.767)
    else:
        assert e.accel_lsb == 0 and e.gyro_lsb == 0 and np.isinf(e.accel_range)
    if ex["mag"] is None:
        assert sc.mag is None
    else:
        np.testing.assert_allclose(sc.mag.hard_iron, ex["mag"][0], rtol=1e-14)
        assert sc.mag.noise == pytest.approx(ex["mag"][1])
    assert list(sc.motion) == ex["motion"]
    a = sc.aiding
    assert dict(zupt=a.zupt, position=a.position, reference=a.reference, magnetometer=a.magnetometer) == ex["aiding"]
    assert a.reference_error == (0.0, 0.0, 0.0)


# ---------------------------------------------------------------- bad files

GOOD = {
    "sensor": "tactical",
    "rate_hz": 100.0,
    "duration_s": 10.0,
    "imu": {"accel_bias_ug": [1.0, 2.0, 3.0], "gyro_bias_dph": [1.0, 1.0, 1.0], "arw_deg_rth": 0.005, "vrw_ug_rthz": 10.0},
}


def _bad(**changes):
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in GOOD.items()}
    for path, val in changes.items():
        keys = path.split("__")
        tgt = d
        for k in keys[:-1]:
            tgt = tgt.setdefault(k, {})
        if val is _DELETE:
            del tgt[keys[-1]]
        else:
            tgt[keys[-1]] = val
    return d


_DELETE = object()


def test_good_dict_loads_with_defaults():
    sc = scenario_from_dict(GOOD, name="x")
    assert sc.name == "x" and sc.message == "HIGHRES_IMU" and sc.motion == ()
    assert sc.site.lat_deg == 34.35 and sc.attitude_deg[2] == pytest.approx(45.0)


@pytest.mark.parametrize(
    "changes, key",
    [
        ({"colour": "red"}, "colour"),
        ({"imu__accel_bias_g": [1, 2, 3]}, "imu.accel_bias_g"),
        ({"site__latitude": 3.0}, "site.latitude"),
        ({"rate_hz": "fast"}, "rate_hz"),
        ({"rate_hz": True}, "rate_hz"),
        ({"rate_hz": -5.0}, "rate_hz"),
        ({"duration_s": 0.0}, "duration_s"),
        ({"site__lat_deg": 95.0}, "site.lat_deg"),
        ({"attitude__pitch_deg": 91.0}, "attitude.pitch_deg"),
        ({"imu__arw_deg_rth": -1.0}, "imu.arw_deg_rth"),
        ({"imu__accel_bias_ug": [1.0, 2.0]}, "imu.accel_bias_ug"),
        ({"imu__gyro_bias_dph": [1.0, "x", 2.0]}, "imu.gyro_bias_dph[1]"),
        ({"imu__accel_bias_mg": [1.0, 2.0, 3.0]}, "imu.accel_bias_ug"),  # both units given
        ({"imu__vrw_ug_rthz": _DELETE}, "imu.vrw_ug_rthz"),
        ({"imu__accel_bias_ug": _DELETE}, "imu.accel_bias_ug"),
        ({"imu__misalignment_mrad": [1.0, 2.0, 3.0, 4.0]}, "imu.misalignment_mrad"),
        ({"message": "RAW_IMU_V2"}, "message"),
        ({"sensor": "unobtainium"}, "sensor"),
        ({"mag": {"noise_mgauss": "loud"}}, "mag.noise_mgauss"),
        ({"aiding": {"magnetometer": True}}, "aiding.magnetometer"),
        ({"aiding": {"zupt": "yes"}}, "aiding.zupt"),
        ({"motion": [{"kind": "loop"}]}, "motion[0].kind"),
        ({"motion": [{"kind": "yaw_turn", "start_s": 1.0, "angle_deg": 90.0}]}, "motion[0].rate_deg_s"),
        ({"motion": [{"kind": "push", "start_s": 1.0, "yaw_deg": 5.0, "duration_s": 1.0, "speed": 2}]}, "motion[0].speed"),
        ({"motion": [{"kind": "push", "start_s": 20.0, "yaw_deg": 5.0, "duration_s": 1.0}]}, "motion[0].start_s"),
        ({"motion": {"kind": "push"}}, "motion"),
        ({"motion": [{"kind": "sway", "amplitude_deg": [0.1, 0.2], "freq_hz": 0.5}]}, "motion[0].amplitude_deg"),
        ({"motion": [{"kind": "random_vibration", "rate_rms_deg_s": 0.05, "band_hz": [80.0, 10.0]}]}, "motion[0].band_hz"),
        ({"motion": [{"kind": "random_vibration", "accel_rms_mg": 20.0, "tones": 2.5}]}, "motion[0].tones"),
        ({"motion": [{"kind": "random_vibration", "accel_rms_ug": 20.0}]}, "motion[0].accel_rms_ug"),
        ({"motion": [{"kind": "drive", "start_s": 1.0, "accel_m_s2": 0.5}]}, "motion[0].duration_s"),
        ({"motion": [{"kind": "drive", "start_s": 1.0, "accel_m_s2": 0.5, "duration_s": 1.0, "ramp_s": 0.8}]},
         "motion[0].ramp_s"),
    ],
)
def test_bad_scenario_names_the_key(changes, key):
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict(_bad(**changes), name="bad")
    assert key in str(exc.value)


def test_bad_file_and_unknown_name(tmp_path):
    with pytest.raises(ConfigError, match="unknown scenario 'nope'.*paper"):
        load_scenario("nope")
    p = tmp_path / "broken.toml"
    p.write_text('sensor = "tactical"\nrate_hz = 100.0\nduration_s = 10.0\n[imu]\narw_deg_rth = 0.1\nvrw_ug_rthz = 1\n'
                 'accel_bias_ug = [0,0,0]\ngyro_bias_dph = [0,0,0]\nbias_ug = 3\n')
    with pytest.raises(ConfigError, match=r"imu\.bias_ug"):
        load_scenario(p)
    p.write_text("rate_hz = = 3")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_scenario(p)
    with pytest.raises(ConfigError, match="not found"):
        load_scenario(tmp_path / "missing.toml")


def test_optional_keys_convert_to_si():
    d = _bad(
        imu__accel_bias_instability_ug=20.0,
        imu__accel_bias_tau_s=100.0,
        imu__gyro_bias_instability_dph=0.1,
        imu__gyro_scale_ppm=[1.0, 2.0, 3.0],
        imu__misalignment_mrad=[1.0, 0.0, 0.0],
        imu__gyro_range_rad_s=5.0,
        imu__accel_lsb_mg=0.5,
        site__gravity_m_s2=9.8,
        aiding={"reference": True, "reference_error_deg": [0.0, 0.0, 0.01]},
    )
    sc = scenario_from_dict(d)
    e = sc.errors
    assert e.accel_bias_instability == pytest.approx(20 * u.UG) and e.accel_bias_tau == 100.0
    assert e.gyro_bias_instability == pytest.approx(0.1 * u.DPH)
    assert e.gyro_scale == pytest.approx((1e-6, 2e-6, 3e-6))
    assert np.asarray(e.gyro_misalignment)[2, 1] == pytest.approx(-1e-3)
    assert e.gyro_range == 5.0 and e.accel_lsb == pytest.approx(0.5 * u.MG)
    assert sc.site.site.g == 9.8
    assert sc.aiding.reference_error[2] == pytest.approx(0.01 * DEG)


# ---------------------------------------------------------------- simulation


def _quiet(name, **kw):
    """The scenario with every error off."""
    return replace(load_scenario(name), errors=ErrorModel(), **kw)


def test_batch_shape_time_and_meta():
    r = simulate("paper", seed=3, duration_s=20.0)
    b = r.imu
    assert isinstance(b, ImuBatch) and len(b) == 2000
    assert b.t[0] == pytest.approx(0.01) and b.t[-1] == pytest.approx(20.0)
    np.testing.assert_allclose(np.diff(b.t), 0.01, atol=1e-12)
    assert b.mag is None and b.accel_lsb == 0 and b.gyro_lsb == 0
    assert b.meta["scenario"] == "paper" and b.meta["seed"] == 3 and b.meta["message"] == "HIGHRES_IMU"
    validate(b)
    tr = r.truth
    assert tr.C_b_n.shape == (2000, 3, 3) and tr.euler_rad.shape == (2000, 3)
    assert tr.accel_bias.shape == (2000, 3) and tr.gyro_bias.shape == (2000, 3)
    np.testing.assert_allclose(tr.accel_bias[0], [250 * u.UG, -200 * u.UG, -250 * u.UG])
    assert tr.mag_field_n.shape == (3,) and tr.hard_iron.shape == (3,)
    assert isinstance(tr.site, earth.Site) and tr.motion_intervals == []


def test_resting_imu_reads_gravity_and_earth_rate():
    r = simulate(_quiet("self-tactical"), duration_s=5.0)
    C = euler_to_dcm(np.deg2rad([2.0, -1.5, 45.0]))
    site = r.truth.site
    np.testing.assert_allclose(r.imu.accel, np.tile(C.T @ [0, 0, -site.g], (500, 1)), atol=1e-12)
    np.testing.assert_allclose(r.imu.gyro, np.tile(C.T @ site.omega_ie_n, (500, 1)), atol=1e-18)
    level = simulate(_quiet("self-tactical", attitude=(0.0, 0.0, 0.0)), duration_s=1.0)
    np.testing.assert_allclose(level.imu.accel[0], [0, 0, -site.g], atol=1e-12)
    assert level.imu.accel[0, 2] == pytest.approx(-9.79, abs=0.01)


def test_noise_matches_scenario_over_seeds():
    for seed in range(4):
        r = simulate("paper", seed=seed, duration_s=300.0)
        n = len(r.imu)
        sc = r.scenario
        for meas, true, bias, sig in (
            (r.imu.gyro, r.truth.gyro_true, r.truth.gyro_bias, sc.errors.arw * 10.0),
            (r.imu.accel, r.truth.accel_true, r.truth.accel_bias, sc.errors.vrw * 10.0),
        ):
            e = meas - true - bias
            assert np.all(np.abs(e.mean(axis=0)) < 4.5 * sig / np.sqrt(n))
            assert np.all(np.abs(e.std(axis=0) / sig - 1) < 4.5 / np.sqrt(2 * n))
            assert np.all(np.abs((meas - true).mean(axis=0) - bias[0]) < 4.5 * sig / np.sqrt(n))


def test_seeds_reproduce_and_differ():
    a = simulate("mems", seed=5, duration_s=5.0)
    b = simulate("mems", seed=5, duration_s=5.0)
    c = simulate("mems", seed=6, duration_s=5.0)
    for x in ("gyro", "accel", "mag"):
        np.testing.assert_array_equal(getattr(a.imu, x), getattr(b.imu, x))
        assert not np.any(getattr(a.imu, x) == getattr(c.imu, x))


def test_randomized_biases_follow_the_prior():
    prior = load_sensor_profile("tactical")
    draws = [simulate("paper", seed=s, duration_s=0.05, randomize_biases=True) for s in range(400)]
    ab = np.array([d.truth.accel_bias[0] for d in draws])
    gb = np.array([d.truth.gyro_bias[0] for d in draws])
    assert len(np.unique(ab[:, 0])) == 400
    n = ab.size
    assert ab.std() == pytest.approx(prior.accel_bias_sigma, rel=4.5 / np.sqrt(2 * n))
    assert gb.std() == pytest.approx(prior.gyro_bias_sigma, rel=4.5 / np.sqrt(2 * n))
    assert abs(ab.mean()) < 4.5 * prior.accel_bias_sigma / np.sqrt(n)
    assert abs(gb.mean()) < 4.5 * prior.gyro_bias_sigma / np.sqrt(n)
    # the sample reflects them, and the noise stream does not change with randomization
    fixed = simulate("paper", seed=7, duration_s=2.0)
    rnd = simulate("paper", seed=7, duration_s=2.0, randomize_biases=True)
    np.testing.assert_allclose(rnd.imu.gyro - rnd.truth.gyro_bias, fixed.imu.gyro - fixed.truth.gyro_bias, atol=1e-17)
    np.testing.assert_allclose(rnd.scenario.errors.gyro_bias, rnd.truth.gyro_bias[0])
    assert rnd.imu.meta["randomized_biases"] is True
    # another prior by name or model
    mems = simulate("paper", seed=1, duration_s=0.05, randomize_biases=True, sensor="industrial-mems")
    m2 = simulate("paper", seed=1, duration_s=0.05, randomize_biases=True, sensor=load_sensor_profile("industrial-mems"))
    np.testing.assert_array_equal(mems.truth.accel_bias, m2.truth.accel_bias)
    ratio = mems.truth.accel_bias[0] / simulate("paper", seed=1, duration_s=0.05, randomize_biases=True).truth.accel_bias[0]
    np.testing.assert_allclose(ratio, load_sensor_profile("industrial-mems").accel_bias_sigma / prior.accel_bias_sigma)


def _integrate(gyro, C0, t, site, gyro_bias=None):
    """C_b_n by rotation-vector steps of (gyro - C_n_b w_ie_n) dt (w_en = 0 at rest)."""
    from aligner.attitude import rotvec_to_dcm

    dt = np.diff(np.concatenate([[t[0] - (t[1] - t[0])], t]))
    C = C0.copy()
    w_ie = site.omega_ie_n
    for k in range(len(t)):
        w = gyro[k] - (0 if gyro_bias is None else gyro_bias[k])
        # Earth rate is removed in n (left side), body rate applied in b (right side)
        C = rotvec_to_dcm(-w_ie * dt[k]) @ C @ rotvec_to_dcm(w * dt[k])
    return C


def test_two_position_turn_integrates_to_180_deg():
    r = simulate("two-position", seed=0)
    tr = r.truth
    assert tr.motion_intervals == [(300.0, 310.5)]
    yaw = np.rad2deg(tr.euler_rad[:, 2])
    assert yaw[0] == pytest.approx(45.0) and yaw[-1] == pytest.approx(225.0, abs=1e-12)
    assert yaw[np.searchsorted(tr.t, 299.99)] == pytest.approx(45.0)
    i0, i1 = np.searchsorted(tr.t, [299.0, 312.0])
    t = tr.t[i0 + 1 : i1 + 1]
    C_clean = _integrate(r.imu.gyro[i0 + 1 : i1 + 1], tr.C_b_n[i0], t, tr.site, tr.gyro_bias[i0 + 1 : i1 + 1])
    err = np.rad2deg(np.linalg.norm(_rotvec(C_clean @ tr.C_b_n[i1].T)))
    assert err < 2e-3  # noise over 13 s: ARW sqrt(13 s) ~ 0.0003 deg
    C_raw = _integrate(r.imu.gyro[i0 + 1 : i1 + 1], tr.C_b_n[i0], t, tr.site)
    from aligner.attitude import dcm_to_euler

    dyaw = np.rad2deg(dcm_to_euler(C_raw)[2] - dcm_to_euler(tr.C_b_n[i0])[2]) % 360
    assert dyaw == pytest.approx(180.0, abs=0.01)  # bias 2.5 deg/h over 13 s is 0.009 deg


def _rotvec(C):
    from aligner.attitude import dcm_to_rotvec

    return dcm_to_rotvec(C)


def test_push_gives_five_degrees():
    r = simulate("bumped", seed=1, duration_s=205.0)
    tr = r.truth
    assert tr.motion_intervals == [(200.0, 201.0)]
    yaw = np.rad2deg(tr.euler_rad[:, 2])
    i0, i1 = np.searchsorted(tr.t, [199.5, 202.0])
    assert yaw[i0] == pytest.approx(45.0) and yaw[i1] == pytest.approx(50.0, abs=1e-12)
    C = _integrate(r.imu.gyro[i0 + 1 : i1 + 1], tr.C_b_n[i0], tr.t[i0 + 1 : i1 + 1], tr.site, tr.gyro_bias[i0 + 1 : i1 + 1])
    assert np.rad2deg(np.linalg.norm(_rotvec(C @ tr.C_b_n[i1].T))) < 1e-3
    assert tr.moving(np.array([199.9, 200.5, 201.1])).tolist() == [False, True, False]
    # the gyros see the push: peak |w| about 10 deg/s
    assert np.rad2deg(np.abs(r.imu.gyro).max()) == pytest.approx(10.0, rel=0.01)


def test_gusty_sway_and_vibration():
    r = simulate("gusty", seed=0, duration_s=20.0)
    tr = r.truth
    assert tr.motion_intervals == []
    sway = np.rad2deg(tr.euler_rad - np.deg2rad([2.0, -1.5, 45.0]))
    np.testing.assert_allclose(sway.max(axis=0), 0.02, rtol=2e-3)
    np.testing.assert_allclose(sway.min(axis=0), -0.02, rtol=2e-3)
    # vibration: |a| 0.05 m/s^2 per axis at 12 Hz on top of gravity (seen in the error-free output)
    f_n = np.einsum("nij,nj->ni", tr.C_b_n, tr.accel_true)
    f_n[:, 2] += tr.site.g
    # interval means of a 12 Hz sine over 0.01 s are attenuated by sinc(12 * 0.01) ~ 0.976
    peak = 0.05 * np.sinc(12.0 * 0.01)
    # (+ g times the sway rotation within one interval, ~1e-4, since C_b_n is the end value)
    assert np.all(np.abs(f_n).max(axis=0) <= peak + 2e-4)
    assert np.abs(f_n).max(axis=0) == pytest.approx(np.full(3, peak), rel=0.01)
    assert np.abs(tr.vel_n).max() == pytest.approx(0.05 / (2 * np.pi * 12), rel=1e-3)
    spec = np.abs(np.fft.rfft(f_n[:, 0]))
    freq = np.fft.rfftfreq(len(f_n), 0.01)
    assert freq[np.argmax(spec)] == pytest.approx(12.0, abs=0.1)


def test_mems_scaled_is_quantized_on_the_grid():
    r = simulate("mems-scaled", seed=0, duration_s=10.0)
    b = r.imu
    assert b.accel_lsb == pytest.approx(u.MG) and b.gyro_lsb == pytest.approx(u.MRAD_S)
    for arr, lsb in ((b.accel, u.MG), (b.gyro, u.MRAD_S), (b.mag, u.MGAUSS_T)):
        q = arr / lsb
        np.testing.assert_allclose(q, np.rint(q), atol=1e-6)
        assert np.abs(q).max() <= 32767
    assert b.meta["message"] == "SCALED_IMU"
    # the gyro bias (0.3 deg/s ~ 5 LSB) survives the averaging of dithered samples
    e = (b.gyro - r.truth.gyro_true).mean(axis=0)
    np.testing.assert_allclose(e, r.truth.gyro_bias[0], atol=1e-4)  # 5 sigma of the mean


def test_mems_magnetometer_and_declination():
    r = simulate("mems", seed=2, duration_s=10.0)
    tr = r.truth
    assert r.imu.mag.shape == (4000, 3)
    assert np.rad2deg(tr.declination_rad) == pytest.approx(4.13, abs=0.1)
    np.testing.assert_allclose(tr.hard_iron, np.array([30.0, -20.0, 10.0]) * u.MGAUSS_T)
    expect = tr.C_b_n[0].T @ tr.mag_field_n + tr.hard_iron
    np.testing.assert_allclose(r.imu.mag.mean(axis=0), expect, atol=5 * 2e-7 / np.sqrt(4000))
    assert (r.imu.mag - expect).std(axis=0) == pytest.approx(np.full(3, 2e-7), rel=0.1)
    # 400 Hz: 48000 samples for 120 s
    assert load_scenario("mems").n_samples == 48000


def test_simulation_is_vectorized_over_the_samples(python_calls):
    """600 s at 100 Hz costs no more Python calls than 60 s: no loop per sample."""
    sc = load_scenario("paper")
    simulate(sc, seed=0, duration_s=60.0)  # (imports and caches outside the count)
    short = python_calls(lambda: simulate(sc, seed=1, duration_s=60.0))
    full = python_calls(lambda: simulate(sc, seed=1))
    assert full <= short + 50, (short, full)


def test_bad_simulate_arguments():
    with pytest.raises(ConfigError):
        simulate("paper", duration_s=0.0)
    with pytest.raises(ConfigError, match="unknown scenario"):
        simulate("nope")
    with pytest.raises(ConfigError, match="unknown sensor profile"):
        simulate("paper", duration_s=1.0, randomize_biases=True, sensor="nope")
