"""The level is read from the mean specific force: its sigma is never below that mean's
standard error over g, whatever the accelerometer biases' observability."""

import numpy as np
import pytest

from aligner import units as u

from _runs import run


@pytest.mark.slow
@pytest.mark.parametrize("method", ["proposed", "conventional"])
def test_the_level_sigma_is_at_least_the_floored_horizontal_accel_sigma_over_g(method):
    """On a swaying base the rest's block means scatter far beyond a navigation-grade
    profile's noise, and the horizontal accelerometer sigmas are raised to it (76 and 84
    micro-g where the prior is 50); the conventional filter's level sigma stayed the
    prior's 0.0029 deg, below what those very sigmas allow (0.0048 and 0.0043 deg)."""
    est, tr, sc = run("sway", method, 0)
    assert any("raised to the standard error of the rest's mean" in w for w in est.warnings), est.warnings
    g = tr.site.g
    sa = np.array([a.sigma for a in est.accel_bias[:2]])
    assert np.all(sa > sc.sensor_model().accel_bias_sigma)  # the floor acted on both horizontal axes
    level = np.asarray(est.euler_sigma[:2])
    assert level[0] >= 0.999 * sa[1] / g and level[1] >= 0.999 * sa[0] / g, (np.rad2deg(level), sa / u.UG)
