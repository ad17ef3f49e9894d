"""Error-state model of the strapdown INS and its discretization (paper eqs. 3-16, 25).

Conventions are those of :mod:`aligner` (see ``../shared/method.md`` sections 1-3).
The 15-state error vector is

    ``x = [dr(3), dv(3), eps(3), db_a(3), db_g(3)]``

with ``dr = r^ - r = [dl, dL, dh]`` (rad, rad, m), ``dv = v^ - v`` (NED, m/s),
``C^_b_n = (I - [eps x]) C_b_n`` (``eps`` in n, rad), and ``db = b - b^`` the part of
the sensor bias that is *not yet* compensated (m/s^2, rad/s): the mechanization is fed
``f~ - b^ = f + db_a + n_a`` and ``w~ - b^ = w + db_g + n_g``. Hence

    ``dr'  = F_rr dr + F_rv dv``
    ``dv'  = F_vr dr + F_vv dv + [f^n x] eps + C_b_n (db_a + n_a)``
    ``eps' = F_er dr + F_ev dv - [w_in^n x] eps - C_b_n (db_g + n_g)``
    ``db'  = -db / tau + w_b``  (``1/tau = 0``: random constants)

Every block here is the derivative of :func:`nav_rhs` (the nonlinear mechanization),
not a copy of the paper's printed matrices: the printed matrix of eq. 3 puts
``1/((N+h) cos L)`` in the wrong column, and the first term of ``F_er32`` must be
``-W cos L`` (the paper prints ``+W_n``). ``tests/aligner/test_errormodel.py`` checks
each block against a complex-step Jacobian of the error dynamics built from
:func:`nav_rhs`.

Pure numpy/scipy, no I/O.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from . import earth
from .attitude import skew

__all__ = [
    "DR",
    "DV",
    "EPS",
    "BA",
    "BG",
    "N_STATES",
    "REF",
    "N_STATES_REF",
    "BIAS",
    "ATT_BIAS",
    "NAV6",
    "REP_EPS",
    "REP_BA",
    "REP_BG",
    "N_REPORT",
    "N_NOISES",
    "NA",
    "NG",
    "WBA",
    "WBG",
    "DV6",
    "EPS6",
    "N_STATES6",
    "nav_rhs",
    "F_matrix",
    "G_matrix",
    "F6_matrix",
    "B6_matrix",
    "van_loan",
    "discretize",
]

# --- 15-state error vector ------------------------------------------------------------
DR = slice(0, 3)  #: position error [dl, dL, dh] (rad, rad, m)
DV = slice(3, 6)  #: velocity error, NED, m/s
EPS = slice(6, 9)  #: attitude error eps_n, rad, C^ = (I - [eps x]) C
BA = slice(9, 12)  #: uncompensated accelerometer bias db_a = b_a - b^_a, body, m/s^2
BG = slice(12, 15)  #: uncompensated gyro bias db_g = b_g - b^_g, body, rad/s
N_STATES = 15

#: with a reference attitude, its own constant error ``delta`` (``C_ref = exp(-[delta x]) C``)
REF = slice(15, 18)
N_STATES_REF = 18
BIAS = slice(9, 15)  #: ``[db_a, db_g]``
ATT_BIAS = slice(6, 15)  #: ``[eps, db_a, db_g]``, the part an alignment reports
NAV6 = slice(3, 9)  #: ``[dv, eps]``, the part that is eq. 25's state (``DV6``, ``EPS6``)

# --- the reported 9-vector [eps, b^_a - b_a, b^_g - b_g] (observability.Estimate.P) ---------
REP_EPS = slice(0, 3)
REP_BA = slice(3, 6)
REP_BG = slice(6, 9)
N_REPORT = 9

# --- noise vector w = [n_a, n_g, w_ba, w_bg] of G_matrix -----------------------------
NA = slice(0, 3)  #: accelerometer white noise, body, m/s^2 (PSD in (m/s^2)^2/Hz)
NG = slice(3, 6)  #: gyro white noise, body, rad/s (PSD in (rad/s)^2/Hz)
WBA = slice(6, 9)  #: accelerometer-bias driving noise, m/s^2/sqrt(s)
WBG = slice(9, 12)  #: gyro-bias driving noise, rad/s/sqrt(s)
N_NOISES = 12

# --- 6-state model of the paper's proposed method (eq. 25) -----------------------------
DV6 = slice(0, 3)  #: velocity error, NED, m/s
EPS6 = slice(3, 6)  #: attitude error, rad
N_STATES6 = 6

_I3 = np.eye(3)


# ======================================================================================
# Nonlinear mechanization
# ======================================================================================
def nav_rhs(r, v_n, C_b_n, f_b, omega_ib_b, g=None):
    """Continuous strapdown mechanization in the local-level NED frame (eqs. 3-5).

    ``l' = v_E / ((N+h) cos L)``, ``L' = v_N / (M+h)``, ``h' = -v_D``;
    ``v_n' = C_b_n f_b - (2 w_ie^n + w_en^n) x v_n + g_n(L, h)``;
    ``C_b_n' = C_b_n [w_nb^b x]``, ``w_nb^b = w_ib^b - C_n_b w_in^n``.

    The function is written without ``abs``, ``real``, ``conj`` or branches on the
    values, so complex inputs propagate analytically (complex-step differentiation of
    the error dynamics relies on this).

    Parameters
    ----------
    r : (3,) ``[l, L, h]`` longitude (rad), latitude (rad), height above the WGS-84
        ellipsoid (m).
    v_n : (3,) velocity over the Earth, NED, m/s.
    C_b_n : (3, 3) rotation body FRD -> NED.
    f_b : (3,) specific force in body, m/s^2 (at rest about ``C_n_b [0, 0, -g]``).
    omega_ib_b : (3,) body rate w.r.t. inertial space, in body, rad/s.
    g : float or None
        Gravity magnitude, m/s^2 (down positive). ``None`` uses
        :func:`aligner.earth.gravity` at ``(L, h)``; a number is used as a constant.

    Returns
    -------
    r_dot : (3,) ``[l', L', h']`` (rad/s, rad/s, m/s)
    v_dot : (3,) NED, m/s^2
    C_dot : (3, 3) derivative of ``C_b_n``, 1/s
    """
    r = np.asarray(r)
    v_n = np.asarray(v_n)
    C_b_n = np.asarray(C_b_n)
    lat, h = r[1], r[2]
    M, N = earth.radii(lat)
    vN, vE, vD = v_n[0], v_n[1], v_n[2]
    r_dot = np.array([vE / ((N + h) * np.cos(lat)), vN / (M + h), -vD])

    w_ie = earth.omega_ie_n(lat)
    w_en = earth.omega_en_n(lat, h, v_n)
    w_in = w_ie + w_en
    gv = earth.gravity(lat, h) if g is None else g
    v_dot = C_b_n @ np.asarray(f_b) - np.cross(2.0 * w_ie + w_en, v_n)
    v_dot = v_dot + np.array([0.0 * gv, 0.0 * gv, gv])

    w_nb = np.asarray(omega_ib_b) - C_b_n.T @ w_in
    C_dot = C_b_n @ skew(w_nb)
    return r_dot, v_dot, C_dot


# ======================================================================================
# Continuous error model
# ======================================================================================
def _gravity_derivatives(lat, h):
    """``dg/dL`` (m/s^2/rad) and ``dg/dh`` (1/s^2) of :func:`aligner.earth.gravity`.

    Complex-step derivatives (``Im g(x + i t) / t``, ``t = 1e-30``): exact to machine
    precision because ``earth.gravity`` is analytic, unlike the central differences of
    ``earth.gravity_derivatives`` (1e-8 to 7e-8 relative at mid latitudes, 1e-5 at
    0.5 deg where ``dg/dL`` goes to zero; its docstring's "below 1e-9" is optimistic).
    """
    t = 1e-30
    lat = float(lat)
    h = float(h)
    dg_dL = earth.gravity(complex(lat, t), h).imag / t
    dg_dh = earth.gravity(lat, complex(h, t)).imag / t
    return float(dg_dL), float(dg_dh)


def _skew_into(out, v):
    """Write ``[v x]`` into the (3, 3) view ``out``."""
    out[0, 0] = 0.0
    out[0, 1] = -v[2]
    out[0, 2] = v[1]
    out[1, 0] = v[2]
    out[1, 1] = 0.0
    out[1, 2] = -v[0]
    out[2, 0] = -v[1]
    out[2, 1] = v[0]
    out[2, 2] = 0.0


def _gm_diag(tau):
    """``-1/tau`` as a (3,) array; ``None`` or ``inf`` -> 0 (random constant)."""
    if tau is None:
        return np.zeros(3)
    tau = np.broadcast_to(np.asarray(tau, dtype=float), (3,))
    if np.any(~(tau > 0.0)):
        raise ValueError(f"Gauss-Markov correlation times must be > 0 s, got {tau}")
    return -1.0 / tau


def _nav_blocks(r, v_n, C_b_n, f_b, g):
    """The nine navigation blocks of F (rows/cols dr, dv, eps) as one (9, 9) array."""
    lat = float(r[1])
    h = float(r[2])
    vN, vE, vD = (float(c) for c in v_n)
    M, N = earth.radii(lat)
    dM, dN = earth.radii_derivatives(lat)
    M, N, dM, dN = float(M), float(N), float(dM), float(dN)
    W = earth.OMEGA_E
    sL, cL = math.sin(lat), math.cos(lat)
    tL = sL / cL
    Rm = M + h
    Rn = N + h

    w_ie = np.array([W * cL, 0.0, -W * sL])
    w_en = np.array([vE / Rn, -vN / Rm, -vE * tL / Rn])
    w_in = w_ie + w_en

    # derivatives of w_ie and w_en by L and h (columns of d/d[l, L, h]; l column is 0)
    dwie_dL = np.array([-W * sL, 0.0, -W * cL])
    dwen_dL = np.array([-vE * dN / Rn**2, vN * dM / Rm**2, -vE / (Rn * cL * cL) + vE * tL * dN / Rn**2])
    dwen_dh = np.array([-vE / Rn**2, vN / Rm**2, vE * tL / Rn**2])

    F = np.zeros((9, 9))
    rr, rv, vr, vv, ve, er, ev, ee = (
        F[0:3, 0:3],
        F[0:3, 3:6],
        F[3:6, 0:3],
        F[3:6, 3:6],
        F[3:6, 6:9],
        F[6:9, 0:3],
        F[6:9, 3:6],
        F[6:9, 6:9],
    )

    # F_rr (eq. 8): derivative of [l', L', h'] by [l, L, h]
    rr[0, 1] = vE * (tL / (Rn * cL) - dN / (Rn**2 * cL))
    rr[0, 2] = -vE / (Rn**2 * cL)
    rr[1, 1] = -vN * dM / Rm**2
    rr[1, 2] = -vN / Rm**2
    # F_rv (eq. 9)
    rv[0, 1] = 1.0 / (Rn * cL)
    rv[1, 0] = 1.0 / Rm
    rv[2, 2] = -1.0

    # F_ev = d w_in / d v (eq. 14)
    ev[0, 1] = 1.0 / Rn
    ev[1, 0] = -1.0 / Rm
    ev[2, 1] = -tL / Rn
    # F_er = d w_in / d r (eq. 14, with F_er32 = -W cos L + ...)
    er[:, 1] = dwie_dL + dwen_dL
    er[:, 2] = dwen_dh

    # F_vv, F_vr (eqs. 11-12): d/d(.) of  -(2 w_ie + w_en) x v + g_n
    Vx = np.empty((3, 3))
    _skew_into(Vx, (vN, vE, vD))
    Ox = np.empty((3, 3))
    _skew_into(Ox, 2.0 * w_ie + w_en)
    np.matmul(Vx, ev, out=vv)
    vv -= Ox
    vr[:, 1] = Vx @ (2.0 * dwie_dL + dwen_dL)
    vr[:, 2] = Vx @ dwen_dh
    if g is None:
        dg_dL, dg_dh = _gravity_derivatives(lat, h)
        vr[2, 1] += dg_dL
        vr[2, 2] += dg_dh

    # [f^n x] and -[w_in x] (eqs. 7, 13)
    _skew_into(ve, np.asarray(C_b_n, dtype=float) @ np.asarray(f_b, dtype=float))
    _skew_into(ee, -w_in)
    return F


def F_matrix(r, v_n, C_b_n, f_b, g=None, accel_tau=None, gyro_tau=None):
    """Continuous-time system matrix of the 15-state error model (eq. 16 with eqs. 8-14).

    ::

        | F_rr  F_rv     0        0       0    |   dr   [l, L, h]
        | F_vr  F_vv  [f^n x]   C_b_n     0    |   dv   NED
        | F_er  F_ev -[w_in x]    0    -C_b_n  |   eps  NED
        |  0     0       0      D_a       0    |   db_a body
        |  0     0       0        0      D_g   |   db_g body

    with ``f^n = C_b_n f_b`` and ``D = diag(-1/tau)`` (zero for random constants). All
    blocks keep the moving-vehicle terms (``v_n != 0``); at rest they reduce to the
    expressions of method.md section 3.

    Parameters
    ----------
    r : (3,) ``[l, L, h]`` rad, rad, m.
    v_n : (3,) NED velocity, m/s.
    C_b_n : (3, 3) body -> NED.
    f_b : (3,) specific force in body, m/s^2 (bias-compensated).
    g : float or None
        ``None``: WGS-84 normal gravity, so ``dg/dL`` and ``dg/dh`` enter ``F_vr``'s
        third row. A number: a measured constant gravity, those derivatives are 0.
    accel_tau, gyro_tau : None, float or (3,), s
        First-order Gauss-Markov correlation times of the bias states; ``None`` (or
        ``inf``) makes them random constants.

    Returns
    -------
    F : (15, 15), ``x' = F x + G w``; units follow the state (1/s, m/s per rad, ...).
    """
    C = np.asarray(C_b_n, dtype=float)
    F = np.zeros((N_STATES, N_STATES))
    F[0:9, 0:9] = _nav_blocks(r, v_n, C, f_b, g)
    F[DV, BA] = C
    F[EPS, BG] = -C
    ia = np.arange(9, 12)
    ig = np.arange(12, 15)
    F[ia, ia] = _gm_diag(accel_tau)
    F[ig, ig] = _gm_diag(gyro_tau)
    return F


def G_matrix(C_b_n):
    """Noise input matrix of the 15-state model, ``x' = F x + G w`` (eq. 16, corrected).

    ``w = [n_a(3), n_g(3), w_ba(3), w_bg(3)]``: accelerometer and gyro white noise in
    body (m/s^2, rad/s), then the driving noises of the two bias states. ``dv`` gets
    ``C_b_n n_a``, ``eps`` gets ``-C_b_n n_g``, and each bias row gets identity on its own
    driving noise (the paper's eq. 16 drives the bias rows with ``n_a``, ``n_g``; that is
    wrong: white sensor noise is not the bias's random walk).

    Parameters
    ----------
    C_b_n : (3, 3) body -> NED.

    Returns
    -------
    G : (15, 12)
    """
    C = np.asarray(C_b_n, dtype=float)
    G = np.zeros((N_STATES, N_NOISES))
    G[DV, NA] = C
    G[EPS, NG] = -C
    G[BA, WBA] = _I3
    G[BG, WBG] = _I3
    return G


def F6_matrix(r, v_n, C_b_n, f_b, g=None):
    """System matrix of the 6-state ``[dv, eps]`` model of the proposed method (eq. 25).

    ``F6 = [[F_vv, [f^n x]], [F_ev, -[w_in x]]]``: the dv/eps sub-blocks of
    :func:`F_matrix` (the coupling to ``dr`` is neglected; at rest it is only the tiny
    ``dg/dL``, ``dg/dh`` and ``W`` terms, and position is known anyway).

    Parameters
    ----------
    r, v_n, C_b_n, f_b, g : as :func:`F_matrix`.

    Returns
    -------
    F6 : (6, 6), state ``[dv (NED, m/s), eps (NED, rad)]``.
    """
    return np.ascontiguousarray(_nav_blocks(r, v_n, C_b_n, f_b, g)[3:9, 3:9])


def B6_matrix(C_b_n):
    """Input matrix of eq. 25: ``x' = F6 x + B6 U + B6 [n_a; n_g]``, ``B6 = diag(C, -C)``.

    ``U = [db_a; db_g]`` (body, m/s^2 and rad/s) is the bias not compensated before
    the mechanization, in the ``db = b - b^`` sign of this module.

    Parameters
    ----------
    C_b_n : (3, 3) body -> NED.

    Returns
    -------
    B6 : (6, 6)
    """
    C = np.asarray(C_b_n, dtype=float)
    B = np.zeros((N_STATES6, N_STATES6))
    B[DV6, 0:3] = C
    B[EPS6, 3:6] = -C
    return B


# ======================================================================================
# Discretization
# ======================================================================================
def van_loan(F, G, Qc, dt):
    """Exact zero-order-hold discretization of ``x' = F x + G w``, ``E[w w^T] = Qc delta``.

    Van Loan's method: ``B = expm([[-F, G Qc G^T], [0, F^T]] dt)``, then
    ``Phi = B22^T`` and ``Qd = Phi B12 = int_0^dt e^{F s} G Qc G^T e^{F^T s} ds``.

    Parameters
    ----------
    F : (n, n) continuous system matrix, 1/s.
    G : (n, m) noise input matrix.
    Qc : (m, m) or (m,) noise power spectral densities (a vector is a diagonal), e.g.
        ``(m/s^2)^2/Hz`` for accelerometer white noise, ``(rad/s)^2/Hz`` for the gyro.
    dt : float, s.

    Returns
    -------
    Phi : (n, n) state transition matrix ``e^{F dt}``.
    Qd : (n, n) discrete process noise covariance (symmetrized).
    """
    F = np.asarray(F, dtype=float)
    G = np.asarray(G, dtype=float)
    Qc = np.asarray(Qc, dtype=float)
    if Qc.ndim == 1:
        Qc = np.diag(Qc)
    n = F.shape[0]
    A = np.zeros((2 * n, 2 * n))
    A[:n, :n] = -F
    A[:n, n:] = G @ Qc @ G.T
    A[n:, n:] = F.T
    B = expm(A * dt)
    Phi = B[n:, n:].T.copy()
    Qd = Phi @ B[:n, n:]
    Qd = 0.5 * (Qd + Qd.T)
    return Phi, Qd


def discretize(F, GQGt, dt, order=5, out=None):
    """Van Loan's ``Phi`` and ``Qd`` by truncated Taylor series (the filter's hot path).

    ``Phi = sum_{k=0}^{order} (F dt)^k / k!`` (Horner) and
    ``Qd = sum_{k=1}^{order} dt^k / k! L_k`` with ``L_1 = G Qc G^T``,
    ``L_{k+1} = F L_k + L_k F^T``: the Taylor series in ``dt`` of the same blocks
    ``B22^T`` and ``B22^T B12`` of the Van Loan exponential (:func:`van_loan`),
    truncated at ``dt^order``. Costs ``2 * order - 2`` (n, n) matrix products and no
    (2n, 2n) work (about 35 us for n = 15, order 5); ``Qd`` is exactly symmetric.

    Why ``order=5``: ``||F dt||`` of the 15-state model is not small (``g dt`` in
    ``[f^n x]`` and the unit couplings ``C_b_n`` and ``h' = -v_D`` make it 0.2-1 at
    10-50 Hz). The series still converges fast because those large entries only chain
    forwards (bias -> eps -> dv -> dr) and every feedback path carries ``W`` or ``1/R``,
    but third order leaves, e.g., ``g * 2 W_n`` (bias -> eps -> dv_E -> dv_D -> h) in
    ``Phi`` and, with horizontal specific force (a turning vehicle), the ``dt^4`` term
    of ``Qd`` through ``eps -> dv_D -> h``. Measured against :func:`van_loan` (Frobenius,
    relative), dt = 0.1 s: order 3 gives 1e-9 (``Phi``) and up to 1e-6 (``Qd``, vehicle
    turning at 18 deg/s with 18 m/s); order 5 gives <= 1e-16 and <= 2e-11 (with a MEMS
    gyro-bias random walk) or 2e-13 (tactical). ``F`` itself does not contain the body
    rate; a turn changes ``C_b_n`` (and ``f^n``) within the step, an error of the
    constant-``F`` assumption that no choice of ``order`` removes (evaluate ``F`` at
    mid-step if it matters).

    Parameters
    ----------
    F : (n, n) continuous system matrix (constant over the step), 1/s.
    GQGt : (n, n) ``G Qc G^T`` (symmetrized here).
    dt : float, s.
    order : int >= 1, highest power of ``dt`` kept (default 5).
    out : optional pair of (n, n) float arrays to write ``(Phi, Qd)`` into (avoids the
        two output allocations in a loop; must not alias ``F`` or ``GQGt``).

    Returns
    -------
    Phi : (n, n) transition matrix.
    Qd : (n, n) process noise covariance.
    """
    if order < 1:
        raise ValueError(f"order must be >= 1, got {order}")
    n = F.shape[0]
    if out is None:
        Phi = np.empty((n, n))
        Qd = np.empty((n, n))
    else:
        Phi, Qd = out
    diag = np.einsum("ii->i", Phi)  # writable view of Phi's diagonal
    tmp = np.empty((n, n))

    # Phi by Horner: P = I + A/k (P), A = F dt, from k = order down to 1
    np.multiply(F, dt / order, out=Phi)
    diag += 1.0
    for k in range(order - 1, 0, -1):
        np.matmul(F, Phi, out=tmp)
        np.multiply(tmp, dt / k, out=Phi)
        diag += 1.0

    # Qd = sum dt^k/k! L_k, every L_k exactly symmetric
    L = np.add(GQGt, GQGt.T)  # 2 L_1 (symmetrized: G Qc G^T is symmetric only to round-off)
    L *= 0.5
    np.multiply(L, dt, out=Qd)
    if order > 1:
        c = dt
        for k in range(2, order + 1):
            np.matmul(F, L, out=tmp)
            np.add(tmp, tmp.T, out=L)  # L_k = F L_{k-1} + (F L_{k-1})^T
            c *= dt / k
            np.multiply(L, c, out=tmp)
            Qd += tmp
    return Phi, Qd
