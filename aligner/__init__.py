"""aligner: static pre-flight alignment of a strapdown INS.

Glossary (binding for every module; see ``../shared/method.md`` section 1)
-------------------------------------------------------------------------
Frames
    ``i`` inertial, ``e`` Earth (ECEF), ``n`` local level North-East-Down (NED),
    ``b`` body Forward-Right-Down (FRD, the MAVLink body frame).
Names
    ``v_n`` a vector resolved in frame n; ``C_b_n`` the rotation matrix from b to n
    (``v_n = C_b_n @ v_b``), ``C_n_b = C_b_n.T``; ``omega_ie_n`` Earth rate in n,
    ``omega_ib_b`` the body rate that gyros measure, ``f_b`` specific force,
    ``g_n = [0, 0, g]`` gravity (down positive), ``eps_n`` the attitude error
    defined by ``C^_b_n = (I - [eps_n x]) C_b_n``.
Euler angles
    roll phi, pitch theta, yaw psi, aerospace ZYX: ``C_b_n = Rz(psi) Ry(theta) Rx(phi)``.
IMU model
    measured = true + bias + noise: ``f~_b = f_b + b_a + n_a``,
    ``w~_ib_b = w_ib_b + b_g + n_g``. A resting level accelerometer reads about
    ``[0, 0, -9.8]`` m/s^2.
Position
    ``r = [l, L, h]``: longitude, latitude (rad), height above the WGS-84 ellipsoid (m).
Error state (15)
    ``x = [dr(3), dv(3), eps(3), db_a(3), db_g(3)]`` with ``r^ = r + dr``,
    ``v^ = v + dv``; ``db = b - b^`` is the bias not yet compensated (so that
    ``dv' = ... + C_b_n db_a`` exactly as in the paper's eq. 16).
Units
    SI and radians everywhere inside the core. Non-SI units appear only at the edges
    and always in the name (``accel_bias_ug``, ``gyro_bias_dph``, ``arw_deg_rth``);
    every conversion lives in :mod:`aligner.units`.
"""

__version__ = "0.1.0"
