"""Turning a core :class:`aligner.observability.Estimate` into the user-facing result
(datasheet units, ``null`` where unobservable) and into rich tables."""

from __future__ import annotations

import math

import numpy as np

from .. import units as u
from ..attitude import wrap_360

# The paper's Tables 2 and 3 (method.md section 7), micro-g and deg/h, body x, y, z.
PAPER_TRUTH = {"accel_bias_ug": [250.0, -200.0, -250.0], "gyro_bias_dph": [2.0, 1.5, 2.5]}
PAPER_TABLES = {
    "conventional": {"accel_bias_ug": [506.7384, -220.5678, -247.6113], "gyro_bias_dph": [1.9439, 1.5188, 2.5972]},
    "proposed": {"accel_bias_ug": [257.0, -228.0, -242.0], "gyro_bias_dph": [2.0003, 1.4999, 2.4994]},
}


def _num(x, nd=6):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return None
    return round(float(x), nd)


#: significant digits a printed sigma keeps at least
SIGMA_DIGITS = 6


def _sigma(x, nd=6):
    """A sigma to ``nd`` decimals, or to :data:`SIGMA_DIGITS` significant digits where that
    is finer: a small sigma (a reference-aided attitude's 1e-5 deg) is not cut to a digit or
    to 0, which would claim less uncertainty than there is."""
    v = _num(x, nd)
    if v is None or float(x) == 0.0:
        return v
    return round(float(x), max(nd, SIGMA_DIGITS - 1 - math.floor(math.log10(abs(float(x))))))


def attitude_correlation(est) -> list | None:
    """:func:`aligner.observability.attitude_correlation` as the result prints it: rows of
    floats to four decimals, None where unknown (the yaw's row and column without a
    heading)."""
    from ..observability import attitude_correlation as correlation

    rho = correlation(est)
    if rho is None:
        return None
    return [[None if not np.isfinite(rho[i, j]) else 1.0 if i == j else _num(float(rho[i, j]), 4) for j in range(3)]
            for i in range(3)]


def estimate_dict(est) -> dict:
    """The estimate in datasheet units (the ``attitude``/``accel_bias``/``gyro_bias`` part
    of ``aligner.result/1``)."""
    r, p, y = est.euler
    sig = [_sigma(np.rad2deg(s)) for s in est.euler_sigma]
    cr, cp, cy = est.coarse_euler
    return {
        "method": est.method,
        "attitude": {
            "roll_deg": _num(np.rad2deg(r)) if r is not None else None,
            "pitch_deg": _num(np.rad2deg(p)) if p is not None else None,
            "yaw_deg": _num(float(wrap_360(np.rad2deg(y)))) if y is not None else None,
            "sigma_deg": sig,
            "correlation": attitude_correlation(est),
            "observable": list(est.attitude_observable),
            "heading_source": est.heading_source,
        },
        "coarse": {
            "roll_deg": _num(np.rad2deg(cr)) if cr is not None else None,
            "pitch_deg": _num(np.rad2deg(cp)) if cp is not None else None,
            "yaw_deg": _num(float(wrap_360(np.rad2deg(cy)))) if cy is not None else None,
            "method": est.coarse_method,
        },
        "accel_bias": {
            "value_ug": [None if a.value is None else _num(a.value / u.UG, 4) for a in est.accel_bias],
            "sigma_ug": [_sigma(a.sigma / u.UG, 4) for a in est.accel_bias],
            "observable": [a.observable for a in est.accel_bias],
        },
        "gyro_bias": {
            "value_dph": [None if a.value is None else _num(a.value / u.DPH, 6) for a in est.gyro_bias],
            "sigma_dph": [_sigma(a.sigma / u.DPH, 6) for a in est.gyro_bias],
            "observable": [a.observable for a in est.gyro_bias],
        },
        "unobservable_combinations": est.unobservable_dims,
        "warnings": list(est.warnings),
    }


def fmt(value, sigma=None, nd=3, observable=True):
    """``value +- sigma`` for a table cell; unobservable values are shown as such."""
    if value is None:
        return "[dim]unobservable[/]" + (f" (±{sigma:.{nd}g})" if sigma is not None and math.isfinite(sigma) else "")
    if sigma is None:
        return f"{value:.{nd}f}"
    return f"{value:.{nd}f} ± {sigma:.{max(1, nd - 1)}g}"


def result_document(rec) -> dict:
    """The ``aligner.result/1`` document (docs/result-schema.md) of an
    :class:`~aligner.record.AlignmentRecord`: the one place a record becomes JSON."""
    doc = {
        "schema": "aligner.result/1",
        "status": rec.status.value,
        "message": rec.message,
        "method": rec.method,
        "aiding": list(rec.aiding),
        "site": rec.site.as_dict() if rec.site is not None else None,
        "input": dict(rec.input),
        "attitude": None,
        "coarse": None,
        "accel_bias": None,
        "gyro_bias": None,
        "observability": None,
        "warnings": rec.warnings,
    }
    if rec.has_estimate:
        est = rec.estimate
        d = estimate_dict(est)
        att = d["attitude"]
        if not rec.withheld:
            doc["attitude"] = {k: att[k] for k in ("roll_deg", "pitch_deg", "yaw_deg", "sigma_deg", "correlation",
                                                   "heading_source")}
        doc["coarse"] = {k: d["coarse"][k] for k in ("roll_deg", "pitch_deg", "yaw_deg")}
        if not rec.withheld:
            doc["accel_bias"] = d["accel_bias"]
            doc["gyro_bias"] = d["gyro_bias"]
        doc["observability"] = {"attitude": att["observable"], "unobservable_combinations": d["unobservable_combinations"]}
        doc["consistency"] = {"nis": _num(getattr(est, "nis", float("nan")), 3)}  # mean NIS per dof (about 1)
    if rec.session_blocks:
        doc["noise"] = None if rec.noise is None else dict(rec.noise)
        doc["guidance"] = None if rec.guidance is None else dict(rec.guidance)
    doc.update(rec.extra)
    return doc
