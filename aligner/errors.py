"""The project's exceptions and warnings.

Every message says what was wrong and what to do about it.
"""

from __future__ import annotations


class AlignerError(Exception):
    """Base of every error the aligner raises on purpose."""

    exit_code = 1


class ConfigError(AlignerError, ValueError):
    """A bad configuration value, site or scenario: the message names the key."""

    exit_code = 4


class BadInputError(AlignerError, ValueError):
    """Input data that cannot be aligned (NaN, wrong units, wrong shape)."""

    exit_code = 4


class NoDataError(AlignerError):
    """Not enough usable samples for the requested phase."""

    exit_code = 3


class NotStationaryError(AlignerError):
    """The vehicle moved when the method needs it at rest."""

    exit_code = 5


class NotConvergedError(AlignerError):
    """The fine alignment did not reach its convergence thresholds."""

    exit_code = 2


class NumericalError(AlignerError, ArithmeticError):
    """The estimator's arithmetic gave no usable result (a non-finite covariance or
    estimate): the session reports status ``failed``."""

    exit_code = 7


class LinkError(AlignerError):
    """A link could not be opened or was lost."""

    exit_code = 6


class DecodeError(AlignerError):
    """A frame or message could not be decoded."""

    exit_code = 4


class HeadingUnavailableWarning(UserWarning):
    """The gyros cannot resolve the horizontal Earth rate ``W cos L`` over the window.

    No gyrocompass heading is returned; heading comes from the magnetometer, a
    reference, or is reported unavailable.
    """
