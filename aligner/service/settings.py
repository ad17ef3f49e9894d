"""The service's settings: one schema, four sources.

A value is taken from, highest first: the command line, the environment
(``ALIGNER_<SECTION>_<KEY>``), the ``--config FILE`` (TOML) and the defaults in
``config/default.toml``. :data:`SCHEMA` is the one list of keys: each key's type,
its check and its help; its default is the value in ``config/default.toml``, which
is read and validated by the same code as any config file, so the two cannot
disagree (the file must hold every key that has a default and no other).

Every refusal is a :class:`~aligner.errors.ConfigError` with one sentence naming
where the value came from and the key: ``config/my.toml: alignment.coarse_s must be
within [1, 3600], got -3``; ``ALIGNER_SITE_LAT_DEG must be within [-90, 90], got
91``; ``--component-id must be within [1, 254], got 255``.

>>> s = load_settings({"alignment.coarse_s": 60.0}, env={})
>>> s.alignment.coarse_s, s.source("alignment.coarse_s"), s.source("alignment.method")
(60.0, 'cli', 'default')
"""

from __future__ import annotations

import difflib
import math
import numbers
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from drivers.decode import INPUT_STREAMS

from ..configfiles import load_toml, sensor_profile_names, shipped_dir
from ..errors import ConfigError
from .config import site_names

ENV_PREFIX = "ALIGNER_"
ENV_CONFIG = "ALIGNER_CONFIG"  # names the config file (when load_settings gets none)

IMU_MESSAGES = INPUT_STREAMS  # what input.message may name (drivers.decode: the one list)

_TRUE = ("true", "1", "yes")
_FALSE = ("false", "0", "no")


def _fmt(x) -> str:
    """A number as the user would write it: 91.0 -> 91, 1e-05 -> 1e-05."""
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        return repr(x)
    x = float(x)
    if math.isfinite(x) and x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(x)


# --- checks: called with a value of the key's type, return None or "must be ..., got ..."


@dataclass(frozen=True)
class Range:
    lo: float
    hi: float
    lo_open: bool = False
    hi_open: bool = False

    def __str__(self) -> str:
        return f"{'(' if self.lo_open else '['}{_fmt(self.lo)}, {_fmt(self.hi)}{')' if self.hi_open else ']'}"

    def contains(self, x) -> bool:
        above = x > self.lo if self.lo_open else x >= self.lo
        below = x < self.hi if self.hi_open else x <= self.hi
        return above and below

    def __call__(self, x) -> str | None:
        return None if self.contains(x) else f"must be within {self}, got {_fmt(x)}"


@dataclass(frozen=True)
class ZeroOr:
    """0 (meaning "not given") or within a range."""

    range: Range
    zero_means: str

    def __str__(self) -> str:
        return f"0 or {self.range}"

    def __call__(self, x) -> str | None:
        if x == 0 or self.range.contains(x):
            return None
        return f"must be 0 ({self.zero_means}) or within {self.range}, got {_fmt(x)}"


@dataclass(frozen=True)
class OneOf:
    choices: tuple

    def __str__(self) -> str:
        return " | ".join(repr(c) for c in self.choices)

    def __call__(self, x) -> str | None:
        return None if x in self.choices else f"must be one of {', '.join(repr(c) for c in self.choices)}, got {x!r}"


class SiteName:
    """"" or a named site (sites.toml, shipped or the user's: ``aligner sites``)."""

    def __str__(self) -> str:
        return '"" or a named site (aligner sites)'

    def __call__(self, x) -> str | None:
        if x == "":
            return None
        names = site_names()
        return None if x in names else f"must be \"\" or a named site ({', '.join(names)}), got {x!r}"


class SensorName:
    """A sensor profile (shipped or the user's: ``aligner sensors``) or a path to a .toml
    profile (read when used)."""

    def __str__(self) -> str:
        return "a sensor profile (aligner sensors) or a .toml path"

    def __call__(self, x) -> str | None:
        if Path(x).suffix == ".toml":
            return None
        names = sensor_profile_names()
        if x in names:
            return None
        return f"must be a sensor profile ({', '.join(names)}) or a path to a .toml file, got {x!r}"


