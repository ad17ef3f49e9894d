"""WGS-84 Earth model: radii, normal gravity, Earth rate (paper eqs. 1-2, 5, 10).

All angles in radians, heights in metres, rates in rad/s.
"""

from __future__ import annotations

import functools
import math

import numpy as np

R_E = 6378137.0  # m, semi-major axis (method.md section 2)
R_P = 6356752.3  # m, semi-minor axis as the paper gives it
E2 = 1.0 - R_P**2 / R_E**2  # first eccentricity squared
OMEGA_E = 7.292115e-5  # rad/s, Earth rate

# Somigliana normal gravity (WGS-84 defining constants)
GAMMA_E = 9.7803253359  # m/s^2 at the equator
GAMMA_P = 9.8321849378  # m/s^2 at the poles
_K_SOM = (R_P * GAMMA_P) / (R_E * GAMMA_E) - 1.0
_F = 1.0 - R_P / R_E  # flattening
_M_GEO = OMEGA_E**2 * R_E**2 * R_P / 3.986004418e14  # omega^2 a^2 b / GM


def radii(lat):
    """Meridian and prime-vertical radii of curvature (eqs. 1-2).

    Parameters
    ----------
    lat : float or array, rad

    Returns
    -------
    M, N : m
    """
    s2 = np.sin(lat) ** 2
    d = 1.0 - E2 * s2
    M = R_E * (1.0 - E2) / d**1.5
    N = R_E / np.sqrt(d)
    return M, N


def radii_derivatives(lat):
    """dM/dL and dN/dL (eq. 10), m/rad."""
    M, N = radii(lat)
    d = 1.0 - E2 * np.sin(lat) ** 2
    s2L = np.sin(2.0 * lat)
    dM = 3.0 * M * E2 * s2L / (2.0 * d)
    dN = N * E2 * s2L / (2.0 * d)
    return dM, dN


def gravity(lat, h):
    """WGS-84 normal gravity with the free-air height term, m/s^2 (positive down).

    Somigliana's closed form on the ellipsoid, then the second-order height
    correction of NIMA TR8350.2 eq. 4-3. Real local gravity differs by the anomaly
    (10-100 micro-g), so :class:`aligner.fine` lets the user override it.
    """
    s2 = np.sin(lat) ** 2
    g0 = GAMMA_E * (1.0 + _K_SOM * s2) / np.sqrt(1.0 - E2 * s2)
    return g0 * (1.0 - 2.0 / R_E * (1.0 + _F + _M_GEO - 2.0 * _F * s2) * h + 3.0 / R_E**2 * h**2)


@functools.lru_cache(maxsize=16)
def gravity_scalar(lat: float, h: float) -> float:
    """:func:`gravity` for one point, in scalar arithmetic (the per-interval path; at
    rest the point repeats, so the last few are remembered)."""
    s2 = math.sin(lat) ** 2
    g0 = GAMMA_E * (1.0 + _K_SOM * s2) / math.sqrt(1.0 - E2 * s2)
    return g0 * (1.0 - 2.0 / R_E * (1.0 + _F + _M_GEO - 2.0 * _F * s2) * h + 3.0 / R_E**2 * h**2)


def gravity_derivatives(lat, h, eps=1e-7):
    """dg/dL (m/s^2/rad) and dg/dh (1/s^2) of :func:`gravity` (central differences).

    The analytic derivative is long and adds nothing: gravity is smooth and these
    terms are 1e-5 of the others in F, so a central difference at 1e-7 rad / 1e-2 m
    is exact to well below 1e-9 relative.
    """
    dg_dL = (gravity(lat + eps, h) - gravity(lat - eps, h)) / (2 * eps)
    dh = 1e-2
    dg_dh = (gravity(lat, h + dh) - gravity(lat, h - dh)) / (2 * dh)
    return dg_dL, dg_dh


def omega_ie_n(lat):
    """Earth rate in NED, ``[W cos L, 0, -W sin L]`` rad/s (eq. 5)."""
    return np.array([OMEGA_E * np.cos(lat), 0.0 * lat, -OMEGA_E * np.sin(lat)])


def omega_en_n(lat, h, v_n):
    """Transport rate ``[v_E/(N+h), -v_N/(M+h), -v_E tan L/(N+h)]`` rad/s (eq. 5)."""
    M, N = radii(lat)
    vN, vE = v_n[0], v_n[1]
    return np.array([vE / (N + h), -vN / (M + h), -vE * np.tan(lat) / (N + h)])


def omega_in_n(lat, h, v_n):
    """``omega_ie_n + omega_en_n`` (eq. 5)."""
    return omega_ie_n(lat) + omega_en_n(lat, h, v_n)


def g_n(lat, h, g=None):
    """Gravity vector in NED ``[0, 0, g]``; ``g`` overrides the normal-gravity model."""
    gv = gravity(lat, h) if g is None else g
    return np.array([0.0 * gv, 0.0 * gv, gv])


class Site:
    """A resting site: position and the gravity that goes with it.

    Parameters
    ----------
    lat_deg, lon_deg : degrees
    alt_m : height above the WGS-84 ellipsoid, m
    gravity_m_s2 : measured local gravity; ``None`` uses WGS-84 normal gravity
    """

    __slots__ = ("lat", "lon", "alt", "g", "g_measured", "_deg")

    def __init__(self, lat_deg: float, lon_deg: float = 0.0, alt_m: float = 0.0, gravity_m_s2: float | None = None):
        from .errors import ConfigError

        for name, val in (("lat_deg", lat_deg), ("lon_deg", lon_deg), ("alt_m", alt_m)):
            if not np.isfinite(val):
                raise ConfigError(f"site {name} is not a finite number: {val!r}")
        if not -90.0 <= lat_deg <= 90.0:
            raise ConfigError(f"site lat_deg must be within [-90, 90], got {lat_deg}")
        if not -180.0 <= lon_deg <= 360.0:
            raise ConfigError(f"site lon_deg must be within [-180, 360], got {lon_deg}")
        if not -12000.0 <= alt_m <= 100000.0:
            raise ConfigError(f"site alt_m must be within [-12000, 100000] m, got {alt_m}")
        if gravity_m_s2 is not None and not 9.7 <= gravity_m_s2 <= 9.9:
            raise ConfigError(f"site gravity_m_s2 must be within [9.7, 9.9], got {gravity_m_s2}")
        self.lat = np.deg2rad(lat_deg)
        self.lon = np.deg2rad(lon_deg)
        self._deg = (float(lat_deg), float(lon_deg))  # as given: 58 stays 58, not 58.00000000000001
        self.alt = float(alt_m)
        self.g_measured = gravity_m_s2 is not None
        self.g = float(gravity_m_s2) if gravity_m_s2 is not None else float(gravity(self.lat, self.alt))

    @property
    def r(self) -> np.ndarray:
        """Position ``[l, L, h]`` (rad, rad, m)."""
        return np.array([self.lon, self.lat, self.alt])

    @property
    def omega_ie_n(self) -> np.ndarray:
        return omega_ie_n(self.lat)

    @property
    def g_n(self) -> np.ndarray:
        return np.array([0.0, 0.0, self.g])

    def as_dict(self) -> dict:
        return {
            "lat_deg": self._deg[0],
            "lon_deg": self._deg[1],
            "alt_m": self.alt,
            "gravity_m_s2": self.g,
        }
