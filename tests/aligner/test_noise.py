"""aligner.noise, aligner.noisestream: Allan deviation, the IEEE 952 fit and the disturbance of the base.

Statistical claims are checked over fixed seeds: each 95 % interval must hold the truth in
at least 25 of 30 trials (the chance of fewer for an honest interval is below 1 %).
"""

import math

import allantools
import numpy as np
import pytest

from aligner import allan, noise, noisestream
from aligner import units as u
from aligner.errors import BadInputError, NoDataError
from aligner.sensor import SensorModel
from sim.imu_model import ErrorModel, apply_errors, gauss_markov
from sim.scenario import scenario_from_dict, simulate

MIN_HITS = 25  # of 30 trials, for a 95 % interval


def _rest_imu(n, rate_hz, errors, seed):
    """The simulator's error model on a level resting IMU (Earth rate and gravity as truth)."""
    w_true = np.tile([1e-5, 0.0, -4e-5], (n, 1))
    f_true = np.tile([0.0, 0.0, -9.79], (n, 1))
    out = apply_errors(w_true, f_true, errors, rate_hz, np.random.default_rng(seed))
    t = np.arange(1, n + 1) / rate_hz
    return t, out["gyro"], out["accel"]


def test_allan_is_allantools_overlapping_adev_and_its_interval():
    rng = np.random.default_rng(3)
    x = rng.standard_normal(5000) * 1e-3 + np.cumsum(rng.standard_normal(5000)) * 1e-6
    taus, adev, lo, hi = allan.allan(x, 50.0)
    t_ref, ad_ref, _, _ = allantools.oadev(x, rate=50.0, data_type="freq", taus="octave")
    k = min(len(taus), len(t_ref))
    np.testing.assert_allclose(taus[:k], t_ref[:k], rtol=1e-12)
    np.testing.assert_allclose(adev[:k], ad_ref[:k], rtol=1e-10)
    from allantools import ci

    for i in (0, 3, k - 2):
        m = int(round(taus[i] * 50.0))
        edf = ci.edf_greenhall(alpha=0, d=2, m=m, N=len(x) + 1, overlapping=True, modified=False)
        lo_ref, hi_ref = ci.confidence_interval(adev[i], edf, ci=noise.CONFIDENCE)
        assert lo[i] == pytest.approx(lo_ref, rel=1e-9) and hi[i] == pytest.approx(hi_ref, rel=1e-9)


@pytest.mark.slow
def test_simulator_white_noise_arw_and_vrw_inside_their_intervals():
    rate, n = 100.0, 60_000
    arw, vrw = 0.05 * u.ARW_DEG_RTH, 50.0 * u.VRW_UG_RTHZ
    hits_g = hits_a = 0
    widths = []
    for seed in range(10):
        t, g, a = _rest_imu(n, rate, ErrorModel(arw=arw, vrw=vrw), seed)
        m = noisestream.measure(t, g, a)
        lo, hi = m.gyro_arw_interval.T
        hits_g += int(np.sum((lo <= arw) & (arw <= hi)))
        lo, hi = m.accel_vrw_interval.T
        hits_a += int(np.sum((lo <= vrw) & (vrw <= hi)))
        widths.append((m.gyro.white_hi - m.gyro.white_lo) / arw)
        assert m.n_samples == n and m.seconds == pytest.approx(600.0)
    assert hits_g >= MIN_HITS and hits_a >= MIN_HITS, (hits_g, hits_a)
    assert np.max(widths) < 0.1  # ten minutes at 100 Hz measure the white noise to a few percent


#: the rate random walk cases: white noise and walk crossing near 5 s, so that the walk
#: holds the seven octaves up to ten minutes (rad/sqrt(s), rad/s/sqrt(s); m/s/sqrt(s), m/s^2/sqrt(s))
RRW_ARW, RRW_K_G = 1e-4, 3.5e-5
RRW_VRW, RRW_K_A = 50.0 * u.VRW_UG_RTHZ, 1.7e-4


