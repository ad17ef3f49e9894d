import numpy as np
import pytest

from aligner import earth
from aligner.errors import ConfigError


def test_radii_at_equator_and_pole():
    M0, N0 = earth.radii(0.0)
    assert N0 == pytest.approx(earth.R_E, rel=1e-12)
    assert M0 == pytest.approx(earth.R_E * (1 - earth.E2), rel=1e-12)
    Mp, Np = earth.radii(np.pi / 2)
    # at the pole both radii equal a^2 / b
    assert Mp == pytest.approx(earth.R_E**2 / earth.R_P, rel=1e-9)
    assert Np == pytest.approx(earth.R_E**2 / earth.R_P, rel=1e-9)


def test_radii_derivatives_match_finite_differences():
    for lat in np.deg2rad([-60.0, 0.3, 34.35, 80.0]):
        dM, dN = earth.radii_derivatives(lat)
        h = 1e-6
        Mp, Np = earth.radii(lat + h)
        Mm, Nm = earth.radii(lat - h)
        assert dM == pytest.approx((Mp - Mm) / (2 * h), rel=1e-6, abs=1e-3)
        assert dN == pytest.approx((Np - Nm) / (2 * h), rel=1e-6, abs=1e-3)


def test_normal_gravity_reference_values():
    assert earth.gravity(0.0, 0.0) == pytest.approx(9.7803253359, abs=1e-9)
    assert earth.gravity(np.pi / 2, 0.0) == pytest.approx(9.8321849378, abs=1e-9)
    # free-air gradient about -3.086e-6 s^-2
    gh = (earth.gravity(0.6, 1000.0) - earth.gravity(0.6, 0.0)) / 1000.0
    assert gh == pytest.approx(-3.086e-6, rel=3e-3)


def test_earth_rate_and_transport_rate():
    lat = np.deg2rad(34.35)
    w = earth.omega_ie_n(lat)
    assert np.linalg.norm(w) == pytest.approx(earth.OMEGA_E)
    assert w[1] == 0.0 and w[2] < 0  # NED: the Earth's axis points up in the north
    v = np.array([10.0, 20.0, 0.0])
    wen = earth.omega_en_n(lat, 0.0, v)
    M, N = earth.radii(lat)
    assert wen[0] == pytest.approx(20.0 / N) and wen[1] == pytest.approx(-10.0 / M)


def test_site_validation_names_the_key():
    with pytest.raises(ConfigError, match="lat_deg"):
        earth.Site(95.0, 0.0, 0.0)
    with pytest.raises(ConfigError, match="gravity_m_s2"):
        earth.Site(10.0, 0.0, 0.0, gravity_m_s2=98.1)
    with pytest.raises(ConfigError, match="alt_m"):
        earth.Site(10.0, 0.0, float("nan"))
    s = earth.Site(34.35, 58.68, 1100.0)
    assert not s.g_measured and s.g == pytest.approx(earth.gravity(s.lat, 1100.0))
    assert earth.Site(34.35, 58.68, 1100.0, gravity_m_s2=9.79).g == 9.79
