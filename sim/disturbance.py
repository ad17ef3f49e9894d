"""Disturbances of a vehicle at rest: sway, vibration, broadband random vibration.

Profiles of :mod:`sim.motion` (a :class:`~sim.motion.Motion` adds them like any other) that
move the base while the vehicle stays where it is: their angles and displacements are
bounded and zero-mean, they make no motion interval (:meth:`~sim.motion.Profile.intervals`
is empty), and the kinematics are the exact analytic ones.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .motion import TWO_PI, Profile, as_times

_DEFAULT_PHASES_DEG = (0.0, 120.0, 240.0)


def _phases(p) -> tuple[float, float, float]:
    p = tuple(float(x) for x in p)
    if len(p) != 3:
        raise ValueError(f"phase_deg needs 3 values, got {len(p)}")
    return p


def _amplitudes(a, what: str):
    """A scalar amplitude (the same on every axis) or three, one per axis."""
    if np.ndim(a) == 0:
        return float(a)
    v = tuple(float(x) for x in np.asarray(a, dtype=float).reshape(-1))
    if len(v) != 3:
        raise ValueError(f"{what} needs 1 or 3 values, got {len(v)}")
    return v


@dataclass(frozen=True)
class Sway(Profile):
    """Angular sway: ``offset_i = A_i sin(2 pi f t + phase_i)`` of roll, pitch, yaw.

    The body rate follows from the Euler angles exactly (:func:`~sim.motion.body_rate_from_euler`),
    so it carries the rectified coning of a multi-axis sway: roll and pitch swaying with
    amplitudes ``A_1``, ``A_2`` (rad) a quarter period apart give a mean body rate of
    ``A_1 A_2 omega / 2`` (``omega = 2 pi f``) about the third axis while the attitude
    stays within the amplitudes (0.3 deg at 0.5 Hz: about 9 deg/h).

    Parameters
    ----------
    amplitude_deg : deg, amplitude of each Euler-angle offset: one value for all three
        axes or three (roll, pitch, yaw)
    freq_hz : Hz
    phase_deg : 3 phases (deg) of roll, pitch, yaw; different so the axes are not in step
    """

    amplitude_deg: float | tuple
    freq_hz: float
    phase_deg: tuple = _DEFAULT_PHASES_DEG
    kind = "sway"

    def __post_init__(self):
        object.__setattr__(self, "amplitude_deg", _amplitudes(self.amplitude_deg, "sway amplitude_deg"))
        object.__setattr__(self, "phase_deg", _phases(self.phase_deg))

    def angles(self, t):
        t = as_times(t)
        A = np.deg2rad(np.broadcast_to(np.asarray(self.amplitude_deg, dtype=float), (3,)))
        w = TWO_PI * self.freq_hz
        ph = np.deg2rad(np.asarray(self.phase_deg))
        arg = w * t[:, None] + ph[None, :]
        return A * np.sin(arg), A * w * np.cos(arg)

    def varying(self, t0, t1):
        shape = np.broadcast(np.asarray(t0), np.asarray(t1)).shape
        return np.full(shape, self.is_rotating)

    @property
    def is_rotating(self):
        return bool(np.any(np.asarray(self.amplitude_deg) != 0)) and self.freq_hz != 0


@dataclass(frozen=True)
class Vibration(Profile):
    """Linear vibration along all three NED axes, zero-mean velocity and position.

    ``a_i = A sin(w t + phase_i)``, ``v_i = -(A/w) cos(w t + phase_i)``,
    ``p_i = -(A/w^2) sin(w t + phase_i)``, ``w = 2 pi f``.

    Parameters
    ----------
    amplitude_m_s2 : m/s^2, acceleration amplitude on each axis
    freq_hz : Hz (> 0)
    phase_deg : 3 phases (deg) of north, east, down
    """

    amplitude_m_s2: float
    freq_hz: float
    phase_deg: tuple = _DEFAULT_PHASES_DEG
    kind = "vibration"

    def __post_init__(self):
        if not self.freq_hz > 0:
            raise ValueError(f"vibration freq_hz must be > 0, got {self.freq_hz}")
        object.__setattr__(self, "phase_deg", _phases(self.phase_deg))

    def linear(self, t):
        t = as_times(t)
        A = float(self.amplitude_m_s2)
        w = TWO_PI * self.freq_hz
        ph = np.deg2rad(np.asarray(self.phase_deg))
        arg = w * t[:, None] + ph[None, :]
        s, c = np.sin(arg), np.cos(arg)
        return A * s, -(A / w) * c, -(A / w**2) * s

    def varying(self, t0, t1):
        shape = np.broadcast(np.asarray(t0), np.asarray(t1)).shape
        return np.full(shape, self.is_translating)

    @property
    def is_translating(self):
        return self.amplitude_m_s2 != 0


@dataclass(frozen=True)
class RandomVibration(Profile):
    """Broadband vibration of the base: band-limited random rotation and translation.

    Each of the three Euler-angle offsets and each of the three NED position offsets is
    a sum of ``tones`` sinusoids with frequencies drawn uniformly in ``band_hz`` and
    uniform random phases, every tone of one axis with the same share of the rms. The
    angles, rates, positions, velocities and accelerations are the exact analytic ones,
    so the motion is real: its gyro and accelerometer contribution integrates to an
    attitude excursion of ``rate_rms / omega`` and a velocity excursion of
    ``accel_rms / omega`` (bounded, zero mean), not to a random walk.

    Parameters
    ----------
    rate_rms_deg_s : deg/s, rms of each Euler-angle rate (for small angles: of each body
        rate) over time
    accel_rms_m_s2 : m/s^2, rms of the linear acceleration on each NED axis
    band_hz : (f_lo, f_hi) Hz, 0 < f_lo <= f_hi
    tones : sinusoids per axis (>= 1)
    seed : seed of the tones' frequencies and phases; None: drawn by the simulation from
        its seed (:meth:`realize`), 0 where nothing realizes it
    """

    rate_rms_deg_s: float
    accel_rms_m_s2: float
    band_hz: tuple = (10.0, 80.0)
    tones: int = 24
    seed: int | None = None
    kind = "random_vibration"

    def __post_init__(self):
        b = tuple(float(x) for x in np.asarray(self.band_hz, dtype=float).reshape(-1))
        if len(b) != 2 or not 0 < b[0] <= b[1]:
            raise ValueError(f"random_vibration band_hz must be (f_lo, f_hi) with 0 < f_lo <= f_hi, got {self.band_hz}")
        object.__setattr__(self, "band_hz", b)
        if not (int(self.tones) == self.tones and self.tones >= 1):
            raise ValueError(f"random_vibration tones must be an integer >= 1, got {self.tones}")
        object.__setattr__(self, "tones", int(self.tones))
        for name in ("rate_rms_deg_s", "accel_rms_m_s2"):
            x = float(getattr(self, name))
            if not (np.isfinite(x) and x >= 0):
                raise ValueError(f"random_vibration {name} must be finite and >= 0, got {x}")
            object.__setattr__(self, name, x)

    def realize(self, rng: np.random.Generator) -> "RandomVibration":
        """This profile with its tones drawn from ``rng`` if it has no seed of its own."""
        if self.seed is not None:
            return self
        return RandomVibration(self.rate_rms_deg_s, self.accel_rms_m_s2, self.band_hz, self.tones,
                               int(rng.integers(2**63 - 1)))

    @functools.cached_property
    def _tones(self):
        """Angular frequencies (rad/s) and phases (rad), each (6, tones): rows roll,
        pitch, yaw, north, east, down."""
        rng = np.random.default_rng(0 if self.seed is None else self.seed)
        f = rng.uniform(self.band_hz[0], self.band_hz[1], (6, self.tones))
        ph = rng.uniform(0.0, TWO_PI, (6, self.tones))
        return TWO_PI * f, ph

    def _sum(self, t, rows, amp, powers):
        """``sum_k amp w_k^p sin|cos(w_k t + ph_k)`` for each power p, chunked over t."""
        w, ph = self._tones
        w, ph = w[rows], ph[rows]  # (3, K)
        out = [np.empty((t.size, 3)) for _ in powers]
        step = 16384
        for i in range(0, t.size, step):
            arg = t[i:i + step, None, None] * w[None] + ph[None]  # (n, 3, K)
            s, c = np.sin(arg), np.cos(arg)
            for o, (p, use_cos) in zip(out, powers):
                o[i:i + step] = np.einsum("nik,ik->ni", c if use_cos else s, amp * w**p)
        return out

    def angles(self, t):
        t = as_times(t)
        if not self.is_rotating:
            z = np.zeros((t.size, 3))
            return z, z.copy()
        w, _ = self._tones
        # each tone's rate amplitude r: rms of the sum = r sqrt(K / 2)
        r = np.deg2rad(self.rate_rms_deg_s) * np.sqrt(2.0 / self.tones)
        amp = r / w[:3]  # angle amplitudes (rad)
        ang, rate = self._sum(t, slice(0, 3), amp, ((0, False), (1, True)))
        return ang, rate

    def linear(self, t):
        t = as_times(t)
        z = np.zeros((t.size, 3))
        if not self.is_translating:
            return z, z.copy(), z.copy()
        w, _ = self._tones
        amp = self.accel_rms_m_s2 * np.sqrt(2.0 / self.tones) / w[3:] ** 2  # position amplitudes (m)
        # p = P sin, v = P w cos, a = -P w^2 sin
        p, v, a = self._sum(t, slice(3, 6), amp, ((0, False), (1, True), (2, False)))
        return -a, v, p

    def varying(self, t0, t1):
        shape = np.broadcast(np.asarray(t0), np.asarray(t1)).shape
        return np.full(shape, self.is_rotating or self.is_translating)

    @property
    def is_rotating(self):
        return self.rate_rms_deg_s != 0

    @property
    def is_translating(self):
        return self.accel_rms_m_s2 != 0