def _rrw_hits(measurements):
    """Over the measurements' axes: how many intervals hold (gyro K, ARW, accel K, VRW),
    and each axis's K over the truth."""
    hits = np.zeros(4, int)
    ratio = []
    for m in measurements:
        for i, (tri, K, N) in enumerate(((m.gyro, RRW_K_G, RRW_ARW), (m.accel, RRW_K_A, RRW_VRW))):
            hits[2 * i] += int(np.sum((tri.rrw_lo <= K) & (K <= tri.rrw_hi)))
            hits[2 * i + 1] += int(np.sum((tri.white_lo <= N) & (N <= tri.white_hi)))
            ratio += list(tri.rrw / K)
    return hits, float(np.mean(ratio))


def test_rate_random_walk_inside_its_interval():
    # the simulator's rate random walk (ErrorModel gyro_rrw, accel_rrw) on both triads,
    # beside their white noise
    errs = ErrorModel(arw=RRW_ARW, vrw=RRW_VRW, gyro_rrw=RRW_K_G, accel_rrw=RRW_K_A)
    hits, ratio = _rrw_hits(noisestream.measure(*_rest_imu(60_000, 100.0, errs, 100 + seed)) for seed in range(10))
    assert np.all(hits >= MIN_HITS), hits  # (gyro K, ARW, accel K, VRW) of 30 axes each
    # each interval is about +-37 % wide here, so the intervals alone would pass a walk
    # 25 % off; the mean over the 60 axes is known to 2 % (it reads 8 % low: the root of
    # a fitted variance), and a walk 20 % weak puts it at 0.73
    assert 0.85 < ratio < 1.15, ratio


@pytest.mark.slow
def test_scenario_rate_random_walk_inside_its_interval():
    # the same walk from a scenario's keys (gyro_rrw_deg_h_rth, accel_rrw_ug_rth) through
    # simulate: the keys reach the error model in the units they are named in (both 20 %
    # weak: 12/30 and 14/30 inside, the mean ratio 0.71)
    sc = scenario_from_dict({
        "sensor": "industrial-mems", "rate_hz": 100.0, "duration_s": 600.0,
        "imu": {"accel_bias_ug": [0.0] * 3, "gyro_bias_dph": [0.0] * 3,
                "arw_deg_rth": RRW_ARW / u.ARW_DEG_RTH, "vrw_ug_rthz": RRW_VRW / u.VRW_UG_RTHZ,
                "gyro_rrw_deg_h_rth": RRW_K_G / u.RRW_DEG_H_RTH, "accel_rrw_ug_rth": RRW_K_A / u.ACCEL_RW_UG_RTH}},
        "rrw")
    ms = []
    for seed in range(10):
        r = simulate(sc, 700 + seed)
        ms.append(noisestream.measure(r.imu.t, r.imu.gyro, r.imu.accel))
    hits, ratio = _rrw_hits(ms)
    assert np.all(hits >= MIN_HITS), hits
    assert 0.85 < ratio < 1.15, ratio


def _flicker(n, rate, sigma, rng, ratio=4.0, tc0=0.05, k=10):
    """Flicker rate noise over a band: the simulator's Gauss-Markov biases at correlation
    times spaced by ``ratio``, all of one sigma."""
    x = np.zeros(n)
    for j in range(k):
        x += gauss_markov(n, sigma, tc0 * ratio**j, 1.0 / rate, rng)[:, 0]
    return x


def _gm_avar(tau, sigma, tc):
    """Allan variance of a first-order Gauss-Markov process (exact)."""
    r = tau / tc
    return 2.0 * sigma**2 * tc / tau * (1.0 - (3.0 - 4.0 * np.exp(-r) + np.exp(-2.0 * r)) / (2.0 * r))


@pytest.mark.slow
def test_bias_instability_of_gauss_markov_flicker_inside_its_interval():
    rate, n, arw, sigma = 20.0, 72_000, 1e-4, 1e-5
    tcs = 0.05 * 4.0 ** np.arange(10)
    # the truth: the flat Allan deviation of the process over the fitted band, as B
    taus = 2.0 ** np.arange(0, 10)
    avar = sum(_gm_avar(taus, sigma, tc) for tc in tcs)
    b_true = float(np.sqrt(np.mean(avar) / (2.0 * math.log(2.0) / math.pi)))
    hits = 0
    for seed in range(30):
        rng = np.random.default_rng(200 + seed)
        x = rng.standard_normal(n) * arw * math.sqrt(rate) + _flicker(n, rate, sigma, rng)
        fit, _ = noise.measure_axis(x, rate)
        hits += fit.bias_instability[1] <= b_true <= fit.bias_instability[2]
    assert hits >= MIN_HITS, hits


