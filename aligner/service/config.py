"""The service's configuration files: the named sites, a profile's convergence
thresholds, and the catalogue that ``aligner sites|sensors|scenarios`` lists.

Where the files are found, the user's directory, the precedence of a name and the
reading of sensor profiles are :mod:`aligner.configfiles`, which the simulator shares
(import them from there).

TOML is read with the standard library's :mod:`tomllib`. Unknown keys, bad types and
out-of-range values are refused with the key named.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..configfiles import KINDS, SHIPPED, USER, config_files, load_toml, sensor_profile_path, shipped_dir, user_dir
from ..errors import ConfigError
from ..sensor import finite_number


def __getattr__(name: str):
    # CONFIG_DIR: shipped_dir(), looked up when first used, so that importing this module
    # never fails (a broken installation is then one ConfigError where it is read)
    if name == "CONFIG_DIR":
        return shipped_dir()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# [converge]: when the service stops filtering (aligner.service.convergence.Convergence)
_CONVERGE_KEYS = {
    "level_sigma_deg": (0.0, 90.0),
    "heading_sigma_deg": (0.0, 180.0),
    "accel_bias_sigma_ug": (0.0, 1e6),
    "gyro_bias_sigma_dph": (0.0, 1e6),
    "min_fine_s": (0.0, 86400.0),
    "max_fine_s": (1.0, 86400.0),
    "settle_s": (1.0, 3600.0),
    "settle_tol": (1e-4, 1.0),
}


def convergence_from_dict(data: dict, where: str = "sensor profile"):
    """The ``[converge]`` table of a profile as a :class:`~aligner.service.convergence.Convergence`."""
    from .convergence import Convergence

    table = data.get("converge", {})
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: [converge] must be a table")
    kwargs = {}
    for key, raw in table.items():
        if key not in _CONVERGE_KEYS:
            raise ConfigError(f"{where}: unknown key converge.{key} (known: {', '.join(_CONVERGE_KEYS)})")
        lo, hi = _CONVERGE_KEYS[key]
        x = finite_number(raw, f"{where}: converge.{key}")
        if not lo <= x <= hi:
            raise ConfigError(f"{where}: converge.{key} = {x} is outside [{lo}, {hi}]")
        kwargs[key] = x
    c = Convergence(**kwargs)
    if c.min_fine_s > c.max_fine_s:
        raise ConfigError(f"{where}: converge.min_fine_s ({c.min_fine_s:g}) exceeds converge.max_fine_s ({c.max_fine_s:g})")
    return c


def load_convergence(name_or_path: str | Path):
    """The convergence thresholds of a sensor profile (defaults where it has none)."""
    p = sensor_profile_path(name_or_path)
    return convergence_from_dict(load_toml(p), where=str(p.name))


_SITE_KEYS = {"lat_deg", "lon_deg", "alt_m", "gravity_m_s2"}


@dataclass(frozen=True)
class SiteEntry:
    """One named site: its ``[sites.NAME]`` table (file units), ``"shipped"`` or
    ``"user"``, and the file it is in (for messages)."""

    name: str
    table: dict
    origin: str
    file: str
    overrides: bool = False


def _site_tables(source, origin: str) -> dict[str, SiteEntry]:
    data = load_toml(source)
    sites = data.get("sites", {})
    if not isinstance(sites, dict) or not all(isinstance(t, dict) for t in sites.values()):
        raise ConfigError(f"{source}: sites must be [sites.NAME] tables")
    return {n: SiteEntry(n, t, origin, str(source)) for n, t in sites.items()}


def known_sites() -> dict[str, SiteEntry]:
    """The named sites by name, sorted: the shipped ``sites.toml`` and the user's, a
    user's ``[sites.NAME]`` replacing the shipped site of that name as a whole."""
    out = _site_tables(shipped_dir() / "sites.toml", SHIPPED)
    home = user_dir()
    if home is not None and (home / "sites.toml").is_file():
        for n, e in _site_tables(home / "sites.toml", USER).items():
            out[n] = SiteEntry(n, e.table, USER, e.file, overrides=n in out)
    return dict(sorted(out.items()))


def site_names() -> list[str]:
    """The named sites, shipped and the user's, sorted."""
    return list(known_sites())


def load_site(name: str):
    """A named site (``[sites.NAME]`` of the user's ``sites.toml``, else of the shipped
    one) as an :class:`aligner.earth.Site`."""
    from ..earth import Site

    sites = known_sites()
    if name not in sites:
        raise ConfigError(f"unknown site {name!r} (known: {', '.join(sites)})")
    e = sites[name]
    t = e.table
    where = f"sites.{name}" if e.origin == SHIPPED else f"{e.file}: sites.{name}"
    unknown = set(t) - _SITE_KEYS
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(sorted(unknown))} (known: {', '.join(sorted(_SITE_KEYS))})")
    if "lat_deg" not in t:
        raise ConfigError(f"{where}: lat_deg is missing")
    vals = {k: finite_number(v, f"{where}.{k}") for k, v in t.items()}
    return Site(vals["lat_deg"], vals.get("lon_deg", 0.0), vals.get("alt_m", 0.0), vals.get("gravity_m_s2"))


def catalogue(what: str) -> list[tuple[str, str, str]]:
    """What ``aligner sites|sensors|scenarios`` lists: ``(name, summary, origin)`` per
    name, sorted; origin is ``shipped``, ``user`` or ``user, overrides shipped``.

    The summary is a site's position (deg, deg, m) or a file's ``description``.
    """
    rows = []
    if what == "sites":
        for n, e in known_sites().items():
            load_site(n)  # refuses a bad table, naming it
            t = {"lon_deg": 0.0, "alt_m": 0.0} | e.table
            pos = f"lat {t['lat_deg']:.10g} deg, lon {t['lon_deg']:.10g} deg, alt {t['alt_m']:.10g} m"
            if "gravity_m_s2" in t:
                pos += f", gravity {t['gravity_m_s2']:.10g} m/s^2"
            rows.append((n, pos, _origin(e)))
        return rows
    if what not in KINDS:
        raise ValueError(f"what must be 'sites' or one of {KINDS}, got {what!r}")
    for n, f in config_files(what).items():
        rows.append((n, str(load_toml(f.path).get("description", "")), _origin(f)))
    return rows


def _origin(e) -> str:
    return "user, overrides shipped" if e.overrides else e.origin
