"""The published attitude's NEES kit (aligner/service/bench/published_nees.py): it reads the result document
as it leaves the product, and its Euler difference is the small-angle error of method.md
to first order."""

import numpy as np

from aligner.service.bench.published_nees import published_run, summary


def test_the_published_block_is_read_back_and_its_nees_is_the_small_angle_one():
    """`mems` (a compass heading, correlations 0.74 and -0.64 between it and the tilt):
    3 dof, and the Euler difference and the Jacobian of the small-angle error give the
    same NEES (to 5 %: second order at errors of 1-2 deg); the summary's interval is the
    chi-square one for the seeds' dof."""
    runs = [published_run("mems", "proposed", seed) for seed in range(2)]
    for r in runs:
        assert r["k"] == 3 and r["heading_source"] == "magnetometer"
        assert np.all(np.isfinite(r["z2"])) and np.isfinite(r["nees"])
        assert abs(r["nees"] - r["nees_small_angle"]) < 0.05 * r["nees"] + 1e-3  # (second order: errors of 1-2 deg)
    s = summary(runs)
    assert s["dof"] == 3 and s["seeds"] == 2 and s["interval"][0] < 1.0 < s["interval"][1]
