"""Unit conversions used at the edges (CLI, reports, archive truth).

Inside socc every angular frequency is in rad/s; a quantity in Hz carries ``_hz``
in its name. Quality factors and half bandwidths are related by
``half_bandwidth = w0 / (2 Q)`` with ``w0 = 2 pi f0``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "hz_to_rad_per_s",
    "rad_per_s_to_hz",
    "q_to_half_bandwidth",
    "half_bandwidth_to_q",
    "loaded_q",
]

TWO_PI = 2.0 * np.pi


def hz_to_rad_per_s(frequency_hz):
    """Convert a frequency in Hz to an angular frequency in rad/s."""
    return TWO_PI * np.asarray(frequency_hz, dtype=float)


def rad_per_s_to_hz(angular_frequency):
    """Convert an angular frequency in rad/s to Hz."""
    return np.asarray(angular_frequency, dtype=float) / TWO_PI


def q_to_half_bandwidth(quality_factor, f0_hz):
    """Half bandwidth ``w12 = 2 pi f0 / (2 Q)`` in rad/s of a resonator with quality factor Q."""
    return TWO_PI * np.asarray(f0_hz, dtype=float) / (2.0 * np.asarray(quality_factor, dtype=float))


def half_bandwidth_to_q(half_bandwidth, f0_hz):
    """Quality factor ``Q = 2 pi f0 / (2 w12)`` from a half bandwidth in rad/s."""
    return TWO_PI * np.asarray(f0_hz, dtype=float) / (2.0 * np.asarray(half_bandwidth, dtype=float))


def loaded_q(external_q, intrinsic_q):
    """Loaded quality factor from eq. (1) of the paper: ``1/QL = 1/Qext + 1/Q0``."""
    external_q = np.asarray(external_q, dtype=float)
    intrinsic_q = np.asarray(intrinsic_q, dtype=float)
    return 1.0 / (1.0 / external_q + 1.0 / intrinsic_q)
