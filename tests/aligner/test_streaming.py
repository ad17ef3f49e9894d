"""The streaming interface: batches of any size give the whole-array result, and the
estimate can be read at any time."""

import warnings

import numpy as np
import pytest

from aligner import magnetic
from aligner.errors import BadInputError, NoDataError
from aligner.fine import AlignConfig, Aiding, Aligner, align
from sim.scenario import load_scenario, simulate


def _setup(name="mems", seed=0, duration_s=None):
    sc = load_scenario(name)
    r = simulate(sc, seed, duration_s=duration_s)
    aid = Aiding(magnetometer=sc.aiding.magnetometer,
                 declination=r.truth.declination_rad if sc.aiding.magnetometer else None,
                 mag_hard_iron=tuple(r.truth.hard_iron) if sc.aiding.magnetometer else (0, 0, 0))
    return sc, r, aid


@pytest.mark.parametrize("method", ["conventional", "proposed"])
def test_batches_of_any_size_give_the_whole_array_result(method):
    sc, r, aid = _setup()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        whole = align(r.imu, r.truth.site, sc.sensor_model(), AlignConfig(method=method), aid)
        chunked = align(r.imu, r.truth.site, sc.sensor_model(), AlignConfig(method=method), aid, chunk_s=0.737)
    assert np.allclose(whole.C_b_n, chunked.C_b_n, atol=1e-9)
    for a, b in zip(whole.gyro_bias + whole.accel_bias, chunked.gyro_bias + chunked.accel_bias):
        assert a.observable == b.observable
        assert a.sigma == pytest.approx(b.sigma, rel=1e-6)
        if a.value is not None:
            assert a.value == pytest.approx(b.value, rel=1e-6, abs=1e-12)


def test_estimate_can_be_read_during_the_run():
    sc, r, aid = _setup()
    al = Aligner(r.truth.site, sc.sensor_model(), AlignConfig(), aid)
    assert al.estimate().phase == "waiting"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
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
        warnings.simplefilter("ignore")
        al.feed(r.imu[:1000])
        with pytest.raises(BadInputError, match="not after the previous"):
            al.feed(r.imu[500:1500])
        with pytest.raises(NoDataError, match="not enough rest for coarse alignment"):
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