# --- the schema


@dataclass(frozen=True)
class Key:
    """One setting. ``type`` is float, int, bool, str or tuple (3 floats);
    ``optional`` keys have no default (absent: None)."""

    name: str  # "section.key"
    type: type
    check: Callable[[Any], str | None] | None
    help: str
    optional: bool = False
    flag: str | None = None  # the command-line option, when it is not --KEY
    section: str = field(init=False)
    key: str = field(init=False)
    option: str = field(init=False)  # the command-line option named in errors
    env: str = field(init=False)

    def __post_init__(self):
        section, key = self.name.split(".")
        object.__setattr__(self, "section", section)
        object.__setattr__(self, "key", key)
        object.__setattr__(self, "option", self.flag or "--" + key.replace("_", "-"))
        object.__setattr__(self, "env", f"{ENV_PREFIX}{section}_{key}".upper())


_KEYS = (
    Key("site.name", str, SiteName(), "a named site of config/sites.toml; \"\" = none", flag="--site"),
    Key("site.lat_deg", float, Range(-90, 90), "latitude, degrees north", optional=True, flag="--lat"),
    Key("site.lon_deg", float, Range(-180, 360, hi_open=True), "longitude, degrees east", flag="--lon"),
    Key("site.alt_m", float, Range(-500, 10000), "height above the WGS-84 ellipsoid, m", flag="--alt"),
    Key("site.gravity_m_s2", float, ZeroOr(Range(9.7, 9.9), "normal gravity"),
        "measured local gravity, m/s^2; 0 = WGS-84 normal gravity", flag="--gravity"),
    Key("alignment.method", str, OneOf(("proposed", "conventional")), "alignment method"),
    Key("alignment.aiding", str, OneOf(("auto", "zupt", "reference")), "aiding for the fine alignment"),
    Key("alignment.reference_rpy_deg", tuple, None, "reference attitude roll,pitch,yaw, degrees", optional=True, flag="--reference-rpy"),
    Key("alignment.reference_sigma_deg", float, Range(0, 90, lo_open=True), "1-sigma of the reference attitude, degrees"),
    Key("alignment.sensor", str, SensorName(), "sensor profile name or .toml path"),
    Key("alignment.coarse_s", float, Range(1, 3600), "coarse alignment window, s"),
    Key("alignment.fine_s", float, Range(0, 86400, lo_open=True),
        "fine alignment duration, s; absent = the profile's maximum", optional=True),
    Key("alignment.early_stop", bool, None, "stop the fine alignment once converged", flag="--no-early-stop"),
    Key("alignment.wait_for_turn", bool, None, "once a turn is asked for, wait for it until the fine limit",
        flag="--wait-for-turn"),
    Key("alignment.filter_rate_hz", float, Range(0.5, 200), "Kalman filter update rate, Hz"),
    Key("alignment.max_motion_s", float, Range(0, 3600, lo_open=True), "motion lasting longer ends the alignment, s"),
    Key("input.message", str, OneOf(("",) + IMU_MESSAGES), "IMU message; \"\" = the best available"),
    Key("input.sysid", int, Range(0, 255), "vehicle MAVLink system id; 0 = any"),
    Key("input.imu_rate_hz", float, Range(1, 10000), "IMU message rate to request, Hz"),
    Key("link.connect", str, None, "MAVLink connection string; \"\" = none"),
    Key("link.timeout_s", float, Range(0, 3600, lo_open=True), "give up on a silent link after, s"),
    Key("link.component_id", int, Range(1, 254), "our MAVLink component id"),
    Key("link.send", bool, None, "send to the vehicle; false = listen only", flag="--no-send"),
    Key("link.signing_key", str, None, "path to a MAVLink 2 signing key; \"\" = none"),
    Key("link.signed_only", bool, None, "accept signed messages only (the default with a signing key)"),
    Key("link.allow_unsigned", bool, None, "with a signing key, also accept unsigned messages"),
    Key("output.json", str, None, "write the result as JSON to this path; \"\" = don't", flag="--json"),
    Key("output.log_tlog", str, None, "record the link to this .tlog; \"\" = don't"),
    Key("output.headless", bool, None, "no dashboard: print the result as JSON"),
    Key("output.attitude_rate_hz", float, Range(0, 100, lo_open=True), "attitude publication rate, Hz"),
    Key("daemon.enabled", bool, None, "run as a long-lived service", flag="--daemon"),
)

