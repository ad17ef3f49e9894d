"""Whether a finished estimate can be believed: the consistency of the fine filter, the
cause of a divergence, the physical range of the numbers, and the estimator's numerical
failures. The :class:`~aligner.service.session.Session` asks these when it ends.

Consistency: the mean normalized innovation squared (NIS) per degree of freedom of the
fine filter's updates is tested against its two-sided chi-square interval for the
number of degrees of freedom (significance :data:`NIS_ALPHA`). Real data with
correlated noise (vibration, sway, a sensor's own filtering) have a NIS above that
interval even when they are alignable: the noise model does not fit, so every sigma is
widened by ``sqrt(NIS)`` (what scaling the measurement and process noise by the NIS
would give, to first order) and a warning says so; the status is then judged on the
widened sigmas. Only a gross misfit (a mean NIS above :data:`NIS_GROSS`) counts as
diverged. A NIS below the interval leaves the sigmas conservative and is not acted on.
A result whose sigmas are not finite or exceed their physical range (level 90 deg,
heading 180 deg) is never ``aligned``: it is ``failed``, as is any numerical failure of
the estimator (a singular matrix, a non-finite estimate), with a one-sentence message.
"""

from __future__ import annotations

import numpy as np

from ..errors import AlignerError, NumericalError
from ..kalman import chi2_ppf
from ..coarse import MAX_HEADING_SIGMA
from ..earth import omega_ie_n
from ..observability import inflated, without_heading
from ..record import Note

#: significance of the consistency test: a filter whose noise model fits has its mean
#: NIS outside the two-sided chi-square interval for its degrees of freedom this often
NIS_ALPHA = 1e-3
#: mean NIS per degree of freedom beyond which the filter has diverged: innovations ten
#: times the size its covariance predicts are a broken linearization or a gross model
#: error, not a noise level to scale the sigmas by
NIS_GROSS = 100.0
#: the physical range of a sigma: a level angle is within +-90 deg, a heading within 180
LEVEL_SIGMA_MAX_DEG = 90.0
HEADING_SIGMA_MAX_DEG = 180.0
#: what the estimator's linear algebra raises on matrices it cannot handle; at the
#: session boundary each becomes status ``failed``, never a traceback
NUMERICAL_ERRORS = (NumericalError, np.linalg.LinAlgError, FloatingPointError, ZeroDivisionError, OverflowError,
                    ValueError)


def nis_interval(dof: int, alpha: float = NIS_ALPHA) -> tuple[float, float]:
    """The two-sided ``1 - alpha`` interval of the mean NIS per degree of freedom of a
    consistent filter over ``dof`` degrees of freedom (chi-square / dof)."""
    lo, hi = chi2_ppf([alpha / 2, 1 - alpha / 2], dof) / dof
    return float(lo), float(hi)


def is_numerical(exc) -> bool:
    """Whether ``exc`` is a numerical failure of the estimator (not a user's mistake: the
    ``aligner.errors`` ones that are ValueErrors, bad input or configuration, are not)."""
    return isinstance(exc, NUMERICAL_ERRORS) and (isinstance(exc, NumericalError) or not isinstance(exc, AlignerError))


def numerical_message(exc) -> str:
    """The one sentence of status ``failed`` for the numerical failure ``exc``."""
    what = {np.linalg.LinAlgError: "a singular or non-finite matrix"}.get(type(exc), type(exc).__name__)
    detail = str(exc).rstrip(".")
    return (f"the estimator's arithmetic failed on these data ({what}{': ' + detail if detail else ''}): no "
            "attitude is given; check that --sensor matches the IMU and that the data are a rest")


def consistency(est, aligner):
    """The chi-square test of the mean NIS of ``aligner``'s estimate ``est`` (module
    docstring): ``(est, diverged, note)``, ``est`` with its sigmas widened and ``note`` saying so when the NIS is above
    its interval (``note`` None otherwise)."""
    nis = getattr(est, "nis", float("nan"))
    if not np.isfinite(nis):
        return est, bool(nis == np.inf), None
    dof = est.nis_dof
    if dof is None:
        p = getattr(aligner, "_pass", None)
        dof = getattr(p, "nis_n", 0) if p is not None else 0
    if nis > NIS_GROSS:
        return est, True, None
    if not dof:
        return est, False, None
    lo, hi = nis_interval(int(dof))
    if nis <= hi:
        return est, False, None
    f = float(np.sqrt(nis))
    text = (f"mean normalized innovation {nis:.3g} over {int(dof)} degrees of freedom is above its "
            f"{100 * (1 - NIS_ALPHA):g} % chi-square interval ({lo:.3g}-{hi:.3g}): the noise model does not fit "
            f"these data (noise larger or more correlated than the profile's), so every sigma is widened "
            f"{f:.3g} times (sqrt of the NIS)")
    note = Note("noise_model_misfit", text, {"nis": float(nis), "dof": int(dof), "interval": (lo, hi), "factor": f})
    wide = inflated(est, f)
    if wide.heading_source == "gyrocompass" and not wide.euler_sigma[2] <= MAX_HEADING_SIGMA:
        # the gyrocompass heading the report printed is, widened, one it would not print
        wide = without_heading(wide, omega_ie_n(aligner.site.lat),
                               f"heading not resolved: the gyrocompass heading the fine alignment gave, its sigma "
                               f"widened {f:.3g} times with every other, is {np.rad2deg(wide.euler_sigma[2]):.0f} deg "
                               f"wide (above {np.rad2deg(MAX_HEADING_SIGMA):.0f}): no heading is given")
    return wide, False, note


