"""Fine alignment: the conventional 15-state EKF and the paper's two-stage method.

Both are closed-loop error-state filters over the strapdown mechanization of
:mod:`aligner.strapdown`, run at a filter rate (5 Hz by default) on preintegrated
IMU intervals, so the attitude follows every sample (turns included) while the
covariance runs slowly.

- ``conventional`` (method.md section 5): the 15-state model of eq. 16,
  ``x = [dr, dv, eps, db_a, db_g]``, with zero-velocity, known-position,
  reference-attitude and magnetic-heading updates.
- ``proposed`` (section 6, Table 1): biases as the running means of eq. 23-24 (with
  ``C_n^b`` from the reference attitude when one is given, else from the current
  estimate carried through the recorded motion), then the 6-state EKF of eq. 25 on
  ``[dv, eps]`` with those means as its input ``U``. The 6-state filter's own
  covariance ignores the error of the means, so it is not what is reported: in one
  orientation the report propagates eq. 23's error from the attitude covariance (of a
  15-state recursion over the same data and aiding) plus the means' own noise. In
  several orientations eq. 23 over every rest interval is solved jointly for the biases,
  the attitude, and one attitude error per motion (the gyro noise the trajectory took
  through it); without a compass or a reference attitude (which the solve does not
  see) the report is that solve's end attitude, biases and covariance (the 6-state
  filter still runs over the data, for its NIS, but its attitude random-walks with the
  gyro noise through rest, where the truth does not move); with one, the 6-state
  filter's attitude and the 15-state audit's covariance.

Both report through :func:`aligner.observability.report`: unobservable bias
combinations are set to zero and reported as such (section 8), never as numbers.

Where the parts live: :mod:`aligner.stream` (samples in, phases, the stored intervals),
:mod:`aligner.conventional` (the 15-state step), :mod:`aligner.proposed` (eq. 24's means,
eq. 25's step), :mod:`aligner.multiposition` (eq. 23's joint solve), :mod:`aligner.aids`
(the checks of the aids and the site, the compass update), :mod:`aligner.floor` (the
data's floor under every bias sigma), :mod:`aligner.reporting` (the running estimate and
a pass's report), :mod:`aligner.options` (:class:`Aiding`, :class:`AlignConfig`),
:mod:`aligner.passes` (a pass's state). This module holds the :class:`Aligner` that
joins them: the coarse window's use, the passes, the second pass and :meth:`finalize`.
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np

from . import earth
from . import aids
from . import errormodel as em
from . import noise as noise_mod
from . import units as u
from .attitude import attitude_error, euler_to_dcm, rot3
from .coarse import CoarseResult, coarse_align, mean_standard_error
from .conventional import Steps as ConventionalSteps
from .conventional import second_pass as conventional_second_pass
from .conventional import transition
from .errors import AlignerError, BadInputError, HeadingUnavailableWarning, NoDataError
from .imu import ImuBatch
from .motion import RestDetector
from .multiposition import RestModel, joint_solve, multiposition_means
from .observability import Estimate, euler_jacobian
from .options import Aiding, AlignConfig
from .passes import Pass, RunConstants
from .reporting import Reporting
from .proposed import Steps as ProposedSteps
from .proposed import pass_means
from .proposed import second_pass as proposed_second_pass
from .sensor import SensorModel
from .swayfree import SwayMeans, base_velocity_sigma, rest_rate
from .stream import TURN_DEG, Stream
from .strapdown import (Intervals, NavState, carry_back, compensate_rows, nav_step,
                        interval_starts, preintegrate)

#: re-linearize a conventional rest segment once its estimate is this far (rad) from the
#: attitude it is linearized at (as ``tr(C C_lin^T) = 1 + 2 cos angle``)
RELINEARIZE_RAD = np.deg2rad(1.0)
RELINEARIZE_TRACE = 1.0 + 2.0 * np.cos(RELINEARIZE_RAD)


class Aligner(Stream, Reporting):
    """Streaming coarse + fine alignment of one IMU at rest.

    Feed batches with :meth:`feed`; read the current :class:`Estimate` at any time with
    :meth:`estimate`; call :meth:`finalize` at the end (it runs the second pass when the
    vehicle changed orientation). :func:`align` wraps it for whole arrays.

    Parameters
    ----------
    site : :class:`aligner.earth.Site`
    sensor : :class:`aligner.sensor.SensorModel`
    config : :class:`AlignConfig`
    aiding : :class:`Aiding`
    """

    def __init__(self, site, sensor: SensorModel, config: AlignConfig | None = None, aiding: Aiding | None = None):
        self.site = site
        self.sensor = sensor
        self.config = config or AlignConfig()
        self.aiding = aiding or Aiding()
        if self.aiding.magnetometer and self.aiding.declination is None:
            raise BadInputError("magnetometer aiding needs a declination (from config or the World Magnetic Model)")
        self.warnings: list[str] = []
        self.phase = "coarse"
        self._coarse_buf: list[ImuBatch] = []
        self._pending: list[ImuBatch] = []  # samples awaiting a rest verdict / interval end
        self._coarse_judged = self._fine_judged = None  # the verdict time each step last took samples up to
        self._flushing = False  # finalizing: the latest verdicts are final too
        self._intervals: list[Intervals] = []  # blocks in time order: merged, then consolidated, then recent
        self._rest: list[np.ndarray] = []
        self._n_merged = 0  # leading blocks of coarsened rest
        self._n_big = 0  # leading blocks that are merged or consolidated
        self._t_last: float | None = None
        self._t0_filter: float | None = None
        self._dt_nominal: float | None = None
        self.coarse: CoarseResult | None = None
        self._pass: Pass | None = None
        self._detector: RestDetector | None = None
        self.n_samples = 0
        self.t_first: float | None = None
        self._orientation_changes = 0
        self._motion_seen = False
        self._lsb_set = False
        self._disturbance = 0.0  # m/s^2 of accelerometer scatter beyond the sensor noise
        self._sway_seen = False  # the coarse window's rest swayed (the gyros saw the base rotate)
        self._coarse_iv = None  # that window preintegrated, when it swayed
        self._base_velocity = None  # m/s, the base's velocity seen with its rotation removed (swaying)
        self._coarse_rate = None  # that window's RestRate (swaying)
        self._sway_floor = None  # (rest s, _bias_floor's result) when last made on a swaying base
        self._thin_warned = False  # the thinned-stream warning was given
        self._run_const = None  # (zs, the constants of the filter steps): see _run_constants
        self._mag_update_sigma = 0.0  # rad: scatter of 1-s magnetic headings seen at rest
        self._final: Estimate | None = None
        self.coarse_t_end: float | None = None  # vehicle time the coarse window ended
        self._fine_rest_s = 0.0  # s of rest in the stored intervals
        self._fine_rest_thin_s = 0.0  # their sum of T times the noise thinning (:meth:`_thinning`)
        self._mag_tilt: tuple | None = None  # d(magnetic heading)/d(roll, pitch) at the last update
        self._rerun: tuple | None = None  # (turn end, next due rest since it, Estimate): the last re-run after a turn
        self._coarse_heading_note: str | None = None  # why the coarse window alone gave no heading
        self._short_rest: ImuBatch | None = None  # the longest rest shorter than the coarse window
        self.noise: noise_mod.WhiteNoise | None = None  # measured over the coarse window (gyro x, y, z, accel x, y, z)
        self._field_seen: tuple | None = None  # (T, rad): the compass field's strength and dip over the coarse window
        self.profile = sensor  # the profile as given (self.sensor carries the measured noise)

    #: measured white noise beyond this many times the profile's gets a warning
    NOISY_RATIO = 3.0
    #: :data:`aligner.noise.INFORMATIVE_RATIO` (a class attribute, so a test may set it)
    INFORMATIVE_RATIO = noise_mod.INFORMATIVE_RATIO

    def noise_informative(self) -> np.ndarray:
        """Which of the measured white noises (gyro x, y, z, accel x, y, z) the data
        pin down (:attr:`INFORMATIVE_RATIO`); all False before the coarse window."""
        m = self.noise
        if m is None:
            return np.zeros(6, bool)
        return noise_mod.pinned_down(m.density, m.lo, m.hi, self.INFORMATIVE_RATIO)

    def measured_white(self) -> tuple[float | None, float | None]:
        """The largest informative measured gyro ARW and accelerometer VRW (SI), None for
        a triad the data do not pin down (:meth:`noise_informative`)."""
        m, ok = self.noise, self.noise_informative()
        arw = float(np.max(m.density[:3][ok[:3]])) if ok[:3].any() else None
        vrw = float(np.max(m.density[3:][ok[3:]])) if ok[3:].any() else None
        return arw, vrw

    def _measure_noise(self, buf: ImuBatch):
        """Measure the sensor's white noise over the coarse window
        (:func:`aligner.noise.white_noise`) and let the filters' Q carry it where it
        exceeds the profile's: a real sensor on a real base is often far noisier than its
        datasheet, and sigmas from the datasheet are then that much too small. The base's
        own motion (sway, vibration) is kept out of it by the fit's bounded-motion term;
        where that term dominates, the interval is wide and the profile's value stands."""
        try:
            m = noise_mod.white_noise((buf.gyro, buf.accel), self.rate)
        except AlignerError:
            return
        self.noise = m
        prof = self.profile
        arw_m, vrw_m = self.measured_white()
        arw, vrw = arw_m or 0.0, vrw_m or 0.0
        if arw > prof.arw or vrw > prof.vrw:
            self.sensor = replace(self.sensor, arw=max(prof.arw, arw), vrw=max(prof.vrw, vrw))
            self._run_const = None
        if arw > self.NOISY_RATIO * prof.arw or vrw > self.NOISY_RATIO * prof.vrw:
            # a triad the data do not pin down is said to be so, not given as 0
            g = (f"gyro ARW {arw / u.ARW_DEG_RTH:.3g} deg/sqrt(h) against {prof.arw / u.ARW_DEG_RTH:.3g}"
                 if arw_m is not None else "gyro ARW not pinned down by the data")
            a = (f"accelerometer VRW {vrw / u.VRW_UG_RTHZ:.3g} micro-g/sqrt(Hz) against {prof.vrw / u.VRW_UG_RTHZ:.3g}"
                 if vrw_m is not None else "accelerometer VRW not pinned down by the data")
            self.warnings.append(
                f"the measured noise is well above the '{prof.name}' profile's ({g}, {a}): vibration, a "
                "running engine or another grade of sensor; sigmas widened to what the data show")

    def _swaying(self) -> bool:
        """The detector's sway verdict held against the gyro noise measured here: its
        excursion test takes the profile's noise, and a gyro far noisier than its profile
        wanders as a sway would. Removing a 'sway' that is gyro noise would carry that
        noise's angle random walk into every mean (about 2 mg over 10 min for a gyro 30
        times its tactical profile)."""
        d = self._detector.disturbance()
        if not d.swaying:
            return False
        arw = self.measured_white()[0] if self.noise is not None else None
        scale = max(1.0, (arw or 0.0) / self.profile.arw) if self.profile.arw > 0 else 1.0
        return bool(np.max(d.excursion_rms) > 5.0 * d.excursion_noise * scale)

    def _do_coarse(self, buf: ImuBatch):
        self._measure_noise(buf)
        s = self.sensor
        g = self.site.g
        # vibration and sway beyond the sensor noise (inflates the zero-velocity noise)
        resid = buf.accel - buf.accel.mean(axis=0)
        excess = max(0.0, float(np.mean(np.var(resid, axis=0))) - s.accel_sample_sigma(self.rate) ** 2)
        self._disturbance = float(np.sqrt(excess))
        disturbed = self._disturbance > 5.0 * s.accel_sample_sigma(self.rate) or self._disturbance > 1e-3
        # a rotation the gyros saw (sway): the inertial-frame solution is made for that base
        disturbed = disturbed or bool(self._detector.swaying)
        w_mean_sigma = mean_standard_error(buf.t, buf.gyro)
        # on a base the gyros saw rotate, the raw mean rate holds the sway (tens of deg/h
        # over a coarse window): the heading test takes the rate with that rotation
        # removed, and its sigma from what remains (:mod:`aligner.swayfree`)
        self._coarse_iv = None
        rate_seen = None
        self._sway_seen = self._swaying()
        if self._sway_seen:
            dt = buf.dt(self._dt_nominal)
            self._coarse_iv = preintegrate(buf.t, buf.gyro, buf.accel, dt,
                                           interval_starts(buf.t, float(buf.t[0]) - dt[0], 1.0 / self.config.filter_rate_hz))
            rate_seen = rest_rate(self._coarse_iv)
        self._coarse_rate = rate_seen

        def run(mag_b):
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", HeadingUnavailableWarning)
                cr = coarse_align(
                    buf.t,
                    buf.gyro,
                    buf.accel,
                    self.site.lat,
                    g,
                    gyro_bias_sigma=s.gyro_bias_sigma,
                    arw=s.effective_arw(self.rate),
                    vrw=s.effective_vrw(self.rate),
                    accel_bias_sigma=s.accel_bias_sigma,
                    mag_b=mag_b,
                    declination=self.aiding.declination,
                    mag_heading_sigma=self._mag_sigma(),
                    method=self.config.coarse_method,
                    disturbed=disturbed,
                    w_mean_sigma=w_mean_sigma,
                    rate_seen=rate_seen,
                )
            return cr, [str(w.message) for w in caught if issubclass(w.category, HeadingUnavailableWarning)]

        cr, msgs = run(None)  # the gyros alone first: the aids are checked against them
        self._check_site(buf, w_mean_sigma)
        if self.aiding.magnetometer and buf.mag is not None and np.isfinite(buf.mag).all(axis=1).any():
            mag_b = np.nanmean(buf.mag, axis=0) - np.asarray(self.aiding.mag_hard_iron)
            self._mag_update_sigma = aids.mag_scatter(buf, self.aiding.mag_hard_iron)
            if self._check_compass(buf, mag_b, cr) and cr.heading_source == "none":
                cr, msgs = run(mag_b)
        for msg in msgs:
            if cr.heading_source == "none":
                # decided again at every report, from the fine filter's posterior
                self._coarse_heading_note = msg
            else:
                src = {"magnetometer": "heading from magnetometer"}.get(cr.heading_source, "")
                self.warnings.append(f"{msg}: {src}" if src else msg)
        if self.aiding.reference_rpy is not None:
            self._check_reference(buf, cr)
        a = self.aiding
        if a.reference_rpy is not None:
            C = euler_to_dcm(*a.reference_rpy)
            cr = CoarseResult(C, "reference", np.asarray(a.reference_sigma, float), "reference", cr.heading)
        self.coarse = cr
        self._start_fine(buf)

    # ------------------------------------------------------------------ checks of the aids and the site
    def _check_site(self, buf: ImuBatch, w_mean_sigma):
        """:func:`aligner.aids.check_site` over the coarse window."""
        self.warnings.extend(aids.check_site(buf, self.sensor, self.site, self.rate, buf.duration + self._dt_nominal,
                                             w_mean_sigma, self._gravity_sigma()))

    def _check_compass(self, buf: ImuBatch, mag_b, cr: CoarseResult) -> bool:
        """:func:`aligner.aids.check_compass` over the coarse window, applied: the aiding
        as it decided, its warnings, the field seen. Returns whether the compass is kept."""
        v = aids.check_compass(buf, mag_b, cr, self.aiding, self.site, self.sensor.mag_noise, self._mag_update_sigma)
        self.aiding = v.aiding
        self.warnings.extend(v.warnings)
        if v.field_seen is not None:
            self._field_seen = v.field_seen
        return v.kept

    def _check_reference(self, buf: ImuBatch, cr: CoarseResult):
        """:func:`aligner.aids.check_reference` over the coarse window, applied."""
        self.aiding, msg = aids.check_reference(buf, cr, self.aiding, self.sensor, self.site.g, self.rate,
                                                buf.duration + self._dt_nominal)
        if msg is not None:
            self.warnings.append(msg)

    def _mag_sigma(self) -> float:
        return float(self.aiding.mag_heading_sigma)

    # ------------------------------------------------------------------ fine
    @property
    def _n_states(self) -> int:
        """15, plus 3 for the reference attitude's own (constant) error when one is given."""
        return em.N_STATES_REF if self.aiding.reference_rpy is not None else em.N_STATES

    def _prior_cov(self) -> np.ndarray:
        sig = self._prior()
        P = np.diag(sig**2)
        if self._n_states == em.N_STATES_REF:
            C_ref = euler_to_dcm(*self.aiding.reference_rpy)
            P[em.REF, em.REF] = _euler_cov_to_eps(C_ref, np.asarray(self.aiding.reference_sigma, float))
        return P

    def _prior(self) -> np.ndarray:
        """Prior sigmas of the states (also the normalization for observability)."""
        s, site, cr = self.sensor, self.site, self.coarse
        M, N = earth.radii(site.lat)
        ps = self.config.position_sigma_m
        att = np.array(cr.sigma, dtype=float)
        att = np.where(np.isfinite(att), att, np.pi / np.sqrt(3.0))
        # tilt sigma in n is the tilt of the coarse window; heading sigma as checked
        out = np.concatenate(
            [
                [ps / ((N + site.alt) * np.cos(site.lat)), ps / (M + site.alt), ps],
                [0.01, 0.01, 0.01],
                [max(att[0], att[1]), max(att[0], att[1]), min(att[2], 1.0)],
                [s.accel_bias_sigma] * 3,
                [s.gyro_bias_sigma] * 3,
            ]
        )
        if self._n_states == em.N_STATES_REF:
            C_ref = euler_to_dcm(*self.aiding.reference_rpy)
            cov = _euler_cov_to_eps(C_ref, np.asarray(self.aiding.reference_sigma, float))
            out = np.concatenate([out, np.sqrt(np.diag(cov))])
        return out

    def _start_fine(self, buf: ImuBatch):
        self.phase = "fine"
        cr = self.coarse
        self._t0_filter = float(buf.t[0]) - self._dt_nominal
        self.coarse_t_end = float(buf.t[-1])
        # the fine filter runs over the coarse window too, from its start
        self._pending = [buf] + self._pending
        C0 = cr.C_b_n
        if cr.method == "inertial" and self._coarse_iv is not None:
            # the attitude at the window's end, carried back by the gyros to where the
            # filter starts: on a swaying base the two differ by the sway
            C0 = carry_back(C0, self._coarse_iv, np.zeros(3), self.site.lat)
        if self._coarse_iv is not None:
            # the zero-velocity noise from the velocity the base had with its measured
            # rotation taken out (the raw specific force's scatter holds the sway's tilt,
            # which the mechanization follows and the update never sees)
            self._base_velocity = base_velocity_sigma(self._coarse_iv, C0, self.site.lat, self.site.g,
                                                      self.sensor.effective_vrw(self.rate))
            self._run_const = None
        self._pass = self._new_pass(C0, np.zeros(3), np.zeros(3))
        if self.config.method == "proposed":
            # eq. 24 "from the first sample to the current one": the coarse window has
            # been seen, so the means start from it (a mean over a few intervals would be
            # dominated by sway, and the 6-state filter takes U as exact)
            p = self._pass
            dt = buf.dt(self._dt_nominal)
            p.sum_f = (buf.accel * dt[:, None]).sum(axis=0)
            p.sum_w = (buf.gyro * dt[:, None]).sum(axis=0)
            p.sum_T = float(dt.sum())
            if self.aiding.reference_rpy is not None:
                p.T_ref = p.sum_T
            else:
                p.A = p.sum_T * p.C_lin.T
            p.t_preloaded = float(buf.t[-1])
            if self._coarse_iv is not None and self.aiding.reference_rpy is None:
                # a swaying base: the means of the motion-removed data instead
                ci = self._coarse_iv
                # (carried with the gyro bias the window's rate shows, so that a MEMS
                # gyro's does not turn the carried frame far from the body's)
                b_g0 = self._coarse_rate.w_b - C0.T @ earth.omega_ie_n(self.site.lat) if self._coarse_rate else np.zeros(3)
                p.sway = SwayMeans(C0, b_g0, self.site.lat)
                for k in range(len(ci)):
                    p.sway.add(float(ci.T[k]), ci.alpha[k] + ci.beta[k], ci.dv_sum[k] + ci.dv_rot[k])
            g_n = np.array([0.0, 0.0, self.site.g])
            p.b_a, p.b_g = pass_means(p, g_n, earth.omega_ie_n(self.site.lat),
                                      euler_to_dcm(*self.aiding.reference_rpy) if self.aiding.reference_rpy is not None else None)
        self._fine_step()

    def _new_pass(self, C0, b_a0, b_g0) -> Pass:
        P = self._prior_cov()
        nav = NavState(C0.copy(), np.zeros(3), self.site.r.copy())
        p = Pass(nav, b_a0.copy(), b_g0.copy(), P)
        p.C_lin = C0.copy()
        if self.aiding.reference_rpy is not None:
            p.C_ref = euler_to_dcm(*self.aiding.reference_rpy)
            if self._n_states == em.N_STATES_REF and np.allclose(C0, p.C_ref, rtol=0.0, atol=1e-12):
                # a pass that starts at the reference attitude starts with its error: one
                # error, not two independent ones (the attitude's prior and the reference
                # state's would count the reference twice: attitude sigma 0.968 of the
                # reference's on `paper`)
                P[em.EPS, em.EPS] = P[em.REF, em.REF]
                P[em.EPS, em.REF] = P[em.REF, em.REF]
                P[em.REF, em.EPS] = P[em.REF, em.REF]
        if self.config.method == "proposed":
            p.P6 = P[em.NAV6, em.NAV6].copy()
        p.ref_valid = self.aiding.reference_rpy is not None
        return p

    def _run_constants(self, zs: float) -> RunConstants:
        """What a pass's filter steps use and that does not change between calls (noise
        densities, measurement matrices and noises, the stacked measurement sets): made
        once per ZUPT noise ``zs`` instead of at every call (a live feed calls ten times a
        second)."""
        if self._run_const is not None and self._run_const[0] == zs:
            return self._run_const[1]
        s, site, a = self.sensor, self.site, self.aiding
        rate = self.rate
        vrw, arw = s.effective_vrw(rate), s.effective_arw(rate)
        qba = 2 * s.accel_bias_instability**2 / s.accel_bias_tau if s.accel_bias_instability else 0.0
        qbg = 2 * s.gyro_bias_instability**2 / s.gyro_bias_tau if s.gyro_bias_instability else 0.0
        Qc = np.diag([vrw**2] * 3 + [arw**2] * 3 + [qba] * 3 + [qbg] * 3)
        tau_a = s.accel_bias_tau if s.accel_bias_instability else None
        tau_g = s.gyro_bias_tau if s.gyro_bias_instability else None
        M, N = earth.radii(site.lat)
        ps = self.config.position_sigma_m
        R_pos = np.diag([(ps / ((N + site.alt) * np.cos(site.lat))) ** 2, (ps / (M + site.alt)) ** 2, ps**2])
        R_v = np.eye(3) * zs**2
        n = self._n_states
        H_v = np.zeros((3, n))
        H_v[:, em.DV] = np.eye(3)
        H_r = np.zeros((3, n))
        H_r[:, em.DR] = np.eye(3)
        # the reference attitude's error is one constant, not fresh noise at each update:
        # it is a state of its own (C_ref = exp(-[delta x]) C_true), so repeated updates
        # learn the gyro drift between them but never beat the reference's own sigma
        H_e = np.zeros((3, n))
        H_e[:, em.EPS] = np.eye(3)
        if n == em.N_STATES_REF:
            H_e[:, em.REF] = -np.eye(3)
        R_e = np.eye(3) * (1e-9) ** 2  # numerical floor only
        R_ref6 = _euler_cov_to_eps(euler_to_dcm(*a.reference_rpy), np.asarray(a.reference_sigma, float)) if a.reference_rpy is not None else None
        C_ref = euler_to_dcm(*a.reference_rpy) if a.reference_rpy is not None else None
        w_ie = earth.omega_ie_n(site.lat)
        g_n = np.array([0.0, 0.0, site.g])
        zeros_n = np.zeros(n)  # the closed-loop prior state (correct() does not write into it)
        mstack: dict = {}  # measurement set -> (H, R, H6, R6): the same at every rest step without mag/reference
        out = RunConstants(Qc=Qc, tau_a=tau_a, tau_g=tau_g, R_pos=R_pos, R_v=R_v, n=n, H_v=H_v, H_r=H_r, H_e=H_e, R_e=R_e,
                           R_ref6=R_ref6, C_ref=C_ref, w_ie=w_ie, g_n=g_n, site_r=site.r, zeros_n=zeros_n, mstack=mstack)
        self._run_const = (zs, out)
        return out

    def _run(self, p: Pass, iv: Intervals, rest: np.ndarray):
        """One pass's filter steps over the intervals ``iv`` (``rest``: their verdicts):
        the mechanization through every interval, the 15-state transition linearized at
        the rest segment's first estimate, and the aids' update at rest; what differs
        between the methods is their :class:`Steps <aligner.conventional.Steps>`
        (:class:`aligner.proposed.Steps`): the biases the intervals are compensated with,
        the covariances stepped, and what a correction feeds back."""
        site, a = self.site, self.aiding
        conv = self.config.method == "conventional"
        g = None if not site.g_measured else site.g  # None: the normal-gravity model and its gradients
        if self._base_velocity is not None:
            zs = max(self.config.zupt_sigma, self._base_velocity)
        else:
            zs = max(self.config.zupt_sigma, self._disturbance * float(np.mean(iv.T)) if len(iv) else 0.0)
        rc = self._run_constants(zs)
        steps = ConventionalSteps(p, rc) if conv else ProposedSteps(p, rc)
        # the intervals' rows as Python lists once (indexing numpy rows per step costs more)
        rows = zip(iv.T.tolist(), (iv.alpha + iv.beta).tolist(), iv.c_con.tolist(), (iv.dv_sum + iv.dv_rot).tolist(),
                   iv.s_tdv.tolist(), iv.s_thdt.tolist(), iv.t_end.tolist(), self._thinning(iv).tolist())
        for k, (T, ab, cc, dd, st, sh, t_end, thin) in enumerate(rows):
            b_a, b_g = steps.biases()
            phi, dvb = compensate_rows(T, ab, cc, dd, st, sh, b_a, b_g)
            C_prev = p.nav.C_b_n
            f_b = dvb / T
            moving = not rest[k]
            if p.C_traj is not None:
                p.C_lin = p.C_traj[k]
            elif p.was_moving and not moving:
                # a new rest segment: linearize at its first estimate from here on
                p.C_lin = C_prev.copy()
                p.segments += 1
            elif conv and p.segments and not moving and float(np.sum(C_prev * p.C_lin)) < RELINEARIZE_TRACE:
                # after a turn, the closed-loop estimate has moved far from the segment's
                # first estimate (even a 5 deg push makes the heading partly observable,
                # and it moves by tens of degrees): F frozen there would project the biases
                # along the wrong axes, and the feedback would run away with them. (Not in
                # the first orientation: there the heading is unobservable, and moving the
                # linearization with it would invent information, docs/method.md item 4.)
                p.C_lin = C_prev.copy()
            p.was_moving = moving
            # First-estimate Jacobians: within a rest segment F is evaluated at a fixed
            # attitude (carried only by the measured motion), never at the corrected one.
            # Re-linearizing at each correction would rotate the bias columns of F and
            # invent information about unobservable biases (the EKF inconsistency).
            C_lin = p.C_lin
            key = None if moving else (round(T, 9), thin)
            if key is not None and p.cache_key == key and (p.cache_val[3] is C_lin
                                                           or np.max(np.abs(p.cache_val[2] - C_lin)) < 1e-6):
                Phi, Qd = p.cache_val[0], p.cache_val[1]
            else:
                f_lin = f_b if moving else C_lin.T @ np.array([0.0, 0.0, -site.g])
                Phi, Qd = transition(p.nav.r, p.nav.v_n, C_lin, f_lin, g, rc.tau_a, rc.tau_g, rc.Qc, T, thin, rc.n)
                p.cache_key, p.cache_val = key, (Phi, Qd, C_lin.copy(), C_lin)
            p.nav = nav_step(p.nav, phi, dvb, T, g=g)
            if moving and p.C_traj is None:
                # in motion the linearization point follows the measured rotation;
                # at rest the true attitude is constant, so it stays frozen
                Z = p.nav.C_b_n @ rot3(phi).T @ C_prev.T  # rotation of n over the step
                p.C_lin = Z @ C_lin @ rot3(phi)
            if p.x is not None:
                p.x = Phi @ p.x
            steps.predict(Phi, Qd, key, C_lin, f_b, T, thin, g)
            if moving:
                p.ref_valid = False
                p.moved = True
                continue
            if p.sway is not None and p.segments == 0 and t_end > p.t_preloaded + 1e-9:
                p.sway.add(T, ab, dd)
            if self._sway_seen and p.segments == 0 and p.C_traj is None and p.x is None:
                # the rest's mean attitude (Pass.mean_rest_attitude), the interval's at its end
                p.rest_att = T * p.nav.C_b_n if p.rest_att is None else p.rest_att + T * p.nav.C_b_n
                p.rest_att_T += T
            steps.rest_interval(T, iv.dv_sum[k], iv.alpha[k], thin, t_end)
            # -------- measurements at rest
            ref = rc.C_ref is not None and p.ref_valid
            mag = a.magnetometer and t_end - p.last_mag_t >= 1.0 - 1e-9 and np.all(np.isfinite(iv.mag[k]))
            if mag and aids.field_disturbed(iv.mag[k], p.C_lin, self._field_seen, a.mag_hard_iron,
                                            self.sensor.accel_bias_sigma, site.g, turned=p.moved):
                p.last_mag_t = t_end
                p.mag_skipped += 1
                mag = False
            if not (a.zupt or (a.position and conv) or ref or mag):
                continue
            ys = []  # in the order of the stacks' rows
            if a.zupt:
                ys.append(p.nav.v_n)
            if a.position and conv:
                ys.append(p.nav.r - rc.site_r)
            if ref:
                ys.append(attitude_error(p.nav.C_b_n, p.C_ref))
            if mag:
                p.last_mag_t = t_end
                yh, Hh, Rh, self._mag_tilt = aids.mag_measurement(p.nav.C_b_n, iv.mag[k], int(iv.n[k]), a, self.sensor.mag_noise,
                                                                  self._n_states, self._mag_update_sigma, C_level=p.C_lin)
                ys.append(yh)
            # the 15-state filter (conventional) or its audit covariance (proposed):
            # both positions are known, so the position rows apply to the audit too
            audit_pos = not conv and a.position
            if audit_pos:
                ys.append(p.nav.r - rc.site_r)
            y = np.concatenate(ys)
            stack = None if mag else rc.mstack.get(ref)
            if stack is None:
                stack = aids.measurement_stack(rc, a.zupt, a.position and conv, ref, (Hh, Rh) if mag else None, audit_pos)
                if not mag:
                    rc.mstack[ref] = stack
            steps.correct(y, stack, t_end)
        steps.finish()
        p.k += len(iv)

    def _rest_model(self, iv: Intervals) -> RestModel:
        """What eq. 23's joint solve takes of this aligner, for the intervals ``iv``."""
        s = self.sensor
        return RestModel(lat=self.site.lat, g=self.site.g, vrw=s.effective_vrw(self.rate), arw=s.effective_arw(self.rate),
                         prior=self._prior(), thin=self._thinning(iv))

    def _joint_solve(self, iv: Intervals, rest, C0, b_g, steps, tol=0.0, hold_still=False):
        """:func:`aligner.multiposition.joint_solve` over the stored intervals."""
        return joint_solve(C0, iv, rest, b_g, steps, self._rest_model(iv), tol=tol, hold_still=hold_still)

    def _multiposition_means(self, C0, iv: Intervals, rest, b_g, hold_still=False):
        """:func:`aligner.multiposition.multiposition_means` over the stored intervals."""
        return multiposition_means(C0, iv, rest, b_g, self._rest_model(iv), hold_still=hold_still)

    @staticmethod
    def _totals(p: Pass):
        """Attitude and biases of a pass: the nominal, corrected by the error state of an
        open-loop pass."""
        if p.x is None:
            return p.nav.C_b_n, p.b_a, p.b_g
        return rot3(p.x[em.EPS]) @ p.nav.C_b_n, p.b_a + p.x[em.BA], p.b_g + p.x[em.BG]

    def _gravity_sigma(self) -> float:
        if self.config.gravity_sigma is not None:
            return self.config.gravity_sigma
        return 0.1 * u.UG if self.site.g_measured else 30.0 * u.UG

    def _second_pass(self, iv, rest, p):
        """The pass over every stored rest interval after a turn (both methods:
        :func:`aligner.conventional.second_pass`, :func:`aligner.proposed.second_pass`);
        returns it and the gyros' and accelerometers' own joint solve, ``(end attitude,
        (9, 9) covariance [eps, b_a, b_g])``, which no compass or reference entered."""
        if self.config.method == "conventional":
            return conventional_second_pass(self, iv, rest, p)
        return proposed_second_pass(self, iv, rest, p)

    def finalize(self) -> Estimate:
        """Finish: process what is pending, run the second pass when the vehicle changed
        orientation, and return the final estimate."""
        if self._final is not None:
            return self._final
        self._flushing = True
        if self.phase == "coarse" and self._detector is not None:
            self._coarse_step()  # the last rest window, final now
        if self.coarse is None and self._detector is not None:
            self._align_short_rest()
        if self.coarse is None:
            n = self.n_samples
            have = 0.0 if not self._coarse_buf else ImuBatch.concat(self._coarse_buf).duration
            raise NoDataError(
                f"not enough rest for an alignment: {have:.1f} s of rest, at least {self.MIN_REST_S:g} s needed "
                f"(the coarse window asks {self.config.coarse_s:g} s; {n} samples received)"
            )
        if self.phase == "fine":
            # flush: the last partial window is judged by its predecessors
            self._fine_step()
        iv, rest = self._all_intervals()
        p = self._pass
        # only motion inside the fine filter's data changes what it saw
        ev = self._fine_motion()
        turned = any(e.max_rotation_deg > TURN_DEG for e in ev)
        if ev:
            self.warnings.append(
                "; ".join(
                    f"motion detected at t = {e.t_start:.2f} s"
                    + (f" until {e.t_end:.2f} s" if e.t_end is not None else " (still moving at the end)")
                    for e in ev
                )
                + ": carried through by the mechanization (the gyros saw the motion), zero-velocity updates paused"
            )
        if turned and self.config.second_pass and len(iv):
            p2, solved = self._second_pass(iv, rest, p)
            why = aids.compass_contradicted(p2.nav.C_b_n, *solved, self._mag_sigma()) if self.aiding.magnetometer else None
            if why is not None:
                # the gyros resolve the heading after the turn and the compass disagrees:
                # the gyros are believed, and the pass is made again without it
                self.warnings.append(why)
                self.aiding = replace(self.aiding, magnetometer=False)
                p2, _ = self._second_pass(iv, rest, p)
            self._pass = p2
            self.warnings.append(
                "the vehicle changed orientation: fine filter re-run over the stored rest data along the first "
                "pass's trajectory"
            )
        self.phase = "done"
        self._final = self._report(self._pass, final=True)
        return self._final


def _euler_cov_to_eps(C, sigma_rpy):
    """Covariance of ``eps_n`` for independent Euler-angle errors ``sigma_rpy`` at C
    (the inverse of :func:`aligner.observability.euler_jacobian`)."""
    Jinv = np.linalg.inv(euler_jacobian(C))
    return Jinv @ np.diag(np.asarray(sigma_rpy, dtype=float) ** 2) @ Jinv.T


def align(batch: ImuBatch, site, sensor: SensorModel, config: AlignConfig | None = None, aiding: Aiding | None = None,
          chunk_s: float | None = None) -> Estimate:
    """Whole-array alignment: feed ``batch`` (in chunks of ``chunk_s`` s, or at once)
    and return the final :class:`Estimate`."""
    al = Aligner(site, sensor, config, aiding)
    if chunk_s is None:
        al.feed(batch)
    else:
        t0 = batch.t[0]
        edges = np.arange(t0, batch.t[-1] + chunk_s, chunk_s)
        idx = np.searchsorted(batch.t, edges)
        for i0, i1 in zip(idx[:-1], idx[1:]):
            if i1 > i0:
                al.feed(batch[i0:i1])
    return al.finalize()