SCHEMA: Mapping[str, Key] = MappingProxyType({k.name: k for k in _KEYS})
SECTIONS: tuple[str, ...] = tuple(dict.fromkeys(k.section for k in _KEYS))
_BY_ENV = {k.env: k for k in _KEYS}
assert len(_BY_ENV) == len(SCHEMA) and ENV_CONFIG not in _BY_ENV
assert len({k.option for k in _KEYS}) == len(SCHEMA), "command-line option names must be unique"


# --- typing and validation


class _Invalid(Exception):
    """A value's problem as a phrase ("must be ..., got ..."); the caller names the key."""


def _number(v, what="a number"):
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        raise _Invalid(f"must be {what}, got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise _Invalid(f"must be a finite number, got {v!r}")
    return x


def _typed(spec: Key, v):
    """``v`` as the key's type, or :class:`_Invalid`. int is fine for float; bool is not a number."""
    t = spec.type
    if t is float:
        return _number(v)
    if t is int:
        if isinstance(v, bool) or not isinstance(v, numbers.Integral):
            raise _Invalid(f"must be an integer, got {v!r}")
        return int(v)
    if t is bool:
        if not isinstance(v, bool):
            raise _Invalid(f"must be true or false, got {v!r}")
        return v
    if t is str:
        if not isinstance(v, str):
            raise _Invalid(f"must be a string, got {v!r}")
        return v
    if t is tuple:
        if isinstance(v, (str, bytes)) or not isinstance(v, (list, tuple)):
            raise _Invalid(f"must be a list of 3 numbers, got {v!r}")
        if len(v) != 3:
            raise _Invalid(f"must be a list of exactly 3 numbers, got {len(v)}: {list(v)!r}")
        try:
            return tuple(_number(x) for x in v)
        except _Invalid:
            raise _Invalid(f"must be a list of 3 finite numbers, got {list(v)!r}") from None
    raise TypeError(f"schema type {t!r} of {spec.name}")  # pragma: no cover


def _parse(spec: Key, text: str):
    """A string (environment, or a command-line string) as the key's type."""
    if spec.type is str:
        return text
    s = text.strip()
    if s == "" and spec.optional:
        return None  # "not set"
    t = spec.type
    try:
        if t is float:
            return float(s)
        if t is int:
            return int(s)
    except ValueError:
        raise _Invalid(f"must be {'a number' if t is float else 'an integer'}, got {text!r}") from None
    if t is bool:
        if s.lower() in _TRUE:
            return True
        if s.lower() in _FALSE:
            return False
        raise _Invalid(f"must be true or false (or 1/0, yes/no), got {text!r}")
    if t is tuple:
        if s.startswith("[") and s.endswith("]"):
            s = s[1:-1]
        parts = [p.strip() for p in s.split(",")] if s.strip() else []
        try:
            return [float(p) for p in parts]
        except ValueError:
            raise _Invalid(f"must be 3 comma-separated numbers, got {text!r}") from None
    raise TypeError(f"schema type {t!r} of {spec.name}")  # pragma: no cover


def _validate(spec: Key, v, subject: str):
    """The checked value, or a ConfigError '<subject> must be ..., got ...'."""
    try:
        if v is None:
            if not spec.optional:
                raise _Invalid("must be given a value")
            return None
        v = _typed(spec, v)
        problem = spec.check(v) if spec.check is not None else None
        if problem:
            raise _Invalid(problem)
        return v
    except _Invalid as exc:
        raise ConfigError(f"{subject} {exc}") from None


def _home_of(key: str) -> str:
    """' (it belongs in [section])' when ``key`` is a key of another section."""
    homes = [k.section for k in _KEYS if k.key == key]
    return f" (it belongs in [{homes[0]}])" if homes else ""


def _close(word: str, choices) -> str:
    m = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.8)
    return f" (did you mean {m[0]}?)" if m else ""