def test_simulator_flicker_bias_instability_inside_its_interval():
    # the simulator's flicker (scenario keys gyro_flicker_dph, accel_flicker_ug) beside white
    # noise, through simulate: white and floor cross near 1 s, so the floor holds the eight
    # octaves up to five minutes; B and the white noise each inside their interval in >= 25
    # of 30 axes for both triads
    arw, vrw, b_g, b_a = 0.3, 100.0, 30.0, 150.0  # deg/sqrt(h), micro-g/sqrt(Hz), deg/h, micro-g
    sc = scenario_from_dict({
        "sensor": "industrial-mems", "rate_hz": 100.0, "duration_s": 600.0,
        "imu": {"accel_bias_ug": [0.0] * 3, "gyro_bias_dph": [0.0] * 3, "arw_deg_rth": arw, "vrw_ug_rthz": vrw,
                "gyro_flicker_dph": b_g, "accel_flicker_ug": b_a}}, "flicker")
    truth = ((b_g * u.DPH, arw * u.ARW_DEG_RTH), (b_a * u.UG, vrw * u.VRW_UG_RTHZ))
    hits = np.zeros(4, int)
    ratio = []
    for seed in range(10):
        r = simulate(sc, 500 + seed)
        m = noisestream.measure(r.imu.t, r.imu.gyro, r.imu.accel)
        for i, (tri, (B, N)) in enumerate(zip((m.gyro, m.accel), truth)):
            hits[2 * i] += int(np.sum((tri.bias_instability_lo <= B) & (B <= tri.bias_instability_hi)))
            hits[2 * i + 1] += int(np.sum((tri.white_lo <= N) & (N <= tri.white_hi)))
            ratio += list(tri.bias_instability / B)
    assert np.all(hits >= MIN_HITS), hits  # (gyro B, ARW, accel B, VRW) of 30 axes each
    # each interval is about +-9 % wide; the mean over the 60 axes is known to 0.5 %
    # (measured 0.99), and a flicker 20 % weak puts it at 0.79 (and no interval holds B)
    assert 0.9 < np.mean(ratio) < 1.1, np.mean(ratio)


def test_sway_is_not_sensor_noise():
    # a bounded-angle oscillation (0.3 deg at 0.5 Hz) and a white noise 100 times smaller
    rate, n, theta, f0 = 100.0, 12_000, 0.3 * u.DEG, 0.5
    t = np.arange(1, n + 1) / rate
    hits = 0
    for seed in range(30):
        rng = np.random.default_rng(300 + seed)
        ph = rng.uniform(0.0, 2.0 * math.pi)
        w = 2.0 * math.pi * f0
        sway = theta * (np.sin(w * t + ph) - np.sin(w * (t - 1.0 / rate) + ph)) * rate  # interval means
        sig = np.std(sway) / 100.0
        x = sway + rng.standard_normal(n) * sig
        fit, _ = noise.measure_axis(x, rate)
        arw = sig / math.sqrt(rate)
        hits += fit.white[1] <= arw <= fit.white[2]
        assert abs(fit.white[0] / arw - 1.0) < 0.15
        (f_hz, rms), = fit.sines
        assert 1.0 / f_hz == pytest.approx(2.0, rel=1e-3)
        assert rms == pytest.approx(np.std(sway), rel=0.01)
    assert hits >= MIN_HITS, hits


def test_disturbance_reported_per_axis():
    rate, n = 100.0, 12_000
    t, g, a = _rest_imu(n, rate, ErrorModel(arw=0.05 * u.ARW_DEG_RTH, vrw=50 * u.VRW_UG_RTHZ), 7)
    amp = 0.3 * u.DEG * 2 * math.pi * 0.5
    g = g.copy()
    g[:, 0] += amp * np.cos(2 * math.pi * 0.5 * t)
    m = noisestream.measure(t, g, a)
    assert m.gyro.sway_period_s[0] == pytest.approx(2.0, rel=1e-3)
    assert m.gyro.disturbance_rms[0] == pytest.approx(amp / math.sqrt(2), rel=0.02)
    assert np.all(np.isnan(m.gyro.sway_period_s[1:])) and np.all(m.gyro.sway_rms[1:] == 0)
    # the quiet axes' per-sample spread is their white noise
    assert np.all(m.gyro.disturbance_rms[1:] < 0.5 * m.gyro.sample_rms[1:])
    d = noise.as_dict(m)["disturbance"]
    assert d["gyro_sway_period_s"][0] == pytest.approx(2.0, rel=1e-3) and d["gyro_sway_period_s"][1] is None


