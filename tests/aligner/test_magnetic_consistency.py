"""A magnetic heading is levelled with the estimated tilt (the rest segment's fixed
linearization tilt), so a tilt error (set, in one
orientation, by an unobservable accelerometer bias) moves it by about tan(dip) per
radian. The report carries that into the heading and its covariance: over biases drawn
from the prior, the attitude NEES is chi-square with 3 degrees of freedom."""

import warnings
from dataclasses import replace

import numpy as np
import pytest

from aligner.attitude import attitude_error, skew
from aligner.earth import omega_ie_n
from aligner.errors import HeadingUnavailableWarning
from aligner.fine import AlignConfig, Aiding, align
from sim.scenario import load_scenario, simulate


@pytest.mark.slow
def test_magnetic_heading_covariance_follows_the_tilt():
    from sim.accuracy import declination_error_for

    sc = load_scenario("mems")
    nees, z = [], []
    for seed in range(16):
        r = simulate(sc, seed, randomize_biases=True, duration_s=60.0)
        # the declination in error by the 0.5 deg the filter allows for a real compass's
        # calibration and declination error (the simulated compass has neither)
        decl = r.truth.declination_rad + declination_error_for(sc, seed)
        aid = Aiding(magnetometer=True, declination=decl, mag_hard_iron=tuple(r.truth.hard_iron))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", HeadingUnavailableWarning)
            est = align(r.imu, r.truth.site, sc.sensor_model(), AlignConfig(), aid)
        eps = attitude_error(est.C_b_n, r.truth.C_b_n[-1])
        P = est.P[0:3, 0:3]
        nees.append(float(eps @ np.linalg.solve(P, eps)))
        dy = (est.euler[2] - r.truth.euler_rad[-1][2] + np.pi) % (2 * np.pi) - np.pi
        z.append(dy / est.euler_sigma[2])
    # 16 seeds x 3 dof: the mean of chi2(48)/16 lies in [2.2, 3.9] with 95 % probability.
    # Without the drawn declination error the allowance is in the covariance and in no
    # error (the mean was about 2.1, and 2.21 over 48 seeds, where the interval starts at
    # 2.36; 3.31 with it); without the tilt term the mean is about 10^4.
    assert 2.2 < np.mean(nees) < 3.9, np.mean(nees)
    assert np.max(np.abs(z)) < 3.5 and np.sqrt(np.mean(np.square(z))) < 1.5


@pytest.mark.slow
def test_the_conventional_vertical_gyro_bias_is_not_pulled_by_the_moving_tilt():
    # the 15-state filter's tilt converges during the run; a magnetometer levelled with that
    # moving tilt moves the measured heading by tan(dip) per radian of it, which reads as
    # vertical gyro drift. Levelled with the segment's fixed linearization tilt, the
    # estimate of b_gz is consistent. Seeds 19-28 hold the worst tails of 50 (before:
    # z -4.7 on seed 24, -3.1 on seed 19; RMS z 2.0 over these ten).
    from sim.accuracy import accuracy_run

    z = []
    for seed in range(19, 29):
        r = accuracy_run("mems", "conventional", seed)
        z.append(r["err"][8] / r["sigma"][8])
    z = np.array(z)
    assert np.max(np.abs(z)) < 3.0 and np.sqrt(np.mean(z**2)) < 1.4, np.round(z, 2)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["proposed", "conventional"])
def test_the_gyro_biases_carry_the_heading_error_the_tilt_gives_the_compass(method):
    # a gyro bias read at rest is the mean rate less Earth rate at the reported attitude, so
    # a heading off by d is a bias off by W cos L d along the body's east, G = C^T [w_ie x].
    # The compass heading carries the tilt's error (an unobservable accelerometer bias, about
    # 2 deg here), and the report's gyro covariance must carry it too. With a gyro ten times
    # quieter than the profile's that share is most of the error: 16 seeds x 1 dof, the mean
    # z^2 along east lies in [0.43, 1.82] with 95 % probability; without the heading's share
    # in the gyro block it was 5.3 (proposed) and 4.2 (conventional).
    sc = load_scenario("mems")
    sc = replace(sc, errors=replace(sc.errors, arw=sc.errors.arw / 10.0))
    model = replace(sc.sensor_model(), arw=sc.sensor_model().arw / 10.0)
    z = []
    for seed in range(16):
        r = simulate(sc, seed, randomize_biases=True, duration_s=60.0)
        aid = Aiding(magnetometer=True, declination=r.truth.declination_rad, mag_hard_iron=tuple(r.truth.hard_iron))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", HeadingUnavailableWarning)
            est = align(r.imu, r.truth.site, model, AlignConfig(method=method), aid)
        C = r.truth.C_b_n[-1]
        u = C.T @ skew(omega_ie_n(r.truth.site.lat)) @ np.array([0.0, 0.0, 1.0])
        u /= np.linalg.norm(u)
        e = np.array([a.value for a in est.gyro_bias]) - r.truth.gyro_bias[-1]
        z.append(float(u @ e) / float(np.sqrt(u @ est.P[6:9, 6:9] @ u)))
    assert 0.43 <= np.mean(np.square(z)) <= 1.82, np.round(z, 2)


def test_after_a_turn_the_compass_heading_stands(tmp_path):
    # after a turn the proposed method reports eq. 23's joint solve only where the gyros and
    # accelerometers are all the aiding: the solve does not see the compass, and on a MEMS
    # IMU it would hand back the coarse heading (1.4 deg RMS off over 12 seeds, at z 2)
    # where the 6-state filter with the compass updates is 0.01 deg off
    from aligner.configfiles import shipped_dir

    src = shipped_dir() / "scenarios" / "mems.toml"
    path = tmp_path / "mems-turn.toml"
    path.write_text(src.read_text().replace('name = "mems"', 'name = "mems-turn"')
                    + '\n[[motion]]\nkind = "yaw_turn"\nstart_s = 60.0\nangle_deg = 90.0\nrate_deg_s = 18.0\n')
    sc = load_scenario(str(path))
    for seed in range(3):
        r = simulate(sc, seed, randomize_biases=True)
        aid = Aiding(magnetometer=True, declination=r.truth.declination_rad, mag_hard_iron=tuple(r.truth.hard_iron))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", HeadingUnavailableWarning)
            est = align(r.imu, r.truth.site, sc.sensor_model(), AlignConfig(method="proposed"), aid, chunk_s=1.0)
        assert any("changed orientation" in w for w in est.warnings)
        dy = (est.euler[2] - r.truth.euler_rad[-1][2] + np.pi) % (2 * np.pi) - np.pi
        assert abs(np.rad2deg(dy)) < 0.1 and abs(dy) < 3 * est.euler_sigma[2], (seed, np.rad2deg([dy, est.euler_sigma[2]]))