#: what to do when an aid's updates were the inconsistent ones
REMEDY = {
    "zero velocity": "keep the vehicle still (a base that moves or vibrates more than --sensor allows) and align "
                     "again",
    "compass": "a magnetic disturbance or an uncalibrated compass: `--aiding zupt` aligns without it",
    "reference attitude": "the reference attitude disagrees with the data: check --reference-rpy and its sigma",
    "position": "the site disagrees with the data: check --lat, --lon and --alt",
}


def divergence_cause(est, aligner, noise_block) -> str:
    """Which update of ``aligner``'s estimate ``est`` was inconsistent (each aid's share of
    the NIS against its own chi-square interval, the worst first) and what the data looked
    like, with what to do (``noise_block``: the result's ``noise`` block, or None)."""
    parts = getattr(est, "nis_by_aid", None) or {}
    # the aids beyond their own interval: the first to go wrong first (the others may
    # follow it), then the worst
    bad = sorted(((np.inf if t0 is None else t0, -v, v, n, name) for name, (v, n, t0) in parts.items()
                  if n and v > nis_interval(int(n))[1]))
    bad = [(v, n, name, t0) for t0, _, v, n, name in bad]
    seen = []
    ev = [e for e in getattr(est, "motion_events", ()) if aligner.coarse_t_end is None
          or e.t_end is None or e.t_end > aligner.coarse_t_end]
    if ev:
        seen.append(f"the vehicle moved ({len(ev)} motion{'s' if len(ev) > 1 else ''}, the first at "
                    f"t = {ev[0].t_start:.1f} s)")
    p = getattr(aligner, "_pass", None)
    if p is not None and p.mag_skipped:
        seen.append(f"the magnetic field was disturbed ({p.mag_skipped} compass updates skipped)")
    prof = aligner.profile
    loud = []
    if aligner.noise is not None:
        arw, vrw = aligner.measured_white()
        ratios = [(name, x / ref) for name, x, ref in (("gyro", arw, prof.arw), ("accelerometer", vrw, prof.vrw))
                  if x is not None]
        loud = [f"{name} noise {r:.3g} times the '{prof.name}' profile's" for name, r in ratios if r > 3.0]
        if loud:
            seen.append(" and ".join(loud))
    if not bad:
        what = "no single update stands out"
        remedy = "align again at rest"
    else:
        v, n, name, t0 = bad[0]
        what = f"the {name} updates were inconsistent (NIS {v:.3g} per degree of freedom over {n}"
        if np.isfinite(t0):
            what += f", the first to go wrong, at t = {t0:.1f} s"
        rest = [f"{nm} {vv:.3g}" for nm, (vv, nn, _) in parts.items() if nm != name]
        what += (f"; {', '.join(rest)})" if rest else ")")
        remedy = REMEDY.get(name, "align again at rest")
    closest = ((noise_block or {}).get("closest_profile") or {}).get("name")
    if loud and closest and closest != prof.name:
        remedy = f"the IMU is noisier than a '{prof.name}' one: try `--sensor {closest}`"
    return what + (f" while {'; '.join(seen)}" if seen else "") + f": {remedy}"


def unphysical(est) -> str | None:
    """Why ``est``'s numbers are outside their physical range, or None."""
    sig = np.rad2deg(np.asarray(est.euler_sigma, dtype=float))
    names = ("roll", "pitch", "heading")
    for i in range(3):
        limit = HEADING_SIGMA_MAX_DEG if i == 2 else LEVEL_SIGMA_MAX_DEG
        if i == 2 and est.euler[2] is None:
            continue
        if not np.isfinite(sig[i]) or sig[i] > limit:
            return f"{names[i]} sigma {sig[i]:.6g} deg is beyond its physical range ({limit:g} deg)"
    vals = [x for x in est.euler if x is not None] + [a.value for a in est.accel_bias + est.gyro_bias
                                                      if a.value is not None]
    sigs = [a.sigma for a in est.accel_bias + est.gyro_bias]
    if not np.all(np.isfinite(vals)) or not np.all(np.isfinite(sigs)):
        return "an estimate or a bias sigma is not a finite number"
    return None
