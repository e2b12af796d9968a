"""Exceptions and warnings of socc.

Every error derives from a built-in exception so that callers can catch it by the
usual type (``ValueError`` for bad values, ``OSError`` for files), following
python-control's ``ControlDimension(ValueError)`` habit.
"""

from __future__ import annotations

__all__ = [
    "SoccError",
    "PulseShapeError",
    "PulseValueError",
    "ArchiveFormatError",
    "MissingDependencyError",
    "NotFittedError",
    "IdentificationError",
    "PhysicsWarning",
    "UnrecordedBeamWarning",
]


class SoccError(Exception):
    """Base class of every socc exception."""


class PulseShapeError(SoccError, ValueError):
    """Waveform arrays whose shapes do not fit together."""


class PulseValueError(SoccError, ValueError):
    """A parameter or waveform value outside what is physically meaningful."""


class ArchiveFormatError(SoccError, OSError):
    """An HDF5 file that does not follow the pulse-archive contract (version 1)."""


class MissingDependencyError(SoccError, ImportError):
    """An optional package a requested feature needs is not installed (the message says which)."""


class NotFittedError(SoccError, RuntimeError):
    """An estimator used before ``fit`` was called."""


class IdentificationError(SoccError, ValueError):
    """Data on which an identification cannot be carried out."""


class PhysicsWarning(UserWarning):
    """A result that is computed but physically doubtful (e.g. a parameter out of range)."""


class UnrecordedBeamWarning(PhysicsWarning):
    """Pulses that look beam-loaded on most cavities at once, with no beam current given."""