def test_thirty_seconds_give_a_usable_arw_with_a_wide_interval():
    rate, n, arw = 100.0, 3000, 0.2 * u.ARW_DEG_RTH
    hits, rel = 0, []
    for seed in range(10):
        t, g, a = _rest_imu(n, rate, ErrorModel(arw=arw, vrw=70 * u.VRW_UG_RTHZ), 400 + seed)
        m = noisestream.measure(t, g, a)
        lo, hi = m.gyro_arw_interval.T
        hits += int(np.sum((lo <= arw) & (arw <= hi)))
        rel.append((hi - lo) / arw)
    assert hits >= MIN_HITS
    assert 0.02 < np.median(rel) < 0.5


def test_block_means_floor_and_drift():
    rate, n = 100.0, 30_000
    t, g, a = _rest_imu(n, rate, ErrorModel(arw=0.1 * u.ARW_DEG_RTH, vrw=50 * u.VRW_UG_RTHZ), 11)
    g = g.copy()
    g[:, 0] += 1e-6 * t  # a drifting x gyro mean
    m = noisestream.measure(t, g, a)
    sigma = 0.1 * u.ARW_DEG_RTH * math.sqrt(rate)
    # white noise: the standard error of the mean is sigma / sqrt(N), to the spread of 300 blocks
    assert m.gyro.mean_se[1] == pytest.approx(sigma / math.sqrt(n), rel=0.15)
    assert m.gyro.drift_p[0] < 1e-6 and m.gyro.drift_slope[0] == pytest.approx(1e-6, rel=0.1)
    assert m.gyro.drift_p[1] > 1e-3 and m.gyro.drift_p[2] > 1e-3


def test_rest_mask_and_gaps_split_runs():
    rate, n = 100.0, 20_000
    t, g, a = _rest_imu(n, rate, ErrorModel(arw=0.1 * u.ARW_DEG_RTH, vrw=50 * u.VRW_UG_RTHZ), 12)
    mask = np.ones(n, bool)
    mask[5000:6000] = False
    a = a.copy()
    a[5000:6000] += 3.0  # motion: excluded by the mask
    t = t.copy()
    t[15000:] += 10.0  # a gap in the stamps
    m = noisestream.measure(t, g, a, rest_mask=mask)
    assert m.n_runs == 3 and m.n_samples == 19_000
    vrw = 50 * u.VRW_UG_RTHZ
    assert np.all((m.accel_vrw_interval[:, 0] <= vrw * 1.001) & (vrw * 0.999 <= m.accel_vrw_interval[:, 1]))


def test_noise_block_and_closest_profile():
    rate, n = 100.0, 30_000
    t, g, a = _rest_imu(n, rate, ErrorModel(arw=0.005 * u.ARW_DEG_RTH, vrw=10 * u.VRW_UG_RTHZ), 13)
    m = noisestream.measure(t, g, a)
    profiles = [
        SensorModel("navigation", 50 * u.UG, 0.01 * u.DPH, 5 * u.VRW_UG_RTHZ, 0.001 * u.ARW_DEG_RTH),
        SensorModel("tactical", 500 * u.UG, 3 * u.DPH, 10 * u.VRW_UG_RTHZ, 0.005 * u.ARW_DEG_RTH),
        SensorModel("industrial-mems", 3e4 * u.UG, 1800 * u.DPH, 70 * u.VRW_UG_RTHZ, 0.2 * u.ARW_DEG_RTH),
    ]
    best, dist = noise.closest_profile(m, profiles)
    assert best.name == "tactical" and dist < 0.1
    d = noise.as_dict(m, best)
    assert d["profile"]["gyro_arw_deg_rth"] == [pytest.approx(0.005)] * 3
    assert all(x == pytest.approx(0.005, rel=0.05) for x in d["gyro_arw_deg_rth"])
    assert all(x == pytest.approx(10.0, rel=0.05) for x in d["accel_vrw_ug_rthz"])
    assert set(d["disturbance"]) >= {"gyro_rms_dps", "accel_rms_mg", "gyro_sway_period_s"}


