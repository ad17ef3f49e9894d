"""What the situation allows (:class:`Aiding`) and the tuning that is not a property of the
sensor (:class:`AlignConfig`): the fine alignment's options, checked when made."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import BadInputError

METHODS = ("proposed", "conventional")


@dataclass(frozen=True)
class Aiding:
    """What the situation allows (all SI / radians).

    Attributes
    ----------
    zupt : zero-velocity updates while at rest
    position : known-position updates
    reference_rpy : (3,) rad, a reference attitude (roll, pitch, yaw) valid while the
        vehicle rests in its first orientation; None for self-alignment
    reference_sigma : (3,) rad, its sigma per Euler angle
    magnetometer : use magnetic heading
    declination : rad, magnetic declination at the site (needed with magnetometer)
    mag_hard_iron : (3,) tesla, compass calibration subtracted from the field
    mag_heading_sigma : rad, systematic heading sigma of the compass (declination model
        and calibration residual); white noise comes from the sensor profile
    """

    zupt: bool = True
    position: bool = True
    reference_rpy: tuple | None = None
    reference_sigma: tuple = (np.deg2rad(1e-5),) * 3
    magnetometer: bool = False
    declination: float | None = None
    mag_hard_iron: tuple = (0.0, 0.0, 0.0)
    mag_heading_sigma: float = np.deg2rad(0.5)

    def __post_init__(self):
        if self.reference_rpy is not None:
            ref = np.asarray(self.reference_rpy, dtype=float)
            if ref.shape != (3,) or not np.all(np.isfinite(ref)):
                raise BadInputError(f"reference_rpy must be three finite angles (roll, pitch, yaw), got shape {ref.shape}")
            sig = np.asarray(self.reference_sigma, dtype=float)
            if sig.shape != (3,) or not np.all(sig > 0):
                raise BadInputError("reference_sigma must be three positive angles")
        if self.declination is not None and not np.isfinite(self.declination):
            raise BadInputError("declination must be finite")

    def names(self) -> list[str]:
        out = []
        if self.zupt:
            out.append("zupt")
        if self.position:
            out.append("position")
        if self.reference_rpy is not None:
            out.append("reference")
        if self.magnetometer:
            out.append("magnetometer")
        return out


@dataclass(frozen=True)
class AlignConfig:
    """Tuning that is not a property of the sensor.

    Attributes
    ----------
    method : "proposed" or "conventional"
    filter_rate_hz : covariance and update rate (the mechanization follows every sample)
    coarse_s : s of rest for the coarse phase
    position_sigma_m : how well the site is known
    gravity_sigma : m/s^2, uncertainty of the gravity value (None: 30 micro-g for the
        normal-gravity model, 0.1 micro-g for a measured value)
    zupt_sigma : m/s, floor of the zero-velocity measurement noise (vibration adds to it)
    second_pass : re-run the fine filter from the start after an orientation change
        (method.md section 10: large initial heading errors break the linearization)
    coarse_method : "auto", "analytic" or "inertial"
    max_passes : at most this many re-runs of the conventional filter (it stops when the
        start attitude moves less than 0.001 deg between passes)
    """

    method: str = "proposed"
    filter_rate_hz: float = 5.0
    coarse_s: float = 30.0
    position_sigma_m: float = 1.0
    gravity_sigma: float | None = None
    zupt_sigma: float = 1e-5
    second_pass: bool = True
    coarse_method: str = "auto"
    max_passes: int = 3

    def __post_init__(self):
        if self.method not in METHODS:
            raise BadInputError(f"method must be one of {METHODS}, got {self.method!r}")
        if not 0.5 <= self.filter_rate_hz <= 200.0:
            raise BadInputError(f"filter_rate_hz must be within [0.5, 200], got {self.filter_rate_hz}")
        if not self.coarse_s > 0:
            raise BadInputError(f"coarse_s must be positive, got {self.coarse_s}")
