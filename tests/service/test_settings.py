import json
import re
import tomllib

import pytest

from aligner.errors import ConfigError
from aligner.service import settings as st
from aligner.service.settings import DEFAULTS_PATH, SCHEMA, load_settings, read_defaults


def _write(tmp_path, text, name="my.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _refused(**kw) -> str:
    kw.setdefault("env", {})
    with pytest.raises(ConfigError) as exc:
        load_settings(**kw)
    msg = str(exc.value)
    assert "\n" not in msg and "Traceback" not in msg
    return msg


# --- defaults and config/default.toml


def test_default_toml_has_exactly_the_schema_keys():
    data = tomllib.loads(DEFAULTS_PATH.read_text())
    active = {f"{sec}.{k}" for sec, table in data.items() for k in table}
    assert active == {k for k, s in SCHEMA.items() if not s.optional}
    # the optional keys are there too, as commented-out examples in their own section
    section, commented = None, set()
    for line in DEFAULTS_PATH.read_text().splitlines():
        if m := re.match(r"\[(\w+)\]", line):
            section = m.group(1)
        elif section and (m := re.match(r"#\s*([a-z_0-9]+)\s*=\s*\S", line)):
            commented.add(f"{section}.{m.group(1)}")
    assert commented == {k for k, s in SCHEMA.items() if s.optional} == {
        "site.lat_deg", "alignment.reference_rpy_deg", "alignment.fine_s"}
    assert list(data) == list(st.SECTIONS)


def test_defaults_come_from_default_toml():
    s = load_settings(env={})
    assert s.site.lat_deg is None and s.alignment.fine_s is None and s.alignment.reference_rpy_deg is None
    assert (s.site.name, s.site.lon_deg, s.site.alt_m, s.site.gravity_m_s2) == ("", 0.0, 0.0, 0.0)
    assert s.alignment.method == "proposed" and s.alignment.aiding == "auto"
    assert s.alignment.reference_sigma_deg == 1e-5 and s.alignment.sensor == "industrial-mems"
    assert s.alignment.coarse_s == 30.0 and s.alignment.early_stop is True
    assert s.alignment.filter_rate_hz == 5.0 and s.alignment.max_motion_s == 20.0
    assert (s.input.message, s.input.sysid, s.input.imu_rate_hz) == ("", 0, 100.0)
    assert (s.link.connect, s.link.timeout_s, s.link.component_id) == ("", 5.0, 191)
    assert s.link.send is True and s.link.signing_key == "" and s.link.signed_only is False
    assert (s.output.json, s.output.log_tlog, s.output.headless, s.output.attitude_rate_hz) == ("", "", False, 2.0)
    assert s.daemon.enabled is False
    assert isinstance(s.input.sysid, int) and isinstance(s.alignment.coarse_s, float)
    assert {s.source(k) for k in SCHEMA} == {"default"}
    assert read_defaults() == {k: s[k] for k in SCHEMA}


def test_the_defaults_file_is_checked_by_the_same_code(tmp_path):
    text = DEFAULTS_PATH.read_text()
    bad = _write(tmp_path, text.replace("coarse_s = 30.0", "coarse_s = 0.5"), "default.toml")
    with pytest.raises(ConfigError, match=r"default\.toml: alignment\.coarse_s must be within \[1, 3600\], got 0\.5"):
        read_defaults(bad)
    missing = _write(tmp_path, text.replace("component_id = 191\n", ""), "d2.toml")
    with pytest.raises(ConfigError, match=r"d2\.toml: no default for link\.component_id"):
        read_defaults(missing)
    extra = _write(tmp_path, text.replace("# fine_s = 300.0", "fine_s = 300.0"), "d3.toml")
    with pytest.raises(ConfigError, match=r"alignment\.fine_s must have no default"):
        read_defaults(extra)


# --- precedence and source()


def test_precedence_cli_over_env_over_file_over_default(tmp_path):
    f = _write(tmp_path, "[alignment]\ncoarse_s = 40\nmethod = 'conventional'\n[link]\ncomponent_id = 42\n")
    env = {"ALIGNER_ALIGNMENT_COARSE_S": "50", "ALIGNER_LINK_COMPONENT_ID": "43"}
    cli = {"alignment.coarse_s": 60.0}

    s = load_settings(cli, env, f)
    assert s.alignment.coarse_s == 60.0 and s.source("alignment.coarse_s") == "cli"
    assert s.link.component_id == 43 and s.source("link.component_id") == "env:ALIGNER_LINK_COMPONENT_ID"
    assert s.alignment.method == "conventional" and s.source("alignment.method") == f"file:{f}"
    assert s.alignment.aiding == "auto" and s.source("alignment.aiding") == "default"

    s = load_settings(None, env, f)
    assert s.alignment.coarse_s == 50.0 and s.source("alignment.coarse_s") == "env:ALIGNER_ALIGNMENT_COARSE_S"
    s = load_settings(None, {}, f)
    assert s.alignment.coarse_s == 40.0 and s.source("alignment.coarse_s") == f"file:{f}"
    assert isinstance(s.alignment.coarse_s, float)  # an int is fine where a float is expected
    s = load_settings(None, {}, None)
    assert s.alignment.coarse_s == 30.0 and s.source("alignment.coarse_s") == "default"


def test_cli_none_means_not_given(tmp_path):
    f = _write(tmp_path, "[alignment]\ncoarse_s = 40\n")
    s = load_settings({"alignment.coarse_s": None, "site.lat_deg": None, "output.headless": True}, {}, f)
    assert s.alignment.coarse_s == 40.0 and s.source("alignment.coarse_s") == f"file:{f}"
    assert s.site.lat_deg is None and s.source("site.lat_deg") == "default"
    assert s.output.headless is True and s.source("output.headless") == "cli"


def test_cli_false_and_zero_are_given_not_skipped():
    s = load_settings({"alignment.early_stop": False, "input.sysid": 0, "site.name": ""},
                      {"ALIGNER_INPUT_SYSID": "7", "ALIGNER_SITE_NAME": "scenario"})
    assert s.alignment.early_stop is False and s.source("alignment.early_stop") == "cli"
    assert s.input.sysid == 0 and s.source("input.sysid") == "cli"
    assert s.site.name == "" and s.source("site.name") == "cli"


def test_aligner_config_names_the_file_unless_one_is_given(tmp_path):
    a = _write(tmp_path, "[site]\nlat_deg = 10\n", "a.toml")
    b = _write(tmp_path, "[site]\nlat_deg = 20\n", "b.toml")
    s = load_settings(env={"ALIGNER_CONFIG": str(a)})
    assert s.site.lat_deg == 10.0 and s.source("site.lat_deg") == f"file:{a}"
    s = load_settings(env={"ALIGNER_CONFIG": str(a)}, config_file=b)
    assert s.site.lat_deg == 20.0 and s.source("site.lat_deg") == f"file:{b}"
    assert load_settings(env={"ALIGNER_CONFIG": ""}).site.lat_deg is None


def test_env_defaults_to_os_environ(monkeypatch):
    monkeypatch.setenv("ALIGNER_SITE_LAT_DEG", "47.4")
    s = load_settings()
    assert s.site.lat_deg == 47.4 and s.source("site.lat_deg") == "env:ALIGNER_SITE_LAT_DEG"
    monkeypatch.setenv("ALIGNER_NO_SUCH_THING", "1")
    with pytest.raises(ConfigError, match="ALIGNER_NO_SUCH_THING"):
        load_settings()


# --- environment parsing


@pytest.mark.parametrize("text, value", [
    ("true", True), ("TRUE", True), ("1", True), ("yes", True), ("Yes", True),
    ("false", False), ("False", False), ("0", False), ("no", False), (" no ", False),
])
def test_env_bools(text, value):
    s = load_settings(env={"ALIGNER_ALIGNMENT_EARLY_STOP": text, "ALIGNER_LINK_SEND": text})
    assert s.alignment.early_stop is value and s.link.send is value


def test_env_lists_and_numbers():
    s = load_settings(env={
        "ALIGNER_ALIGNMENT_REFERENCE_RPY_DEG": "1,2.5, -3e1",
        "ALIGNER_SITE_LAT_DEG": "47.4",
        "ALIGNER_SITE_ALT_M": "-12.5",
        "ALIGNER_ALIGNMENT_REFERENCE_SIGMA_DEG": "1e-4",
        "ALIGNER_INPUT_SYSID": "1",
        "ALIGNER_INPUT_MESSAGE": "SCALED_IMU2",
        "ALIGNER_LINK_CONNECT": "udpin:0.0.0.0:14550",
        "HOME": "/not/ours",  # not ALIGNER_*: ignored
    })
    assert s.alignment.reference_rpy_deg == (1.0, 2.5, -30.0)
    assert s.site.lat_deg == 47.4 and s.site.alt_m == -12.5 and s.alignment.reference_sigma_deg == 1e-4
    assert s.input.sysid == 1 and isinstance(s.input.sysid, int)
    assert s.input.message == "SCALED_IMU2" and s.link.connect == "udpin:0.0.0.0:14550"
    assert load_settings(env={"ALIGNER_ALIGNMENT_REFERENCE_RPY_DEG": "[0, 0, 90]"}).alignment.reference_rpy_deg == (0, 0, 90)


def test_env_empty_unsets_an_optional_key(tmp_path):
    f = _write(tmp_path, "[alignment]\nfine_s = 100\n")
    s = load_settings(env={"ALIGNER_ALIGNMENT_FINE_S": ""}, config_file=f)
    assert s.alignment.fine_s is None and s.source("alignment.fine_s") == "env:ALIGNER_ALIGNMENT_FINE_S"
    msg = _refused(env={"ALIGNER_ALIGNMENT_COARSE_S": ""})
    assert msg == "ALIGNER_ALIGNMENT_COARSE_S must be a number, got ''"


@pytest.mark.parametrize("name", sorted(SCHEMA))
def test_every_key_round_trips_through_its_environment_variable(name):
    spec = SCHEMA[name]
    samples = {"site.lat_deg": 12.5, "alignment.reference_rpy_deg": (1.0, -2.0, 3.0), "alignment.fine_s": 60.0,
               "site.name": "zurich-sitl", "alignment.sensor": "tactical", "input.message": "RAW_IMU",
               "alignment.method": "conventional", "alignment.aiding": "zupt", "site.gravity_m_s2": 9.81}
    default = read_defaults()[name]
    value = samples.get(name, default)
    if spec.type is bool:
        value = not default
    elif spec.type is float and name not in samples:
        value = default + 1.0 if default < 9 else default / 2
    elif spec.type is int:
        value = default + 1
    elif spec.type is str and name not in samples:
        value = "some/where.x"
    text = ",".join(map(str, value)) if spec.type is tuple else str(value).lower() if spec.type is bool else str(value)
    env = f"ALIGNER_{name.replace('.', '_').upper()}"
    assert spec.env == env
    s = load_settings(env={env: text})
    assert s[name] == value and s[name] != default and s.source(name) == f"env:{env}"


# --- refusals, each naming the key and where it came from


def test_the_example_message(tmp_path):
    f = _write(tmp_path, "[alignment]\ncoarse_s = -3\n")
    assert _refused(config_file=f) == f"{f}: alignment.coarse_s must be within [1, 3600], got -3"


def test_unknown_key_section_or_top_level_key_in_file(tmp_path):
    f = _write(tmp_path, "[alignment]\ncoarse_seconds = 3\n")
    msg = _refused(config_file=f)
    assert msg.startswith(f"{f}: unknown key alignment.coarse_seconds") and "coarse_s" in msg
    f = _write(tmp_path, "[site]\ncoarse_s = 3\n")
    assert "unknown key site.coarse_s (it belongs in [alignment])" in _refused(config_file=f)
    f = _write(tmp_path, "[sites]\nlat_deg = 3\n")
    assert _refused(config_file=f).startswith(f"{f}: unknown section [sites] (known: site, alignment,")
    f = _write(tmp_path, "lat_deg = 3\n")
    assert _refused(config_file=f) == f"{f}: unknown key lat_deg outside any section (it belongs in [site])"
    f = _write(tmp_path, "site = 3\n")
    assert _refused(config_file=f).startswith(f"{f}: site must be a section [site]")


def test_unknown_aligner_variable():
    msg = _refused(env={"ALIGNER_ALIGNMENT_COARSE_SS": "3"})
    assert msg.startswith("unknown environment variable ALIGNER_ALIGNMENT_COARSE_SS")
    assert "did you mean ALIGNER_ALIGNMENT_COARSE_S?" in msg
    assert "ALIGNER_TYPO" in _refused(env={"ALIGNER_TYPO": "x"})


def test_unknown_cli_key():
    assert "'alignment.coarse'" in _refused(cli={"alignment.coarse": 3.0})


@pytest.mark.parametrize("toml, message", [
    ("[alignment]\ncoarse_s = 'long'", "alignment.coarse_s must be a number, got 'long'"),
    ("[alignment]\ncoarse_s = true", "alignment.coarse_s must be a number, got True"),
    ("[site]\nlat_deg = inf", "site.lat_deg must be a finite number, got inf"),
    ("[site]\nlat_deg = nan", "site.lat_deg must be a finite number, got nan"),
    ("[input]\nsysid = 1.5", "input.sysid must be an integer, got 1.5"),
    ("[input]\nsysid = 1.0", "input.sysid must be an integer, got 1.0"),
    ("[input]\nsysid = '1'", "input.sysid must be an integer, got '1'"),
    ("[link]\nsend = 'yes'", "link.send must be true or false, got 'yes'"),
    ("[link]\nsend = 1", "link.send must be true or false, got 1"),
    ("[link]\nconnect = 14550", "link.connect must be a string, got 14550"),
    ("[alignment]\nreference_rpy_deg = '1,2,3'", "alignment.reference_rpy_deg must be a list of 3 numbers, got '1,2,3'"),
    ("[alignment]\nreference_rpy_deg = [1, 'a', 3]", "alignment.reference_rpy_deg must be a list of 3 finite numbers"),
    ("[alignment]\nreference_rpy_deg = [1, 2]", "alignment.reference_rpy_deg must be a list of exactly 3 numbers, got 2"),
    ("[alignment]\nreference_rpy_deg = [1, 2, 3, 4]", "alignment.reference_rpy_deg must be a list of exactly 3 numbers"),
    ("[site]\nlat_deg = 91", "site.lat_deg must be within [-90, 90], got 91"),
    ("[site]\nlon_deg = 360", "site.lon_deg must be within [-180, 360), got 360"),
    ("[site]\nalt_m = -501", "site.alt_m must be within [-500, 10000], got -501"),
    ("[site]\ngravity_m_s2 = 5", "site.gravity_m_s2 must be 0 (normal gravity) or within [9.7, 9.9], got 5"),
    ("[site]\nname = 'atlantis'", "site.name must be \"\" or a named site ("),
    ("[alignment]\nmethod = 'foo'", "alignment.method must be one of 'proposed', 'conventional', got 'foo'"),
    ("[alignment]\naiding = 'ZUPT'", "alignment.aiding must be one of 'auto', 'zupt', 'reference', got 'ZUPT'"),
    ("[alignment]\nsensor = 'no-such-imu'", "alignment.sensor must be a sensor profile ("),
    ("[alignment]\nreference_sigma_deg = 0", "alignment.reference_sigma_deg must be within (0, 90], got 0"),
    ("[alignment]\nfine_s = 0", "alignment.fine_s must be within (0, 86400], got 0"),
    ("[alignment]\nfilter_rate_hz = 0.25", "alignment.filter_rate_hz must be within [0.5, 200], got 0.25"),
    ("[alignment]\nmax_motion_s = 0", "alignment.max_motion_s must be within (0, 3600], got 0"),
    ("[input]\nmessage = 'ATTITUDE'", "input.message must be one of '', 'HIGHRES_IMU',"),
    ("[input]\nsysid = 256", "input.sysid must be within [0, 255], got 256"),
    ("[input]\nimu_rate_hz = 0.5", "input.imu_rate_hz must be within [1, 10000], got 0.5"),
    ("[link]\ntimeout_s = 0", "link.timeout_s must be within (0, 3600], got 0"),
    ("[link]\ncomponent_id = 255", "link.component_id must be within [1, 254], got 255"),
    ("[link]\ncomponent_id = 0", "link.component_id must be within [1, 254], got 0"),
    ("[output]\nattitude_rate_hz = 0", "output.attitude_rate_hz must be within (0, 100], got 0"),
    ("[daemon]\nenabled = 'no'", "daemon.enabled must be true or false, got 'no'"),
])
def test_bad_values_in_file(tmp_path, toml, message):
    f = _write(tmp_path, toml + "\n")
    msg = _refused(config_file=f)
    assert msg.startswith(f"{f}: {message}"), msg


@pytest.mark.parametrize("toml", [
    "[site]\nlat_deg = -90\nlon_deg = -180\nalt_m = 10000\ngravity_m_s2 = 9.9",
    "[site]\nlat_deg = 90\nlon_deg = 359.999\nalt_m = -500\ngravity_m_s2 = 9.7",
    "[site]\nname = 'canberra-sitl'",
    "[alignment]\nreference_sigma_deg = 90\nfine_s = 86400\ncoarse_s = 1\nfilter_rate_hz = 200\nmax_motion_s = 3600",
    "[alignment]\nsensor = 'my/own-imu.toml'\nreference_rpy_deg = [0, 0.5, 359]",
    "[input]\nsysid = 255\nimu_rate_hz = 10000\nmessage = 'IMU'",
    "[link]\ncomponent_id = 1\ntimeout_s = 3600\nsigned_only = true\n[output]\nattitude_rate_hz = 100",
])
def test_edges_that_are_allowed(tmp_path, toml):
    f = _write(tmp_path, toml + "\n")
    s = load_settings(env={}, config_file=f)
    data = tomllib.loads(toml)
    for sec, table in data.items():
        for k, v in table.items():
            assert s[f"{sec}.{k}"] == (tuple(v) if isinstance(v, list) else v)


def test_bad_values_from_env_name_the_variable():
    assert _refused(env={"ALIGNER_SITE_LAT_DEG": "91"}) == "ALIGNER_SITE_LAT_DEG must be within [-90, 90], got 91"
    assert _refused(env={"ALIGNER_LINK_COMPONENT_ID": "255"}) == \
        "ALIGNER_LINK_COMPONENT_ID must be within [1, 254], got 255"
    assert _refused(env={"ALIGNER_ALIGNMENT_METHOD": "foo"}) == \
        "ALIGNER_ALIGNMENT_METHOD must be one of 'proposed', 'conventional', got 'foo'"
    assert _refused(env={"ALIGNER_ALIGNMENT_REFERENCE_RPY_DEG": "1,2"}).startswith(
        "ALIGNER_ALIGNMENT_REFERENCE_RPY_DEG must be a list of exactly 3 numbers, got 2")
    assert _refused(env={"ALIGNER_ALIGNMENT_REFERENCE_RPY_DEG": "1,x,3"}) == \
        "ALIGNER_ALIGNMENT_REFERENCE_RPY_DEG must be 3 comma-separated numbers, got '1,x,3'"
    assert _refused(env={"ALIGNER_ALIGNMENT_EARLY_STOP": "maybe"}).startswith(
        "ALIGNER_ALIGNMENT_EARLY_STOP must be true or false")
    assert _refused(env={"ALIGNER_INPUT_SYSID": "1.5"}) == "ALIGNER_INPUT_SYSID must be an integer, got '1.5'"
    assert _refused(env={"ALIGNER_SITE_ALT_M": "high"}) == "ALIGNER_SITE_ALT_M must be a number, got 'high'"
    assert _refused(env={"ALIGNER_SITE_ALT_M": "nan"}) == "ALIGNER_SITE_ALT_M must be a finite number, got nan"


def test_bad_values_from_cli_name_the_option():
    assert _refused(cli={"site.lat_deg": 91.0}) == "--lat must be within [-90, 90], got 91"
    assert _refused(cli={"link.component_id": 255}) == "--component-id must be within [1, 254], got 255"
    assert _refused(cli={"alignment.method": "foo"}).startswith("--method must be one of")
    assert _refused(cli={"alignment.reference_rpy_deg": (1.0, 2.0)}).startswith(
        "--reference-rpy must be a list of exactly 3 numbers, got 2")
    assert _refused(cli={"alignment.reference_rpy_deg": "1,2"}).startswith("--reference-rpy must be a list of exactly 3")
    assert _refused(cli={"alignment.coarse_s": "abc"}) == "--coarse-s must be a number, got 'abc'"
    assert _refused(cli={"input.sysid": True}) == "--sysid must be an integer, got True"
    assert _refused(cli={"output.headless": 1}) == "--headless must be true or false, got 1"


def test_cli_strings_are_parsed_like_the_environment():
    s = load_settings({"alignment.reference_rpy_deg": "1,2,3", "alignment.coarse_s": "45", "link.send": "no"}, {})
    assert s.alignment.reference_rpy_deg == (1.0, 2.0, 3.0) and s.alignment.coarse_s == 45.0 and s.link.send is False


def test_a_bad_value_is_refused_even_if_a_higher_source_overrides_it(tmp_path):
    f = _write(tmp_path, "[site]\nlat_deg = 91\n")
    assert "site.lat_deg" in _refused(cli={"site.lat_deg": 10.0}, config_file=f)


def test_toml_syntax_error_says_the_line(tmp_path):
    f = _write(tmp_path, "[alignment]\ncoarse_s = 30\nmethod = proposed\n")
    msg = _refused(config_file=f)
    assert msg.startswith(f"{f}: not valid TOML") and "line 3" in msg


def test_missing_file(tmp_path):
    f = tmp_path / "nope.toml"
    assert _refused(config_file=f) == f"config file not found: {f}"
    assert _refused(env={"ALIGNER_CONFIG": str(f)}) == f"config file not found: {f} (named by ALIGNER_CONFIG)"


def test_config_error_is_the_bad_input_exit_code(tmp_path):
    with pytest.raises(ConfigError) as exc:
        load_settings(env={"ALIGNER_SITE_LAT_DEG": "91"})
    assert exc.value.exit_code == 4 and isinstance(exc.value, ValueError)


# --- the Settings object


def test_settings_are_read_only_and_serialisable():
    s = load_settings({"alignment.reference_rpy_deg": [1, 2, 3]}, {"ALIGNER_SITE_LAT_DEG": "47.4"})
    with pytest.raises(AttributeError):
        s.alignment.coarse_s = 1.0
    with pytest.raises(AttributeError):
        s.alignment = None
    with pytest.raises(AttributeError, match="no key 'coarse'"):
        s.alignment.coarse
    with pytest.raises(AttributeError, match="no settings section"):
        s.alignments
    with pytest.raises(KeyError):
        s.source("alignment.coarse")
    assert s.alignment.reference_rpy_deg == (1.0, 2.0, 3.0)  # a tuple: immutable
    d = s.as_dict()
    assert list(d) == list(st.SECTIONS) and d["site"]["lat_deg"] == 47.4
    assert d["alignment"]["reference_rpy_deg"] == [1.0, 2.0, 3.0] and d["alignment"]["fine_s"] is None
    assert {f"{sec}.{k}" for sec, t in d.items() for k in t} == set(SCHEMA)
    assert json.loads(json.dumps(d)) == d
    d["site"]["lat_deg"] = 0.0  # a copy
    assert s.site.lat_deg == 47.4
    assert s == load_settings({"alignment.reference_rpy_deg": (1, 2, 3)}, {"ALIGNER_SITE_LAT_DEG": "47.4"})
    assert s != load_settings(env={})