def read_config_file(path: str | Path, named_by: str | None = None) -> dict[str, Any]:
    """The checked values of a TOML config file, by "section.key" (any subset of the schema)."""
    p = Path(path)
    if not p.exists():
        by = f" (named by {named_by})" if named_by else ""
        raise ConfigError(f"config file not found: {path}{by}")
    data = load_toml(p)  # syntax errors name the line
    out: dict[str, Any] = {}
    for section, table in data.items():
        if section not in SECTIONS:
            if isinstance(table, dict):
                raise ConfigError(f"{path}: unknown section [{section}] (known: {', '.join(SECTIONS)})")
            raise ConfigError(f"{path}: unknown key {section} outside any section{_home_of(section)}")
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: {section} must be a section [{section}], got {table!r}")
        for k, v in table.items():
            name = f"{section}.{k}"
            spec = SCHEMA.get(name)
            if spec is None:
                known = ", ".join(s.key for s in _KEYS if s.section == section)
                hint = _home_of(k) or _close(k, [s.key for s in _KEYS if s.section == section])
                raise ConfigError(f"{path}: unknown key {name}{hint} (known in [{section}]: {known})")
            out[name] = _validate(spec, v, f"{path}: {name}")
    return out


def __getattr__(name: str):
    # DEFAULTS_PATH: the shipped default.toml (a Traversable), looked up when first used
    if name == "DEFAULTS_PATH":
        return shipped_dir() / "default.toml"
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def read_defaults(path=None) -> dict[str, Any]:
    """Every key's default from ``path``, by default the shipped ``default.toml``
    (None for the optional keys), which must set every key that has a default and no
    optional one."""
    vals = read_config_file(shipped_dir() / "default.toml" if path is None else path)
    missing = [k for k, s in SCHEMA.items() if not s.optional and k not in vals]
    if missing:
        raise ConfigError(f"{path}: no default for {', '.join(missing)}")
    extra = [k for k, s in SCHEMA.items() if s.optional and k in vals]
    if extra:
        raise ConfigError(f"{path}: {', '.join(extra)} must have no default (absent means not set)")
    return {k: vals.get(k) for k in SCHEMA}


#: the project's own variables that are not settings (the test data's location, read by
#: tests/shared_data.py): never refused as unknown
OTHER_ENV = ("ALIGNER_SHARED_DATA",)


def _read_env(env: Mapping[str, str]) -> dict[str, tuple[Any, str]]:
    out = {}
    for name in sorted(env):
        if not name.startswith(ENV_PREFIX) or name in (ENV_CONFIG, *OTHER_ENV):
            continue
        spec = _BY_ENV.get(name)
        if spec is None:
            raise ConfigError(
                f"unknown environment variable {name}{_close(name, list(_BY_ENV) + [ENV_CONFIG])}: the aligner's are "
                f"{ENV_PREFIX}<SECTION>_<KEY> for the keys of config/default.toml (e.g. {_KEYS[1].env}) and {ENV_CONFIG}"
            )
        text = env[name]
        try:
            v = _parse(spec, text)
        except _Invalid as exc:
            raise ConfigError(f"{name} {exc}") from None
        out[spec.name] = (_validate(spec, v, name), f"env:{name}")
    return out


def _read_cli(cli: Mapping[str, Any]) -> dict[str, tuple[Any, str]]:
    out = {}
    for name, v in cli.items():
        if v is None:
            continue  # not given
        spec = SCHEMA.get(name)
        if spec is None:
            raise ConfigError(f"unknown setting {name!r} from the command line{_close(name, SCHEMA)}")
        if isinstance(v, str) and spec.type is not str:
            try:
                v = _parse(spec, v)
            except _Invalid as exc:
                raise ConfigError(f"{spec.option} {exc}") from None
        out[name] = (_validate(spec, v, spec.option), "cli")
    return out


# --- the result


