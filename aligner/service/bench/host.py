"""The host: this process's resident size and CPU time, free UDP ports, the environment of
a child interpreter that imports this checkout, the machine's description, and the wait
for a live aligner's link."""

from __future__ import annotations

import asyncio
import os
import platform
import resource
import socket
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[3]


def child_env() -> dict:
    """The environment for a child interpreter that imports this checkout."""
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


async def link_open(live, task) -> None:
    """Wait until a LiveAligner's link is open (a UDP listener is then bound)."""
    while live.link is None or not live.link.is_open:
        if task.done():
            raise RuntimeError("the live aligner did not open its link")
        await asyncio.sleep(0.01)


async def watch_child(proc, task, sample, every_s: float = 0.5) -> None:
    """Call ``sample()`` every ``every_s`` until the child process ``proc`` exits or the
    aligner's ``task`` ends (the memory and soak sections' series)."""
    while True:
        try:
            await asyncio.wait_for(proc.wait(), every_s)
            return
        except asyncio.TimeoutError:
            pass
        if task.done():
            return
        sample()


def rss_mb() -> float:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) / 1024.0  # (peak, where /proc is missing)


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def machine_info() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    import pymavlink

    from ... import __version__

    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__,
            "pymavlink": getattr(pymavlink, "__version__", None), "platform": platform.platform(),
            "aligner": __version__}
