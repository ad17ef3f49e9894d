"""Shared, cached alignment runs of the reference scenarios for the accuracy tests."""

from __future__ import annotations

import functools
import warnings

import numpy as np

from aligner.attitude import attitude_error
from aligner.earth import Site
from aligner.errors import HeadingUnavailableWarning
from aligner.fine import AlignConfig, align
from sim.accuracy import aiding_for, declination_error_for, reference_error_for  # (the benchmark's)
from sim.scenario import load_scenario, simulate

SEEDS = range(5)


@functools.lru_cache(maxsize=None)
def run(name: str, method: str, seed: int, randomize: bool = False, measured_gravity: bool = False):
    """Simulate and align; return (estimate, truth, scenario). ``randomize``: the biases
    drawn from the sensor prior and a reference attitude in error by its own sigma (as
    the benchmark's accuracy run), and a compass's declination in error by the filter's
    allowance for it, so that NEES tests the filter, not the priors."""
    sc = load_scenario(name)
    r = simulate(sc, seed, randomize_biases=randomize)
    ref_err = reference_error_for(sc, seed) if randomize else None
    decl_err = declination_error_for(sc, seed) if randomize else None
    site = r.truth.site
    if measured_gravity:
        s = site.as_dict()
        site = Site(s["lat_deg"], s["lon_deg"], s["alt_m"], gravity_m_s2=s["gravity_m_s2"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HeadingUnavailableWarning)
        est = align(r.imu, site, sc.sensor_model(), AlignConfig(method=method),
                    aiding_for(sc, r.truth, reference_error=ref_err, declination_error=decl_err))
    return est, r.truth, sc


def errors(est, truth):
    """Attitude error eps_n (rad) at the end, bias errors (SI), with NaN where unreported."""
    eps = attitude_error(est.C_b_n, truth.C_b_n[-1])
    ba = np.array([np.nan if a.value is None else a.value for a in est.accel_bias]) - truth.accel_bias[-1]
    bg = np.array([np.nan if a.value is None else a.value for a in est.gyro_bias]) - truth.gyro_bias[-1]
    return eps, ba, bg


def euler_error(est, truth):
    e = np.array([np.nan if x is None else x for x in est.euler]) - truth.euler_rad[-1]
    e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi
    return e


def single_position_prediction(truth):
    """method.md section 8: eps_N = Da_E/g, eps_E = -Da_N/g, eps_D = Dg_E/(W cos L) - tan L Da_E/g,
    and the exact gyrocompass heading error atan2(Dg_E, W cos L + Dg_N) - tan L Da_E / g."""
    C = truth.C_b_n[-1]
    Da = C @ truth.accel_bias[-1]
    Dg = C @ truth.gyro_bias[-1]
    g = truth.site.g
    L = truth.site.lat
    Wn = 7.292115e-5 * np.cos(L)
    lin = np.array([Da[1] / g, -Da[0] / g, Dg[1] / Wn - np.tan(L) * Da[1] / g])
    exact_heading = np.arctan2(Dg[1], Wn + Dg[0]) - np.tan(L) * Da[1] / g
    return lin, exact_heading
