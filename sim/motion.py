"""Motion profiles with exact (analytic) kinematics, vectorized over time.

A :class:`Motion` is a base attitude plus a sum of profiles. Each profile contributes

* Euler-angle offsets ``(roll, pitch, yaw)`` and their exact time derivatives, rad and
  rad/s, that add to the base attitude (``C_b_n = Rz(yaw) Ry(pitch) Rx(roll)`` of the sum);
* a linear acceleration, velocity and position offset of the IMU in NED, m/s^2, m/s, m,
  that add (the site itself is fixed: only vibration moves the IMU, by micrometres).

The body rate ``w_nb_b`` follows from the Euler angles and rates exactly (ZYX):

    w_nb_b = [phi' - psi' sin(theta),
              theta' cos(phi) + psi' cos(theta) sin(phi),
              -theta' sin(phi) + psi' cos(theta) cos(phi)]

Profiles
--------
:class:`Rest`, :class:`YawTurn`, :class:`Push`, :class:`Drive` here; :class:`~sim.disturbance.Sway`,
:class:`~sim.disturbance.Vibration`, :class:`~sim.disturbance.RandomVibration` in
:mod:`sim.disturbance`. Turns, pushes and drives are "real motion" (:meth:`Profile.intervals`);
sway and vibration are disturbances of a vehicle that is still at rest.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


TWO_PI = 2.0 * np.pi


def as_times(t) -> np.ndarray:
    return np.atleast_1d(np.asarray(t, dtype=float))


def euler_to_dcm(euler) -> np.ndarray:
    """``C_b_n = Rz(yaw) Ry(pitch) Rx(roll)`` for a stack of Euler angles, written out.

    Same result as :func:`aligner.attitude.euler_to_dcm` (a test checks it), about 20
    times faster than going through :class:`scipy.spatial.transform.Rotation`.

    Parameters
    ----------
    euler : (..., 3) rad, ``[roll, pitch, yaw]``

    Returns
    -------
    (..., 3, 3)
    """
    e = np.asarray(euler, dtype=float)
    sr, cr = np.sin(e[..., 0]), np.cos(e[..., 0])
    sp, cp = np.sin(e[..., 1]), np.cos(e[..., 1])
    sy, cy = np.sin(e[..., 2]), np.cos(e[..., 2])
    C = np.empty(e.shape[:-1] + (3, 3))
    C[..., 0, 0] = cy * cp
    C[..., 0, 1] = cy * sp * sr - sy * cr
    C[..., 0, 2] = cy * sp * cr + sy * sr
    C[..., 1, 0] = sy * cp
    C[..., 1, 1] = sy * sp * sr + cy * cr
    C[..., 1, 2] = sy * sp * cr - cy * sr
    C[..., 2, 0] = -sp
    C[..., 2, 1] = cp * sr
    C[..., 2, 2] = cp * cr
    return C


def body_rate_from_euler(euler, euler_dot) -> np.ndarray:
    """Exact body rate ``w_nb_b`` from ZYX Euler angles and their rates.

    Parameters
    ----------
    euler : (..., 3) rad, ``[roll, pitch, yaw]``
    euler_dot : (..., 3) rad/s, their time derivatives

    Returns
    -------
    (..., 3) rad/s, ``w_nb_b`` (rotation of b relative to n, resolved in FRD body)
    """
    e = np.asarray(euler, dtype=float)
    d = np.asarray(euler_dot, dtype=float)
    phi, theta = e[..., 0], e[..., 1]
    dphi, dtheta, dpsi = d[..., 0], d[..., 1], d[..., 2]
    sphi, cphi = np.sin(phi), np.cos(phi)
    sth, cth = np.sin(theta), np.cos(theta)
    return np.stack(
        [
            dphi - dpsi * sth,
            dtheta * cphi + dpsi * cth * sphi,
            -dtheta * sphi + dpsi * cth * cphi,
        ],
        axis=-1,
    )


class Profile:
    """Base of the motion profiles: zero everywhere (which is :class:`Rest`).

    Subclasses override :meth:`angles` and/or :meth:`linear`.
    """

    kind = "rest"

    def angles(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Euler-angle offsets and their rates at times ``t``.

        Parameters
        ----------
        t : (N,) s

        Returns
        -------
        angles : (N, 3) rad, offsets of ``[roll, pitch, yaw]``
        rates : (N, 3) rad/s, their exact time derivatives
        """
        t = as_times(t)
        z = np.zeros((t.size, 3))
        return z, z.copy()

    def linear(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Linear acceleration, velocity and position offset of the IMU in NED.

        Parameters
        ----------
        t : (N,) s

        Returns
        -------
        a_n : (N, 3) m/s^2, ``dv_n/dt``
        v_n : (N, 3) m/s
        p_n : (N, 3) m, displacement from the site (north, east, down)
        """
        t = as_times(t)
        z = np.zeros((t.size, 3))
        return z, z.copy(), z.copy()

    def intervals(self) -> list[tuple[float, float]]:
        """Time intervals ``(t_start, t_end)`` (s) where the vehicle really moves."""
        return []

    def realize(self, rng: np.random.Generator) -> "Profile":
        """The profile with any random part drawn from ``rng`` (deterministic ones: itself)."""
        return self

    def varying(self, t0, t1) -> np.ndarray:
        """True where the profile is not constant somewhere in ``[t0, t1]`` (arrays, s)."""
        return np.zeros(np.broadcast(np.asarray(t0), np.asarray(t1)).shape, dtype=bool)

    @property
    def is_rotating(self) -> bool:
        """Whether the profile changes the attitude at all."""
        return False

    @property
    def is_translating(self) -> bool:
        """Whether the profile has a linear acceleration at all."""
        return False


@dataclass(frozen=True)
class Rest(Profile):
    """No motion at all."""

    kind = "rest"


def _interval_mask(t0, t1, a, b):
    """Intervals ``[t0, t1]`` that overlap ``[a, b]``."""
    return (np.asarray(t1) > a) & (np.asarray(t0) < b)


class _Transient(Profile):
    """A profile that moves between ``start_s`` and ``end_s`` and rests otherwise."""

    def intervals(self):
        return [(float(self.start_s), float(self.end_s))]

    def varying(self, t0, t1):
        return _interval_mask(t0, t1, self.start_s, self.end_s)


@dataclass(frozen=True)
class YawTurn(_Transient):
    """A turn about the vertical: yaw grows by ``angle_deg`` starting at ``start_s``.

    The yaw rate rises from zero to ``rate_deg_s`` along a raised-cosine ramp of
    ``ramp_s``, holds, and falls back along the mirrored ramp, so the rate and its
    derivative are continuous and the net angle is exactly ``angle_deg``. If the
    angle is too small for two full ramps at the peak rate, the ramps shorten to
    ``angle / rate`` (the peak rate is still reached for an instant).

    Parameters
    ----------
    start_s : s, when the rate starts to rise
    angle_deg : deg, net yaw change (the sign gives the direction; positive turns right)
    rate_deg_s : deg/s, peak yaw rate magnitude (> 0)
    ramp_s : s, duration of each raised-cosine ramp
    """

    start_s: float
    angle_deg: float
    rate_deg_s: float
    ramp_s: float = 0.5
    kind = "yaw_turn"

    def __post_init__(self):
        if not self.rate_deg_s > 0:
            raise ValueError(f"yaw_turn rate_deg_s must be > 0, got {self.rate_deg_s}")
        if not self.ramp_s >= 0:
            raise ValueError(f"yaw_turn ramp_s must be >= 0, got {self.ramp_s}")

    @property
    def _shape(self):
        A = np.deg2rad(self.angle_deg)
        R = np.copysign(np.deg2rad(self.rate_deg_s), A if A != 0 else 1.0)
        T = abs(self.angle_deg) / self.rate_deg_s  # angle/rate: ramp + hold
        Tr = min(self.ramp_s, T)
        Tc = T - Tr
        return A, R, Tr, Tc

    @property
    def duration_s(self) -> float:
        """Total duration of the turn (s): ``angle/rate + ramp``."""
        _, _, Tr, Tc = self._shape
        return 2 * Tr + Tc

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def angles(self, t):
        t = as_times(t)
        A, R, Tr, Tc = self._shape
        s = t - self.start_s
        yaw = np.zeros_like(s)
        rate = np.zeros_like(s)
        if A == 0:
            z = np.zeros((t.size, 3))
            return z, z.copy()
        up = (s > 0) & (s < Tr)
        hold = (s >= Tr) & (s <= Tr + Tc)
        down = (s > Tr + Tc) & (s < 2 * Tr + Tc)
        after = s >= 2 * Tr + Tc
        if Tr > 0:
            su = s[up]
            yaw[up] = 0.5 * R * (su - Tr / np.pi * np.sin(np.pi * su / Tr))
            rate[up] = 0.5 * R * (1.0 - np.cos(np.pi * su / Tr))
            ud = s[down] - Tr - Tc
            yaw[down] = 0.5 * R * Tr + R * Tc + 0.5 * R * (ud + Tr / np.pi * np.sin(np.pi * ud / Tr))
            rate[down] = 0.5 * R * (1.0 + np.cos(np.pi * ud / Tr))
        yaw[hold] = 0.5 * R * Tr + R * (s[hold] - Tr)
        rate[hold] = R
        yaw[after] = A
        z = np.zeros_like(s)
        return np.stack([z, z, yaw], axis=-1), np.stack([z, z.copy(), rate], axis=-1)

    @property
    def is_rotating(self):
        return self.angle_deg != 0


@dataclass(frozen=True)
class Push(_Transient):
    """A push: the yaw changes by ``yaw_deg`` within ``duration_s`` from ``start_s``.

    The yaw rate is a full raised cosine (Hann window),
    ``psi'(s) = (A/D) (1 - cos(2 pi s / D))`` for ``0 <= s <= D``: zero rate and zero
    angular acceleration at both ends, peak rate ``2 A / D`` at mid-push, net angle A.

    Parameters
    ----------
    start_s : s
    yaw_deg : deg, net yaw change (signed)
    duration_s : s (> 0)
    """

    start_s: float
    yaw_deg: float
    duration_s: float
    kind = "push"

    def __post_init__(self):
        if not self.duration_s > 0:
            raise ValueError(f"push duration_s must be > 0, got {self.duration_s}")

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def angles(self, t):
        t = as_times(t)
        A = np.deg2rad(self.yaw_deg)
        D = self.duration_s
        s = np.clip(t - self.start_s, 0.0, D)
        w = TWO_PI / D
        yaw = A * (s / D - np.sin(w * s) / TWO_PI)
        inside = (t > self.start_s) & (t < self.end_s)
        rate = np.where(inside, (A / D) * (1.0 - np.cos(w * s)), 0.0)
        z = np.zeros_like(t)
        return np.stack([z, z, yaw], axis=-1), np.stack([z, z.copy(), rate], axis=-1)

    @property
    def is_rotating(self):
        return self.yaw_deg != 0


@dataclass(frozen=True)
class Drive(Profile):
    """The vehicle drives off: a level acceleration ``accel_m_s2`` toward ``heading_deg``
    (from north, clockwise) for ``duration_s`` from ``start_s``, then constant velocity.

    The acceleration rises and falls along raised-cosine ramps of ``ramp_s`` (within the
    duration), so it is continuous; the net speed is ``accel (duration - ramp)``. It is
    real motion from ``start_s`` to the end of the run.

    Parameters
    ----------
    start_s : s
    accel_m_s2 : m/s^2, the held acceleration (signed: negative backs away)
    duration_s : s (> 0)
    heading_deg : deg, direction of the acceleration in the level plane
    ramp_s : s, each ramp (0 <= 2 ramp_s <= duration_s)
    """

    start_s: float
    accel_m_s2: float
    duration_s: float
    heading_deg: float = 0.0
    ramp_s: float = 0.2
    kind = "drive"

    def __post_init__(self):
        if not self.duration_s > 0:
            raise ValueError(f"drive duration_s must be > 0, got {self.duration_s}")
        if not 0 <= 2 * self.ramp_s <= self.duration_s:
            raise ValueError(f"drive ramp_s must be in [0, duration_s / 2], got {self.ramp_s}")

    def intervals(self):
        return [(float(self.start_s), float("inf"))]

    def varying(self, t0, t1):
        return np.asarray(t1) > self.start_s

    def _speed(self, s):
        """Acceleration, speed and distance along the heading at ``s`` s after the start."""
        A, D, R = float(self.accel_m_s2), float(self.duration_s), float(self.ramp_s)
        s = np.clip(s, 0.0, None)
        a = np.zeros_like(s)
        v = np.zeros_like(s)
        x = np.zeros_like(s)
        if R > 0:
            k = np.pi / R
            up = s < R
            su = s[up]
            a[up] = 0.5 * A * (1 - np.cos(k * su))
            v[up] = 0.5 * A * (su - np.sin(k * su) / k)
            x[up] = 0.5 * A * (su * su / 2 + (np.cos(k * su) - 1) / k**2)
        vR, xR = 0.5 * A * R, 0.5 * A * R * R / 2 - A / (np.pi / R) ** 2 if R > 0 else 0.0
        hold = (s >= R) & (s < D - R)
        sh = s[hold] - R
        a[hold] = A
        v[hold] = vR + A * sh
        x[hold] = xR + vR * sh + 0.5 * A * sh * sh
        # the down ramp mirrors the up ramp: a = A - a_up(s'), s' = s - (D - R)
        Th = D - 2 * R
        vH, xH = vR + A * Th, xR + vR * Th + 0.5 * A * Th * Th
        down = (s >= D - R) & (s < D)
        sd = s[down] - (D - R)
        if R > 0:
            k = np.pi / R
            a[down] = A - 0.5 * A * (1 - np.cos(k * sd))
            v[down] = vH + A * sd - 0.5 * A * (sd - np.sin(k * sd) / k)
            x[down] = xH + vH * sd + 0.5 * A * sd * sd - 0.5 * A * (sd * sd / 2 + (np.cos(k * sd) - 1) / k**2)
        vE = vH + A * R - vR
        xE = xH + vH * R + 0.5 * A * R * R - (xR if R > 0 else 0.0)
        after = s >= D
        v[after] = vE
        x[after] = xE + vE * (s[after] - D)
        return a, v, x

    def linear(self, t):
        t = as_times(t)
        a, v, x = self._speed(t - self.start_s)
        h = np.deg2rad(self.heading_deg)
        u = np.array([np.cos(h), np.sin(h), 0.0])
        return a[:, None] * u, v[:, None] * u, x[:, None] * u

    @property
    def is_translating(self):
        return self.accel_m_s2 != 0


@dataclass(frozen=True)
class Kinematics:
    """Exact kinematics at N times (all arrays share the leading N).

    Attributes
    ----------
    t : (N,) s
    euler : (N, 3) rad, ``[roll, pitch, yaw]`` (yaw not wrapped: a 180 deg turn from
        45 deg ends at 225 deg)
    euler_dot : (N, 3) rad/s
    C_b_n : (N, 3, 3) body FRD -> NED
    w_nb_b : (N, 3) rad/s, body rate relative to the navigation frame, in body
    a_n : (N, 3) m/s^2, linear acceleration ``dv_n/dt`` in NED
    v_n : (N, 3) m/s, velocity in NED
    p_n : (N, 3) m, displacement from the site in NED
    """

    t: np.ndarray
    euler: np.ndarray
    euler_dot: np.ndarray
    C_b_n: np.ndarray
    w_nb_b: np.ndarray
    a_n: np.ndarray
    v_n: np.ndarray
    p_n: np.ndarray


@dataclass(frozen=True)
class Motion:
    """A base attitude plus a sum of profiles.

    Parameters
    ----------
    base_euler : (3,) rad, ``[roll, pitch, yaw]`` at rest
    profiles : profiles whose angle offsets and accelerations add
    """

    base_euler: tuple = (0.0, 0.0, 0.0)
    profiles: tuple = field(default_factory=tuple)

    def __post_init__(self):
        b = tuple(float(x) for x in np.asarray(self.base_euler, dtype=float).reshape(-1))
        if len(b) != 3:
            raise ValueError(f"base_euler needs 3 values, got {len(b)}")
        object.__setattr__(self, "base_euler", b)
        object.__setattr__(self, "profiles", tuple(self.profiles))

    def evaluate(self, t) -> Kinematics:
        """Exact kinematics at times ``t`` ((N,) s); see :class:`Kinematics`."""
        t = as_times(t)
        n = t.size
        euler = np.broadcast_to(np.asarray(self.base_euler), (n, 3)).copy()
        euler_dot = np.zeros((n, 3))
        a_n = np.zeros((n, 3))
        v_n = np.zeros((n, 3))
        p_n = np.zeros((n, 3))
        for p in self.profiles:
            if p.is_rotating:
                ang, rate = p.angles(t)
                euler += ang
                euler_dot += rate
            if p.is_translating:
                a, v, x = p.linear(t)
                a_n += a
                v_n += v
                p_n += x
        C = euler_to_dcm(euler)
        w = body_rate_from_euler(euler, euler_dot)
        return Kinematics(t, euler, euler_dot, C, w, a_n, v_n, p_n)

    def intervals(self, t_end: float | None = None) -> list[tuple[float, float]]:
        """Sorted intervals of real motion (turns, pushes), clipped to ``[0, t_end]``."""
        out = []
        for p in self.profiles:
            for a, b in p.intervals():
                if t_end is not None:
                    if a >= t_end:
                        continue
                    b = min(b, float(t_end))
                out.append((float(a), float(b)))
        return sorted(out)

    def varying(self, t0, t1) -> np.ndarray:
        """True for intervals ``[t0, t1]`` (arrays, s) in which anything changes."""
        t0 = np.asarray(t0, dtype=float)
        t1 = np.asarray(t1, dtype=float)
        m = np.zeros(np.broadcast(t0, t1).shape, dtype=bool)
        for p in self.profiles:
            m |= p.varying(t0, t1)
        return m