def test_bad_input_is_one_sentence():
    t = np.arange(100) / 100.0
    g = np.zeros((100, 3))
    with pytest.raises(BadInputError, match="shape"):
        noisestream.measure(t, g[:, :2], g)
    g2 = g.copy()
    g2[3, 1] = np.nan
    with pytest.raises(NoDataError):
        noisestream.measure(t, g2, g, rest_mask=np.arange(100) < 10)
    with pytest.raises(BadInputError, match="increase"):
        noisestream.measure(t[::-1], g, g)
    with pytest.raises(BadInputError, match="NaN"):
        allan.allan(np.r_[np.zeros(20), np.nan], 10.0)


def test_a_constant_column_has_no_white_noise_and_the_others_are_unchanged():
    """A quantized or simulated column can be constant: its Allan variance is zero or at
    round-off, and the fit's weights (its inverse) overflowed; the other columns are fitted
    as before, whatever their scale."""
    rng = np.random.default_rng(3)
    n, rate = 40000, 20000.0
    noisy = rng.normal(0.0, 1e-3, (n, 2))
    x = np.column_stack([np.zeros(n), np.full(n, -9.79), noisy])
    with np.errstate(all="raise"):
        m = noise.white_noise(x, rate)
        ref = noise.white_noise(noisy * 1e-6, rate)
    assert m.density[0] == 0.0 and m.lo[0] == 0.0 and m.hi[0] == 0.0
    assert m.density[1] < 1e-12 * 9.79  # round-off of a constant
    expect = 1e-3 / math.sqrt(rate)
    assert np.all(np.abs(m.density[2:] / expect - 1) < 0.1)
    assert np.allclose(ref.density, 1e-6 * m.density[2:], rtol=1e-9)  # the fit is scale-free


def test_allan_over_many_blocks_is_allantools():
    # longer than several blocks of the summing loop, with a large mean: the phase built
    # in place and the sums a block at a time give allantools' values
    import allantools

    from aligner.allan import _SUM_BLOCK

    rng = np.random.default_rng(11)
    x = 3.0 + rng.normal(0.0, 1e-3, 3 * _SUM_BLOCK + 1234) + np.cumsum(rng.normal(0.0, 1e-6, 3 * _SUM_BLOCK + 1234))
    taus, ad, _, _ = allan.allan(x, 1000.0)
    t_ref, ad_ref, _, _ = allantools.oadev(x, rate=1000.0, data_type="freq", taus="octave")
    k = min(len(ad), len(ad_ref))
    assert k >= 15
    np.testing.assert_allclose(taus[:k], t_ref[:k], rtol=1e-12)
    np.testing.assert_allclose(ad[:k], ad_ref[:k], rtol=1e-12)


# ----------------------------------------------------------------------------------------
# the streamed measurement (NoiseStream, AllanStream): what it keeps does not grow with N


def _decimated_sum(x, s, k):
    """Squared second differences at lag k of the phase decimated by s, from the definition."""
    ph = np.concatenate(([0.0], np.cumsum(x - x.mean())))[::s]
    d = ph[2 * k:] - 2.0 * ph[k:-k] + ph[:-2 * k]
    return float(d @ d), len(d)


def _feed_uneven(st, x, rng):
    a = 0
    while a < len(x):
        b = a + int(rng.integers(1, 5000))
        st.feed(x[a:b])
        a = b
    st.end_run()


