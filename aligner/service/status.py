"""What the dashboard shows: one :class:`Status` per aligner (one per vehicle).

The live service fills it from its own pipeline; ``aligner monitor`` fills the same
type from what a remote aligner publishes over MAVLink. The dashboard renders nothing
else, so both look the same.
"""

from __future__ import annotations

from dataclasses import dataclass, field

# the phases in order: their numbers are what ALN_PHASE publishes, so the published
# protocol (drivers.publish) holds them
from drivers.publish import PHASES

from .guidance import sigma_deg

PHASE_LABEL = {
    "connecting": "connecting",
    "waiting_for_imu": "waiting for IMU data (stream requested)",
    "waiting_for_rest": "waiting for the vehicle to rest",
    "coarse": "coarse alignment",
    "fine": "fine alignment",
    "result": "result",
    "monitoring": "monitoring (daemon)",
}


def sigma_points(est) -> tuple:
    """The sparklines' values of an SI estimate: ``(heading sigma, level sigma)`` in
    degrees (the level's the larger of roll and pitch), each None where it has none."""
    if est is None or est.C_b_n is None:
        return None, None
    sig = [sigma_deg(x) for x in est.euler_sigma]
    heading = sig[2] if est.euler[2] is not None else None
    level = max(sig[0], sig[1]) if sig[0] is not None and sig[1] is not None else None
    return heading, level


@dataclass
class LinkView:
    """The link as the operator sees it."""

    endpoint: str = ""
    sysid: int | None = None  # the vehicle's
    compid: int | None = None
    autopilot: str | None = None  # "ArduPilot", "PX4", ...
    message: str | None = None  # the IMU message in use
    rate_hz: float = 0.0  # measured: messages arriving per wall second
    imu_rate_hz: float | None = None  # the IMU's own rate, from the vehicle's timestamps
    dropped: int = 0  # overload drops + stream repeats
    corrupt: int = 0  # frames that failed to parse
    since_last_s: float | None = None  # wall seconds since the last IMU sample
    requested: str | None = None  # how the stream was asked for


@dataclass
class Status:
    """A snapshot of one aligner for display.

    ``doc`` is an ``aligner.result/1`` document (the running estimate while aligning,
    the final one after): the dashboard takes attitude, sigmas, biases and their
    observability from it. Histories are ``(vehicle time s, value deg)`` pairs.
    """

    phase: str = "connecting"
    progress: float = 0.0  # 0..1 within the phase
    eta_s: float | None = None  # to convergence (fine phase), s of vehicle time, None when unknown
    eta_wall_s: float | None = None  # the same in wall seconds (a vehicle faster than real time)
    t_vehicle: float | None = None
    moving: bool = False
    rest_s: float | None = 0.0  # seconds of uninterrupted rest so far (None: not known, a monitor)
    method: str = "proposed"
    doc: dict | None = None
    heading_sigma_hist: list = field(default_factory=list)
    level_sigma_hist: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    link: LinkView = field(default_factory=LinkView)
    alignments: int = 0  # results so far (daemon: more than one)
    final_status: str | None = None  # the result's status once there is one
    keys: str = "q quit  r restart"  # the keys that act (the dashboard's footer)

    @property
    def phase_index(self) -> int:
        return PHASES.index(self.phase)
