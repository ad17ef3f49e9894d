"""The BROAD benchmark reader, kept here for the simulator's users: it lives in
:mod:`drivers.broad` (``aligner replay`` reads BROAD trials through it)."""

from drivers.broad import (BERLIN_LAT_DEG, BERLIN_LON_DEG, P_ENU_TO_NED, REQUIRED_KEYS, T_IMU_TO_FRD,  # noqa: F401
                           BroadRecording, load_broad, read_broad)