def test_allan_stream_is_allantools_then_the_decimated_overlapping_estimator():
    from aligner.allan import AllanStream, _oadev_sums

    rng = np.random.default_rng(21)
    n, R = 50_123, 64
    x = 0.3 + rng.normal(0.0, 1e-3, (n, 2)) + np.cumsum(rng.normal(0.0, 1e-6, (n, 2)), axis=0)
    st = AllanStream(2, R)
    _feed_uneven(st, x, rng)
    ms, S, N, strides = st.sums()
    assert list(ms) == [2**j for j in range(len(ms))] and ms[-1] == 2**14
    assert np.all(strides == np.maximum(1, ms // R))
    ref_s, ref_n = _oadev_sums(x[:, 1], 1.0, ms)
    full = strides == 1
    np.testing.assert_allclose(S[full, 1], ref_s[full], rtol=1e-10)  # every second difference
    assert np.all(N[full] == ref_n[full])
    # beyond R: the fully overlapping estimator of the phase decimated by the stride
    for j in np.flatnonzero(~full):
        for c in range(2):
            acc, cnt = _decimated_sum(x[:, c], int(strides[j]), R)
            assert S[j, c] * 2.0 * float(ms[j]) ** 2 == pytest.approx(acc, rel=1e-9) and N[j] == cnt
    # the chunking does not matter
    one = AllanStream(2, R)
    one.feed(x)
    one.end_run()
    np.testing.assert_allclose(one.sums()[1], S, rtol=1e-10)


def test_allan_stream_within_a_few_permille_of_the_overlapping_estimator():
    # the default resolution (1024 shifts per averaging time) on 2^17 samples of white and
    # random-walk rate noise: exact up to m = 1024, within 5e-3 of allantools beyond (the
    # top octave differs most, the loss of shifts being largest against the fewest spans)
    from aligner.allan import ALLAN_RESOLUTION, AllanStream, curve_from_sums

    worst = 0.0
    for seed in range(3):
        rng = np.random.default_rng(40 + seed)
        n = 1 << 17
        x = rng.normal(0.0, 1e-3, n) + np.cumsum(rng.normal(0.0, 3e-6, n))
        st = AllanStream(1, ALLAN_RESOLUTION)
        _feed_uneven(st, x[:, None], rng)
        ms, S, N, strides = st.sums()
        c = curve_from_sums((ms, S[:, 0], N, strides), st.run_lengths, 100.0)
        _, ad_ref, _, _ = allan.allan(x, 100.0)
        r = c.adev / ad_ref[:len(c.adev)]
        assert len(c.adev) == len(ad_ref)
        np.testing.assert_allclose(r[strides == 1], 1.0, rtol=1e-10)
        worst = max(worst, float(np.max(np.abs(r - 1.0))))
    assert 0 < worst < 5e-3, worst


def test_a_strided_octave_has_greenhalls_edf_of_the_decimated_series():
    from allantools import ci

    from aligner.allan import curve_from_sums

    ms = np.array([512, 1024, 2048, 4096])
    strides = np.array([1, 1, 2, 4])
    lengths = [30_000, 9_000]
    sums = (ms, np.ones(4), np.full(4, 100), strides)
    c = curve_from_sums(sums, lengths, 100.0, alpha=[0, 0, -1, -2])
    for i, (m, s, al) in enumerate(zip(ms, strides, (0, 0, -1, -2))):
        k = m // s
        want = sum(ci.edf_greenhall(alpha=al, d=2, m=k, N=L // s + 1, overlapping=True, modified=False)
                   for L in lengths if L // s + 1 > 2 * k + 1)
        assert c.edf[i] == pytest.approx(want, rel=1e-12)


def test_noise_stream_in_any_chunks_is_measure():
    rate, n = 100.0, 40_000
    t, g, a = _rest_imu(n, rate, ErrorModel(arw=0.1 * u.ARW_DEG_RTH, vrw=50 * u.VRW_UG_RTHZ, gyro_rrw=1e-5), 31)
    g, a, t = g.copy(), a.copy(), t.copy()
    mask = np.ones(n, bool)
    mask[9_990:10_010] = False
    mask[10_500:10_510] = False  # a rest of 490 samples, then one of 10 (too short: left out)
    mask[10_520:11_000] = False
    t[25_000:] += 3.0  # a gap
    g[30_000, 1] = np.nan  # a bad sample splits a run
    a[:, 2] += 2e-7 * t  # a drifting mean
    m = noisestream.measure(t, g, a, rest_mask=mask)
    assert m.n_runs == 5 and m.n_samples == n - 20 - 10 - 480 - 10 - 1
    rng = np.random.default_rng(5)
    st = noisestream.NoiseStream(m.rate_hz)
    # chunks of random lengths, and one starting at the gap, in the short rest, at the bad sample
    cuts = np.unique(np.r_[0, np.cumsum(rng.integers(1, 3000, 40)), 10_505, 25_000, 30_000, n])
    for i, j in zip(cuts[:-1], cuts[1:]):
        st.feed(t[i:j], g[i:j], a[i:j], mask[i:j])
    s = st.result()
    assert (s.n_runs, s.n_samples) == (m.n_runs, m.n_samples)
    for tm, ts in ((m.gyro, s.gyro), (m.accel, s.accel)):
        for name in ("white", "white_lo", "white_hi", "bias_instability", "rrw", "rrw_hi", "sample_rms", "mean",
                     "mean_se", "drift_slope", "drift_slope_se", "drift_p"):
            np.testing.assert_allclose(getattr(ts, name), getattr(tm, name), rtol=1e-8, atol=1e-300, err_msg=name)
        for cm, cs in zip(tm.curves, ts.curves):
            np.testing.assert_allclose(cs.adev, cm.adev, rtol=1e-10)


def test_noise_stream_block_means_and_spread_are_the_definitions():
    rate, n = 50.0, 20_000
    t, g, a = _rest_imu(n, rate, ErrorModel(arw=0.1 * u.ARW_DEG_RTH, vrw=50 * u.VRW_UG_RTHZ), 32)
    g = g.copy()
    g[:, 0] += 3e-7 * t
    mask = np.ones(n, bool)
    mask[7_777:8_000] = False
    m = noisestream.measure(t, g, a, rest_mask=mask)
    runs = [(0, 7_777), (8_000, n)]
    b = int(round(m.block_s * m.rate_hz))  # at least a second (51 samples: the median step is a hair short)
    assert b == 51
    y, tt, rid = [], [], []
    for r, (s0, s1) in enumerate(runs):
        nb = (s1 - s0) // b
        y.append(g[s0:s0 + nb * b].reshape(nb, b, 3).mean(axis=1))
        tt.append((s0 + b * (np.arange(nb) + 0.5)) / rate)
        rid.append(np.full(nb, r))
    y, tt, rid = np.concatenate(y), np.concatenate(tt), np.concatenate(rid)
    assert m.gyro.mean_se == pytest.approx(y.std(axis=0, ddof=1) / math.sqrt(len(y)), rel=1e-9)
    # slope within runs: least squares with an intercept per run
    A = np.column_stack([tt, rid == 0, rid == 1])
    coef, res, *_ = np.linalg.lstsq(A, y, rcond=None)
    dof = len(y) - 3
    se = np.sqrt(res / dof * np.linalg.inv(A.T @ A)[0, 0])
    assert m.gyro.drift_slope == pytest.approx(coef[0], rel=1e-8)
    assert m.gyro.drift_slope_se == pytest.approx(se, rel=1e-8)
    assert m.gyro.drift_p[0] < 1e-6
    parts = [g[s0:s1] for s0, s1 in runs]
    ss = sum(((p - p.mean(axis=0)) ** 2).sum(axis=0) for p in parts)
    assert m.gyro.sample_rms == pytest.approx(np.sqrt(ss / (n - 223 - 2)), rel=1e-12)
    assert m.gyro.mean == pytest.approx(np.concatenate(parts).mean(axis=0), rel=1e-12)


def test_allan_stream_keeps_log2_of_the_run():
    # 2^21 samples: 2 R points a stride for at most log2(N / R) + 1 strides
    from aligner.allan import AllanStream

    R, chunk = 64, 1 << 14
    rng = np.random.default_rng(8)
    st = AllanStream(1, R)
    held = []
    for i in range(128):
        st.feed(rng.standard_normal((chunk, 1)))
        held.append(sum(len(b[0]) for b in st._bufs.values()))
    strides = len(st._bufs)
    st.end_run()
    n = 128 * chunk
    assert strides == int(math.log2(n // R)) + 1
    assert max(held) <= 2 * R * strides
    assert len(st.acc) == 21  # octaves up to m = 2^20


def test_noise_stream_holds_less_than_a_welch_segment_and_a_chunk():
    rng = np.random.default_rng(9)
    chunk = 1 << 14
    ns = noisestream.NoiseStream(1000.0)
    t = np.arange(chunk) / 1000.0
    for i in range(8):
        ns.feed(t + i * chunk / 1000.0, rng.standard_normal((chunk, 3)), rng.standard_normal((chunk, 3)))
        assert ns._run.wlen < ns._nper + chunk
    assert ns._run.nseg == (8 * chunk - ns._nper) // (ns._nper // 2) + 1
