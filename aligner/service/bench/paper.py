"""The ``paper`` section: the paper scenario aligned with both methods beside the paper's
Tables 2 and 3."""

from __future__ import annotations

import warnings

from .plan import METHODS


def bench_paper(say=print) -> dict:
    """The paper scenario (its fixed biases, seed 0, gravity as measured) beside Tables 2 and 3."""
    from ...earth import Site
    from ...fine import AlignConfig, align
    from sim.accuracy import aiding_for
    from sim.scenario import load_scenario, simulate

    from ..result import PAPER_TABLES, PAPER_TRUTH, estimate_dict

    sc = load_scenario("paper")
    r = simulate(sc, 0)
    s = r.truth.site.as_dict()
    site = Site(s["lat_deg"], s["lon_deg"], s["alt_m"], gravity_m_s2=s["gravity_m_s2"])
    ours = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for m in METHODS:
            d = estimate_dict(align(r.imu, site, sc.sensor_model(), AlignConfig(method=m), aiding_for(sc, r.truth)))
            ours[m] = {"accel_bias_ug": d["accel_bias"]["value_ug"], "accel_sigma_ug": d["accel_bias"]["sigma_ug"],
                       "gyro_bias_dph": d["gyro_bias"]["value_dph"], "gyro_sigma_dph": d["gyro_bias"]["sigma_dph"]}
    from ... import units as u

    truth = {"accel_bias_ug": (r.truth.accel_bias[-1] / u.UG).tolist(), "gyro_bias_dph": (r.truth.gyro_bias[-1] / u.DPH).tolist()}
    say("paper: scenario 'paper' seed 0 aligned with both methods beside the paper's Tables 2 and 3")
    return {"seed": 0, "truth": truth, "paper_truth": PAPER_TRUTH, "paper": PAPER_TABLES, "ours": ours}
