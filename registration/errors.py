"""Errors and warnings for registration input that cannot (or should not) be trusted.

Every error is a `ValueError`, so the CLI prints it as one line and exits 2.
"""

from __future__ import annotations


class RegistrationError(ValueError):
    """Registration input that would give a wrong or untrustworthy answer."""


class TooFewPairsError(RegistrationError):
    """Fewer than three landmark pairs (a rigid fit needs three non-collinear points)."""


class NonFiniteError(RegistrationError):
    """A coordinate or weight is NaN or infinite."""


class DuplicateNameError(RegistrationError):
    """The same landmark name appears twice in one set."""


class NameMismatchError(RegistrationError):
    """The two landmark sets do not hold the same names."""


class CollinearError(RegistrationError):
    """The landmarks lie (nearly) on a line, so rotation about that line is undetermined."""


class ReflectionError(RegistrationError):
    """The sets are mirror images: the best fit is a reflection, not a rigid motion."""


class SurfaceRefinementError(RegistrationError):
    """Surface refinement input is unusable, or it wants to move too far from the landmark fit."""


class HandEyeError(RegistrationError):
    """Hand-eye calibration poses that cannot determine the answer."""


class RegistrationWarning(UserWarning):
    """The registration is valid but close to degenerate: check the predicted TRE."""
