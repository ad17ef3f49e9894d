"""The emulated autopilots as data: the two flavours (the IMU messages each streams, its
boot defaults, its parameters, its HEARTBEAT), the options of a vehicle, and one IMU
message as the autopilot sends it. :mod:`sim.vehicle` runs them on a link; its module
docstring says how each flavour behaves.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402

from aligner import units as u  # noqa: E402
from aligner.errors import ConfigError  # noqa: E402
from drivers.imu_messages import BY_NAME  # noqa: E402
from drivers.links import mavlink2 as mv  # noqa: E402

from .tlog import HIGHRES_ACC_GYRO, HIGHRES_MAG, MESSAGES, TESLA_PER_GAUSS, int16_clipped  # noqa: E402

FLAVORS = ("px4", "ardupilot")
#: IMU messages each flavour streams (the first is its default ``message``)
SUPPORTED = {"px4": ("HIGHRES_IMU", "SCALED_IMU"), "ardupilot": ("RAW_IMU", "SCALED_IMU", "HIGHRES_IMU")}
INT16_MESSAGES = tuple(m for m in MESSAGES if BY_NAME[m].int16)
PX4_BOOT_RATE_HZ = 50.0
HEARTBEAT_HZ = 1.0
AUTOPILOT = {"px4": mv.MAV_AUTOPILOT_PX4, "ardupilot": mv.MAV_AUTOPILOT_ARDUPILOTMEGA}
#: the parameters the emulated autopilots have (the gyro offsets are applied to the stream:
#: what is sent is the simulated gyro minus the offset, as the autopilots do)
PARAMS = {
    "ardupilot": {"INS_GYROFFS_X": 0.0, "INS_GYROFFS_Y": 0.0, "INS_GYROFFS_Z": 0.0, "AHRS_ORIENTATION": 0.0,
                  "INS_GYR_CAL": 1.0},
    "px4": {"CAL_GYRO0_XOFF": 0.0, "CAL_GYRO0_YOFF": 0.0, "CAL_GYRO0_ZOFF": 0.0, "SENS_BOARD_ROT": 0.0},
}
GYRO_OFFSET_PARAMS = {"ardupilot": ("INS_GYROFFS_X", "INS_GYROFFS_Y", "INS_GYROFFS_Z"),
                      "px4": ("CAL_GYRO0_XOFF", "CAL_GYRO0_YOFF", "CAL_GYRO0_ZOFF")}


def _prob(name, x):
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or not 0.0 <= x <= 1.0:
        raise ConfigError(f"{name} = {x!r} is not a probability in [0, 1]")
    return float(x)


def _time(name, x, *, positive=False, allow_none=True):
    if x is None and allow_none:
        return None
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or x < 0 or (positive and x == 0):
        raise ConfigError(f"{name} = {x!r} must be a {'positive' if positive else 'non-negative'} number of seconds")
    return float(x)


@dataclass
class VehicleOptions:
    """How the emulated vehicle behaves (see :mod:`sim.vehicle`).

    Attributes
    ----------
    scenario : scenario name (``config/scenarios``) or path of a ``.toml``
    seed : simulator seed (the fault draws use a generator derived from it)
    speed : time factor: the vehicle clock runs ``speed`` times the wall clock
    flavor : ``px4`` or ``ardupilot``
    message : px4: its boot stream (default HIGHRES_IMU); ardupilot: the int16 message
        REQUEST_DATA_STREAM turns on (default RAW_IMU); also the message of :func:`sim.vehicle.write_log`
    sysid, compid : our MAVLink system and component
    duration_s : s of vehicle time to simulate (default the scenario's)
    drop, duplicate, corrupt : probability per IMU message
    pause_at, pause_s : vehicle time (s) and length (s) of a silence
    reboot_at : vehicle time (s) at which the boot clock restarts at 0
    loop : after the scenario ends keep sending heartbeats until stopped
    obey_turn : the operator who turns when told: on the aligner's STATUSTEXT
        :data:`drivers.publish.TURN_TEXT` turn about 90 deg and rest again (:mod:`sim.operator`)
    """

    scenario: str | Path
    seed: int = 0
    speed: float = 1.0
    flavor: str = "px4"
    message: str | None = None
    sysid: int = 1
    compid: int = 1
    duration_s: float | None = None
    drop: float = 0.0
    duplicate: float = 0.0
    corrupt: float = 0.0
    pause_at: float | None = None
    pause_s: float = 0.0
    reboot_at: float | None = None
    loop: bool = False
    key: bytes | None = None  # MAVLink 2 signing secret: sign what the vehicle sends
    obey_turn: bool = False

    def __post_init__(self):
        if self.flavor not in FLAVORS:
            raise ConfigError(f"flavor {self.flavor!r} is not one of {', '.join(FLAVORS)}")
        if self.message is not None and self.message not in SUPPORTED[self.flavor]:
            raise ConfigError(f"the {self.flavor} flavour does not stream {self.message!r} "
                              f"(it streams {', '.join(SUPPORTED[self.flavor])})")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ConfigError(f"seed = {self.seed!r} must be a non-negative integer")
        if (isinstance(self.speed, bool) or not isinstance(self.speed, (int, float)) or not math.isfinite(self.speed)
                or not 0 < self.speed <= 1000):
            raise ConfigError(f"speed = {self.speed!r} must be a time factor in (0, 1000]")
        for name in ("sysid", "compid"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 255:
                raise ConfigError(f"{name} = {v!r} must be an integer in 1-255")
        for name in ("drop", "duplicate", "corrupt"):
            setattr(self, name, _prob(name, getattr(self, name)))
        self.duration_s = _time("duration_s", self.duration_s, positive=True)
        self.pause_at = _time("pause_at", self.pause_at)
        self.pause_s = _time("pause_s", self.pause_s, allow_none=False)
        self.reboot_at = _time("reboot_at", self.reboot_at, positive=True)
        if self.pause_at is not None and self.pause_s <= 0:
            raise ConfigError("pause_at needs a pause_s > 0 (the length of the silence)")
        if self.pause_at is None and self.pause_s > 0:
            raise ConfigError("pause_s needs pause_at (when the silence starts)")

    @property
    def resolved_message(self) -> str:
        """``message``, or the flavour's default (px4 HIGHRES_IMU, ardupilot RAW_IMU)."""
        return self.message or SUPPORTED[self.flavor][0]

    @property
    def data_stream_message(self) -> str:
        """The int16 message ardupilot's REQUEST_DATA_STREAM turns on."""
        m = self.resolved_message
        return m if m in INT16_MESSAGES else "RAW_IMU"


def heartbeat_message(flavor: str):
    """The vehicle's HEARTBEAT: a quadrotor of the flavour's autopilot, disarmed, standby."""
    return mv.MAVLink_heartbeat_message(mv.MAV_TYPE_QUADROTOR, AUTOPILOT[flavor], 0, 0, mv.MAV_STATE_STANDBY, 3)


def imu_message(name: str, t_boot: float, gyro, accel, mag=None, imu_id: int = 0):
    """One IMU message (pymavlink), with :mod:`sim.tlog`'s scaling.

    ``t_boot`` s since boot; gyro rad/s, accel m/s^2 (FRD), mag tesla or None (NaN: absent).
    HIGHRES_IMU: float SI, mag in gauss, ``fields_updated`` 0x3F | 0x1C0 with a mag;
    RAW_IMU / SCALED_IMU: int16 milli-g, milli-rad/s, milli-gauss, rounded and clipped.
    """
    has_mag = mag is not None and bool(np.all(np.isfinite(mag)))
    m3 = np.asarray(mag, float) if has_mag else np.zeros(3)
    if name == "HIGHRES_IMU":
        a, g, m = [float(x) for x in accel], [float(x) for x in gyro], (m3 / TESLA_PER_GAUSS).tolist()
        flags = HIGHRES_ACC_GYRO | (HIGHRES_MAG if has_mag else 0)
        return mv.MAVLink_highres_imu_message(int(round(t_boot * 1e6)), *a, *g, *m, 0.0, 0.0, 0.0, 0.0, flags, imu_id)
    r = int16_clipped(np.concatenate([np.asarray(accel, float) / u.MG, np.asarray(gyro, float) / u.MRAD_S,
                                      m3 / u.MGAUSS_T])).tolist()
    if name == "RAW_IMU":
        return mv.MAVLink_raw_imu_message(int(round(t_boot * 1e6)), *r, imu_id, 0)
    if name == "SCALED_IMU":
        return mv.MAVLink_scaled_imu_message(int(round(t_boot * 1e3)) & 0xFFFFFFFF, *r, 0)
    raise ValueError(f"no encoder for {name!r}")
