import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from aligner import attitude as att

angle = st.floats(-np.pi + 1e-6, np.pi - 1e-6, allow_nan=False)
pitch = st.floats(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3, allow_nan=False)
vec = st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=3, max_size=3)


@settings(max_examples=200, deadline=None)
@given(angle, pitch, angle)
def test_euler_dcm_round_trip(r, p, y):
    C = att.euler_to_dcm(r, p, y)
    assert np.allclose(C @ C.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(C) > 0
    r2, p2, y2 = att.dcm_to_euler(C)
    assert np.allclose(att.euler_to_dcm(r2, p2, y2), C, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(angle, pitch, angle)
def test_quaternion_round_trip(r, p, y):
    C = att.euler_to_dcm(r, p, y)
    q = att.dcm_to_quat(C)
    assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
    assert np.allclose(att.quat_to_dcm(q), C, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(vec)
def test_rotation_vector_exp_log_and_fast_path(v):
    v = np.array(v)
    if np.linalg.norm(v) > np.pi - 1e-3:
        v = v / np.linalg.norm(v) * (np.pi - 1e-3)
    C = att.rotvec_to_dcm(v)
    assert np.allclose(att.rot3(v), C, atol=1e-13)
    assert np.allclose(att.dcm_to_rotvec(C), v, atol=1e-9)
    assert np.allclose(att.cross3(v, [0.3, -1.0, 2.0]), np.cross(v, [0.3, -1.0, 2.0]))


def test_convention_zyx_and_frd():
    # yaw 90 deg: body forward points east
    C = att.euler_to_dcm(0.0, 0.0, np.pi / 2)
    assert np.allclose(C @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    # positive pitch: nose up, forward axis has negative down component
    C = att.euler_to_dcm(0.0, 0.1, 0.0)
    assert (C @ [1, 0, 0])[2] < 0
    # the attitude error convention C_est = (I - [eps x]) C_true
    Ct = att.euler_to_dcm(0.2, -0.1, 1.0)
    eps = np.array([1e-4, -2e-4, 3e-4])
    Ce = (np.eye(3) - att.skew(eps)) @ Ct
    assert np.allclose(att.attitude_error(Ce, Ct), eps, atol=1e-10)
