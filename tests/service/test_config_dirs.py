"""The shipped configuration and the user's configuration directory (XDG): what a name
resolves to, what the listings print, and that a run uses the user's files."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from aligner import units as u
from aligner.configfiles import config_files, load_sensor_profile, sensor_profile_names, shipped_dir, user_dir
from aligner.errors import ConfigError
from aligner.service.cli import main
from aligner.service.config import catalogue, known_sites, load_site, site_names

ROOT = Path(__file__).resolve().parents[2]

MY_IMU = """name = "my-imu"
description = "the bench unit"
[accel]
bias_sigma_ug = 800.0
vrw_ug_rthz = 30.0
[gyro]
bias_sigma_dph = 4.0
arw_deg_rth = 0.01
"""
TACTICAL_OVER = MY_IMU.replace('"my-imu"', '"tactical"').replace("bias_sigma_dph = 4.0", "bias_sigma_dph = 7.0")
MY_SITES = """[sites.my-field]
lat_deg = 51.5
lon_deg = -0.12
alt_m = 20.0
[sites.scenario]
lat_deg = 10.0
"""


@pytest.fixture
def home(tmp_path, monkeypatch):
    """An empty user configuration directory ($XDG_CONFIG_HOME/aligner)."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))
    d = tmp_path / "xdg" / "aligner"
    (d / "sensors").mkdir(parents=True)
    (d / "scenarios").mkdir()
    return d


def test_the_shipped_configuration_is_the_repository_config_in_a_checkout():
    # the suite imports this checkout's aligner: its data are config/ beside the package
    assert Path(os.fspath(shipped_dir())) == ROOT / "config"
    on_disk = {p.stem for p in (ROOT / "config" / "sensors").glob("*.toml")}
    assert set(sensor_profile_names()) == on_disk and all(f.origin == "shipped" for f in config_files("sensors").values())


def test_user_dir_follows_xdg(tmp_path):
    assert user_dir({"XDG_CONFIG_HOME": str(tmp_path)}) == tmp_path / "aligner"
    # unset, empty or relative (the XDG spec: ignored): ~/.config
    for env in ({}, {"XDG_CONFIG_HOME": ""}, {"XDG_CONFIG_HOME": "rel/dir"}):
        assert user_dir(env) == Path.home() / ".config" / "aligner"


def test_user_profiles_extend_and_override_the_shipped(home):
    shipped_tactical = load_sensor_profile("tactical")
    (home / "sensors" / "my-imu.toml").write_text(MY_IMU)
    assert "my-imu" in sensor_profile_names() and "tactical" in sensor_profile_names()
    s = load_sensor_profile("my-imu")
    assert s.name == "my-imu" and s.gyro_bias_sigma == pytest.approx(4.0 * u.DPH)
    assert load_sensor_profile("tactical").gyro_bias_sigma == shipped_tactical.gyro_bias_sigma
    (home / "sensors" / "tactical.toml").write_text(TACTICAL_OVER)
    assert load_sensor_profile("tactical").gyro_bias_sigma == pytest.approx(7.0 * u.DPH)
    f = config_files("sensors")
    assert (f["my-imu"].origin, f["my-imu"].overrides) == ("user", False)
    assert (f["tactical"].origin, f["tactical"].overrides) == ("user", True)
    assert f["navigation"].origin == "shipped"


def test_a_path_is_never_looked_up(home, tmp_path):
    # --sensor FILE.toml: the file, even where a user's profile has the same stem
    (home / "sensors" / "tactical.toml").write_text(TACTICAL_OVER)
    p = tmp_path / "tactical.toml"
    p.write_text(MY_IMU.replace("bias_sigma_dph = 4.0", "bias_sigma_dph = 9.0"))
    assert load_sensor_profile(str(p)).gyro_bias_sigma == pytest.approx(9.0 * u.DPH)
    with pytest.raises(ConfigError, match="config file not found"):
        load_sensor_profile(str(tmp_path / "none.toml"))


def test_user_sites_add_and_replace_whole_tables(home):
    (home / "sites.toml").write_text(MY_SITES)
    assert {"my-field", "scenario", "zurich-sitl"} <= set(site_names())
    s = load_site("my-field").as_dict()
    assert s["lat_deg"] == pytest.approx(51.5) and s["lon_deg"] == pytest.approx(-0.12)
    # the user's [sites.scenario] replaces the shipped one as a whole: no shipped lon/alt
    s = load_site("scenario").as_dict()
    assert (s["lat_deg"], s["lon_deg"], s["alt_m"]) == pytest.approx((10.0, 0.0, 0.0))
    assert known_sites()["scenario"].overrides and known_sites()["zurich-sitl"].origin == "shipped"


