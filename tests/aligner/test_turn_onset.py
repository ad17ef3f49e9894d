"""A turn that starts inside a rest window does not leak into the estimate."""

import numpy as np
import pytest

from aligner import units as u
from aligner.fine import AlignConfig, align
from sim.scenario import load_scenario, simulate

from _runs import aiding_for


@pytest.mark.slow
@pytest.mark.parametrize("offset", [0, 23, 37])
@pytest.mark.parametrize("method", ["proposed", "conventional"])
def test_two_position_biases_whatever_the_windows_phase(method, offset):
    """The rest windows' phase against the turn's start moves the turn's first ramp into a
    window judged by its thresholds alone; without the onset guard the proposed method's
    means took 0.6 deg of turn as 300 s of rest (z gyro 6 deg/h off at sigma 0.03)."""
    sc = load_scenario("two-position")
    r = simulate(sc, 0)
    est = align(r.imu[offset:], r.truth.site, sc.sensor_model(), AlignConfig(method=method, coarse_s=30.0),
                aiding_for(sc, r.truth))
    e = np.array([b.value for b in est.gyro_bias]) - r.truth.gyro_bias[-1]
    s = np.array([b.sigma for b in est.gyro_bias])
    assert np.all(np.abs(e) <= 3.0 * s), (e / u.DPH, s / u.DPH)
