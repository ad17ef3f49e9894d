"""The streaming interface: batches of any size give the whole-array result, and the
estimate can be read at any time."""

import warnings

import numpy as np
import pytest

from aligner import magnetic
from aligner.errors import BadInputError, HeadingUnavailableWarning, NoDataError
from aligner.attitude import attitude_error
from aligner.fine import AlignConfig, Aiding, Aligner, align
from aligner.strapdown import Intervals
from sim.scenario import load_scenario, simulate


def _setup(name="mems", seed=0, duration_s=None):
    sc = load_scenario(name)
    r = simulate(sc, seed, duration_s=duration_s)
    aid = Aiding(magnetometer=sc.aiding.magnetometer,
                 declination=r.truth.declination_rad if sc.aiding.magnetometer else None,
                 mag_hard_iron=tuple(r.truth.hard_iron) if sc.aiding.magnetometer else (0, 0, 0))
    return sc, r, aid


@pytest.mark.slow
@pytest.mark.parametrize("method", ["conventional", "proposed"])
def test_batches_of_any_size_give_the_whole_array_result(method):
    sc, r, aid = _setup()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HeadingUnavailableWarning)
        whole = align(r.imu, r.truth.site, sc.sensor_model(), AlignConfig(method=method), aid)
        chunked = align(r.imu, r.truth.site, sc.sensor_model(), AlignConfig(method=method), aid, chunk_s=0.737)
    assert np.allclose(whole.C_b_n, chunked.C_b_n, atol=1e-9)
    for a, b in zip(whole.gyro_bias + whole.accel_bias, chunked.gyro_bias + chunked.accel_bias):
        assert a.observable == b.observable
        assert a.sigma == pytest.approx(b.sigma, rel=1e-6)
        if a.value is not None:
            assert a.value == pytest.approx(b.value, rel=1e-6, abs=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["conventional", "proposed"])
def test_batches_of_one_to_four_samples_give_the_whole_array_result(method):
    """A feed of a sample or two completes no detector window and no filter interval
    most of the time (both then only keep the samples, without joining them); the result
    is the whole array's (to its rounding), across the coarse window, the start of the fine
    filter and the push of ``bumped``."""
    sc = load_scenario("bumped")
    r = simulate(sc, 1, duration_s=230.0)
    cfg = AlignConfig(method=method, coarse_s=20.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HeadingUnavailableWarning)
        whole = align(r.imu, r.truth.site, sc.sensor_model(), cfg)
        al = Aligner(r.truth.site, sc.sensor_model(), cfg)
        sizes = np.random.default_rng(3).integers(1, 5, len(r.imu))
        ends = np.cumsum(sizes)
        ends = np.append(ends[ends < len(r.imu)], len(r.imu))
        for i0, i1 in zip(np.append(0, ends[:-1]), ends):
            al.feed(r.imu[i0:i1])
        small = al.finalize()
    assert len(ends) > 0.3 * len(r.imu)
    assert len(whole.motion_events) == len(small.motion_events) == 1
    assert np.allclose(whole.C_b_n, small.C_b_n, atol=1e-9)
    for a, b in zip(whole.gyro_bias + whole.accel_bias, small.gyro_bias + small.accel_bias):
        assert a.observable == b.observable
        assert a.sigma == pytest.approx(b.sigma, rel=1e-6)
        if a.value is not None:
            assert a.value == pytest.approx(b.value, rel=1e-6, abs=1e-12)


def test_estimate_can_be_read_during_the_run():
    sc, r, aid = _setup()
    al = Aligner(r.truth.site, sc.sensor_model(), AlignConfig(), aid)
    assert al.estimate().phase == "waiting"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HeadingUnavailableWarning)
        al.feed(r.imu[:400])  # 1 s: still collecting the coarse window
        assert al.estimate().phase == "coarse" and al.estimate().C_b_n is None
        al.feed(r.imu[400:20000])  # 50 s
        mid = al.estimate()
        al.feed(r.imu[20000:])
        end = al.finalize()
    assert mid.phase == "fine" and mid.C_b_n is not None
    # the gyro bias sigma shrinks as the rest goes on
    assert end.gyro_bias[0].sigma < mid.gyro_bias[0].sigma
    assert end.phase == "done"


