"""A plain install (``pip install .``, not editable) gives a working ``aligner``: the
wheel carries the configuration as package data, and the installed commands find it
from any directory.

Offline by construction: the wheel is built with the project venv's own setuptools
(``--no-build-isolation --no-index``; the ``test`` extra pins setuptools >= 77, the
build-system's requirement) from a copy of the source tree, so nothing is fetched and
the checkout gets no ``build/`` or ``*.egg-info``. It is installed with ``--no-deps``
into a fresh venv (``--without-pip``, by this interpreter's pip with ``--python``)
while that venv still sees nothing else. Only then does a ``.pth`` file put the project
venv's site-packages after the fresh venv's own: numpy, scipy, pymavlink and the rest
come from there, while ``aligner``, ``sim`` and ``drivers`` come from the wheel (a
directory named in a ``.pth`` is not itself scanned for ``.pth`` files, so the editable
install's import hook in the project venv stays out). ``--system-site-packages`` would
not do: it exposes the base interpreter's packages, not a venv's.
"""

import json
import os
import subprocess
import sys
import sysconfig
import zipfile
from importlib.metadata import version
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
# what a source distribution would not hold: the checkout's own state and the tests
_NOT_SOURCE = (".git", ".venv", "build", "*.egg-info", "__pycache__", ".pytest_cache", ".hypothesis", "out", "tests")


def _run(args, **kw):
    return subprocess.run([str(a) for a in args], capture_output=True, text=True, timeout=600, **kw)


def _clean_env(**extra) -> dict:
    """The environment without anything that would import this checkout."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "PIP_REQUIRE_VIRTUALENV")}
    env.update(PIP_DISABLE_PIP_VERSION_CHECK="1", PIP_NO_INPUT="1", **extra)
    return env


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(the built wheel, the fresh venv's bin directory, its build output)."""
    import shutil

    assert int(version("setuptools").split(".")[0]) >= 77, "the wheel needs setuptools >= 77 (make setup installs it)"
    work = tmp_path_factory.mktemp("install")
    src = work / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(*_NOT_SOURCE))
    wheels = work / "wheels"
    b = _run([sys.executable, "-m", "pip", "wheel", "-v", "--no-deps", "--no-build-isolation", "--no-index", "-w", wheels, src],
             env=_clean_env())
    assert b.returncode == 0, b.stdout[-3000:] + b.stderr[-3000:]
    (wheel,) = wheels.glob("aligner-*.whl")

    venv = work / "venv"
    v = _run([sys.executable, "-m", "venv", "--without-pip", venv])
    assert v.returncode == 0, v.stderr
    py = venv / "bin" / "python"
    i = _run([sys.executable, "-m", "pip", "--python", py, "install", "--no-deps", "--no-index", wheel], env=_clean_env())
    assert i.returncode == 0, i.stdout[-2000:] + i.stderr[-2000:]
    site = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
    ours = dict.fromkeys(sysconfig.get_paths()[k] for k in ("purelib", "platlib"))  # the project venv's
    (site / "zz-aligner-test-deps.pth").write_text("".join(f"{p}\n" for p in ours))
    return wheel, venv / "bin", b.stdout + b.stderr


def test_the_build_prints_no_deprecation_warning(installed):
    _, _, log = installed
    bad = [ln for ln in log.splitlines() if "deprecat" in ln.lower() or "SetuptoolsWarning" in ln or "BuildBackendWarning" in ln]
    assert not bad, "\n".join(bad)


def test_the_wheel_carries_every_module_and_config_file(installed):
    wheel, _, _ = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {p.relative_to(ROOT).as_posix() for top in ("aligner", "drivers", "sim") for p in (ROOT / top).rglob("*.py")}
    assert modules and not modules - names, sorted(modules - names)
    shipped = {p.relative_to(ROOT / "config").as_posix() for p in (ROOT / "config").rglob("*") if p.is_file()}
    assert shipped and {"default.toml", "sites.toml"} <= shipped
    assert {f"aligner/defaults/{n}" for n in shipped} <= names
    assert not any(n.startswith(("config/", "tests/")) for n in names)


def test_the_installed_aligner_replays_a_simulated_log_and_runs_the_demo(installed, tmp_path):
    _, bin_, _ = installed
    elsewhere = tmp_path / "elsewhere"  # neither the checkout nor its parent
    elsewhere.mkdir()
    env = _clean_env(XDG_CONFIG_HOME=str(tmp_path / "xdg"))
    pr = _run([bin_ / "python", "-c", "import aligner, sim, drivers; print(aligner.__file__, sim.__file__, drivers.__file__)"],
              cwd=elsewhere, env=env)
    assert pr.returncode == 0, pr.stderr
    for f in pr.stdout.split():
        assert Path(f).is_relative_to(bin_.parent) and not Path(f).is_relative_to(ROOT), f

    pr = _run([bin_ / "aligner", "sim", "--scenario", "mems", "--seed", "0", "--duration-s", "60", "--out", "m.tlog"],
              cwd=elsewhere, env=env)
    assert pr.returncode == 0 and (elsewhere / "m.tlog").stat().st_size > 0, pr.stderr
    pr = _run([bin_ / "aligner", "replay", "m.tlog", "--site", "scenario", "--sensor", "industrial-mems", "--json", "r.json",
               "--headless"], cwd=elsewhere, env=env)
    assert pr.returncode == 0, pr.stderr
    doc = json.loads((elsewhere / "r.json").read_text())
    assert doc["schema"] == "aligner.result/1" and doc["status"] == "aligned"
    assert doc["site"]["lat_deg"] == pytest.approx(34.35)  # the shipped sites.toml's "scenario"

    pr = _run([bin_ / "aligner", "demo", "--offline"], cwd=elsewhere, env=env)
    assert pr.returncode == 0, pr.stderr
    assert "two-position" in pr.stdout and "conventional" in pr.stdout and "proposed" in pr.stdout

    for command, directory in (("sensors", "sensors"), ("scenarios", "scenarios")):
        pr = _run([bin_ / "aligner", command], cwd=elsewhere, env=env)
        assert pr.returncode == 0, pr.stderr
        assert [ln.split()[0] for ln in pr.stdout.splitlines()] == sorted(p.stem for p in (ROOT / "config" / directory).glob("*.toml"))
