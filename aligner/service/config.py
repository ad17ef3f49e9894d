"""Configuration files: sensor profiles (``config/sensors/*.toml``) and the project's
config directory. TOML is read with the standard library's :mod:`tomllib`.

Unknown keys, bad types and out-of-range values are refused with the key named.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

from .. import units as u
from ..errors import ConfigError
from ..sensor import SensorModel

CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"

# key -> (conversion to SI, SensorModel field, lower bound, upper bound) in file units
_SENSOR_KEYS = {
    "accel": {
        "bias_sigma_ug": (u.UG, "accel_bias_sigma", 1e-3, 1e6),
        "vrw_ug_rthz": (u.VRW_UG_RTHZ, "vrw", 1e-4, 1e5),
        "bias_instability_ug": (u.UG, "accel_bias_instability", 0.0, 1e6),
        "bias_tau_s": (1.0, "accel_bias_tau", 1e-3, 1e9),
        "lsb_mg": (u.MG, "accel_lsb", 0.0, 1e3),
    },
    "gyro": {
        "bias_sigma_dph": (u.DPH, "gyro_bias_sigma", 1e-6, 1e6),
        "arw_deg_rth": (u.ARW_DEG_RTH, "arw", 1e-6, 1e3),
        "bias_instability_dph": (u.DPH, "gyro_bias_instability", 0.0, 1e6),
        "bias_tau_s": (1.0, "gyro_bias_tau", 1e-3, 1e9),
        "lsb_mrad_s": (u.MRAD_S, "gyro_lsb", 0.0, 1e3),
    },
    "mag": {
        "noise_mgauss": (u.MGAUSS_T, "mag_noise", 0.0, 1e4),
    },
    "rest": {
        "window_s": (1.0, "rest_window", 0.05, 60.0),
        "max_rotation_deg": (u.DEG, "rest_max_rotation", 1e-4, 90.0),
        "max_accel_change_m_s2": (1.0, "rest_max_accel_change", 1e-5, 50.0),
        "max_excursion_deg": (u.DEG, "rest_max_excursion", 1e-3, 90.0),
    },
}
_REQUIRED = {("accel", "bias_sigma_ug"), ("accel", "vrw_ug_rthz"), ("gyro", "bias_sigma_dph"), ("gyro", "arw_deg_rth")}


def _number(value, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{key} must be a finite number, got {value!r}")
    return float(value)


def sensor_from_dict(data: dict, name: str = "custom", where: str = "sensor profile") -> SensorModel:
    """Build a :class:`SensorModel` from a profile table (file units). Refuses unknown
    keys, bad types and out-of-range values, naming the key."""
    kwargs: dict = {"name": str(data.get("name", name))}
    seen = set()
    for section, value in data.items():
        if section in ("name", "description", "converge"):
            continue  # [converge] is the service's (load_convergence)
        if section not in _SENSOR_KEYS:
            raise ConfigError(f"{where}: unknown section [{section}] (known: {', '.join(_SENSOR_KEYS)})")
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: [{section}] must be a table")
        for key, raw in value.items():
            spec = _SENSOR_KEYS[section].get(key)
            if spec is None:
                raise ConfigError(
                    f"{where}: unknown key {section}.{key} (known: {', '.join(_SENSOR_KEYS[section])})"
                )
            scale, field, lo, hi = spec
            x = _number(raw, f"{where}: {section}.{key}")
            if not lo <= x <= hi:
                raise ConfigError(f"{where}: {section}.{key} = {x} is outside [{lo}, {hi}]")
            kwargs[field] = x * scale
            seen.add((section, key))
    missing = _REQUIRED - seen
    if missing:
        raise ConfigError(f"{where}: missing " + ", ".join(f"{s}.{k}" for s, k in sorted(missing)))
    return SensorModel(**kwargs)


def load_toml(path: Path | str) -> dict:
    """Read a TOML file; a missing or malformed file is a :class:`ConfigError`."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {p}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot be read: {exc.strerror}") from None


def sensor_profile_names() -> list[str]:
    return sorted(p.stem for p in (CONFIG_DIR / "sensors").glob("*.toml"))


def load_sensor_profile(name_or_path: str | Path) -> SensorModel:
    """A sensor profile by name (``config/sensors/NAME.toml``) or by file path."""
    p = _profile_path(name_or_path)
    return sensor_from_dict(load_toml(p), name=p.stem, where=str(p.name))


# [converge]: when the service stops filtering (aligner.service.session.Convergence)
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
    """The ``[converge]`` table of a profile as a :class:`~aligner.service.session.Convergence`."""
    from .session import Convergence

    table = data.get("converge", {})
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: [converge] must be a table")
    kwargs = {}
    for key, raw in table.items():
        if key not in _CONVERGE_KEYS:
            raise ConfigError(f"{where}: unknown key converge.{key} (known: {', '.join(_CONVERGE_KEYS)})")
        lo, hi = _CONVERGE_KEYS[key]
        x = _number(raw, f"{where}: converge.{key}")
        if not lo <= x <= hi:
            raise ConfigError(f"{where}: converge.{key} = {x} is outside [{lo}, {hi}]")
        kwargs[key] = x
    c = Convergence(**kwargs)
    if c.min_fine_s > c.max_fine_s:
        raise ConfigError(f"{where}: converge.min_fine_s ({c.min_fine_s:g}) exceeds converge.max_fine_s ({c.max_fine_s:g})")
    return c


def _profile_path(name_or_path) -> Path:
    p = Path(name_or_path)
    if p.suffix != ".toml":
        p = CONFIG_DIR / "sensors" / f"{name_or_path}.toml"
        if not p.exists():
            raise ConfigError(
                f"unknown sensor profile {name_or_path!r} (known: {', '.join(sensor_profile_names())})"
            )
    return p


def load_convergence(name_or_path: str | Path):
    """The convergence thresholds of a sensor profile (defaults where it has none)."""
    p = _profile_path(name_or_path)
    return convergence_from_dict(load_toml(p), where=str(p.name))


_SITE_KEYS = {"lat_deg", "lon_deg", "alt_m", "gravity_m_s2"}


def site_names() -> list[str]:
    return sorted(load_toml(CONFIG_DIR / "sites.toml").get("sites", {}))


def load_site(name: str):
    """A named site from ``config/sites.toml`` as an :class:`aligner.earth.Site`."""
    from ..earth import Site

    sites = load_toml(CONFIG_DIR / "sites.toml").get("sites", {})
    if name not in sites:
        raise ConfigError(f"unknown site {name!r} (known: {', '.join(sorted(sites))})")
    t = sites[name]
    unknown = set(t) - _SITE_KEYS
    if unknown:
        raise ConfigError(f"sites.{name}: unknown key(s) {', '.join(sorted(unknown))} (known: {', '.join(sorted(_SITE_KEYS))})")
    if "lat_deg" not in t:
        raise ConfigError(f"sites.{name}: lat_deg is missing")
    vals = {k: _number(v, f"sites.{name}.{k}") for k, v in t.items()}
    return Site(vals["lat_deg"], vals.get("lon_deg", 0.0), vals.get("alt_m", 0.0), vals.get("gravity_m_s2"))