def test_bad_input_is_refused_with_the_reason():
    sc, r, aid = _setup(duration_s=20.0)
    al = Aligner(r.truth.site, sc.sensor_model(), AlignConfig(), aid)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HeadingUnavailableWarning)
        al.feed(r.imu[:400])
        with pytest.raises(BadInputError, match="not after the previous"):
            al.feed(r.imu[200:600])
        with pytest.raises(NoDataError, match="not enough rest for an alignment: 1.0 s of rest, at least 5 s"):
            al.finalize()
    from aligner.imu import ImuBatch
    bad = ImuBatch(r.imu.t, r.imu.gyro, r.imu.accel / 9.80665)
    with pytest.raises(BadInputError, match="g units"):
        Aligner(r.truth.site, sc.sensor_model()).feed(bad)
    nan = ImuBatch(r.imu.t, r.imu.gyro, np.where(np.arange(len(r.imu))[:, None] == 7, np.nan, r.imu.accel))
    with pytest.raises(BadInputError, match="non-finite"):
        Aligner(r.truth.site, sc.sensor_model()).feed(nan)
    slow = ImuBatch(np.arange(1, 200) * 0.25, r.imu.gyro[:199], r.imu.accel[:199])
    with pytest.raises(BadInputError, match="too low for the method"):
        Aligner(r.truth.site, sc.sensor_model()).feed(slow)


def test_declination_from_the_world_magnetic_model():
    d = np.rad2deg(magnetic.declination(34.35, 58.68, 1100.0))
    assert 3.0 < d < 5.5  # Mashhad, about 4.1 deg east in WMM-2025
    B, _ = magnetic.earth_field(34.35, 58.68, 1100.0)
    assert 40e-6 < np.linalg.norm(B) < 55e-6 and B[2] > 0  # down component in the north


def test_increments_and_rates_are_the_same_input():
    from aligner.imu import ImuBatch

    sc, r, aid = _setup("self-tactical", duration_s=60.0)
    dt = r.imu.dt()
    inc = ImuBatch.from_increments(r.imu.t, r.imu.gyro * dt[:, None], r.imu.accel * dt[:, None])
    assert np.allclose(inc.gyro, r.imu.gyro, rtol=1e-12) and np.allclose(inc.accel, r.imu.accel, rtol=1e-12)
    with pytest.raises(BadInputError, match="positive"):
        ImuBatch.from_increments([1.0, 1.0], np.zeros((2, 3)), np.zeros((2, 3)))


