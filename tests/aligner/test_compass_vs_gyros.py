"""A compass the gyros contradict after a turn is not believed over them."""

from pathlib import Path

import numpy as np
import pytest

from aligner.fine import AlignConfig, Aiding, align
from sim.scenario import load_scenario, simulate

ROOT = Path(__file__).resolve().parents[2]


def _scenario(tmp_path, hard_iron_mgauss):
    p = tmp_path / "two-position-compass.toml"
    p.write_text((ROOT / "config" / "scenarios" / "two-position.toml").read_text().replace(
        'name = "two-position"', 'name = "two-position-compass"')
        + f"\n[mag]\nhard_iron_mgauss = {list(hard_iron_mgauss)}\nnoise_mgauss = 1.0\n")
    return load_scenario(p)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["proposed", "conventional"])
@pytest.mark.parametrize("calibrated", [False, True])
def test_an_uncalibrated_compass_is_dropped_after_the_turn_a_calibrated_one_kept(tmp_path, method, calibrated):
    """A tactical IMU turned 180 deg, its compass with a 150 milli-gauss hard iron (31 deg
    off at the first orientation, strength and dip within the checks). Before: the
    result's heading was 31 deg off at sigma 0.5 (`gyrocompass+magnetometer`, 63 sigma).
    Told the hard iron (a calibrated compass), the compass agrees and is kept."""
    sc = _scenario(tmp_path, (40.0, 150.0, 20.0))
    r = simulate(sc, 0, duration_s=420.0)
    aid = Aiding(magnetometer=True, declination=r.truth.declination_rad,
                 mag_hard_iron=tuple(r.truth.hard_iron) if calibrated else (0.0, 0.0, 0.0))
    est = align(r.imu, r.truth.site, sc.sensor_model(), AlignConfig(method=method, coarse_s=30.0), aid)
    err = np.rad2deg((est.euler[2] - r.truth.euler_rad[-1][2] + np.pi) % (2 * np.pi) - np.pi)
    sig = np.rad2deg(est.euler_sigma[2])
    assert abs(err) <= 3.0 * sig, (err, sig, est.warnings)
    dropped = any("the compass is not used" in w for w in est.warnings)
    if calibrated:
        assert not dropped and est.heading_source == "gyrocompass+magnetometer", est.warnings
    else:
        assert dropped and est.heading_source == "gyrocompass" and sig < 0.2, (sig, est.warnings)