class Section:
    """One section's values as read-only attributes (``settings.site.lat_deg``)."""

    __slots__ = ("_name", "_values")

    def __init__(self, name: str, values: Mapping[str, Any]):
        object.__setattr__(self, "_name", name)
        object.__setattr__(self, "_values", MappingProxyType(dict(values)))

    def __getattr__(self, key):
        try:
            return self._values[key]
        except KeyError:
            raise AttributeError(f"settings section [{self._name}] has no key {key!r}") from None

    def __setattr__(self, key, value):
        raise AttributeError("settings are read-only")

    __delattr__ = __setattr__

    def __dir__(self):
        return list(self._values)

    def __eq__(self, other):
        return isinstance(other, Section) and (self._name, dict(self._values)) == (other._name, dict(other._values))

    def __hash__(self):
        return hash((self._name, tuple(self._values.items())))

    def __repr__(self):
        return f"Section({self._name!r}, {dict(self._values)!r})"

    def as_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self._values.items()}


class Settings:
    """The merged settings: ``settings.<section>.<key>``, ``settings["section.key"]``,
    :meth:`source` and :meth:`as_dict`. Read-only."""

    __slots__ = ("_values", "_sources", "_sections")

    def __init__(self, values: Mapping[str, Any], sources: Mapping[str, str]):
        if set(values) != set(SCHEMA) or set(sources) != set(SCHEMA):
            raise ValueError("Settings needs a value and a source for every key of SCHEMA")
        object.__setattr__(self, "_values", MappingProxyType({k: values[k] for k in SCHEMA}))
        object.__setattr__(self, "_sources", MappingProxyType({k: sources[k] for k in SCHEMA}))
        object.__setattr__(self, "_sections", MappingProxyType({
            sec: Section(sec, {s.key: values[s.name] for s in _KEYS if s.section == sec}) for sec in SECTIONS
        }))

    def __getattr__(self, section) -> Section:
        try:
            return self._sections[section]
        except KeyError:
            raise AttributeError(f"no settings section [{section}] (known: {', '.join(SECTIONS)})") from None

    def __setattr__(self, key, value):
        raise AttributeError("settings are read-only")

    __delattr__ = __setattr__

    def __dir__(self):
        return list(SECTIONS) + ["source", "as_dict"]

    def __getitem__(self, key: str):
        return self._values[key]

    def __eq__(self, other):
        return isinstance(other, Settings) and dict(self._values) == dict(other._values)

    def __hash__(self):
        return hash(tuple(self._values.items()))

    def __repr__(self):
        return f"Settings({dict(self._values)!r})"

    def source(self, key: str) -> str:
        """Where ``"section.key"`` came from: "default", "file:PATH", "env:NAME" or "cli"."""
        try:
            return self._sources[key]
        except KeyError:
            raise KeyError(f"no setting {key!r}{_close(key, SCHEMA)}") from None

    def as_dict(self) -> dict[str, dict[str, Any]]:
        """``{section: {key: value}}`` (lists for tuples, None for unset keys): JSON-ready."""
        return {sec: self._sections[sec].as_dict() for sec in SECTIONS}


def load_settings(cli: Mapping[str, Any] | None = None, env: Mapping[str, str] | None = None,
                  config_file: str | Path | None = None) -> Settings:
    """Merge, highest first: ``cli`` ({"section.key": value}, None = not given; strings
    are parsed like the environment's), ``env`` (default :data:`os.environ`;
    ``ALIGNER_<SECTION>_<KEY>``, an unknown ``ALIGNER_*`` is refused), ``config_file``
    (default ``$ALIGNER_CONFIG``; none if neither) and ``config/default.toml``.
    """
    env = os.environ if env is None else env
    values = read_defaults()
    sources = dict.fromkeys(values, "default")
    named_by = None
    if config_file is None and env.get(ENV_CONFIG):
        config_file, named_by = env[ENV_CONFIG], ENV_CONFIG
    if config_file is not None:
        for k, v in read_config_file(config_file, named_by).items():
            values[k], sources[k] = v, f"file:{config_file}"
    for layer in (_read_env(env), _read_cli(cli or {})):
        for k, (v, src) in layer.items():
            values[k], sources[k] = v, src
    return Settings(values, sources)
