"""BROAD reader (drivers.broad): frames, levelling against the optical truth, bad input.

The data file is read in place from ``../shared/data`` (never copied into the project).
If it is absent the tests fail, they do not skip.
"""


import numpy as np
import pytest
import scipy.io

from aligner.attitude import euler_to_dcm, wrap_pi
from aligner.coarse import level, magnetic_heading
from aligner.errors import BadInputError
from drivers.broad import load_broad
from shared_data import shared_data

DATA = shared_data() / "broad-02-slow-rotation.mat"
G = 9.81


@pytest.fixture(scope="module")
def rec():
    if not DATA.is_file():
        pytest.fail(f"BROAD data file not found at {DATA}: these tests need ../shared/data/broad-02-slow-rotation.mat")
    return load_broad(DATA)


def _truth_down_b(rec, mask):
    """Unit 'down' in body FRD predicted by the truth, averaged over mask (NaN rows ignored)."""
    C = rec.truth_C_b_n[mask]
    C = C[np.all(np.isfinite(C), axis=(1, 2))]
    assert len(C) > 0, "no truth samples in the window"
    d = C[:, 2, :].mean(axis=0)  # row 3 of C_b_n = n-frame down resolved in b
    return d / np.linalg.norm(d)


def _angle_deg(a, b):
    c = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def test_shapes_rate_and_timestamps(rec):
    n = len(rec.imu)
    assert n == 53240
    assert rec.rate_hz == pytest.approx(2000.0 / 7.0)
    assert rec.imu.t[0] == pytest.approx(1.0 / rec.rate_hz)
    assert rec.imu.t[-1] == pytest.approx(n / rec.rate_hz)
    assert rec.imu.rate_hz == pytest.approx(rec.rate_hz)
    assert rec.truth_euler_rad.shape == (n, 3)
    # the truth starts with a gap (markers not yet tracked): NaN rows, not zeros
    assert np.all(np.isnan(rec.truth_euler_rad[0]))
    assert np.isfinite(rec.truth_euler_rad[n // 2]).all()
    assert np.degrees(rec.site.lat) == pytest.approx(52.5)
    assert not rec.moving[rec.imu.t < 40.0].any()


def test_imu_frame_is_rotated_180_about_x(rec):
    """FRD = (x, -y, -z) of the BROAD IMU frame, for every sensor (pins the body axes:
    the truth goes through the same rotation, so consistency tests alone cannot)."""
    raw = scipy.io.loadmat(str(DATA), variable_names=["imu_gyr", "imu_acc", "imu_mag"])
    flip = np.array([1.0, -1.0, -1.0])
    np.testing.assert_array_equal(rec.imu.accel, raw["imu_acc"] * flip)
    np.testing.assert_array_equal(rec.imu.gyro, raw["imu_gyr"] * flip)
    np.testing.assert_allclose(rec.imu.mag, raw["imu_mag"] * 1e-6 * flip, rtol=1e-15)


def test_truth_conversion_of_identity_quaternion(tmp_path):
    """q = 1: IMU level with its x axis east (ENU) -> roll 0, pitch 0, yaw +90 deg in NED."""
    p = tmp_path / "one.mat"
    n = 3
    scipy.io.savemat(
        str(p),
        {
            "imu_gyr": np.zeros((n, 3)),
            "imu_acc": np.tile([0.0, 0.0, 9.8], (n, 1)),
            "imu_mag": np.zeros((n, 3)),
            "opt_quat": np.array([[1.0, 0, 0, 0], [np.nan] * 4, [np.cos(0.1), np.sin(0.1), 0, 0]]),
            "sampling_rate": np.array([[100.0]]),
        },
    )
    r = load_broad(p)
    np.testing.assert_allclose(r.imu.t, [0.01, 0.02, 0.03])
    np.testing.assert_allclose(r.imu.accel[0], [0.0, 0.0, -9.8])
    np.testing.assert_allclose(r.truth_euler_rad[0], [0.0, 0.0, np.pi / 2], atol=1e-12)
    assert np.all(np.isnan(r.truth_euler_rad[1]))
    # 0.2 rad right-handed about the IMU x axis (= FRD x, forward) is +0.2 rad roll
    np.testing.assert_allclose(r.truth_euler_rad[2], [0.2, 0.0, np.pi / 2], atol=1e-12)
    np.testing.assert_allclose(r.truth_C_b_n[2], euler_to_dcm(0.2, 0.0, np.pi / 2), atol=1e-12)


def test_resting_specific_force_is_frd_and_matches_truth_tilt(rec):
    w = rec.imu.t < 5.0
    f = rec.imu.accel[w].mean(axis=0)
    assert abs(np.linalg.norm(f) - G) < 0.3
    assert f[2] < -9.5  # FRD: down is +z, the specific force at rest points up
    # x, y are small only because the truth says the IMU is nearly level
    down = _truth_down_b(rec, w)
    tilt_truth = _angle_deg(down, [0.0, 0.0, 1.0])
    assert tilt_truth < 2.0
    assert np.hypot(f[0], f[1]) < G * np.sin(np.radians(tilt_truth + 0.5))
    # and the measured gravity direction is the truth's, within the accelerometer's bias
    assert _angle_deg(-f, down) < 0.5


def test_frames_agree_with_truth_at_large_tilt(rec):
    """A sign error in either conversion stays hidden near level; it shows at large tilt."""
    ok = np.all(np.isfinite(rec.truth_C_b_n), axis=(1, 2))
    down = rec.truth_C_b_n[:, 2, :]
    tilt = np.degrees(np.arccos(np.clip(np.where(ok, down[:, 2], 1.0), -1.0, 1.0)))
    slow = np.linalg.norm(rec.imu.gyro, axis=1) < np.radians(30.0)
    sel = ok & (tilt > 20.0) & slow
    assert sel.sum() > 1000
    f = rec.imu.accel[sel]
    c = -np.sum(f * down[sel], axis=1) / np.linalg.norm(f, axis=1)
    err = np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
    assert np.median(err) < 3.0


def test_gyro_agrees_with_truth_rotation(rec):
    """Body rate from successive truth attitudes, C_b_n(k)^T C_b_n(k+1), matches the FRD gyro."""
    C = rec.truth_C_b_n
    ok = np.all(np.isfinite(C), axis=(1, 2))
    both = ok[:-1] & ok[1:]
    moving = np.linalg.norm(rec.imu.gyro[1:], axis=1) > 0.3
    k = np.flatnonzero(both & moving)
    dC = np.einsum("nji,njk->nik", C[k], C[k + 1])  # C_b(k)_b(k+1)
    w_truth = 0.5 * np.stack([dC[:, 2, 1] - dC[:, 1, 2], dC[:, 0, 2] - dC[:, 2, 0], dC[:, 1, 0] - dC[:, 0, 1]], axis=1)
    w_truth *= rec.rate_hz
    w_gyro = rec.imu.gyro[k + 1]
    for j in range(3):
        assert np.corrcoef(w_truth[:, j], w_gyro[:, j])[0, 1] > 0.95


def test_magnetometer_in_tesla_frd(rec):
    m = rec.imu.mag[rec.imu.t < 40.0].mean(axis=0)
    assert 25e-6 < np.linalg.norm(m) < 65e-6
    assert m[2] > 0.0  # northern hemisphere: the field points down, +z in FRD when level


def test_truth_yaw_is_magnetic_heading(rec):
    """The optical reference's 'north' is about magnetic north: yaw from the level
    magnetometer (no declination, no hard-iron calibration) agrees within a few degrees."""
    w = rec.imu.t < 40.0
    roll, pitch = level(rec.imu.accel[w].mean(axis=0))
    psi_mag = magnetic_heading(rec.imu.mag[w].mean(axis=0), roll, pitch, 0.0)
    yaw = np.nanmean(rec.truth_euler_rad[w, 2])
    assert abs(np.degrees(wrap_pi(psi_mag - yaw))) < 3.0


def test_levelling_matches_optical_truth(rec):
    w = rec.imu.t < 40.0
    roll, pitch = level(rec.imu.accel[w].mean(axis=0))
    truth = np.nanmean(rec.truth_euler_rad[w], axis=0)
    assert np.isfinite(truth).all()
    assert abs(np.degrees(roll - truth[0])) < 0.5
    assert abs(np.degrees(pitch - truth[1])) < 0.5


def test_missing_file_raises(tmp_path):
    p = tmp_path / "no-such-broad.mat"
    with pytest.raises(BadInputError, match="no-such-broad.mat"):
        load_broad(p)


def test_file_without_broad_keys_raises(tmp_path):
    p = tmp_path / "not-broad.mat"
    scipy.io.savemat(str(p), {"imu_acc": np.zeros((4, 3)), "something": np.ones(2)})
    with pytest.raises(BadInputError, match="not-broad.mat.*imu_gyr"):
        load_broad(p)


def test_non_mat_file_raises(tmp_path):
    p = tmp_path / "garbage.mat"
    p.write_bytes(b"this is not a MATLAB file\n" * 10)
    with pytest.raises(BadInputError, match="garbage.mat"):
        load_broad(p)