def test_bad_user_files_are_named(home):
    (home / "sites.toml").write_text("[sites.x]\nlat_deg = 'north'\n")
    with pytest.raises(ConfigError, match=r"sites\.toml: sites\.x\.lat_deg must be a finite number"):
        load_site("x")
    (home / "sites.toml").write_text("sites = 3\n")
    with pytest.raises(ConfigError, match=r"sites\.toml: sites must be \[sites\.NAME\] tables"):
        site_names()
    (home / "sensors" / "broken.toml").write_text("[accel\n")
    with pytest.raises(ConfigError, match="broken.toml: not valid TOML"):
        load_sensor_profile("broken")


def test_user_scenarios_resolve_their_sensor_in_the_user_directory(home):
    from sim.scenario import load_scenario, scenario_names

    (home / "sensors" / "my-imu.toml").write_text(MY_IMU)
    text = (shipped_dir() / "scenarios" / "self-tactical.toml").read_text()
    (home / "scenarios" / "my-rest.toml").write_text(
        text.replace('name = "self-tactical"', 'name = "my-rest"').replace('sensor = "tactical"', 'sensor = "my-imu"'))
    assert "my-rest" in scenario_names() and "paper" in scenario_names()
    sc = load_scenario("my-rest")
    assert sc.name == "my-rest" and sc.sensor == "my-imu" and sc.path == str(home / "scenarios" / "my-rest.toml")
    with pytest.raises(ConfigError, match="unknown scenario 'nope' .*my-rest"):
        load_scenario("nope")


def test_the_listings_print_one_line_per_name_with_its_origin(home, capsys):
    (home / "sensors" / "my-imu.toml").write_text(MY_IMU)
    (home / "sensors" / "tactical.toml").write_text(TACTICAL_OVER)
    (home / "sites.toml").write_text(MY_SITES)
    for command, names in (("sensors", sensor_profile_names()), ("sites", site_names()),
                           ("scenarios", list(config_files("scenarios")))):
        assert main([command]) == 0
        lines = capsys.readouterr().out.splitlines()
        assert [ln.split()[0] for ln in lines] == names  # one line each, sorted
        assert len(lines) == len(catalogue(command))
    assert main(["sensors"]) == 0
    out = {ln.split()[0]: ln for ln in capsys.readouterr().out.splitlines()}
    assert "the bench unit" in out["my-imu"] and out["my-imu"].endswith("[user]")
    assert out["tactical"].endswith("[user, overrides shipped]") and out["navigation"].endswith("[shipped]")
    assert main(["sites"]) == 0
    out = {ln.split()[0]: ln for ln in capsys.readouterr().out.splitlines()}
    assert "lat 51.5 deg, lon -0.12 deg, alt 20 m" in out["my-field"] and out["my-field"].endswith("[user]")
    assert "lat 47.397742 deg" in out["zurich-sitl"]


def test_a_replay_uses_the_users_site_and_profile(home, tmp_path):
    from sim.scenario import simulate
    from sim.tlog import write_tlog

    (home / "sensors" / "my-imu.toml").write_text(MY_IMU)
    (home / "sites.toml").write_text(MY_SITES)
    p = tmp_path / "m.tlog"
    write_tlog(p, simulate("mems", 0, duration_s=40.0).imu)
    out = tmp_path / "r.json"
    args = [sys.executable, "-m", "aligner", "replay", str(p), "--site", "my-field", "--sensor", "my-imu", "--coarse-s", "10",
            "--json", str(out), "--headless"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))  # XDG_CONFIG_HOME from the fixture
    pr = subprocess.run(args, capture_output=True, text=True, env=env)
    assert pr.returncode == 0, pr.stderr
    doc = json.loads(out.read_text())
    assert doc["status"] == "aligned"
    assert doc["site"]["lat_deg"] == pytest.approx(51.5) and doc["site"]["lon_deg"] == pytest.approx(-0.12)
    # the same command without the user's directory: neither name is known
    env["XDG_CONFIG_HOME"] = str(tmp_path / "elsewhere")
    pr = subprocess.run(args, capture_output=True, text=True, env=env)
    assert pr.returncode == 4 and "'my-" in pr.stderr and "Traceback" not in pr.stderr
