"""The Earth's magnetic field at a site, from the World Magnetic Model (``pygeomag``):
the declination that turns magnetic heading into true heading, and the field a
magnetometer at rest should see."""

from __future__ import annotations

import numpy as np

from . import units as u
from .errors import ConfigError

DEFAULT_YEAR = 2026.5


def earth_field(lat_deg: float, lon_deg: float, alt_m: float, year: float = DEFAULT_YEAR):
    """WMM field at a site.

    Parameters
    ----------
    lat_deg, lon_deg : deg (geodetic; longitude wrapped into [-180, 180))
    alt_m : m above the WGS-84 ellipsoid
    year : decimal year (WMM-2025 is valid 2025.0-2030.0)

    Returns
    -------
    field_n : (3,) tesla, ``[north, east, down]``
    declination : rad, east of true north positive
    """
    from pygeomag import GeoMag

    if not 2025.0 <= float(year) <= 2030.0:
        raise ConfigError(f"magnetic model year {year} is outside WMM-2025's validity (2025.0-2030.0)")
    lon = ((float(lon_deg) + 180.0) % 360.0) - 180.0
    r = GeoMag().calculate(glat=float(lat_deg), glon=lon, alt=float(alt_m) / 1000.0, time=float(year))
    field = np.array([r.x, r.y, r.z]) * u.NT_T
    field.setflags(write=False)
    return field, float(np.deg2rad(r.d))


def declination(lat_deg: float, lon_deg: float, alt_m: float = 0.0, year: float = DEFAULT_YEAR) -> float:
    """Magnetic declination at a site, rad (east positive)."""
    return earth_field(lat_deg, lon_deg, alt_m, year)[1]
