"""The report of :class:`aligner.fine.Aligner`: the running estimate (after a turn, the
re-run over the stored data), a pass's report through :func:`aligner.observability.report`
with the heading decided from the posterior, and the data's floor under every sigma
(:mod:`aligner.floor`)."""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np

from . import aids
from . import earth
from . import errormodel as em
from . import floor as floor_mod
from . import units as u
from .errors import BadInputError, NoDataError
from .observability import Estimate, report
from .passes import Pass
from .conventional import mean_coupled
from .proposed import means_cov
from .stream import TURN_DEG
from .strapdown import Intervals


class Reporting:
    """What :class:`aligner.fine.Aligner` reports: :meth:`estimate` and the report of a
    pass. A part of the Aligner (it reads the Aligner's state), kept apart so that the
    filter's passes and their report each have one home."""

    #: after a turn, the running estimate is the re-run over the stored data, done again
    #: each time the rest since the turn has doubled (at RERUN_FIRST_S x 2^k)
    RERUN_FIRST_S = 5.0

    def estimate(self) -> Estimate:
        """The current estimate (coarse until the fine filter has run).

        After a turn, at rest again, it is the re-run over the stored data that
        :meth:`finalize` does (on a copy), not the streamed pass: that pass went through
        the turn closed loop, linearized degrees from the truth, and its sigmas after it
        are several times too small (two-position: attitude z-scores of RMS 5-27). The
        re-run is repeated each time the rest since the turn has doubled; in between the
        last one stands (its sigma from less data: larger, not smaller, than it could be).
        """
        if self._final is not None:
            return self._final
        if self.coarse is None or self._pass is None:
            return Estimate.empty(self._status_phase(), self.warnings, self._detector)
        turn_end = self._turn_end() if self.config.second_pass else None
        if turn_end is None or self._t_last is None:
            return self._report(self._pass)
        since = self._t_last - turn_end
        cached = self._rerun if self._rerun is not None and self._rerun[0] == turn_end else None
        # at fixed rests since the turn (RERUN_FIRST_S x 2^k), however the samples were
        # batched: a schedule doubling from each re-run's own late start would drift
        if since >= (self.RERUN_FIRST_S if cached is None else cached[1]):
            trial = self.snapshot()
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    est = trial.finalize()
            except (NoDataError, BadInputError):
                est = None
            if est is not None:
                due = self.RERUN_FIRST_S
                while due <= since + 1e-9:
                    due *= 2.0
                cached = self._rerun = (turn_end, due, est)
        if cached is None:
            return self._report(self._pass)
        est = cached[2]
        note = (f"after the turn ending at t = {turn_end:.2f} s: the re-run over the stored data up to "
                f"t = {est.t:.2f} s (repeated as the rest since the turn doubles)")
        extra = tuple(w for w in est.warnings if w not in self.warnings)  # the re-run's own (heading not resolved, ...)
        return replace(est, phase=self.phase, warnings=tuple(self.warnings) + extra + (note,),
                       motion_events=tuple(self._detector.events), moving=bool(self._detector.moving),
                       n_samples=self.n_samples)

    def _report(self, p: Pass, final=False) -> Estimate:
        t_fine = self._fine_rest_s
        C_est, b_a, b_g = self._totals(p)
        if p.sway is not None and p.segments == 0 and p.fixed_U is None and p.sway.T > 0:
            # the bias as read at the report's attitude, from the rate at the end of the
            # data (eq. 23's means are in the frame of the rest's start)
            b_g = p.sway.reading_now(b_g) - C_est.T @ earth.omega_ie_n(self.site.lat)
        P = p.P
        # on a swaying base the data trade the tilt against the biases at the sway's
        # mean attitude, not at the end's or the rest's start (Pass.mean_rest_attitude)
        C_mean = p.mean_rest_attitude() if p.segments == 0 else None
        if self.config.method == "proposed" and p.fixed_U is None and p.sum_T > 0:
            P = means_cov(p.P, C_est if C_mean is None else C_mean, self.site.g, self.site.lat, p.sum_T, p.sum_Tthin,
                          self.sensor.effective_vrw(self.rate), self.sensor.effective_arw(self.rate))
        elif self.config.method == "proposed" and p.ls_solution is not None:
            C_est, cov = p.ls_solution
            P = p.P.copy()
            P[em.ATT_BIAS, :] = 0.0
            P[:, em.ATT_BIAS] = 0.0
            P[em.ATT_BIAS, em.ATT_BIAS] = cov
        elif self.config.method == "conventional" and C_mean is not None:
            P = mean_coupled(p.P, p.C_lin, C_mean, self.site.g, self.site.lat)
        args = dict(
            C_b_n=C_est,
            b_a=b_a,
            b_g=b_g,
            P=P,
            prior=self._prior(),
            gravity_sigma=self._gravity_sigma(),
            mag_sigma=self._mag_sigma() if self.aiding.magnetometer else None,
            mag_tilt=self._mag_tilt if self.aiding.magnetometer else None,
            method=self.config.method,
            phase="done" if final else self.phase,
            t=self._t_last,
            n_samples=self.n_samples,
            duration=(self._t_last - self.t_first) if self.t_first is not None else 0.0,
            fine_rest_s=t_fine,
            warnings=list(self.warnings),
            detector=self._detector,
            nis=(p.nis_sum / p.nis_n) if p.nis_n else float("nan"),
            nis_dof=p.nis_n,
            nis_by_aid={k: (v[0] / v[1], int(v[1]), v[3]) for k, v in p.nis_aid.items() if v[1]},
            w_ie_n=earth.omega_ie_n(self.site.lat),
            rate_noise=self._rate_noise(),
        )
        est = self._heading_decided(args)
        extra = []
        if est.heading_source == "gyrocompass" and self.aiding.magnetometer:
            est = replace(est, heading_source="gyrocompass+magnetometer")  # the compass agreed and was used
        if p.mag_skipped:
            st0, dip0 = self._field_seen
            extra.append(f"{p.mag_skipped} compass update(s) skipped: the field moved more than "
                         f"{100 * aids.MAG_DISTURBED_STRENGTH:g} % or {np.rad2deg(aids.MAG_DISTURBED_DIP):g} deg of dip "
                         f"from the coarse window's ({st0 / u.UT_T:.1f} micro-T, dip {np.rad2deg(dip0):.1f} deg): a magnetic "
                         "disturbance")
        if extra:
            est = replace(est, warnings=est.warnings + tuple(extra))
        return self._floored(est, final)

    def _rate_noise(self):
        """(3,) rad/s, the sigma of the rest's mean gyro reading from the gyro noise alone:
        ``ARW / sqrt(T_eff)``, ``T_eff = T^2 / sum(T_k thin_k)`` over the rest intervals
        stored (:meth:`_thinning`: a thinned stream's samples weigh less). None before
        any rest."""
        if not self._fine_rest_s > 0:
            return None
        T_eff = self._fine_rest_s**2 / max(self._fine_rest_thin_s, self._fine_rest_s)
        return np.full(3, self.sensor.effective_arw(self.rate) / np.sqrt(T_eff))

    #: above this latitude the horizontal Earth rate is too small to decide a heading from
    MAX_GYROCOMPASS_LAT = np.deg2rad(85.0)

    def _heading_decided(self, args) -> Estimate:
        """The report, with the heading decided from the posterior rather than from the
        coarse window's prior alone.

        The coarse window refuses a gyrocompass heading when the bias prior is comparable
        to Earth rate or the measured rate exceeds it; the fine data can still resolve it
        (a turn, a reference, or just more rest than the prior alone allowed for). So the
        report is first made as a gyrocompass one: in one orientation its heading density
        over the bias prior decides (no heading past its sigma limit); after a turn the
        filter's own covariance does. A coarse refusal for a rate beyond Earth rate (a gyro
        bias outside its prior, or motion) stands unless the posterior heading is
        observable (a turn or a reference: then it no longer rests on that prior)."""
        cr = self.coarse
        note = self._coarse_heading_note
        if cr.heading_source != "none" or note is None or abs(self.site.lat) > self.MAX_GYROCOMPASS_LAT:
            est = report(coarse=cr, **args)
            if note is not None and est.heading_source == "none":
                est = replace(est, warnings=(f"{note}: heading unavailable",) + est.warnings)
            return est
        est = report(coarse=replace(cr, heading_source="gyrocompass"), **args)
        beyond = not cr.heading.reason.startswith("gyros cannot see")
        if beyond and not est.attitude_observable[2]:
            est = report(coarse=cr, **args)
        if est.heading_source == "none":
            if any(w.startswith("heading not resolved") for w in est.warnings):
                return est  # the posterior's own reason, from the data, says it better than the prior's
            return replace(est, warnings=(f"{note}: heading unavailable",) + est.warnings)
        return replace(est, warnings=(f"the coarse window alone gave no heading ({note}); the fine alignment "
                                      f"resolved it",) + est.warnings)

    def _bias_floor(self, C_end=None, b_g_end=None, final=False):
        """:func:`aligner.floor.bias_floor` over the stored intervals, carried from
        ``C_end`` and ``b_g_end`` (the report's; the current pass's without them) on a
        swaying base, where it is made again only once the rest has grown by
        :data:`aligner.floor.SWAY_FLOOR_GROWTH` (or at the end)."""
        if not self._intervals:
            return None
        iv = Intervals.concat(self._intervals)
        rest = np.concatenate(self._rest)
        if np.count_nonzero(rest) < 3:
            return None
        swayed = self._sway_seen or self._swaying()
        if not swayed:
            return floor_mod.bias_floor(iv, rest, swayed=False)
        rest_s = float(iv.T[rest].sum())
        if not final and self._sway_floor is not None and rest_s < (1 + floor_mod.SWAY_FLOOR_GROWTH) * self._sway_floor[0]:
            return self._sway_floor[1]
        if C_end is None:
            C_end, _, b_g_end = self._totals(self._pass)
        out = floor_mod.bias_floor(iv, rest, swayed=True, C_end=C_end, b_g=b_g_end, lat=self.site.lat,
                                   arw=self.sensor.effective_arw(self.rate))
        if out is not None:
            self._sway_floor = (out[2], out)
        return out

    def _floored(self, est: Estimate, final: bool = False) -> Estimate:
        """``est`` held to the data's floor (:func:`aligner.floor.floored`), the conventional
        filter's vertical gyro bias first checked against the vertical gyro's mean where a
        compass set it (:func:`aligner.floor.vertical_rate_checked`)."""
        if est.P is None or est.C_b_n is None:
            return est
        fl = self._bias_floor(est.C_b_n, np.asarray(est.raw.get("b_report", np.zeros(6)), dtype=float)[3:6], final)
        if fl is None:
            return est
        # (without a compass the filter's weak heading coupling is consistent; after a
        # turn the filter sees the vertical bias through the turn)
        if (self.config.method == "conventional" and self.aiding.magnetometer
                and not any(e.max_rotation_deg > TURN_DEG for e in self._fine_motion())):
            est = floor_mod.vertical_rate_checked(est, fl[0], Intervals.concat(self._intervals),
                                                  np.concatenate(self._rest), self.site.lat, self._prior()[12:15])
        return floor_mod.floored(est, fl, self.site.g, self.site.lat, self._prior()[9:15])
