"""The level is read from the mean specific force: its sigma is never below that mean's
standard error over g, whatever the accelerometer biases' observability."""

import warnings
from dataclasses import replace

import numpy as np
import pytest

from aligner import units as u
from aligner.errors import HeadingUnavailableWarning
from aligner.fine import AlignConfig, align
from sim.scenario import load_scenario, simulate

from _runs import aiding_for


@pytest.mark.slow
@pytest.mark.parametrize("method", ["proposed", "conventional"])
def test_the_level_sigma_is_at_least_the_floored_horizontal_accel_sigma_over_g(method):
    """A navigation-grade accelerometer whose bias wanders (400 micro-g, 30 s) on a still
    base: the rest's block means scatter beyond the profile's noise and the horizontal
    accelerometer sigmas are raised to it; the conventional filter's level sigma stayed
    the prior's 0.0029 deg, below what those very sigmas allow."""
    sc = load_scenario("nav-grade")
    sc = replace(sc, errors=replace(sc.errors, accel_bias_instability=400 * u.UG, accel_bias_tau=30.0))
    r = simulate(sc, 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HeadingUnavailableWarning)
        est = align(r.imu, r.truth.site, sc.sensor_model(), AlignConfig(method=method), aiding_for(sc, r.truth))
    assert any("raised to the standard error of the rest's mean" in w for w in est.warnings), est.warnings
    g = r.truth.site.g
    sa = np.array([a.sigma for a in est.accel_bias[:2]])
    assert np.all(sa > sc.sensor_model().accel_bias_sigma)  # the floor acted on both horizontal axes
    level = np.asarray(est.euler_sigma[:2])
    assert level[0] >= 0.999 * sa[1] / g and level[1] >= 0.999 * sa[0] / g, (np.rad2deg(level), sa / u.UG)
