"""A stream that thins out (another request overrode ours, a log recorded at a lower
rate from some point) keeps one sample in several: each carries the noise of a sample at
the first rate, and the sigmas widen to it."""

import warnings

import numpy as np
import pytest
from scipy.stats import chi2

from aligner.errors import HeadingUnavailableWarning
from aligner.fine import AlignConfig, Aligner
from sim.scenario import load_scenario, simulate

from _runs import aiding_for, euler_error

SEEDS = range(8)


def _thinned(seed, keep_every=40, after_s=50.0):
    sc = load_scenario("nav-grade")
    r = simulate(sc, seed, randomize_biases=True)
    b = r.imu
    keep = np.ones(len(b), bool)
    late = np.flatnonzero(b.t > after_s)
    keep[late] = False
    keep[late[::keep_every]] = True
    return sc, r, b[keep]


@pytest.mark.slow
@pytest.mark.parametrize("method", ["proposed", "conventional"])
def test_the_heading_sigma_covers_its_error_on_a_thinned_stream(method):
    """Navigation grade, 200 Hz for 50 s, then one sample in 40 (5 Hz) to 900 s: the
    heading's z over 8 seeds within the 97.5 % bound of its rms for a consistent sigma.
    Before, every sample was taken as the mean over its longer interval: heading z rms
    2.23 (proposed) and 1.53 (conventional) on these seeds' kind of run."""
    z = []
    for seed in SEEDS:
        sc, r, b = _thinned(seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", HeadingUnavailableWarning)
            al = Aligner(r.truth.site, sc.sensor_model(), AlignConfig(method=method), aiding_for(sc, r.truth))
            al.feed(b)
            est = al.finalize()
        assert any("stream thinned" in w for w in est.warnings), est.warnings
        z.append(euler_error(est, r.truth)[2] / est.euler_sigma[2])
    z = np.array(z)
    bound = np.sqrt(chi2.ppf(0.975, len(z)) / len(z))
    assert np.sqrt(np.mean(z**2)) < bound, z
    assert np.all(np.abs(z) < 3.5), z


def test_a_full_stream_is_not_thinned():
    """The same vehicle at its full rate: no warning, no factor."""
    sc = load_scenario("nav-grade")
    r = simulate(sc, 0, duration_s=120.0)
    al = Aligner(r.truth.site, sc.sensor_model(), AlignConfig(), aiding_for(sc, r.truth))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HeadingUnavailableWarning)
        al.feed(r.imu)
        est = al.finalize()
    assert not any("stream thinned" in w for w in est.warnings), est.warnings