@pytest.mark.slow
@pytest.mark.parametrize("method", ["conventional", "proposed"])
def test_coarsened_stored_rest_gives_the_same_second_pass(method, monkeypatch):
    """A long stream's stored rest is merged into 1-s intervals (memory flat in the
    stream's length); the second pass after the turn over them gives what it gives over
    the 10-Hz intervals, to a fraction of its sigma (the 1-s filter steps over the old
    rest see the same sums, not the same 10-Hz innovations: 0.005-0.015 deg of heading
    at a sigma of 0.17 over seeds 0-2, either way)."""
    sc = load_scenario("two-position")
    r = simulate(sc, 1)
    aid = Aiding(zupt=True, position=True)

    def run(keep_s):
        monkeypatch.setattr(Aligner, "KEEP_FULL_S", keep_s)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", HeadingUnavailableWarning)
            a = Aligner(r.truth.site, sc.sensor_model(), AlignConfig(method=method), aid)
            for i in range(0, len(r.imu), 50):  # 0.5 s per feed, as a live link
                a.feed(r.imu[i:i + 50])
            return a, a.finalize()

    a_full, full = run(1e9)
    a_merged, merged = run(10.0)  # all but the last 10 s (the default keeps 900 s)
    n_full, n_merged = len(Intervals.concat(a_full._intervals)), len(Intervals.concat(a_merged._intervals))
    assert n_merged < 0.5 * n_full  # the stored rest was coarsened (whole blocks at a time)
    assert any("re-run" in w for w in merged.warnings)  # and the second pass ran over it
    d = np.rad2deg(attitude_error(merged.C_b_n, full.C_b_n))
    sig = np.rad2deg(full.euler_sigma)
    assert np.all(np.abs(d) < 0.3 * sig), (d, sig)  # (tilt: 0.2 sigma of 3e-4 deg, conventional)
    for x, y in zip(merged.gyro_bias + merged.accel_bias, full.gyro_bias + full.accel_bias):
        if y.value is not None:
            assert abs(x.value - y.value) < 0.5 * y.sigma, (x, y)
            # a little less efficient (the 15-state filter's steps over the merged rest), and it
            # says so; the proposed method's eq. 23 solve sees the same sums: the same sigma
            # (the data's floor, from 1-s block means, is taken of 1-s and 0.2-s intervals
            # alike, to within the last block's edge)
            assert y.sigma * (1.0 - 5e-3) <= x.sigma < 1.1 * y.sigma


@pytest.mark.slow
@pytest.mark.parametrize("method", ["conventional", "proposed"])
def test_the_running_estimate_after_a_turn_is_the_honest_re_run(method):
    """two-position with prior-drawn biases (seeds 22 and 48: the first orientation's
    heading 56 and 41 deg off): the streamed pass goes through the turn closed loop, far
    from the truth, and its attitude sigmas afterwards were 5-27 times too small. The
    running estimate at rest after the turn is the re-run over the stored data instead."""
    sc = load_scenario("two-position")
    z = []
    for seed in (22, 48):
        r = simulate(sc, seed, duration_s=450.0, randomize_biases=True)
        al = Aligner(r.truth.site, sc.sensor_model(), AlignConfig(method=method), Aiding())
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", HeadingUnavailableWarning)
            for i0 in range(0, len(r.imu), 1000):
                al.feed(r.imu[i0:i0 + 1000])
                if 310.0 < r.imu.t[min(i0 + 999, len(r.imu) - 1)] < 330.0:
                    al.estimate()  # read during the new rest: the re-runs start
            est = al.estimate()
            streamed = al._report(al._pass)
        assert est.phase == "fine" and any("re-run over the stored data" in w for w in est.warnings)
        e = attitude_error(est.C_b_n, r.truth.C_b_n[-1])
        z.append(e / np.sqrt(np.diag(est.P)[:3]))
        es = attitude_error(streamed.C_b_n, r.truth.C_b_n[-1])
        zs = es / np.sqrt(np.diag(streamed.P)[:3])
        assert np.max(np.abs(zs)) > 5.0  # what it replaces: the streamed pass is not honest here
    assert np.max(np.abs(z)) < 3.5, np.round(z, 2)


@pytest.mark.parametrize("method, rate, warned", [("conventional", 2.0, True), ("conventional", 5.0, False),
                                                  ("proposed", 2.0, False)])
def test_a_slow_conventional_filter_on_a_mems_gyro_is_flagged(method, rate, warned):
    # below 5 Hz the conventional filter was measured inconsistent on industrial MEMS (it
    # starts at zero gyro bias): the result says so rather than printing sigmas as usual
    sc = load_scenario("mems")
    r = simulate(sc, 0, duration_s=40.0)
    al = Aligner(r.truth.site, sc.sensor_model(), AlignConfig(method=method, filter_rate_hz=rate),
                 Aiding(zupt=True, position=True))
    al.feed(r.imu[:200])
    flagged = any("measured inconsistent below 5 Hz" in w for w in al.warnings)
    assert flagged == warned


