"""The suite reads the shipped configuration only: the user's configuration directory
(aligner.service.config.user_dir) is pointed at an empty directory for every test and
every interpreter a test starts, so the user's own sites, sensor profiles and scenarios
cannot change a result. A test of the user's directory sets XDG_CONFIG_HOME itself."""

import os
import shutil
import tempfile

_XDG = tempfile.mkdtemp(prefix="aligner-tests-xdg-")


def pytest_configure(config):
    os.environ["XDG_CONFIG_HOME"] = _XDG


def pytest_unconfigure(config):
    shutil.rmtree(_XDG, ignore_errors=True)
