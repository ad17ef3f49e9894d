"""Where the shared real recordings are (the tests read them): ``../shared/data`` beside
the repository. Tests take it as the ``shared_data_dir`` fixture (tests/conftest.py), or
call :func:`shared_data` where a module needs it at import (to parametrize over files).

A clone made elsewhere (CI clones into a temporary directory) finds them beside the
repository it was cloned from (its ``origin``), a git worktree beside its main checkout;
``ALIGNER_SHARED_DATA`` overrides them all.
The recordings are read in place, never copied into the project.
"""

import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _candidates():
    env = os.environ.get("ALIGNER_SHARED_DATA")
    if env:
        yield Path(env)
    yield ROOT.parent / "shared" / "data"
    try:
        common = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--path-format=absolute", "--git-common-dir"],
                                capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        common = ""
    if common:  # (a worktree's common .git is its main checkout's)
        yield Path(common).parent.parent / "shared" / "data"
    try:
        url = subprocess.run(["git", "-C", str(ROOT), "config", "--get", "remote.origin.url"], capture_output=True,
                             text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        url = ""
    if url and "://" not in url and ":" not in url.split("/")[0]:  # a local path, not a network remote
        yield Path(url).expanduser().resolve().parent / "shared" / "data"


def shared_data() -> Path:
    """The first existing candidate (or the first candidate, so a test fails naming it)."""
    cands = list(_candidates())
    for c in cands:
        if c.is_dir():
            return c
    return cands[0]