def test_the_joint_solve_over_many_motions_is_the_dense_least_squares():
    """Eq. 23's joint solve sums its normal equations per motion group and spreads them over
    (e, d_1..d_m) with suffix sums; with 8 motions it must be the plain weighted least
    squares over the dense design (each rest interval k: b_a, b_g, and e + d_1 + ... + d_s
    for the s motions before it), to rounding."""
    from aligner import earth
    from aligner.attitude import skew
    from aligner.strapdown import forward_trajectory

    sc = load_scenario("two-position")
    r = simulate(sc, 0, duration_s=400.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", HeadingUnavailableWarning)
        a = Aligner(r.truth.site, sc.sensor_model(), AlignConfig(method="proposed"), Aiding(zupt=True, position=True))
        for i in range(0, len(r.imu), 100):
            a.feed(r.imu[i:i + 100])
        a.finalize()
    iv, rest = a._all_intervals()
    rest = rest.copy()
    rest[np.linspace(300, len(rest) - 100, 7).astype(int)] = False  # 7 more one-interval "motions"
    C0, bg0 = a.coarse.C_b_n, np.zeros(3)
    b_a, b_g, e, cov, _ = a._multiposition_means(C0, iv, rest, bg0)

    # the dense reference
    idx = np.flatnonzero(rest)
    moving = ~rest
    seg = np.cumsum(moving & ~np.concatenate([[False], moving[:-1]]))
    m = int(seg[-1])
    assert m == 8
    w_ie, g_n = earth.omega_ie_n(a.site.lat), np.array([0.0, 0.0, a.site.g])
    Ct = np.transpose(forward_trajectory(C0, iv, rest, bg0, a.site.lat)[idx], (0, 2, 1))
    T = iv.T[idx]
    rows, ys, ws = [], [], []
    va, vg = a.sensor.effective_vrw(a.rate) ** 2, a.sensor.effective_arw(a.rate) ** 2
    for k in range(len(idx)):
        D = np.zeros((6, 9 + 3 * m))
        D[0:3, 0:3] = D[3:6, 3:6] = np.eye(3)
        for c in [6] + [9 + 3 * j for j in range(seg[idx[k]])]:
            D[0:3, c:c + 3] = -Ct[k] @ skew(g_n)
            D[3:6, c:c + 3] = Ct[k] @ skew(w_ie)
        rows.append(D)
        ys.append(np.concatenate([iv.dv_sum[idx[k]] / T[k] + Ct[k] @ g_n, iv.alpha[idx[k]] / T[k] - Ct[k] @ w_ie]))
        ws.append(np.repeat([T[k] / va, T[k] / vg], 3))
    D, y, W = np.concatenate(rows), np.concatenate(ys), np.concatenate(ws)
    prior = a._prior()
    dur = np.bincount(seg[moving] - 1, weights=iv.T[moving], minlength=m)
    N = D.T @ (W[:, None] * D) + np.diag(np.concatenate([1.0 / np.concatenate([prior[9:15], prior[6:9]]) ** 2,
                                                         np.repeat(1.0 / (vg * dur), 3)]))
    x = np.linalg.solve(N, D.T @ (W * y))
    P = np.linalg.inv(N)
    sig_b = np.sqrt(np.diag(P)[0:6])
    assert np.all(np.abs(np.concatenate([b_a, b_g]) - x[0:6]) < 1e-6 * sig_b)
    assert np.allclose(e, x[6:9], rtol=0.0, atol=1e-12)
    L = np.zeros((9, 9 + 3 * m))
    L[0:3, 6:9] = np.eye(3)
    L[0:3, 9:] = np.tile(np.eye(3), m)
    L[3:9, 0:6] = np.eye(6)
    Pe = L @ P @ L.T
    s = np.sqrt(np.diag(Pe))
    assert np.max(np.abs(cov - Pe) / np.outer(s, s)) < 1e-8
